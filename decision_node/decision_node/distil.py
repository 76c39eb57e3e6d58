"""Shield distillation: a network that predicts the safety shield's mask from the observation.

The safety shield (``highway_gym.shield``) rolls every action out against a model of the
other cars; it needs the world state and costs a rollout per action. A *safety head* learns
its answer from the observation alone: ``highway-distil policy POLICY --out FILE`` drives
``POLICY`` with the shield on (and a share of random safe actions, so that the head also
sees states off the greedy path), records the shield's mask at every step, fits a
classifier (:class:`~decision_node.safety_head.SafetyHead`: one logistic output per
action, an MLP on the normalised, flattened observation, for a grid policy two convolutions
along the road first; the unsafe examples weigh more, since calling an unsafe action safe
is the costly mistake) and writes a checkpoint holding the policy's network unchanged and the
head. ``highway-distil generalists`` does it for the shipped ``mixed`` generalists and ships
the best seeds (:mod:`decision_node.distil_ship`).

A policy with a head (:class:`~decision_node.agent.Policy`) that is given no shield mask
acts greedily among the actions whose predicted probability of being safe exceeds the
head's threshold (the most probably safe one when none does): it drives without the shield,
the world model and the rollouts, from its observation alone. With a shield mask the mask
decides and the head is not used. The head's tensors sit in the checkpoint as
``safety.<name>`` and its shape and threshold in the metadata (``safety_head``); a checkpoint
without them loads as before (:mod:`decision_node.safety_head`). ``highway-distil
calibrate``, ``threshold`` and ``refine`` tune a fitted head (:mod:`decision_node.distil_tune`).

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
from .safety_head import HEADS, META_KEY, SafetyHead, head_grid_shape, head_tensors

__all__ = ['DISTIL_SEED_BASE', 'HEADS', 'META_KEY', 'SafetyHead', 'collect', 'distil', 'fit',
           'held_out_count', 'main']

DISTIL_SEED_BASE = 1_500_000_000
"""Environment i of distillation seed s starts from DISTIL_SEED_BASE + s * 10_000 + i."""

def collect(policy, scenario, observation, steps, seed=0, num_envs=256, explore=0.1,
            shield_params=None, progress=None, driver='shield'):
    """(X, M): ``steps`` observations (float32, flattened) and the shield's masks (bool).

    ``policy`` drives ``num_envs`` environments of ``scenario``, greedy among the shield's
    safe actions (``driver='shield'``) or among those its own safety head lets through
    (``'head'``: the states it meets when it drives without the shield); with probability
    ``explore`` per step and environment it takes a random safe action (of the shield)
    instead. ``progress`` (optional) is called with the number of steps collected so far.
    """
    if not 0.0 <= explore <= 1.0:
        raise ValueError(f'explore must be in [0, 1], got {explore!r}')
    if driver not in ('shield', 'head') or (driver == 'head' and policy.safety is None):
        raise ValueError(f"driver must be 'shield', or 'head' for a policy with a safety "
                         f'head, got {driver!r}')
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
        actions = policy.act(obs, valid=mask if driver == 'shield' else None)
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
        seed=0, progress=None, grid_shape=None, head=None):
    """Fit a :class:`SafetyHead` to observations ``X`` and masks ``M``; (head, history).

    Adam on the binary cross-entropy of every (observation, action) pair, the unsafe ones
    weighted ``unsafe_weight``; the learning rate falls by 0.3 per epoch. The last 5 % of
    the pairs are held out: ``history`` has per epoch the training loss and, on the held-out
    part, the share of unsafe actions predicted safe (p > 0.5) and of safe ones predicted
    unsafe. ``progress`` (optional) is called once per batch. With ``grid_shape`` the head
    reads ``X``'s rows as grids of that shape with convolutions (:class:`SafetyHead`).
    ``head``, optional, is trained further instead (its shape and normalisation kept).
    """
    if len(X) != len(M) or len(X) < 40:
        raise ValueError(f'fit needs as many masks as observations, 40 or more '
                         f'(got {len(X)} and {len(M)})')
    torch.manual_seed(seed)
    n_val = held_out_count(len(X))
    x_train = torch.from_numpy(X[:-n_val])
    m_train = torch.from_numpy(M[:-n_val].astype(np.float32))
    if head is None:
        head = SafetyHead(X.shape[1], M.shape[1], hidden, layers, grid_shape)
        head.normalise_from(x_train)
    head.train()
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
           explore=0.1, hidden=256, layers=3, scenario=None, progress=True, head='auto',
           max_unsafe_called_safe=None):
    """Distil the shield into a head for shipped policy or checkpoint ``policy_name``.

    ``head``: ``mlp`` (on the flattened observation), ``cnn`` (grid observations: the
    convolutions first) or ``auto`` (``cnn`` for a grid policy, else ``mlp``). With
    ``max_unsafe_called_safe`` the threshold is calibrated (``distil_tune.calibrate``, from
    ``threshold`` up). Writes the checkpoint ``out`` (the policy's network and metadata, and
    the head) and returns its ``safety_head`` metadata.
    """
    from tqdm import tqdm
    from .registry import load_policy
    if not 0.0 <= threshold < 1.0:
        raise ValueError(f'threshold must be in [0, 1), got {threshold!r}')
    policy, trained_on, observation = load_policy(policy_name)
    scenario = scenario or trained_on
    grid_shape = head_grid_shape(head, policy.spec)
    with tqdm(total=steps, unit='step', unit_scale=True, desc='shield masks',
              disable=not progress) as bar:
        X, M = collect(policy, scenario, observation, steps, seed, num_envs, explore,
                       progress=lambda n: bar.update(n - bar.n))
    batches = epochs * -(-(len(X) - held_out_count(len(X))) // 2048)
    with tqdm(total=batches, unit='batch', desc='safety head', disable=not progress) as bar:
        net, history = fit(X, M, hidden, layers, epochs, seed=seed, progress=bar.update,
                           grid_shape=grid_shape)
    calibration = {}
    if max_unsafe_called_safe is not None:
        from .distil_tune import calibrate
        threshold, record = calibrate(policy, net, scenario, observation, max_unsafe_called_safe,
                                      seed=seed, floor=threshold, num_envs=num_envs,
                                      explore=explore)
        calibration['calibration'] = record
    info = dict(net.shape, threshold=float(threshold), teacher='ShieldParams()',
                scenario=scenario, steps=int(len(X)), seed=int(seed), explore=float(explore),
                epochs=int(epochs), unsafe_share=float(1.0 - M.mean()), history=history,
                base=str(policy_name), **calibration)
    save_with_head(out, policy, net, info)
    return info


def save_with_head(out, policy, head, info):
    """Write ``policy``'s network and metadata with ``head`` and its ``info`` to ``out``."""
    from .agent import CheckpointError, save_checkpoint
    if 'ensemble' in policy.metadata:
        raise CheckpointError('a safety head cannot be added to an ensemble (its members '
                              'would be lost); distil one of its members instead')
    metadata = dict(policy.metadata)
    metadata.pop('network', None)
    metadata[META_KEY] = info
    save_checkpoint(out, policy.network, metadata, head_tensors(head))


