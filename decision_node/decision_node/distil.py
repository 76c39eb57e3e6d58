"""Shield distillation: a network that predicts the safety shield's mask from the observation.

The safety shield (``highway_gym.shield``) rolls every action out against a model of the
other cars; it needs the world state and costs a rollout per action. A *safety head* learns
its answer from the observation alone: ``highway-distil policy POLICY --out FILE`` drives
``POLICY`` with the shield on (and a share of random safe actions, so that the head also
sees states off the greedy path), records the shield's mask at every step, fits a
classifier (one logistic output per action, an MLP on the normalised, flattened
observation; the unsafe examples weigh more, since calling an unsafe action safe is the
costly mistake) and writes a checkpoint holding the policy's network unchanged and the
head. ``highway-distil generalists`` does it for the shipped ``mixed`` generalists and ships
the best seeds (:mod:`decision_node.distil_ship`).

A policy with a head (:class:`~decision_node.agent.Policy`) that is given no shield mask
acts greedily among the actions whose predicted probability of being safe exceeds the
head's threshold (the most probably safe one when none does): it drives without the shield,
the world model and the rollouts, from its observation alone. With a shield mask the mask
decides and the head is not used. The head's tensors sit in the checkpoint as
``safety.<name>`` and its shape and threshold in the metadata (``safety_head``); a checkpoint
without them loads as before.

Distillation episodes use seeds of their own: environment i of distillation seed s starts
from ``DISTIL_SEED_BASE + s * 10_000 + i`` (no evaluation or test seed).
"""

import argparse
import json
import math
import pathlib
import sys

import numpy as np
import torch
from torch import nn

from highway_gym.envs import HighwayVecEnv
from highway_gym.options import env_options
from highway_gym.shield import ShieldParams

from .evaluation import observation_params_of, policy_config

DISTIL_SEED_BASE = 1_500_000_000
"""Environment i of distillation seed s starts from DISTIL_SEED_BASE + s * 10_000 + i."""

PREFIX = 'safety.'
"""Name prefix of the head's tensors in a checkpoint."""

META_KEY = 'safety_head'
"""Metadata key of the head's shape, threshold and how it was made."""


class SafetyHead(nn.Module):
    """P(action safe | observation): normalisation, an MLP, one logit per action."""

    def __init__(self, obs_dim, n_actions, hidden=256, layers=3):
        """A head for flattened observations of ``obs_dim`` values and ``n_actions`` actions."""
        super().__init__()
        for name, value in (('obs_dim', obs_dim), ('n_actions', n_actions), ('hidden', hidden),
                            ('layers', layers)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f'SafetyHead {name} must be a positive integer, got {value!r}')
        self.shape = {'obs_dim': int(obs_dim), 'n_actions': int(n_actions),
                      'hidden': int(hidden), 'layers': int(layers)}
        self.register_buffer('mean', torch.zeros(obs_dim))
        self.register_buffer('scale', torch.ones(obs_dim))
        blocks, width = [], int(obs_dim)
        for _ in range(int(layers)):
            blocks += [nn.Linear(width, int(hidden)), nn.ReLU()]
            width = int(hidden)
        self.net = nn.Sequential(*blocks, nn.Linear(width, int(n_actions)))

    def forward(self, x):
        """Logits (B, n_actions) of float32 observations (B, ...)."""
        return self.net((x.flatten(1) - self.mean) / self.scale)

    def safe_probability(self, obs):
        """Probabilities (B, n_actions) that each action is safe, numpy in and out."""
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        with torch.no_grad():
            return torch.sigmoid(self(x)).numpy()


def safe_mask(head, obs, threshold):
    """(B, A) bool: the actions ``head`` deems safe above ``threshold``, at least one a row."""
    p = head.safe_probability(obs)
    valid = p > threshold
    none = ~valid.any(axis=1)
    if none.any():
        valid[none] = p[none] == p[none].max(axis=1, keepdims=True)
    return valid


def head_tensors(head):
    """The head's tensors, named for a checkpoint."""
    return {PREFIX + k: v for k, v in head.state_dict().items()}


