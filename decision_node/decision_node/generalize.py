"""``highway-generalize``: train on N configurations, test on held-out ones (MetaDrive-style).

A *configuration* is one draw of a scenario distribution's ranges (lanes, car counts, speed
bounds, goal, variant of a mixture); the traffic of each episode is drawn anew within it. A
run trained with ``--train-configs N`` sees the N configurations of the seeds
``TRAIN_CONFIG_BASE + i`` only (0: a new configuration every episode, "unlimited"). Testing
uses episodes whose configurations come from their own seeds (``TEST_SEED_BASE + k``), which
no run trained on: held-out configurations of the same distribution.

``highway-generalize run`` trains the grid of runs (observation x N x seed) into
``runs/generalize/<obs>-n<N>-s<seed>``, with ``--shield`` the shield-trained generalists
``runs/generalize/shield-<obs>-s<seed>`` and with ``--taught P`` the shield-taught ones
``runs/generalize/taught-<obs>-s<seed>`` (trained without the shield, penalised by P for each
action it marks unsafe: ``TrainConfig.unsafe_penalty``; tested without it), all on unlimited
configurations; each run resumes where it stopped (``--hidden-units``, ``--buffer-size``
and the budgets set the runs of one call: the shield-trained ones can take their own).
``highway-generalize select`` chooses between each unlimited run's best and final weights
on fresh evaluation episodes. ``highway-generalize report`` tests every run found (cached
in ``results.json`` with the digest of the weights tested: the selected ones where there
are): on its training configurations, on ``--episodes`` held-out
episodes and on the paper's two scenarios, and writes ``docs/generalization.md`` with a plot
of completion and collisions against N; ``--ship`` copies the best seed of each unlimited
run set into the shipped policies (``mixed-<obs>``: the best plain or shield-taught
run; ``mixed-<obs>-shielded``) with sidecars of these figures.
"""

import argparse
import hashlib
import json
import pathlib
import re
import shutil
import sys

from highway_gym.observations import LIST_LAYOUTS

from .config import PRESETS, TrainConfig
from .evaluate import add_threads_argument, apply_threads
from .evaluation import (EVAL_SEED_BASE, TEST_SEED_BASE, evaluate_policy, selection_key,
                         train_config_seeds)
from .run_state import RunStopped

RUN_NAME = re.compile(r'^(?:(?P<mode>shield|taught)-(?P<sobs>full|limited|grid)|'
                      r'(?P<obs>full|limited|grid)-n(?P<n>\d+))-s(?P<seed>\d+)$')
"""Folder names of the runs: ``<obs>-n<N>-s<seed>``, ``shield-<obs>-s<seed>`` and
``taught-<obs>-s<seed>``."""

MODES = ('plain', 'shield', 'taught')
"""How a run trains and is tested: plain, with the shield, taught by it (tested without)."""

PAPER_SCENARIOS = ('overtake', 'oncoming')

SELECTED = 'selected.safetensors'
"""A run's weights chosen by ``highway-generalize select`` (tested instead of the best)."""


def run_name(observation, n_configs, seed, mode='plain'):
    """Folder name of one run (``n_configs`` 0: unlimited; ``mode`` one of :data:`MODES`)."""
    if mode != 'plain':
        return f'{mode}-{observation}-s{seed}'
    return f'{observation}-n{n_configs}-s{seed}'


def parse_run_name(name):
    """``(observation, n_configs, seed, mode)`` of a run folder name, or None."""
    m = RUN_NAME.match(name)
    if m is None:
        return None
    if m['mode']:
        return m['sobs'], 0, int(m['seed']), m['mode']
    return m['obs'], int(m['n']), int(m['seed']), 'plain'


def run_config(args, observation, n_configs, seed, mode):
    """The TrainConfig of one run: the ``mixed`` preset with the run's settings."""
    steps = args.grid_steps if observation == 'grid' else args.total_steps
    sizes = {k: v for k, v in (('hidden_units', args.hidden_units),
                               ('buffer_size', args.buffer_size)) if v}
    if observation != 'grid':                 # the list views' slots
        sizes.update({k: v for k, v in (('vehicle_capacity', args.vehicle_capacity),
                                        ('list_layout', args.list_layout),
                                        ('car_encoder', args.car_encoder),
                                        ('time_features', args.time_features)) if v})
    return TrainConfig(**{**PRESETS[args.preset], **sizes, 'observation': observation,
                          'train_configs': n_configs if mode == 'plain' else 0, 'seed': seed,
                          'shield': mode == 'shield', 'total_steps': steps,
                          'unsafe_penalty': args.taught if mode == 'taught' else 0.0,
                          'eval_every': args.eval_every, 'progress': args.progress,
                          'out_dir': str(args.runs / run_name(observation, n_configs, seed,
                                                              mode))})


