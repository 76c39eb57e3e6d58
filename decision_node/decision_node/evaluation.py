"""The evaluation protocol of the paper (sec. III): greedy episodes on fixed seeds.

Seeds are split into three disjoint ranges so that no policy is tested on what it was trained
or selected on: training environments draw from ``TRAIN_SEED_BASE``, the periodic evaluation
during training (and the best-checkpoint selection) uses ``EVAL_SEED_BASE + k``, and the final
test of ``highway-evaluate`` uses ``TEST_SEED_BASE + k``.
"""

from dataclasses import asdict, dataclass

import gymnasium as gym
import numpy as np

from highway_common.world import EpisodeStatus
from highway_gym.actions import ActionCodec
from highway_gym.envs import HighwayVecEnv
from highway_gym.observations import POLICY_FIELDS, VEHICLE_FEATURES, ObservationParams
from highway_gym.options import env_options
from sim_node.runs import TEST_SEED_BASE  # noqa: F401 (test episode k: seed base + k)

TRAIN_SEED_BASE = 0
"""Training environment i of a run with seed s starts from seed s * 10_000 + i."""

EVAL_SEED_BASE = 1_000_000_000
"""Evaluation episode k during training uses seed EVAL_SEED_BASE + k."""

TRAIN_CONFIG_BASE = 3_000_000_000
"""A run trained on N configurations (``TrainConfig.train_configs``) uses the configuration
seeds TRAIN_CONFIG_BASE + i, i < N. Evaluation and test episodes draw a configuration of
their own from their seed (``sim_node.sampling.config_seed_of``), so they are held out."""


def train_config_seeds(n_configs):
    """The configuration seeds of a run trained on ``n_configs`` configurations (0: all)."""
    if n_configs < 0:
        raise ValueError(f'train_configs must be >= 0, got {n_configs}')
    return [TRAIN_CONFIG_BASE + i for i in range(n_configs)]


def train_seeds(run_seed, num_envs):
    """Seeds of the training environments of a run."""
    if num_envs > 10_000:
        raise ValueError('at most 10,000 training environments per run')
    return [TRAIN_SEED_BASE + run_seed * 10_000 + i for i in range(num_envs)]


@dataclass(frozen=True)
class EvalResult:
    """Figures of a set of greedy episodes (percentages in 0..100)."""

    episodes: int
    completion_pct: float
    collision_pct: float
    timeout_pct: float
    mean_return: float
    mean_speed_mps: float
    mean_length_steps: float

    def as_dict(self):
        """The figures as a plain dict."""
        return asdict(self)


def selection_key(result):
    """Order of evaluation results for best-checkpoint selection (larger is better).

    The paper selects on completed episodes, average velocity and reward. A collision is
    worse than a time-out, so the first key is completions minus collisions (a checkpoint
    that completes 72 % and crashes in 26 % ranks below one at 68 % and 9 %), then fewer
    collisions, then speed, then reward. ``result`` is an :class:`EvalResult` dict; a dict
    with only ``mean_return`` (any Gymnasium env) is ordered by it.
    """
    if 'completion_pct' not in result:
        return (result['mean_return'],)
    return (round(result['completion_pct'] - result['collision_pct'], 6),
            -round(result['collision_pct'], 6), round(result['mean_speed_mps'], 3),
            result['mean_return'])


def run_episodes(act, scenario, observation, seeds, scenario_overrides=None,
                 shield_params=None, **env_kwargs):
    """Run one episode per seed with ``act(obs) -> actions`` (batched); return per-episode arrays.

    With ``shield_params`` (a :class:`~highway_gym.shield.ShieldParams`) the safety shield
    is on: ``act(obs, valid)`` gets the (B, n_actions) mask of safe actions as well and must
    pick among them (``Policy.act(obs, valid=valid)``).

    Returns a dict of (len(seeds),) arrays: ``status`` (EpisodeStatus values), ``return``,
    ``speed_mps`` (mean over the episode), ``length`` (steps). Episodes run as one batch.
    """
    n = len(seeds)
    env = HighwayVecEnv(n, scenario, observation, scenario_overrides=scenario_overrides,
                        shield_params=shield_params, **env_kwargs)
    obs, _ = env.reset(seed=list(seeds))
    out = {'status': np.full(n, -1), 'return': np.zeros(n), 'speed_mps': np.zeros(n),
           'length': np.zeros(n, dtype=np.int64)}
    done = np.zeros(n, dtype=bool)
    while not done.all():
        actions = act(obs) if shield_params is None else act(obs, env.action_mask())
        obs, _, terminated, truncated, info = env.step(actions)
        first = (terminated | truncated) & ~done
        if first.any():
            out['status'][first] = info['status'][first]
            out['return'][first] = info['episode']['r'][first]
            out['speed_mps'][first] = info['episode']['v'][first]
            out['length'][first] = info['episode']['l'][first]
            done |= first
    return out


def summarize(episodes):
    """Turn :func:`run_episodes` output into an :class:`EvalResult`."""
    status = episodes['status']
    n = len(status)
    return EvalResult(
        episodes=n,
        completion_pct=100.0 * float(np.mean(status == EpisodeStatus.COMPLETED)),
        collision_pct=100.0 * float(np.mean((status == EpisodeStatus.COLLISION)
                                            | (status == EpisodeStatus.OFF_ROAD))),
        timeout_pct=100.0 * float(np.mean(status == EpisodeStatus.TIMEOUT)),
        mean_return=float(np.mean(episodes['return'])),
        mean_speed_mps=float(np.mean(episodes['speed_mps'])),
        mean_length_steps=float(np.mean(episodes['length'])))