def head_from_checkpoint(tensors, info, spec, where):
    """Rebuild a :class:`SafetyHead` from a checkpoint's tensors and ``safety_head`` metadata.

    ``spec`` is the policy's :class:`~decision_node.agent.NetworkSpec`: the head must take
    its observation and give its actions. Raises ``ValueError`` naming ``where`` and the
    field when something does not fit.
    """
    if not isinstance(info, dict):
        raise ValueError(f'{where}: {META_KEY} must be a mapping, got {info!r}')
    threshold = info.get('threshold')
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) \
            or not 0.0 <= threshold < 1.0:
        raise ValueError(f'{where}: {META_KEY}.threshold must be in [0, 1), got {threshold!r}')
    try:
        head = SafetyHead(info.get('obs_dim'), info.get('n_actions'), info.get('hidden'),
                          info.get('layers'))
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{where}: {META_KEY}: {exc}') from None
    if head.shape['obs_dim'] != math.prod(spec.obs_shape) \
            or head.shape['n_actions'] != spec.n_actions:
        raise ValueError(f'{where}: {META_KEY} is for {head.shape["obs_dim"]} inputs and '
                         f'{head.shape["n_actions"]} actions, the network has '
                         f'{math.prod(spec.obs_shape)} and {spec.n_actions}')
    weights = {k[len(PREFIX):]: v for k, v in tensors.items() if k.startswith(PREFIX)}
    expected = head.state_dict()
    if set(weights) != set(expected):
        raise ValueError(f'{where}: the {PREFIX}* tensors do not match {META_KEY} (missing '
                         f'{sorted(set(expected) - set(weights))[:3]}, unexpected '
                         f'{sorted(set(weights) - set(expected))[:3]})')
    for name, tensor in weights.items():
        if tuple(tensor.shape) != tuple(expected[name].shape) \
                or not bool(torch.isfinite(tensor).all()):
            raise ValueError(f'{where}: tensor {PREFIX}{name} has the wrong shape or is not '
                             f'finite')
    head.load_state_dict(weights)
    return head.eval(), float(threshold)


