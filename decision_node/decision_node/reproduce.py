"""``highway-reproduce``: the paper's experiments, 3 observations x 2 scenarios x 3 seeds.

``highway-reproduce run`` trains the 18 agents, each the same ``highway-train --resume`` run
(which continues its checkpoint if it was interrupted, and is skipped when finished): by
default as Ray Tune trials (``--engine ray``, ``decision_node.ray_runs``: an embedded local
Ray with the machine's cores, or ``--address`` of a cluster; a trial whose worker dies resumes
from its checkpoint on another), or ``--engine processes``: ``--workers`` local processes.
``highway-reproduce report`` tests every best checkpoint on 100 fresh seeds, writes
``docs/results.md`` with the paper's Tables III and IV beside ours, draws the figures into
``docs/figures/``, and copies the best policy of each (scenario, observation) into
``decision_node/policies/`` with a JSON sidecar of its config and figures.
With ``--target paper`` both train and report the paper as printed (preset ``paper_strict``)
in ``runs/reproduce-paper``: a section of ``docs/results.md`` of its own, nothing shipped.
"""

import argparse
import concurrent.futures
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

SCENARIOS = ('overtake', 'oncoming')
OBSERVATIONS = ('full', 'limited', 'grid')
SEEDS = (0, 1, 2)

SHIPPED_PRESET = {'overtake': 'overtake', 'oncoming': 'oncoming'}
"""The ``highway-train --preset`` (``PRESETS`` in ``config.py``) of each scenario that the
shipped paper-scenario policies and ``docs/results.md`` were trained with, for every
observation: 16 environments, the torch learner."""

SCENARIO_PRESET = {'overtake': 'fast', 'oncoming': 'oncoming_fast'}
"""The preset of each scenario's runs now, every observation: 64 environments per policy
call on the compiled learner (the grid's CNN included), a fraction of the time of
:data:`SHIPPED_PRESET`'s (``docs/paper_conformance.md``, ``docs/benchmarks.md``)."""

TARGETS = {
    'project': {'root': 'runs/reproduce', 'presets': SCENARIO_PRESET},
    'paper': {'root': 'runs/reproduce-paper',
              'presets': {'overtake': 'paper_strict', 'oncoming': 'paper_strict'}},
}
"""What ``--target`` trains: ``project`` the project's presets, ``paper`` the paper as
printed (``paper_strict``: Table II and the paper's text) in a root of its own, reported as a
column beside the others and never shipped. ``presets`` are per scenario."""


def run_preset(target, scenario, observation):
    """The ``highway-train --preset`` of one run of ``target`` (see :data:`TARGETS`)."""
    del observation                              # one preset per scenario, every view
    return TARGETS[target]['presets'][scenario]


PAPER_TABLE_III = {  # overtake: completion %, avg reward, avg velocity m/s; best (mean)
    'full': ('100 (73.66)', '-857 (-4639)', '31.97 (29.97)'),
    'limited': ('100 (100)', '-1022 (.1432)', '31.88 (31.26)'),
    'grid': ('100 (61.33)', '-1766 (-3835)', '30.48 (27.75)'),
}
PAPER_TABLE_IV = {  # oncoming: completion %, collision %, avg velocity m/s; best (mean)
    'full': ('100 (66.6)', '0 (0)', '30.78 (28.5)'),
    'limited': ('100 (100)', '0 (1.6)', '31.84 (31.23)'),
    'grid': ('75 (65)', '0 (9.33)', '30.03 (31.24)'),
}


def below_paper_best(figures, observation):
    """The paper scenarios below the paper's best completion for ``observation``.

    ``figures`` maps a scenario to a dict with ``completion_pct``; overtake or oncoming
    missing from it counts as below.
    """
    best = {'overtake': PAPER_TABLE_III[observation][0],
            'oncoming': PAPER_TABLE_IV[observation][0]}
    return [s for s, b in best.items()
            if s not in figures or figures[s]['completion_pct'] < float(b.split()[0])]


