"""``highway-evaluate``: test policies on fresh seeds, per policy and across policies.

Each policy (a checkpoint path, or the name of a shipped policy such as
``oncoming-limited``) drives ``--episodes`` greedy episodes on the test seeds, which are
disjoint from the training and evaluation seeds. It prints completion %, collision %,
average reward and average velocity for each policy and their mean across policies (for
example across the training seeds of one configuration). Scenario parameters can be changed
from a YAML file, to try policies on variants of the scenarios. Episode k is the one of test
seed 2,000,000,000 + k, whatever the batch; ``--first-episode K`` starts at episode K, so
that a policy chosen on episodes 0 .. N - 1 can be confirmed on episodes no one has run.

The safety shield is on with --shield and off with --no-shield; with neither, it follows the
--params-file's shield.enabled, and is off without a params file. The table and the JSON say
which, and from where (flag, params file or default). A policy with a safety head
(``highway-distil``) drives with its head where the shield is off ("head" in the table,
``safety_head`` in the JSON). --json prints the figures as JSON on
stdout instead of the table; --json-file PATH writes them to a file as well.

A checkpoint trained on a Gymnasium env id (highway-train --env-id CartPole-v1) is tested on
that env: --episodes greedy episodes on the test seeds, run side by side, and its mean return
(the scenario, shield and params options do not apply to it).
"""

import argparse
from dataclasses import replace
import json
import pathlib
import sys

import gymnasium as gym
import numpy as np

from highway_common.scenarios import SCENARIOS, scenario_from_dict
from highway_gym.observations import POLICY_FIELDS
from highway_gym.params_file import load_params_file
from highway_gym.shield import ShieldParams

from .agent import CheckpointError
from .evaluation import (TEST_SEED_BASE, TRAIN_CONFIG_BASE, env_options, evaluate_env,
                         evaluate_policy, observation_params_of, policy_config)
from .registry import load_policy
from .scenario_flags import read_scenario_config


def main(argv=None):
    """Entry point of ``highway-evaluate``."""
    parser = _parser()
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error('--episodes must be >= 1')
    if not 0 <= args.first_episode <= TRAIN_CONFIG_BASE - TEST_SEED_BASE - args.episodes:
        parser.error(f'--first-episode must be >= 0 and leave the episodes within the '
                     f'{TRAIN_CONFIG_BASE - TEST_SEED_BASE:,} test seeds (the training '
                     f'configurations follow them), got {args.first_episode}')
    apply_threads(parser, args)
    overrides = read_scenario_config(parser, args.scenario_config)
    rows = []
    for name in args.policies:
        try:
            policy, scenario, observation = _load(name, args.scenario)
        except CheckpointError as exc:
            print(f'highway-evaluate: {exc}', file=sys.stderr)
            return 2
        try:
            rows.append(_test_env(name, policy, args) if scenario is _ENV
                        else _test(name, policy, scenario, observation, args, overrides))
        except (TypeError, ValueError, gym.error.Error) as exc:
            print(f'highway-evaluate: {exc}', file=sys.stderr)
            return 2
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        _print_table(rows)
    if args.json_file is not None:
        args.json_file.write_text(json.dumps(rows, indent=2) + '\n')
    return 0


def limit_threads(count):
    """Run this process on ``count`` threads: the simulator's parallel kernels, BLAS, torch.

    Several evaluations (or trainings) side by side each take their share of the cores: the
    shield's masks run on numba's pool, whose threads, like OpenBLAS's, spin while they wait.
    """
    import torch

    from highway_common.jit import set_threads

    from .fast_learner import limit_blas_threads
    set_threads(count)
    limit_blas_threads(count)
    torch.set_num_threads(count)


def add_threads_argument(parser):
    """The ``--threads N`` option of the commands that evaluate (see :func:`apply_threads`)."""
    parser.add_argument('--threads', type=int, default=0, metavar='N',
                        help='threads of the simulator, the shield and BLAS (default 0: every '
                             'core; 1 for each of several evaluations side by side)')


def apply_threads(parser, args):
    """Refuse a negative ``--threads``; limit this process to a positive one."""
    if args.threads < 0:
        parser.error(f'--threads must be >= 0 (0: every core), got {args.threads}')
    if args.threads:
        limit_threads(args.threads)