def collect(policy, scenario, observation, steps, seed=0, num_envs=256, explore=0.1,
            shield_params=None, progress=None):
    """(X, M): ``steps`` observations (float32, flattened) and the shield's masks (bool).

    ``policy`` drives ``num_envs`` environments of ``scenario`` with the shield on; with
    probability ``explore`` per step and environment it takes a random safe action instead.
    ``progress`` (optional) is called with the number of steps collected so far.
    """
    if not 0.0 <= explore <= 1.0:
        raise ValueError(f'explore must be in [0, 1], got {explore!r}')
    kwargs = dict(env_options(policy_config(policy)), fewer_lanes_ok=True,
                  observation_params=observation_params_of(policy, observation))
    env = HighwayVecEnv(num_envs, scenario, observation,
                        shield_params=shield_params or ShieldParams(), **kwargs)
    obs, _ = env.reset(seed=[DISTIL_SEED_BASE + seed * 10_000 + i for i in range(num_envs)])
    rng = np.random.default_rng(seed)
    rows = -(-steps // num_envs)
    X = np.empty((rows * num_envs, math.prod(obs.shape[1:])), dtype=np.float32)
    M = np.empty((rows * num_envs, policy.spec.n_actions), dtype=bool)
    for r in range(rows):
        mask = env.action_mask()
        X[r * num_envs:(r + 1) * num_envs] = obs.reshape(num_envs, -1)
        M[r * num_envs:(r + 1) * num_envs] = mask
        actions = policy.act(obs, valid=mask)
        explore_now = rng.random(num_envs) < explore
        if explore_now.any():
            random_safe = (rng.random(mask.shape) * mask).argmax(axis=1)
            actions = np.where(explore_now, random_safe, actions)
        obs, *_ = env.step(actions)
        if progress is not None:
            progress((r + 1) * num_envs)
    return X[:steps], M[:steps]


def held_out_count(n):
    """How many of ``n`` (observation, mask) pairs :func:`fit` keeps for its check (5 %)."""
    return max(n // 20, 1)


def fit(X, M, hidden=256, layers=3, epochs=6, batch_size=2048, lr=1e-3, unsafe_weight=5.0,
        seed=0, progress=None):
    """Fit a :class:`SafetyHead` to observations ``X`` and masks ``M``; (head, history).

    Adam on the binary cross-entropy of every (observation, action) pair, the unsafe ones
    weighted ``unsafe_weight``; the learning rate falls by 0.3 per epoch. The last 5 % of
    the pairs are held out: ``history`` has per epoch the training loss and, on the held-out
    part, the share of unsafe actions predicted safe (p > 0.5) and of safe ones predicted
    unsafe. ``progress`` (optional) is called once per batch.
    """
    if len(X) != len(M) or len(X) < 40:
        raise ValueError(f'fit needs as many masks as observations, 40 or more '
                         f'(got {len(X)} and {len(M)})')
    torch.manual_seed(seed)
    n_val = held_out_count(len(X))
    x_train = torch.from_numpy(X[:-n_val])
    m_train = torch.from_numpy(M[:-n_val].astype(np.float32))
    head = SafetyHead(X.shape[1], M.shape[1], hidden, layers)
    head.mean.copy_(x_train.mean(0))
    head.scale.copy_(x_train.std(0) + 1e-6)
    opt = torch.optim.Adam(head.parameters(), lr)
    order_rng = np.random.default_rng(seed)
    history = []
    for epoch in range(epochs):
        for group in opt.param_groups:
            group['lr'] = lr * 0.3 ** epoch
        perm = torch.from_numpy(order_rng.permutation(len(x_train)))
        total = 0.0
        for k in range(0, len(perm), batch_size):
            idx = perm[k:k + batch_size]
            target = m_train[idx]
            weight = 1.0 + (unsafe_weight - 1.0) * (1.0 - target)
            loss = (nn.functional.binary_cross_entropy_with_logits(
                head(x_train[idx]), target, reduction='none') * weight).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(idx)
            if progress is not None:
                progress()
        p = head.safe_probability(X[-n_val:])
        unsafe, safe = ~M[-n_val:], M[-n_val:]
        history.append({'epoch': epoch, 'loss': total / len(x_train),
                        'unsafe_called_safe': float((p > 0.5)[unsafe].mean()) if unsafe.any()
                        else 0.0,
                        'safe_called_unsafe': float((p <= 0.5)[safe].mean()) if safe.any()
                        else 0.0})
    return head.eval(), history


def distil(policy_name, out, steps=3_000_000, epochs=6, threshold=0.5, seed=0, num_envs=256,
           explore=0.1, hidden=256, layers=3, scenario=None, progress=True):
    """Distil the shield into a head for shipped policy or checkpoint ``policy_name``.

    Writes the checkpoint ``out`` (the policy's network and metadata, and the head) and
    returns its ``safety_head`` metadata.
    """
    from tqdm import tqdm
    from .agent import save_checkpoint
    from .registry import load_policy
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f'threshold must be in [0, 1), got {threshold!r}')
    policy, trained_on, observation = load_policy(policy_name)
    scenario = scenario or trained_on
    with tqdm(total=steps, unit='step', unit_scale=True, desc='shield masks',
              disable=not progress) as bar:
        X, M = collect(policy, scenario, observation, steps, seed, num_envs, explore,
                       progress=lambda n: bar.update(n - bar.n))
    batches = epochs * -(-(len(X) - held_out_count(len(X))) // 2048)
    with tqdm(total=batches, unit='batch', desc='safety head', disable=not progress) as bar:
        head, history = fit(X, M, hidden, layers, epochs, seed=seed, progress=bar.update)
    metadata = dict(policy.metadata)
    metadata.pop('network', None)
    info = dict(head.shape, threshold=float(threshold), teacher='ShieldParams()',
                scenario=scenario, steps=int(len(X)), seed=int(seed), explore=float(explore),
                epochs=int(epochs), unsafe_share=float(1.0 - M.mean()), history=history,
                base=str(policy_name))
    metadata[META_KEY] = info
    save_checkpoint(out, policy.network, metadata, head_tensors(head))
    return info


def parser():
    """The command line of ``highway-distil``."""
    p = argparse.ArgumentParser(prog='highway-distil', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = p.add_subparsers(dest='command', required=True)
    one = sub.add_parser('policy', help="write one policy's checkpoint with a safety head",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    many = sub.add_parser('generalists', help='distil, test and ship the mixed generalists',
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    one.add_argument('policy', metavar='POLICY', help='shipped policy name or checkpoint file')
    one.add_argument('--out', type=pathlib.Path, required=True,
                     help='checkpoint to write (the network and the head)')
    one.add_argument('--seed', type=int, default=0)
    one.add_argument('--num-envs', type=int, default=256)
    one.add_argument('--explore', type=float, default=0.1,
                     help='share of random safe actions while collecting')
    one.add_argument('--scenario', default=None, help="default: the policy's training scenario")
    for q in (one, many):
        q.add_argument('--steps', type=int, default=3_000_000, help='shield masks to collect')
        q.add_argument('--epochs', type=int, default=6)
        q.add_argument('--threshold', type=float, default=0.5,
                       help='an action is taken as safe above this predicted probability')
        q.add_argument('--progress', action=argparse.BooleanOptionalAction, default=True)
    from .distil_ship import add_arguments
    add_arguments(many)
    return p


def main(argv=None):
    """``highway-distil``: learn the shield's mask into a policy's checkpoint."""
    p = parser()
    args = p.parse_args(argv)
    for name in ('steps', 'epochs', 'num_envs', 'episodes', 'paper_episodes'):
        if getattr(args, name, 1) < 1:
            p.error(f'--{name.replace("_", "-")} must be >= 1')
    if not 0.0 <= args.threshold < 1.0:
        p.error(f'--threshold must be in [0, 1), got {args.threshold}')
    try:
        if args.command == 'generalists':
            from .distil_ship import cmd_generalists
            return cmd_generalists(args)
        info = distil(args.policy, args.out, args.steps, args.epochs, args.threshold,
                      args.seed, args.num_envs, args.explore, scenario=args.scenario,
                      progress=args.progress)
    except (ValueError, OSError) as exc:
        sys.exit(f'highway-distil: {exc}')
    last = info['history'][-1]
    print(json.dumps({'out': str(args.out), 'steps': info['steps'],
                      'unsafe_share': round(info['unsafe_share'], 4),
                      'unsafe_called_safe': round(last['unsafe_called_safe'], 4),
                      'safe_called_unsafe': round(last['safe_called_unsafe'], 4)}))
    return 0