RUN_STEPS = {('oncoming', 'full'): 1_500_000, ('oncoming', 'limited'): 1_500_000}
"""Env steps per run where not 400,000: the oncoming list agents were still improving at
1,000,000 (the grid runs, three times slower per step, stay at 400,000)."""
DEFAULT_STEPS = 400_000


def run_dir(root, scenario, observation, seed):
    """Folder of one training run."""
    return pathlib.Path(root) / f'{scenario}-{observation}-s{seed}'


def train_argv(root, scenario, observation, seed, total_steps, preset=None):
    """The ``highway-train`` flags of one run (both engines train exactly this).

    ``preset`` defaults to the project's (:func:`run_preset`).
    """
    preset = preset or run_preset('project', scenario, observation)
    return ['--preset', preset, '--scenario', scenario,
            '--observation',
            observation, '--seed', str(seed), '--total-steps', str(total_steps), '--out-dir',
            str(run_dir(root, scenario, observation, seed)), '--no-progress']


def finished(out, total_steps):
    """Whether the run in folder ``out`` has trained ``total_steps`` (its ``done`` mark)."""
    done = out / 'done'
    return done.exists() and json.loads(done.read_text())['total_steps'] >= total_steps


def _train_one(root, scenario, observation, seed, total_steps, preset=None):
    out = run_dir(root, scenario, observation, seed)
    if finished(out, total_steps):
        return str(out), 0.0, 'skipped (finished)'
    # --resume: an interrupted run continues from its checkpoint, and a shorter finished one
    # is trained on to total_steps (a run of another configuration is refused, not replaced).
    cmd = [sys.executable, '-m', 'decision_node.train',
           *train_argv(root, scenario, observation, seed, total_steps, preset), '--resume']
    start = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    # One BLAS/OpenMP/numba thread per run: the runs share the cores, and numpy's threaded
    # matmuls in two processes at once oversubscribe them (3x slower grid runs, measured); so
    # do the numba learner's parallel parts (grid updates 1.6x slower, measured).
    env = dict(os.environ, OMP_NUM_THREADS='1', OPENBLAS_NUM_THREADS='1', MKL_NUM_THREADS='1',
               NUMBA_NUM_THREADS='1')
    with open(out / 'train.log', 'a') as log:
        result = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
    wall = time.perf_counter() - start
    if result.returncode != 0:
        return str(out), wall, f'failed (exit {result.returncode}, see {out / "train.log"})'
    (out / 'done').write_text(json.dumps({'wall_s': wall, 'total_steps': total_steps}))
    return str(out), wall, 'trained'


def cmd_run(args):
    """Train every (scenario, observation, seed) not finished yet."""
    jobs = [(s, o, seed) for s in args.scenarios for o in args.observations for seed in args.seeds]
    steps = {(s, o): args.total_steps or RUN_STEPS.get((s, o), DEFAULT_STEPS)
             for s, o, _ in jobs}
    if args.engine == 'ray':
        return _run_on_ray(args, jobs, steps)
    print(f'highway-reproduce: {len(jobs)} runs ({sum(steps[s, o] for s, o, _ in jobs):,} env '
          f'steps in all), {args.workers} at a time, into {args.root}')
    failed = 0
    with concurrent.futures.ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = [pool.submit(_train_one, args.root, s, o, seed, steps[s, o],
                               run_preset(args.target, s, o))
                   for s, o, seed in jobs]
        for k, fut in enumerate(concurrent.futures.as_completed(futures), 1):
            out, wall, status = fut.result()
            failed += status.startswith('failed')
            print(f'  [{k}/{len(jobs)}] {out}: {status} ({wall:.0f} s)', flush=True)
    return 1 if failed else 0


