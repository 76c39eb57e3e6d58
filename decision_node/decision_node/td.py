"""The TD learning step: the (double) DQN target and one gradient step on a minibatch.

:class:`Learner` is what learns: the online network, the target network it bootstraps from
(a copy synced every ``target_update_steps``) and the optimiser of the online network. The
trainer drives it through a few methods (``learn``, ``sync_target``, ``policy``,
``network``, ``save``, ``load``) that the compiled
:class:`~decision_node.fast_learner.NumbaLearner` has as well.
"""

from typing import NamedTuple

import torch
import torch.nn.functional as F

from .agent import Policy, QNetwork

STATE_FILE = 'learner.pt'
"""The torch learner's file in a run's checkpoint folder."""


class DeviceError(ValueError):
    """A torch device that this machine does not have (one line)."""


class Learner(NamedTuple):
    """The online network, its target copy and the online network's optimiser."""

    online: torch.nn.Module
    target: torch.nn.Module
    optimizer: torch.optim.Optimizer

    def learn(self, buffer, n_updates, rng, config, learning_rate):
        """``n_updates`` TD updates on uniform minibatches of ``buffer``: [(loss, mean Q)]."""
        set_learning_rate(self.optimizer, learning_rate)
        device = next(self.online.parameters()).device
        return [td_update(self.online, self.target, self.optimizer,
                          buffer.sample(config.batch_size, rng).to(device), config.gamma,
                          config.double, config.max_grad_norm) for _ in range(n_updates)]

    def sync_target(self):
        """Copy the online weights to the target network."""
        self.target.load_state_dict(self.online.state_dict())

    def network(self):
        """The online network (what a policy checkpoint holds)."""
        return self.online

    def policy(self):
        """The acting policy: a numpy copy of the online network, refreshed by ``sync``."""
        return Policy(self.online)

    def save(self, folder):
        """Write networks, optimiser and torch's random state to ``folder``."""
        torch.save({'online': self.online.state_dict(), 'target': self.target.state_dict(),
                    'optimizer': self.optimizer.state_dict(),
                    'torch_rng': torch.get_rng_state()}, folder / STATE_FILE)

    def load(self, folder):
        """Restore :meth:`save` output from ``folder``."""
        path = folder / STATE_FILE
        if not path.exists():
            raise ValueError(f'{folder}: no {STATE_FILE}; the run was not trained with '
                             '--learner torch')
        saved = torch.load(path, weights_only=True,
                           map_location=next(self.online.parameters()).device)
        self.online.load_state_dict(saved['online'])
        self.target.load_state_dict(saved['target'])
        self.optimizer.load_state_dict(saved['optimizer'])
        torch.set_rng_state(saved['torch_rng'].cpu())


def check_device(device):
    """``device`` as a torch device; :class:`DeviceError` if this machine lacks it."""
    if device == 'cuda' and not torch.cuda.is_available():
        raise DeviceError('TrainConfig.device cuda: torch finds no CUDA device on this '
                          'machine (torch.cuda.is_available() is False); use --device cpu')
    return torch.device(device)


def make_learner(spec, learning_rate, device='cpu'):
    """A fresh :class:`Learner`: online and target networks of ``spec``, the same weights.

    ``device`` is 'cpu' or 'cuda' (:class:`DeviceError` where there is none).
    """
    device = check_device(device)
    online, target = QNetwork(spec), QNetwork(spec)
    target.load_state_dict(online.state_dict())
    online, target = online.to(device), target.to(device)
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
