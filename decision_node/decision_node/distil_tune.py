"""After the fit: a safety head's threshold calibrated, the head refined on its own states.

``highway-distil calibrate`` (:func:`recalibrate`) sets the threshold of a head from shield
masks it never saw: the smallest at which at most a given share of the unsafe actions are
called safe. ``highway-distil threshold`` (:func:`select_threshold`) sets it from how the
policy drives: the lowest of some candidates at which it collides in at most a given share
of evaluation episodes, driving with its head and no shield. ``highway-distil refine``
(:func:`refine`) trains a head further on the states that the policy meets when it drives
with the head instead of the shield (one round of dataset aggregation, DAgger). Each writes a
new checkpoint with the same Q-network.
"""

import numpy as np

from .distil import DISTIL_SEED_BASE, collect, fit, save_with_head
from .evaluation import EVAL_SEED_BASE, evaluate_policy
from .safety_head import META_KEY

CALIBRATION_SEED_OFFSET = 1000
"""The threshold of distillation seed s is calibrated on distillation seed s + 1000."""

EVAL_EPISODES_SPAN = DISTIL_SEED_BASE - EVAL_SEED_BASE
"""Evaluation episodes k < this; from there on the seeds are the distillation episodes'."""


def calibrated_threshold(head, X, M, max_unsafe_called_safe, floor=0.5):
    """The head's threshold for a share of unsafe actions called safe, on masks ``X``, ``M``.

    The smallest threshold from ``floor`` up (steps of 0.01, at most 0.99) at which at most
    ``max_unsafe_called_safe`` of the unsafe (observation, action) pairs are predicted safe;
    0.99 if none is. Returns (threshold, share of unsafe called safe, of safe called unsafe).
    """
    if not 0.0 <= max_unsafe_called_safe <= 1.0:
        raise ValueError(f'max_unsafe_called_safe must be in [0, 1], got '
                         f'{max_unsafe_called_safe!r}')
    p = head.safe_probability(X)
    unsafe = ~M
    for threshold in np.arange(round(floor * 100), 100) / 100:
        called_safe = float((p > threshold)[unsafe].mean()) if unsafe.any() else 0.0
        if called_safe <= max_unsafe_called_safe:
            break
    called_unsafe = float((p <= threshold)[M].mean()) if M.any() else 0.0
    return float(threshold), called_safe, called_unsafe


def calibrate(policy, head, scenario, observation, max_unsafe_called_safe, steps=300_000,
              seed=0, floor=0.5, num_envs=256, explore=0.1, driver='shield'):
    """(threshold, record) for ``head`` on masks of a collection of its own.

    The masks are collected as for the fit (``driver='head'``: with ``policy`` driving with
    its head), with distillation seed ``seed + CALIBRATION_SEED_OFFSET`` (episodes the fit
    never saw); :func:`calibrated_threshold` picks the threshold. ``record`` says how, for
    the checkpoint's metadata.
    """
    cal_seed = seed + CALIBRATION_SEED_OFFSET
    X, M = collect(policy, scenario, observation, steps, cal_seed, num_envs, explore,
                   driver=driver)
    threshold, called_safe, called_unsafe = calibrated_threshold(
        head, X, M, max_unsafe_called_safe, floor)
    return threshold, {'max_unsafe_called_safe': float(max_unsafe_called_safe),
                       'floor': float(floor), 'steps': int(len(X)), 'seed': int(cal_seed),
                       'driver': driver,
                       'unsafe_called_safe': called_safe, 'safe_called_unsafe': called_unsafe}


def threshold_candidates(values):
    """Candidate thresholds as :func:`driven_threshold` tries and records them: sorted, once."""
    return sorted({float(t) for t in values})


def driven_threshold(policy, scenario, observation, candidates, max_collision_pct,
                     episodes=4000, first_episode=0):
    """(threshold, record): the lowest of ``candidates`` at which ``policy`` is safe enough.

    ``policy`` drives with its safety head at each candidate threshold in turn, lowest first
    and without the shield, on the evaluation episodes ``first_episode`` ...
    ``first_episode + episodes - 1`` of ``scenario`` (seeds ``EVAL_SEED_BASE + k``: no test
    seed); the first candidate whose collisions (leaving the road included) are at most
    ``max_collision_pct`` % is taken, the highest when none is. ``record`` holds every
    measured candidate, for the checkpoint's metadata.
    """
    candidates = threshold_candidates(candidates)
    if not candidates or not all(0.0 <= t < 1.0 for t in candidates):
        raise ValueError(f'candidates must be thresholds in [0, 1), got {candidates!r}')
    if not 0.0 <= max_collision_pct <= 100.0:
        raise ValueError(f'max_collision_pct must be in [0, 100], got {max_collision_pct!r}')
    if episodes < 1 or first_episode < 0 or first_episode + episodes > EVAL_EPISODES_SPAN:
        raise ValueError(f'episodes {first_episode} ... {first_episode + episodes - 1} are not '
                         f'evaluation episodes (0 ... {EVAL_EPISODES_SPAN - 1})')
    head, own = policy.safety
    measured, chosen = [], candidates[-1]
    try:
        for threshold in candidates:
            policy.safety = (head, threshold)
            result = evaluate_policy(policy, scenario, observation, episodes,
                                     EVAL_SEED_BASE + first_episode)[0]
            measured.append({'threshold': threshold, 'completion_pct': result.completion_pct,
                             'collision_pct': result.collision_pct})
            if result.collision_pct <= max_collision_pct:
                chosen = threshold
                break
    finally:
        policy.safety = (head, own)
    return chosen, {'candidates': candidates, 'max_collision_pct': float(max_collision_pct),
                    'scenario': scenario, 'episodes': int(episodes),
                    'first_episode': int(first_episode), 'measured': measured}