def _run_on_ray(args, jobs, steps):
    """``--engine ray``: the unfinished runs as Ray Tune trials (``decision_node.ray_runs``)."""
    from .ray_runs import EngineError, run_trials, trial_outcomes

    todo = [(run_dir(args.root, s, o, seed).name,
             train_argv(args.root, s, o, seed, steps[s, o], run_preset(args.target, s, o)))
            for s, o, seed in jobs
            if not finished(run_dir(args.root, s, o, seed), steps[s, o])]
    print(f'highway-reproduce: {len(jobs)} runs, {len(jobs) - len(todo)} finished, '
          f'{len(todo)} as Ray Tune trials ({args.address or "local Ray"}), into {args.root}')
    if not todo:
        return 0
    try:
        grid = run_trials(todo, args.storage or args.root / 'tune', args.address,
                          args.workers if args.workers_given else None)
    except EngineError as exc:
        print(f'highway-reproduce: {exc} (or: --engine processes)', file=sys.stderr)
        return 2
    outcomes = trial_outcomes(grid)
    for k, (name, status, wall) in enumerate(outcomes, 1):
        print(f'  [{k}/{len(outcomes)}] {args.root / name}: {status} ({wall:.0f} s)', flush=True)
    return 1 if any(status.startswith('failed') for _, status, _ in outcomes) else 0


def _engine_args(run):
    """The execution engine's flags of ``highway-reproduce run``."""
    run.add_argument('--engine', choices=('ray', 'processes'), default='ray',
                     help='ray (the default): each run a Ray Tune trial (a killed trial '
                          'resumes from its checkpoint on any worker; needs ray[tune]); '
                          'processes: a local pool of --workers processes')
    run.add_argument('--address', default=None,
                     help="Ray cluster to join ('auto', or host:port of a ray start --head); "
                          "default: an embedded local Ray with --workers cores")
    run.add_argument('--storage', type=pathlib.Path, default=None,
                     help="Tune's checkpoints and trial logs (default: <root>/tune; on a "
                          'cluster a folder every node shares)')


def main(argv=None):
    """Entry point of ``highway-reproduce``."""
    parser = argparse.ArgumentParser(prog='highway-reproduce', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest='command', required=True)
    for name in ('run', 'report'):
        p = sub.add_parser(name)
        p.add_argument('--target', choices=sorted(TARGETS), default='project',
                       help="what to reproduce: 'project' (the project's presets) or "
                            "'paper' (the paper as printed, preset paper_strict)")
        p.add_argument('--root', type=pathlib.Path, default=None,
                       help='folder of the training runs (default: runs/reproduce, '
                            'runs/reproduce-paper for --target paper)')
        p.add_argument('--scenarios', nargs='+', choices=SCENARIOS, default=list(SCENARIOS))
        p.add_argument('--observations', nargs='+', choices=OBSERVATIONS,
                       default=list(OBSERVATIONS))
        p.add_argument('--seeds', nargs='+', type=int, default=list(SEEDS))
    sub.choices['run'].add_argument('--total-steps', type=int, default=None,
                                    help='env steps per run (default: 400,000, and 1,500,000 '
                                         'for the oncoming full and limited runs)')
    sub.choices['run'].add_argument('--workers', type=int, default=None,
                                    help="runs at a time: the local Ray's cores (default: "
                                         "the machine's) or the pool's processes (default: 2)")
    _engine_args(sub.choices['run'])
    report = sub.choices['report']
    report.add_argument('--episodes', type=int, default=100, help='test episodes per agent')
    report.add_argument('--docs', type=pathlib.Path, default=pathlib.Path('docs'))
    report.add_argument('--ship', action=argparse.BooleanOptionalAction, default=True,
                        help='copy the best policies into decision_node/policies/ (never '
                             'with --target paper)')
    args = parser.parse_args(argv)
    if args.root is None:
        args.root = pathlib.Path(TARGETS[args.target]['root'])
    if args.command == 'run':
        args.workers_given, args.workers = args.workers is not None, args.workers or 2
        return cmd_run(args)
    if args.target == 'paper':
        from .report_paper import write_paper_report

        return write_paper_report(args, PAPER_TABLE_III, PAPER_TABLE_IV, run_dir)
    from .report import write_report

    return write_report(args, PAPER_TABLE_III, PAPER_TABLE_IV, run_dir, shutil)


if __name__ == '__main__':
    sys.exit(main())