def observation_params_of(policy, kind):
    """The :class:`ObservationParams` ``policy`` was trained with, for observation ``kind``.

    The list order (``oncoming_last``) and the road block are part of what a network
    learned; checkpoints carry them in their training config, and older ones, without the
    fields, used the defaults. The capacities come from the network itself: its input size
    gives the list's vehicle slots and the grid's lanes, its action count the lanes of the
    action codec (eq. 5), so the policy gets its own observation on any scenario.
    """
    return observation_params_for(policy_config(policy), kind, getattr(policy, 'spec', None))


def observation_params_for(config, kind, spec=None):
    """:func:`observation_params_of` from a training config dict and a ``NetworkSpec``."""
    config, defaults = config or {}, ObservationParams()
    params = ObservationParams(kind=kind, **{
        f: type(getattr(defaults, f))(config[f]) for f in POLICY_FIELDS
        if f != 'kind' and config.get(f) is not None})
    if spec is None:
        return params
    d_max = ActionCodec().d_max
    lanes = max((int(spec.n_actions) - 1) // d_max, 1)
    if kind == 'grid' and len(spec.obs_shape) == 3:
        return ObservationParams(**{**asdict(params), 'lane_capacity': int(spec.obs_shape[1])})
    slots = (int(spec.obs_shape[0]) - params.list_blocks_size) // VEHICLE_FEATURES
    if len(spec.obs_shape) != 1 or slots < 1:
        return params
    return ObservationParams(**{**asdict(params), 'vehicle_capacity': slots,
                                'lane_capacity': lanes})


def policy_config(policy):
    """The training config dict a policy's file carries (empty when it has none)."""
    return (getattr(policy, 'metadata', None) or {}).get('config') or {}


def evaluate_policy(policy, scenario, observation, n_episodes=100, seed_base=EVAL_SEED_BASE,
                    scenario_overrides=None, shield_params=None, **env_kwargs):
    """Greedy episodes of ``policy`` (a :class:`~decision_node.agent.Policy`) on fixed seeds.

    With ``shield_params`` the greedy choice is restricted to the shield's safe actions;
    ``env_kwargs`` go to the environments (e.g. ``scenario_params``, ``planner_params``);
    ``observation_params`` defaults to the policy's own (:func:`observation_params_of`), and
    the planner, traffic and reward parameters to those it was trained with
    (:func:`env_options`).
    """
    env_kwargs.setdefault('observation_params', observation_params_of(policy, observation))
    env_kwargs.setdefault('fewer_lanes_ok', True)     # a policy of fewer lanes still drives
    for key, value in env_options(policy_config(policy)).items():
        env_kwargs.setdefault(key, value)
    seeds = [seed_base + k for k in range(n_episodes)]
    if shield_params is None:
        act = policy.act
    else:
        def act(obs, valid):
            return policy.act(obs, valid=valid)
    episodes = run_episodes(act, scenario, observation, seeds, scenario_overrides,
                            shield_params, **env_kwargs)
    return summarize(episodes), episodes


def evaluate_env(policy, env_id, n_episodes, seed_base=EVAL_SEED_BASE, max_batch=100):
    """Greedy episodes of ``policy`` on any Gymnasium env id, vectorised, on fixed seeds.

    Episode k starts from ``env.reset(seed=seed_base + k)``; up to ``max_batch`` episodes run
    side by side in one synchronous vector env (one policy call per step for all of them),
    each counted until it first ends. Returns a dict: ``episodes``, ``mean_return``,
    ``std_return``, ``mean_length_steps`` (the env's own reward, unscaled).
    """
    returns, lengths = [], []
    for first in range(0, n_episodes, max_batch):
        seeds = list(range(seed_base + first, seed_base + min(first + max_batch, n_episodes)))
        r, n = _env_episodes(policy, env_id, seeds)
        returns.append(r)
        lengths.append(n)
    returns, lengths = np.concatenate(returns), np.concatenate(lengths)
    return {'episodes': n_episodes, 'mean_return': float(np.mean(returns)),
            'std_return': float(np.std(returns)), 'mean_length_steps': float(np.mean(lengths))}


def _env_episodes(policy, env_id, seeds):
    """Return and length of the first episode of each seed: two (len(seeds),) arrays."""
    n = len(seeds)
    envs = gym.make_vec(env_id, num_envs=n, vectorization_mode='sync',
                        vector_kwargs={'autoreset_mode': gym.vector.AutoresetMode.SAME_STEP})
    try:
        obs, _ = envs.reset(seed=seeds)
        returns, lengths = np.zeros(n), np.zeros(n, dtype=np.int64)
        done = np.zeros(n, dtype=bool)
        while not done.all():
            obs, rewards, terminated, truncated, _ = envs.step(policy.act(obs))
            running = ~done
            returns[running] += rewards[running]
            lengths[running] += 1
            done |= terminated | truncated
    finally:
        envs.close()
    return returns, lengths