def _parser():
    """The command line of ``highway-evaluate``."""
    parser = argparse.ArgumentParser(prog='highway-evaluate', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('policies', nargs='+', metavar='POLICY',
                        help='checkpoint file or shipped policy name')
    parser.add_argument('--scenario', choices=sorted(SCENARIOS),
                        help="scenario (default: the policy's training scenario, with the "
                             'scenario fields it was trained with)')
    parser.add_argument('--episodes', type=int, default=100, help='test episodes per policy')
    parser.add_argument('--first-episode', type=int, default=0, metavar='K',
                        help='start at test episode K (test seed 2,000,000,000 + K; default 0)')
    parser.add_argument('--scenario-config', type=pathlib.Path,
                        help='YAML mapping of ScenarioParams fields to override')
    parser.add_argument('--params-file', type=pathlib.Path,
                        help="the node graph's ROS params YAML (e.g. bringup/config/"
                             'highway.yaml): scenario, planner, controller, observation and '
                             'shield parameters as the nodes use them (the shield follows '
                             'its shield.enabled unless --shield or --no-shield is given)')
    parser.add_argument('--shield', action=argparse.BooleanOptionalAction, default=None,
                        help='drive with the safety shield (the greedy choice among the safe '
                             "actions) or without it (default: the params file's "
                             'shield.enabled, off without a params file)')
    add_threads_argument(parser)
    parser.add_argument('--json', action='store_true',
                        help='print the figures as JSON on stdout instead of the table')
    parser.add_argument('--json-file', type=pathlib.Path, metavar='PATH',
                        help='also write the figures as JSON to PATH')
    return parser


_ENV = object()
"""What :func:`_load` gives as the scenario of a policy trained on a Gymnasium env id."""


def _load(name, scenario=None):
    """``(policy, scenario, observation)`` of a policy; ``scenario`` overrides its own.

    A policy trained on a Gymnasium env id (its config's ``env_id``) gives ``_ENV``.
    """
    policy, own_scenario, observation = load_policy(name)
    if policy.metadata.get('config', {}).get('env_id'):
        return policy, _ENV, None
    scenario = scenario or own_scenario
    if scenario is None or observation is None:
        raise CheckpointError(f'{name}: the checkpoint names no scenario/observation; '
                              'pass --scenario')
    return policy, scenario, observation


def _test(name, policy, scenario, observation, args, overrides):
    """Drive ``policy`` on the test seeds; returns its row of the table (a dict)."""
    shield, env_kwargs = ShieldParams(), {}
    on, source = bool(args.shield), 'flag' if args.shield is not None else 'default'
    if overrides is None and args.scenario is None:
        overrides = policy_config(policy).get('scenario_overrides') or None
    if args.params_file is not None:
        shield, env_kwargs = _node_settings(args.params_file, args.scenario, policy,
                                            observation, overrides)
        overrides = None                     # already in env_kwargs['scenario_params']
        if args.shield is None:
            on, source = shield.enabled, 'params file'
    result, _ = evaluate_policy(policy, scenario, observation, args.episodes,
                                TEST_SEED_BASE + args.first_episode, overrides,
                                replace(shield, enabled=True) if on else None,
                                **env_kwargs)
    return {'policy': str(name), 'scenario': scenario, 'observation': observation,
            'shield': on, 'shield_source': source,
            'safety_head': policy.safety is not None and not on,
            'first_episode': args.first_episode, **result.as_dict()}


def _test_env(name, policy, args):
    """Drive a policy trained on a Gymnasium env id on that env's test seeds (its row)."""
    env_id = policy.metadata['config']['env_id']
    result = evaluate_env(policy, env_id, args.episodes, TEST_SEED_BASE + args.first_episode)
    return {'policy': str(name), 'env_id': env_id, 'first_episode': args.first_episode,
            **result}


def _node_settings(path, scenario, policy, observation, overrides):
    """``(ShieldParams, env_kwargs)`` as the nodes run with the params file at ``path``.

    ``overrides`` (ScenarioParams fields, or None) change the file's scenario parameters.
    """
    params = load_params_file(path, scenario, observation)
    if overrides:
        params['scenario'] = scenario_from_dict(overrides, params['scenario'])
    shield = params['shield']
    # The list order is the policy's, like the kind (not a deployment setting); so are the
    # path's end condition, the other cars' model and r3 (what it was trained with).
    own = observation_params_of(policy, observation)
    trained = env_options(policy_config(policy))
    planner = replace(params['planner'],
                      end_condition=trained['planner_params'].end_condition)
    return shield, {'scenario_params': params['scenario'],
                    'planner_params': planner,
                    'idm_params': trained['idm_params'],
                    'reward_params': trained['reward_params'],
                    'controller_params': params['controller'],
                    'observation_params': replace(
                        params['observation'], **{f: getattr(own, f) for f in POLICY_FIELDS
                                                  if f != 'kind'})}


def _print_table(rows):
    """The figures of each policy, and their mean when there are several."""
    env_rows = [r for r in rows if 'env_id' in r]
    rows = [r for r in rows if 'env_id' not in r]
    if env_rows:
        print(f"{'policy':40s} {'env':20s} {'episodes':>8s} {'return':>9s} {'std':>8s} "
              f"{'length':>7s}")
        for r in env_rows:
            print(f"{r['policy'][-40:]:40s} {r['env_id'][-20:]:20s} {r['episodes']:8d} "
                  f"{r['mean_return']:9.1f} {r['std_return']:8.1f} "
                  f"{r['mean_length_steps']:7.1f}")
    if not rows:
        return
    print(f"{'policy':40s} {'scenario':9s} {'obs':8s} {'shield':17s} {'done %':>7s} "
          f"{'crash %':>8s} {'reward':>9s} {'v m/s':>6s}")
    for r in rows:
        shield = f"{'on' if r['shield'] else 'off'} ({r['shield_source']})"
        if r.get('safety_head'):
            shield = f"head ({r['shield_source']})"
        print(f"{r['policy'][-40:]:40s} {r['scenario']:9s} {r['observation']:8s} {shield:17s} "
              f"{r['completion_pct']:7.1f} {r['collision_pct']:8.1f} {r['mean_return']:9.1f} "
              f"{r['mean_speed_mps']:6.2f}")
    if len(rows) > 1:
        mean = {k: float(np.mean([r[k] for r in rows]))
                for k in ('completion_pct', 'collision_pct', 'mean_return', 'mean_speed_mps')}
        print(f"{'mean across policies':40s} {'':9s} {'':8s} {'':17s} "
              f"{mean['completion_pct']:7.1f} "
              f"{mean['collision_pct']:8.1f} {mean['mean_return']:9.1f} "
              f"{mean['mean_speed_mps']:6.2f}")


if __name__ == '__main__':
    sys.exit(main())