def cmd_run(args):
    """Train every run of the grid that is not finished (each resumes)."""
    from .train import train
    jobs = [(o, n, s, 'plain') for o in args.observations for n in args.configs
            for s in args.seeds]
    for mode, wanted in (('shield', args.shield), ('taught', args.taught)):
        if wanted:
            jobs += [(o, 0, s, mode) for o in args.observations for s in args.seeds]
    for k, (obs, n, seed, mode) in enumerate(jobs):
        config = run_config(args, obs, n, seed, mode)
        print(f'highway-generalize: run {k + 1}/{len(jobs)}: {config.out_dir}', flush=True)
        train(config, resume=True)
    return 0


def tested_weights(folder):
    """The weights of a run that the report tests and ships.

    ``selected.safetensors`` (of :func:`cmd_select`) where there is one, else
    ``best.safetensors``.
    """
    selected = folder / SELECTED
    return selected if selected.exists() else folder / 'best.safetensors'


def cmd_select(args):
    """Choose between each run's best and final weights on fresh evaluation episodes.

    The periodic evaluations that chose ``best.safetensors`` saw the first ``eval_episodes``
    evaluation seeds only (200 in the ``mixed`` preset); both weight files are evaluated on
    the ``--episodes`` seeds after those (``EVAL_SEED_BASE + eval_episodes + k``), never on
    a test seed, and the better by :func:`~decision_node.evaluation.selection_key` is copied
    to ``selected.safetensors``, with both figures in ``selection.json``.
    """
    from .agent import Policy
    for folder in sorted(args.runs.iterdir()):
        parsed = parse_run_name(folder.name)
        if not parsed or parsed[1] or parsed[3] not in args.modes or not all(
                (folder / f).exists() for f in ('best.safetensors', 'final.safetensors')):
            continue
        files = {w: folder / f'{w}.safetensors' for w in ('best', 'final')}
        digests = {w: file_digest(f) for w, f in files.items()}
        record = folder / 'selection.json'
        old = json.loads(record.read_text()) if record.exists() else {}
        if old.get('digests') == digests and old.get('episodes') == args.episodes \
                and (folder / SELECTED).exists():
            continue
        figures = {}
        for which, path in files.items():
            policy = Policy.load(path)
            start = EVAL_SEED_BASE + int((policy.metadata.get('config') or {})
                                         .get('eval_episodes', 0))
            result, _ = evaluate_policy(policy, 'mixed', parsed[0], args.episodes, start,
                                        shield_params=_shield_of(parsed[3]))
            figures[which] = _figures(result)
        chosen = max(figures, key=lambda w: selection_key(figures[w]))
        shutil.copyfile(files[chosen], folder / SELECTED)
        record.write_text(json.dumps({'episodes': args.episodes, 'first_seed': start,
                                      'chosen': chosen, 'digests': digests, **figures},
                                     indent=2) + '\n')
        done = ' / '.join(f"{figures[w]['completion_pct']:.2f}" for w in files)
        print(f'highway-generalize: {folder.name}: {chosen} ({done} % best / final)',
              flush=True)
    return 0


def _figures(result):
    keys = ('episodes', 'completion_pct', 'collision_pct', 'timeout_pct', 'mean_speed_mps',
            'mean_return')
    return {k: result.as_dict()[k] for k in keys}


def test_run(folder, args):
    """The figures of one run's best policy: training configurations, held out, paper."""
    from .agent import Policy
    observation, n_configs, _, mode = parse_run_name(folder.name)
    policy = Policy.load(tested_weights(folder))
    shield_params = _shield_of(mode)
    out = {'selection_eval': (policy.metadata.get('eval') or {}),
           'unsafe_penalty': float((policy.metadata.get('config') or {}).get('unsafe_penalty',
                                                                              0.0))}
    held, _ = evaluate_policy(policy, 'mixed', observation, episodes_of(args, mode),
                              TEST_SEED_BASE, shield_params=shield_params)
    out['test'] = _figures(held)
    if n_configs:
        seen, _ = evaluate_policy(policy, 'mixed', observation, args.train_episodes,
                                  TEST_SEED_BASE, shield_params=shield_params,
                                  config_seeds=train_config_seeds(n_configs))
        out['train'] = _figures(seen)
    for scenario in PAPER_SCENARIOS:
        paper, _ = evaluate_policy(policy, scenario, observation, args.paper_episodes,
                                   TEST_SEED_BASE, shield_params=shield_params)
        out[scenario] = _figures(paper)
    return out


