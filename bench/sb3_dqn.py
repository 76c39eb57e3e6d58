#!/usr/bin/env python3
"""Our DQN trainer against Stable-Baselines3's DQN on overtake with the limited view.

Both train for ``--total-steps`` env steps on ``highway_dqn/Overtake-v0`` (limited view) with
the settings of one ``highway-train`` preset (``--preset``):

* ``fast`` (the default): ``highway-train --preset fast`` as it is, the compiled (numba)
  learner on 64 environments with one gradient step of batch 128 per 64 env steps;
* ``overtake``: the ``fast`` preset as it was before (and the overtake runs of ``make
  reproduce``): the torch learner, 16 environments, batch 32 per 16 env steps.

SB3's DQN gets the same numbers, read off the preset's ``TrainConfig`` (:func:`sb3_settings`):
the 3 x 50 network (``net_arch``), batch, one gradient step per step of all the environments
(``train_freq=1``, ``gradient_steps=1``), the target sync (SB3 counts it in calls of
``env.step``: ``target_update_interval // n_envs`` of them, so 2,000 env steps are 31 calls of
64 environments, 1,984 env steps; exactly 2,000 with 16), Adam's learning rate, gamma,
epsilon 1 -> 0.1 over 150,000 env steps (``exploration_fraction`` = 150,000 / total steps,
above 1 when the run is shorter: the same linear schedule), 5,000 steps before learning, the
buffer, the gradient norm clip, the Huber loss (SB3's as well), the training reward (collision
penalty, then scaled by 0.01 in a ``TransformReward`` wrapper). SB3's DQN has no dueling head
and no double target, so it learns a plain DQN; ``--plain`` trains ours without both as well
(the same algorithm). SB3 steps ``num_envs`` single ``HighwayEnv`` copies in its
``DummyVecEnv`` (what an SB3 user gets from ``make_vec_env``), where ours steps the compiled
batch. SB3 also gets ours' periodic evaluations (``--no-sb3-evaluations``: not): 100
greedy episodes on the evaluation seeds every 10,000 env steps and at the end, ranked by
ours' selection key, the best weights kept (an ``EvalCallback`` of our own: SB3's runs its
episodes one by one). Each side then drives ``--test-episodes`` greedy episodes with its
final and its best policy on the test seeds of ``highway-evaluate`` (the same for both).

For each of ``--seeds`` the two run one after the other, each in its own process, so they
never share the CPUs: ours under this interpreter, SB3 under ``--sb3-python`` (default
``.venv-sb3/bin/python``, the bench's own venv: ``make sb3-venv``); each loads the
simulator's compiled kernels (ours: and its learner's) before its clock starts. Figures: the
wall time of the training, with the seconds inside the TD updates and inside the
evaluations (both in the wall time), env steps/s, the test completion / collision /
time-out %, the load average before each side, and the first evaluation at 100 % completion.

    make sb3-venv                                                # once: .venv-sb3
    .venv/bin/python bench/sb3_dqn.py --json out/sb3.json        # seeds 0 1 2, ~2 minutes
    .venv/bin/python bench/sb3_dqn.py --preset overtake          # the 16-environment one
"""

import argparse
from dataclasses import replace
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

REPO = Path(__file__).resolve().parents[1]
DEFAULT_SB3_PYTHON = REPO / '.venv-sb3' / 'bin' / 'python'
CREATE_SB3_VENV = 'make sb3-venv'
PRESETS = ('fast', 'overtake')
SB3_IMPORTS = 'import stable_baselines3, torch, highway_gym, decision_node.evaluation'
"""What the SB3 side imports (checked before the runs start)."""


def train_config(args, out_dir=''):
    """The preset's :class:`TrainConfig` for this run (both sides read their settings here)."""
    from decision_node.config import config_from_args

    argv = ['--preset', args.preset, '--scenario', 'overtake', '--observation', 'limited',
            '--seed', str(args.seed), '--total-steps', str(args.total_steps), '--no-progress']
    if args.plain:
        argv += ['--no-dueling', '--no-double']
    return config_from_args(argv + (['--out-dir', str(out_dir)] if out_dir else []))