def select_threshold(policy_name, out, candidates, max_collision_pct, episodes=4000,
                     first_episode=0):
    """Set a policy's head threshold by :func:`driven_threshold`; write ``out``.

    The episodes are of the head's distillation scenario. Returns the ``safety_head``
    metadata (the selection in ``driven_threshold``).
    """
    policy, scenario, observation, info, _ = _with_head(policy_name, None)
    threshold, record = driven_threshold(policy, scenario, observation, candidates,
                                         max_collision_pct, episodes, first_episode)
    info.update(threshold=threshold, driven_threshold=record)
    save_with_head(out, policy, policy.safety[0], info)
    return info


def _with_head(policy_name, seed):
    """(policy, scenario, observation, its head's metadata, seed) of a policy with a head.

    The scenario is the head's distillation scenario, ``seed`` (None) the head's seed.
    """
    from .registry import load_policy
    policy, trained_on, observation = load_policy(policy_name)
    if policy.safety is None:
        raise ValueError(f'{policy_name} has no safety head (highway-distil policy adds one)')
    info = dict(policy.metadata[META_KEY])
    seed = int(info.get('seed', 0)) if seed is None else seed
    return policy, info.get('scenario', trained_on), observation, info, seed


def recalibrate(policy_name, out, max_unsafe_called_safe, steps=300_000, seed=None, floor=0.5,
                driver='shield'):
    """Calibrate the threshold of a policy's safety head (:func:`calibrate`); write ``out``.

    ``seed`` defaults to the head's distillation seed. Returns the ``safety_head`` metadata.
    """
    policy, scenario, observation, info, seed = _with_head(policy_name, seed)
    threshold, record = calibrate(policy, policy.safety[0], scenario,
                                  observation, max_unsafe_called_safe, steps, seed, floor,
                                  explore=float(info.get('explore', 0.1)), driver=driver)
    info.update(threshold=threshold, calibration=record)
    save_with_head(out, policy, policy.safety[0], info)
    return info


def refine(policy_name, out, steps=1_000_000, epochs=2, lr=3e-4, seed=None, own_share=0.5,
           num_envs=256):
    """Train a policy's safety head further on the states it drives into itself; write ``out``.

    One round of dataset aggregation (DAgger): ``own_share`` of ``steps`` shield masks are
    collected with the policy driving with its head (:func:`collect`, ``driver='head'``),
    the rest as for the fit, with distillation seeds ``seed + 2000`` and ``seed + 3000``
    (``seed`` defaults to the head's); the head is trained ``epochs`` more on both from
    learning rate ``lr`` (the fit's held-out 5 % are the last of the head's own states).
    Returns the ``safety_head`` metadata (the round in ``refined``).
    """
    if not 0.0 < own_share <= 1.0:
        raise ValueError(f'own_share must be in (0, 1], got {own_share!r}')
    policy, scenario, observation, info, seed = _with_head(policy_name, seed)
    explore = float(info.get('explore', 0.1))
    own = max(1, round(steps * own_share))
    parts = [collect(policy, scenario, observation, own, seed + 2000, num_envs, explore,
                     driver='head')]
    if steps > own:             # first, so that the fit's held-out part is the head's own
        parts.insert(0, collect(policy, scenario, observation, steps - own, seed + 3000,
                                num_envs, explore))
    X, M = (np.concatenate(a) for a in zip(*parts))
    del parts
    head, history = fit(X, M, epochs=epochs, lr=lr, seed=seed, head=policy.safety[0])
    info.setdefault('refined', []).append({
        'steps': int(len(X)), 'own_share': float(own_share), 'seeds': [seed + 2000, seed + 3000],
        'epochs': int(epochs), 'lr': float(lr), 'history': history})
    save_with_head(out, policy, head.eval(), info)
    return info