def test_variants(folder, args):
    """Held-out figures of a run's best policy on each variant of the mixture alone."""
    from highway_common.scenarios import SCENARIOS
    from .agent import Policy
    observation, _, _, mode = parse_run_name(folder.name)
    policy = Policy.load(tested_weights(folder))
    out = {'episodes': args.variant_episodes}
    for variant in SCENARIOS['mixed'].variants:
        result, _ = evaluate_policy(policy, 'mixed', observation, args.variant_episodes,
                                    TEST_SEED_BASE, scenario_params=variant,
                                    shield_params=_shield_of(mode))
        out[variant.name] = _figures(result)
    return out


def cmd_report(args):
    """Test the runs found (new ones only, unless --retest), write the page and the plot."""
    from .generalize_report import ship, write_report
    cache_path = args.runs / 'results.json'
    cache = json.loads(cache_path.read_text()) if cache_path.exists() else {}
    folders = sorted(p for p in args.runs.iterdir()
                     if parse_run_name(p.name) and (p / 'best.safetensors').exists())
    if not folders:
        print(f'highway-generalize: no finished runs in {args.runs}', file=sys.stderr)
        return 1
    for folder in folders:
        key = folder.name
        wanted = episodes_of(args, parse_run_name(key)[3])
        digest = checkpoint_digest(folder)
        if key in cache and not args.retest and (args.keep_cached or (
                cache[key]['test']['episodes'] == wanted
                and cache[key].get('checkpoint') == digest)):
            continue
        print(f'highway-generalize: testing {key}', flush=True)
        cache[key] = dict(test_run(folder, args), checkpoint=digest)
        cache_path.write_text(json.dumps(cache, indent=2, sort_keys=True) + '\n')
    rows = {k: dict(v, run=k, parsed=parse_run_name(k)) for k, v in cache.items()
            if parse_run_name(k) and (args.runs / k).exists()}
    if args.variant_episodes:
        for obs in ('full', 'limited', 'grid'):
            for mode in MODES:
                best = best_seed(rows, obs, mode)
                if best is None or best.get('variants', {}).get('episodes') == \
                        args.variant_episodes:
                    continue
                print(f"highway-generalize: per variant, {best['run']}", flush=True)
                cache[best['run']]['variants'] = test_variants(args.runs / best['run'], args)
                rows[best['run']]['variants'] = cache[best['run']]['variants']
                cache_path.write_text(json.dumps(cache, indent=2, sort_keys=True) + '\n')
    write_report(rows, args)
    if args.ship:
        ship(rows, args)
    return 0


def checkpoint_digest(folder):
    """SHA-256 of the weights a run is tested with: a cached result is of these only."""
    return file_digest(tested_weights(folder))


def file_digest(path):
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _shield_of(mode):
    """The shield a run of ``mode`` drives with: ShieldParams() for shield-trained, else None."""
    from highway_gym.shield import ShieldParams
    return ShieldParams() if mode == 'shield' else None


def episodes_of(args, mode):
    """Held-out test episodes of a run (``--shield-episodes`` for the shield-trained ones)."""
    return args.shield_episodes if mode == 'shield' and args.shield_episodes else args.episodes


def best_seed(rows, observation, mode):
    """The unlimited run of ``observation`` with the best held-out figures (or None)."""
    candidates = [r for r in rows.values() if r['parsed'][0] == observation
                  and r['parsed'][1] == 0 and r['parsed'][3] == mode]
    if not candidates:
        return None
    return max(candidates, key=lambda r: selection_key(r['test']))


