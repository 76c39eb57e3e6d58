"""The TD learning step: the (double) DQN target and one gradient step on a minibatch.

:class:`Learner` is what learns: the online network, the target network it bootstraps from
(a copy synced every ``target_update_steps``) and the optimiser of the online network.
"""

from typing import NamedTuple

import torch
import torch.nn.functional as F

from .agent import QNetwork


class Learner(NamedTuple):
    """The online network, its target copy and the online network's optimiser."""

    online: torch.nn.Module
    target: torch.nn.Module
    optimizer: torch.optim.Optimizer


def make_learner(spec, learning_rate):
    """A fresh :class:`Learner`: online and target networks of ``spec``, the same weights."""
    online, target = QNetwork(spec), QNetwork(spec)
    target.load_state_dict(online.state_dict())
    # The fused Adam kernel: one call per step instead of a dozen per parameter tensor.
    optimizer = torch.optim.Adam(online.parameters(), lr=learning_rate, fused=True)
    return Learner(online, target, optimizer)


def set_learning_rate(optimizer, learning_rate):
    """Set the learning rate of every parameter group (for a schedule)."""
    for group in optimizer.param_groups:
        group['lr'] = learning_rate


def td_target(online, target, rewards, next_obs, dones, gamma, double=True, next_masks=None,
              horizons=None):
    """The bootstrapped TD target r + gamma^h (1 - done) Q_T(s', a*).

    Double DQN (van Hasselt et al.): the online network picks a* = argmax_a Q_M(s', a), the
    target network evaluates it, which removes the max operator's overestimation. Without
    ``double``, a* = argmax_a Q_T(s', a) (the original DQN target). ``next_masks`` (B, A)
    bool restricts a* to the actions the safety shield allows in s' (what the shielded
    greedy policy would do there). ``horizons`` (B,) are the steps of n-step transitions
    (h = 1 where None).
    """
    with torch.no_grad():
        next_q = target(next_obs)
        pick = online(next_obs) if double else next_q
        if next_masks is not None:
            pick = pick.masked_fill(~next_masks, -torch.inf)
        best = pick.argmax(dim=1, keepdim=True)
        discount = gamma if horizons is None else torch.pow(gamma, horizons)
        return rewards + discount * (1.0 - dones) * next_q.gather(1, best).squeeze(1)


def td_update(online, target, optimizer, batch, gamma, double, max_grad_norm):
    """One gradient step on a minibatch (:class:`Batch`); returns (TD loss, mean Q)."""
    y = td_target(online, target, batch.rewards, batch.next_obs, batch.dones, gamma, double,
                  batch.next_masks, batch.horizons)
    q = online(batch.obs).gather(1, batch.actions[:, None]).squeeze(1)
    # Huber loss: less sensitive to the large completion bonus and collision penalty.
    loss = F.smooth_l1_loss(q, y)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(online.parameters(), max_grad_norm)
    optimizer.step()
    return float(loss.detach()), float(q.detach().mean())