def sb3_settings(config):
    """SB3 ``DQN`` keyword arguments with ``config``'s settings (a ValueError where it has none).

    ``_sync_env_steps`` is the target sync SB3 will do, in env steps (not an SB3 argument).
    """
    unmatched = {'n_step': 1, 'learning_rate_end': 0.0, 'shield': False, 'epsilon_start': 1.0,
                 'eval_confirm_episodes': 0}
    for name, value in unmatched.items():
        if getattr(config, name) != value:
            raise ValueError(f'TrainConfig.{name}={getattr(config, name)!r}: the SB3 side has '
                             f'no such setting (only {value!r} compares)')
    if config.train_every != config.num_envs:
        raise ValueError(f'TrainConfig.train_every={config.train_every} must equal num_envs '
                         f'({config.num_envs}): SB3 trains once per step of all environments')
    calls = max(config.target_update_steps // config.num_envs, 1)
    return {'learning_rate': config.learning_rate, 'gamma': config.gamma,
            'buffer_size': config.buffer_size, 'batch_size': config.batch_size,
            'learning_starts': config.learning_starts, 'train_freq': 1, 'gradient_steps': 1,
            'target_update_interval': config.target_update_steps,
            'exploration_initial_eps': config.epsilon_start,
            'exploration_final_eps': config.epsilon_end,
            'exploration_fraction': config.epsilon_steps / config.total_steps,
            'max_grad_norm': config.max_grad_norm,
            'policy_kwargs': {'net_arch': [config.hidden_units] * config.hidden_layers},
            'seed': config.seed, 'device': 'cpu', '_sync_env_steps': calls * config.num_envs}


def train_env_kwargs(config):
    """Keyword arguments of one training ``HighwayEnv``: the reward ours trains on."""
    from decision_node.evaluation import env_options, observation_params_for

    options = env_options(config.as_dict())
    options['reward_params'] = replace(options['reward_params'],
                                       collision_penalty=config.collision_penalty)
    return dict(options, observation=config.observation,
                observation_params=observation_params_for(config.as_dict(),
                                                          config.observation))


def _test(act, episodes):
    """Greedy test figures of ``act(obs) -> actions`` on the test seeds (a dict)."""
    from decision_node.evaluation import TEST_SEED_BASE, run_episodes, summarize

    seeds = [TEST_SEED_BASE + k for k in range(episodes)]
    return summarize(run_episodes(act, 'overtake', 'limited', seeds)).as_dict()


def _warm_up():
    """Load (or compile) the simulator's kernels before the clock starts, for both sides."""
    import numpy as np

    _test(lambda obs: np.zeros(len(obs), dtype=np.int64), 1)


def _warm_up_learner(args):
    """A run of a few updates before the clock starts: compiles (or loads) ours' learner."""
    from decision_node.train import train

    with tempfile.TemporaryDirectory(prefix='sb3_bench_warm_') as out:
        config = train_config(args, out)
        train(replace(config, total_steps=config.learning_starts + 2 * config.num_envs,
                      eval_episodes=1))


class Stopwatch:
    """Seconds spent inside the calls of the functions it wraps."""

    def __init__(self):
        self.seconds, self.calls = 0.0, 0
        self.origin, self.log = time.perf_counter(), []

    def note(self, step, result):
        """Keep an evaluation's step, completion and collision %, and seconds since origin."""
        self.log.append({'step': int(step), 's': time.perf_counter() - self.origin,
                         'completion_pct': result['completion_pct'],
                         'collision_pct': result['collision_pct']})

    def wrap(self, fn, materialise=False, step_of=None):
        """``fn`` timed (its result turned into a list first where it is lazy).

        ``step_of(calls)``: the env step of an evaluation, to :meth:`note` its result.
        """
        def timed(*args, **kwargs):
            start = time.perf_counter()
            result = fn(*args, **kwargs)
            result = list(result) if materialise else result
            self.seconds += time.perf_counter() - start
            self.calls += 1
            if step_of is not None:
                self.note(step_of(self.calls), result)
            return result
        return timed


class _TimedLearner:
    """A learner whose ``learn`` calls are timed by a :class:`Stopwatch`; the rest is its own."""

    def __init__(self, learner, watch):
        self._learner = learner
        self.learn = watch.wrap(learner.learn, materialise=True)

    def __getattr__(self, name):
        return getattr(self._learner, name)


def worker_ours(args):
    """Train with highway-train's ``train``; test the final and the best checkpoint."""
    _warm_up()
    _warm_up_learner(args)
    with tempfile.TemporaryDirectory(prefix='sb3_bench_ours_') as out:
        return _train_ours(args, Path(out))


def _train_ours(args, out):
    """:func:`worker_ours` with its run folder ``out``."""
    from decision_node import train as train_module
    from decision_node.agent import Policy

    config = train_config(args, out)
    learning, evaluating = Stopwatch(), Stopwatch()
    make_learner, learners = train_module._make_learner, []

    def timed_learner(*a):
        learner = make_learner(*a)
        learners.append({'NumbaLearner': 'numba'}.get(type(learner).__name__, 'torch'))
        return _TimedLearner(learner, learning)

    train_module._make_learner = timed_learner
    steps = -(-config.total_steps // config.num_envs) * config.num_envs

    def step_of(k):                         # ours evaluates on the step crossing k * eval_every
        return min(-(-k * config.eval_every // config.num_envs) * config.num_envs, steps)

    train_module._evaluate = evaluating.wrap(train_module._evaluate, step_of=step_of)
    start = evaluating.origin = time.perf_counter()
    train_module.train(config)
    wall_s = time.perf_counter() - start
    final = Policy.load(out / 'final.safetensors')
    best = Policy.load(out / 'best.safetensors')
    return {'wall_s': wall_s, 'learn_s': learning.seconds, 'eval_s': evaluating.seconds,
            'evaluations': evaluating.calls, 'learner': learners[0], 'steps': steps,
            'evals': evaluating.log,
            'test': _test(final.act, args.test_episodes),
            'test_best': _test(best.act, args.test_episodes)}


def _evaluate(act, config):
    """``highway-train``'s periodic evaluation of ``act``: its seeds and episodes (a dict)."""
    from decision_node.evaluation import EVAL_SEED_BASE, run_episodes, summarize

    seeds = [EVAL_SEED_BASE + k for k in range(config.eval_episodes)]
    return summarize(run_episodes(act, 'overtake', config.observation, seeds)).as_dict()


def sb3_evaluations(model, config, watch):
    """An SB3 callback with ours' evaluations: every ``eval_every`` env steps, keeping the best.

    It evaluates on the step that crosses each multiple of ``eval_every`` (as ours does),
    ranks by ours' ``selection_key`` and keeps a copy of the best weights (``.best_state``);
    :meth:`final` evaluates the trained model once more, as ours does at its last step.
    """
    import copy

    from stable_baselines3.common.callbacks import BaseCallback

    from decision_node.evaluation import selection_key

    def act(obs):
        return model.predict(obs, deterministic=True)[0]

    class Evaluations(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next, self.count = config.eval_every, 0
            self.best_key = self.best_state = None

        def evaluate(self):
            start = time.perf_counter()
            result = _evaluate(act, config)
            watch.note(model.num_timesteps, result)
            key = selection_key(result)
            if self.best_key is None or key > self.best_key:
                self.best_key, self.best_state = key, copy.deepcopy(model.policy.state_dict())
            self.count += 1
            watch.seconds += time.perf_counter() - start

        def _on_step(self):
            if config.total_steps > self.num_timesteps >= self.next:
                self.next += config.eval_every
                self.evaluate()
            return True

    return Evaluations()


def worker_sb3(args):
    """Train SB3's DQN with the preset's settings (and ours' evaluations); test final and best."""
    with tempfile.TemporaryDirectory(prefix='sb3_bench_sb3_') as tmp:
        tempfile.tempdir = tmp      # SB3's logger makes a folder there for every model
        return _train_sb3(args)


def _train_sb3(args):
    """:func:`worker_sb3` inside its temporary folder."""
    import gymnasium as gym
    import stable_baselines3
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_util import make_vec_env
    import torch

    import highway_gym  # noqa: F401  (registers highway_dqn/Overtake-v0)

    config = train_config(args)
    settings = sb3_settings(config)
    sync_env_steps = settings.pop('_sync_env_steps')
    torch.set_num_threads(config.torch_threads)
    _warm_up()

    def scaled(env):
        return gym.wrappers.TransformReward(env, lambda r: r * config.reward_scale)

    envs = make_vec_env('highway_dqn/Overtake-v0', n_envs=config.num_envs, seed=args.seed,
                        env_kwargs=train_env_kwargs(config), wrapper_class=scaled)
    model = DQN('MlpPolicy', envs, **settings)
    learning, evaluating = Stopwatch(), Stopwatch()
    model.train = learning.wrap(model.train)
    evaluations = sb3_evaluations(model, config, evaluating)
    start = evaluating.origin = time.perf_counter()
    model.learn(total_timesteps=args.total_steps,
                callback=evaluations if args.sb3_evaluations else None)
    if args.sb3_evaluations:
        evaluations.evaluate()
    wall_s = time.perf_counter() - start

    def act(obs):
        return model.predict(obs, deterministic=True)[0]

    result = {'wall_s': wall_s, 'learn_s': learning.seconds, 'eval_s': evaluating.seconds,
              'evaluations': evaluations.count, 'evals': evaluating.log,
              'sync_env_steps': sync_env_steps,
              'steps': int(model.num_timesteps), 'test': _test(act, args.test_episodes),
              'versions': {'stable_baselines3': stable_baselines3.__version__,
                           'torch': torch.__version__}}
    if args.sb3_evaluations:
        model.policy.load_state_dict(evaluations.best_state)
        result['test_best'] = _test(act, args.test_episodes)
    return result


def _run(python, which, args, seed):
    """One worker (run seed ``seed``) in a subprocess; its JSON result and the load before."""
    cmd = [str(python), __file__, '--worker', which, '--preset', args.preset, '--seed',
           str(seed), '--total-steps', str(args.total_steps), '--test-episodes',
           str(args.test_episodes)] + (['--plain'] if args.plain else [])
    cmd += [] if args.sb3_evaluations else ['--no-sb3-evaluations']
    env = dict(os.environ, OPENBLAS_NUM_THREADS='1', OMP_NUM_THREADS='1')
    load = os.getloadavg()[0]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO, env=env)
    if done.returncode != 0:
        sys.stderr.write(done.stderr[-3000:])
        raise SystemExit(f'sb3_dqn: the {which} worker failed (exit {done.returncode})')
    return dict(json.loads(done.stdout.strip().splitlines()[-1]), load_before=load, seed=seed)


def _row(name, r, test):
    """One Markdown row; ``r`` None: a test row only (the best checkpoint)."""
    times = (f"{r['wall_s']:.1f} | {r['learn_s']:.1f} | {r['eval_s']:.1f} ({r['evaluations']}) "
             f"| {r['steps'] / r['wall_s']:,.0f}" if r else '| | |')
    figures = ' | '.join(f'{test[k]:.1f}' for k in ('completion_pct', 'collision_pct',
                                                     'timeout_pct'))
    load = f"{r['load_before']:.1f}" if r else ''
    return f'| {name} | {times} | {figures} | {load} |'


def _first_solved(row):
    """'step N (S s)' of the first evaluation at 100 % completion, or 'none'."""
    solved = [e for e in row.get('evals', []) if e['completion_pct'] >= 100.0]
    return f"step {solved[0]['step']:,} ({solved[0]['s']:.1f} s)" if solved else 'none'


def print_table(runs, args):
    """The comparison as a table (Markdown, as docs/benchmarks.md keeps it)."""
    print('| seed | trainer | wall s | TD updates s | evaluations s (count) | env steps/s '
          '| test completion % | collision % | time-out % | load before |')
    print('|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|')
    for rows in runs:
        ours, sb3 = rows['ours'], rows['sb3']
        label = f"`highway-train --preset {args.preset}` ({ours['learner']} learner)"
        sb3_label = f"Stable-Baselines3 {sb3['versions']['stable_baselines3']} DQN"
        lines = [(f'{label}, final', ours, ours['test']), (f'{label}, best', None,
                                                           ours['test_best']),
                 (f'{sb3_label}, final', sb3, sb3['test'])]
        if 'test_best' in sb3:
            lines.append((f'{sb3_label}, best', None, sb3['test_best']))
        for name, r, test in lines:
            print(f"| {ours['seed']} " + _row(name, r, test))
    for rows in runs:
        ours, sb3 = rows['ours'], rows['sb3']
        k = ours['seed']
        print(f"seed {k}: ours / SB3 in env steps/s {sb3['wall_s'] / ours['wall_s']:.1f}x, "
              "without either side's evaluations "
              f"{(sb3['wall_s'] - sb3['eval_s']) / (ours['wall_s'] - ours['eval_s']):.1f}x")
        print(f'seed {k}: first evaluation at 100 % completion: ours {_first_solved(ours)}, '
              f'SB3 {_first_solved(sb3)}')
    for side, name in (('ours', 'ours'), ('sb3', 'SB3')):
        rate = sum(r[side]['steps'] / r[side]['wall_s'] for r in runs) / len(runs)
        solved = {kind: sum(r[side].get(kind, {}).get('completion_pct') == 100.0 for r in runs)
                  for kind in ('test', 'test_best')}
        print(f'{name}: mean {rate:,.0f} env steps/s over {len(runs)} seed(s); 100 % test '
              f"completion with the final policy on {solved['test']}, with the best on "
              f"{solved['test_best']}")
    print(f"SB3 synced its target every {runs[0]['sb3']['sync_env_steps']:,} env steps")


def parse_args(argv=None):
    """The command line."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--preset', choices=PRESETS, default='fast',
                        help='highway-train preset whose settings both get (default: fast; '
                             'overtake: the 16-environment torch-learner one)')
    parser.add_argument('--plain', action='store_true',
                        help='ours without the dueling head and the double target (as SB3)')
    parser.add_argument('--total-steps', type=int, default=100_000, help='env steps each')
    parser.add_argument('--seeds', type=int, nargs='+', default=[0, 1, 2],
                        help='run seeds: one run of each side per seed (default: 0 1 2)')
    parser.add_argument('--seed', type=int, default=0, help=argparse.SUPPRESS)  # a worker's
    parser.add_argument('--test-episodes', type=int, default=200,
                        help='greedy test episodes of each trained policy')
    parser.add_argument('--sb3-python', type=Path, default=DEFAULT_SB3_PYTHON,
                        help="interpreter of SB3's run (default: .venv-sb3/bin/python, "
                             f'made by `{CREATE_SB3_VENV}`)')
    parser.add_argument('--sb3-evaluations', action=argparse.BooleanOptionalAction,
                        default=True,
                        help="give SB3 ours' periodic evaluations and best-model keeping "
                             '(inside its wall time, as ours; default: on)')
    parser.add_argument('--json', type=Path, help='write the figures as JSON here')
    parser.add_argument('--worker', choices=['ours', 'sb3'], help=argparse.SUPPRESS)
    return parser.parse_args(argv)


def main(argv=None):
    """Run both workers and print the comparison."""
    args = parse_args(argv)
    if args.worker:
        result = (worker_ours if args.worker == 'ours' else worker_sb3)(args)
        print(json.dumps(result))
        return 0
    if not args.sb3_python.exists():
        print(f'sb3_dqn: no SB3 interpreter at {args.sb3_python}: create the bench venv with '
              f'`{CREATE_SB3_VENV}` (or pass --sb3-python PATH)', file=sys.stderr)
        return 2
    check = subprocess.run([str(args.sb3_python), '-c', SB3_IMPORTS], capture_output=True,
                           text=True, cwd=REPO)
    if check.returncode != 0:
        last = (check.stderr.strip().splitlines() or ['no output'])[-1]
        print(f'sb3_dqn: {args.sb3_python} cannot run the SB3 side ({last}): recreate the '
              f'bench venv with `{CREATE_SB3_VENV}`', file=sys.stderr)
        return 2
    print(f"{os.cpu_count()} CPUs, load {' '.join(f'{x:.1f}' for x in os.getloadavg())}; "
          f'{args.total_steps:,} env steps each, seeds {args.seeds}, preset {args.preset}'
          + (' (plain DQN)' if args.plain else ''), flush=True)
    runs = []
    for seed in args.seeds:
        rows = {'ours': _run(sys.executable, 'ours', args, seed)}
        runs.append(dict(rows, sb3=_run(args.sb3_python, 'sb3', args, seed)))
    print_table(runs, args)
    print(f"load after: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({'runs': runs, 'args': {k: str(v) for k, v in
                                                                vars(args).items()}},
                                        indent=2) + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