def parser():
    """The command line of ``highway-generalize``."""
    p = argparse.ArgumentParser(prog='highway-generalize', description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest='command', required=True)
    run = sub.add_parser('run', help='train the runs (each resumes)')
    select = sub.add_parser('select', help="choose between each unlimited run's best and final "
                                           'weights on fresh evaluation episodes')
    report = sub.add_parser('report', help='test the runs, write docs/generalization.md')
    select.add_argument('--modes', nargs='+', default=list(MODES), choices=MODES,
                        help='the run sets to select in (default: all)')
    select.add_argument('--episodes', type=int, default=1_000,
                        help='evaluation episodes per weight file (default: 1,000)')
    for q in (run, select, report):
        q.add_argument('--runs', type=pathlib.Path, default=pathlib.Path('runs/generalize'),
                       help='folder of the runs (default: runs/generalize)')
    for q in (select, report):
        add_threads_argument(q)
    run.add_argument('--observations', nargs='+', default=['full', 'limited', 'grid'],
                     choices=['full', 'limited', 'grid'])
    run.add_argument('--configs', nargs='*', type=int, default=[1, 10, 100, 0],
                     help='numbers of training configurations N (0: unlimited; none given: '
                          'only the runs of --shield and --taught)')
    run.add_argument('--seeds', nargs='+', type=int, default=[0, 1, 2])
    run.add_argument('--shield', action='store_true',
                     help='also train the shield-trained generalists (unlimited configurations)')
    run.add_argument('--taught', type=float, default=0.0, metavar='PENALTY',
                     help='also train shield-taught generalists: no shield, PENALTY for each '
                          'action it marks unsafe (unlimited configurations; 0: none)')
    run.add_argument('--preset', default='mixed', choices=sorted(PRESETS))
    run.add_argument('--total-steps', type=int, default=1_000_000,
                     help='env steps of a list-observation run (default: 1,000,000)')
    run.add_argument('--grid-steps', type=int, default=500_000,
                     help='env steps of a grid run (default: 500,000)')
    run.add_argument('--hidden-units', type=int, default=0,
                     help="units per hidden layer (0: the preset's; TrainConfig.hidden_units)")
    run.add_argument('--buffer-size', type=int, default=0,
                     help="replay buffer capacity (0: the preset's; TrainConfig.buffer_size)")
    run.add_argument('--vehicle-capacity', type=int, default=0,
                     help="list views: vehicle slots K (0: the preset's; "
                          'TrainConfig.vehicle_capacity)')
    run.add_argument('--list-layout', choices=LIST_LAYOUTS, default=None,
                     help="list views: 'nearest' or 'lanes' (default: the preset's; "
                          'TrainConfig.list_layout)')
    run.add_argument('--car-encoder', type=int, default=0, metavar='UNITS',
                     help='list views: the per-car encoder of UNITS units (0: none; '
                          'TrainConfig.car_encoder)')
    run.add_argument('--time-features', action='store_true',
                     help='list views: append the time and distance left to the observation '
                          '(TrainConfig.time_features)')
    run.add_argument('--eval-every', type=int, default=50_000,
                     help='env steps between evaluations that select best.safetensors '
                          '(default: 50,000)')
    run.add_argument('--progress', action=argparse.BooleanOptionalAction, default=True)
    _report_arguments(report)
    return p


def _report_arguments(report):
    """The options of ``highway-generalize report``."""
    report.add_argument('--episodes', type=int, default=10_000,
                        help='held-out test episodes per run (default: 10,000)')
    report.add_argument('--shield-episodes', type=int, default=0,
                        help='held-out test episodes of a shield-trained run (0: --episodes; '
                             'the shield costs most of a shielded episode)')
    report.add_argument('--train-episodes', type=int, default=1_000,
                        help='episodes on the training configurations (default: 1,000)')
    report.add_argument('--paper-episodes', type=int, default=1_000,
                        help="episodes of each of the paper's scenarios (default: 1,000)")
    report.add_argument('--variant-episodes', type=int, default=0,
                        help='held-out episodes per variant of the mixture for the best seed '
                             'of each observation (0: none)')
    report.add_argument('--retest', action='store_true', help='test every run again')
    report.add_argument('--keep-cached', action='store_true',
                        help='keep every cached result, whatever its episode count (test only '
                             'the runs not yet tested)')
    report.add_argument('--ship', action='store_true',
                        help='ship the best unlimited run of each observation as mixed-<obs>')
    report.add_argument('--out', type=pathlib.Path,
                        default=pathlib.Path('docs/generalization.md'))
    report.add_argument('--figure', type=pathlib.Path,
                        default=pathlib.Path('docs/figures/generalization.png'))


def main(argv=None):
    """Entry point of ``highway-generalize``."""
    p = parser()
    args = p.parse_args(argv)
    if args.command != 'run':
        apply_threads(p, args)
    try:
        return {'run': cmd_run, 'select': cmd_select, 'report': cmd_report}[args.command](args)
    except RunStopped as exc:
        print(f'highway-generalize: {exc}; the runs after it were not started')
        return 130


if __name__ == '__main__':
    raise SystemExit(main())