def _head_command(sub, name, help_text, steps):
    """A subcommand that takes a policy with a safety head and writes a checkpoint."""
    q = sub.add_parser(name, help=help_text,
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    q.add_argument('policy', metavar='POLICY', help='shipped policy or checkpoint with a head')
    q.add_argument('--out', type=pathlib.Path, required=True, help='checkpoint to write')
    q.add_argument('--steps', type=int, default=steps, help='shield masks to collect')
    return q


def parser():
    """The command line of ``highway-distil``."""
    p = argparse.ArgumentParser(prog='highway-distil', description=__doc__.split('\n\n')[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = p.add_subparsers(dest='command', required=True)
    one = sub.add_parser('policy', help="write one policy's checkpoint with a safety head",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    many = sub.add_parser('generalists', help='distil, test and ship the mixed generalists',
                          formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    cal = _head_command(sub, 'calibrate', "set the threshold of a policy's safety head from "
                        'masks of its own', 300_000)
    cal.add_argument('--seed', type=int, default=None,
                     help="distillation seed (+ 1000 for the masks); default: the head's")
    cal.add_argument('--floor', type=float, default=0.5, help='lowest threshold taken')
    cal.add_argument('--driver', choices=('shield', 'head'), default='shield',
                     help='who drives while the masks are collected: the shield, or the '
                          'policy with its head (the states it meets without the shield)')
    thr = sub.add_parser('threshold', help="set the threshold of a policy's safety head from "
                         'how it drives: the lowest candidate that keeps its collisions under '
                         'a cap on evaluation episodes',
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    thr.add_argument('policy', metavar='POLICY', help='shipped policy or checkpoint with a head')
    thr.add_argument('--out', type=pathlib.Path, required=True, help='checkpoint to write')
    ref = _head_command(sub, 'refine', "train a policy's safety head further on the states it "
                        'drives into (one DAgger round)', 1_000_000)
    ref.add_argument('--epochs', type=int, default=2)
    ref.add_argument('--lr', type=float, default=3e-4, help='learning rate of the first epoch')
    ref.add_argument('--own-share', type=float, default=0.5,
                     help='share of the masks collected with the head driving')
    ref.add_argument('--seed', type=int, default=None,
                     help="distillation seed (+ 2000 and + 3000); default: the head's")
    one.add_argument('policy', metavar='POLICY', help='shipped policy name or checkpoint file')
    one.add_argument('--out', type=pathlib.Path, required=True,
                     help='checkpoint to write (the network and the head)')
    one.add_argument('--seed', type=int, default=0)
    one.add_argument('--num-envs', type=int, default=256)
    one.add_argument('--explore', type=float, default=0.1,
                     help='share of random safe actions while collecting')
    one.add_argument('--scenario', default=None, help="default: the policy's training scenario")
    for q, required in ((cal, True), (one, False), (many, False)):
        q.add_argument('--max-unsafe-called-safe', type=float, required=required,
                       default=None, metavar='SHARE',
                       help='calibrate the threshold: the smallest (from --threshold or '
                            '--floor up) at which at most this share of the unsafe actions of '
                            'masks of its own are called safe')
    for q in (one, many):
        q.add_argument('--steps', type=int, default=3_000_000, help='shield masks to collect')
        q.add_argument('--epochs', type=int, default=6)
        q.add_argument('--threshold', type=float, default=0.5,
                       help='an action is taken as safe above this predicted probability')
        q.add_argument('--progress', action=argparse.BooleanOptionalAction, default=True)
        q.add_argument('--head', choices=HEADS, default='auto',
                       help='safety head: an MLP on the flattened observation, or (grid '
                            'policies) convolutions first; auto: cnn for a grid policy')
    for q, prefix in ((thr, ''), (many, 'threshold-')):
        add_threshold_arguments(q, prefix)
    from .distil_ship import add_arguments
    add_arguments(many)
    return p


def add_threshold_arguments(q, prefix):
    """The options of the driven threshold (``highway-distil threshold``), names prefixed."""
    q.add_argument(f'--{prefix}candidates', type=float, nargs='+', metavar='T',
                   default=None if prefix else [0.5, 0.6, 0.7, 0.75, 0.8, 0.9],
                   help='thresholds tried, lowest first' + (
                       ' (default: keep the fitted threshold)' if prefix else ''))
    q.add_argument(f'--{prefix}max-collision-pct', type=float, default=1.0, metavar='PCT',
                   help='the lowest candidate whose collisions are at most this %% of the '
                        'episodes is taken (the highest if none)')
    q.add_argument(f'--{prefix}episodes', type=int, default=4000,
                   help='evaluation episodes per candidate (no shield, the head drives)')
    q.add_argument(f'--{prefix}first-episode', type=int, default=0,
                   help='first evaluation episode (seed 1,000,000,000 + this)')


def main(argv=None):
    """``highway-distil``: learn the shield's mask into a policy's checkpoint."""
    p = parser()
    args = p.parse_args(argv)
    for name in ('steps', 'epochs', 'num_envs', 'episodes', 'paper_episodes'):
        if getattr(args, name, 1) < 1:
            p.error(f'--{name.replace("_", "-")} must be >= 1')
    if not getattr(args, 'lr', 1.0) > 0.0:
        p.error(f'--lr must be > 0, got {args.lr}')
    for name in ('threshold', 'floor'):
        if not 0.0 <= getattr(args, name, 0.5) < 1.0:
            p.error(f'--{name} must be in [0, 1), got {getattr(args, name)}')
    share = getattr(args, 'max_unsafe_called_safe', None)
    if share is not None and not 0.0 <= share <= 1.0:
        p.error(f'--max-unsafe-called-safe must be in [0, 1], got {share}')
    try:
        if args.command == 'generalists':
            from .distil_ship import cmd_generalists
            return cmd_generalists(args)
        from .distil_tune import recalibrate, refine, select_threshold
        if args.command == 'threshold':
            info = select_threshold(args.policy, args.out, args.candidates,
                                    args.max_collision_pct, args.episodes, args.first_episode)
            print(json.dumps({'out': str(args.out), 'threshold': info['threshold'],
                              'measured': info['driven_threshold']['measured']}))
            return 0
        if args.command == 'refine':
            info = refine(args.policy, args.out, args.steps, args.epochs, args.lr, args.seed,
                          args.own_share)
            last = info['refined'][-1]['history'][-1]
            print(json.dumps({'out': str(args.out), 'steps': info['refined'][-1]['steps'],
                              'unsafe_called_safe': round(last['unsafe_called_safe'], 4),
                              'safe_called_unsafe': round(last['safe_called_unsafe'], 4)}))
            return 0
        if args.command == 'calibrate':
            info = recalibrate(args.policy, args.out, args.max_unsafe_called_safe, args.steps,
                               args.seed, args.floor, args.driver)
            print(json.dumps({'out': str(args.out), 'threshold': info['threshold'],
                              **info['calibration']}))
            return 0
        info = distil(args.policy, args.out, args.steps, args.epochs, args.threshold,
                      args.seed, args.num_envs, args.explore, scenario=args.scenario,
                      progress=args.progress, head=args.head,
                      max_unsafe_called_safe=args.max_unsafe_called_safe)
    except (ValueError, OSError) as exc:
        sys.exit(f'highway-distil: {exc}')
    last = info['history'][-1]
    print(json.dumps({'out': str(args.out), 'steps': info['steps'],
                      'unsafe_share': round(info['unsafe_share'], 4),
                      'unsafe_called_safe': round(last['unsafe_called_safe'], 4),
                      'safe_called_unsafe': round(last['safe_called_unsafe'], 4)}))
    return 0
