"""The report of ``highway-reproduce report --target paper``: the paper as printed.

The runs of the ``paper_strict`` preset (Table II and every option at the paper's text) are
tested like the project's (the best checkpoint of each run, 100 fresh test episodes, best
and mean of the seeds) in the environment they were trained in, and written as a section of
``docs/results.md`` with a "paper as printed" column between the project's figures (read
from the file's Tables III and IV, which stay as they are) and the paper's. The section is
the last of the file and replaced on every run; nothing is shipped. Figure 3's counterpart
is drawn for both path end conditions.
"""

import json
import pathlib

import numpy as np

from .agent import Policy
from .evaluation import TEST_SEED_BASE, evaluate_policy, selection_key
from .report import OBS_LABEL, _training_figure, read_progress, trajectory_panels

SECTION = '## The paper as printed'
"""Heading of the section this report writes (from it to the end of docs/results.md)."""

TABLES = {'overtake': ('Table III: overtake scenario',
                       ('completion_pct', 'mean_return', 'mean_speed_mps'),
                       ('Completion %', 'Avg. reward', 'Avg. velo in m/s')),
          'oncoming': ('Table IV: oncoming scenario',
                       ('completion_pct', 'collision_pct', 'mean_speed_mps'),
                       ('Completion %', 'Collision %', 'Avg. velo in m/s'))}


def project_figures(text, title):
    """The project's cells of Table III or IV in the text of results.md: {label: [3 cells]}."""
    rows, inside = {}, False
    for line in text.splitlines():
        if line.startswith('## '):
            inside = line == f'## {title}'
        elif inside and line.startswith('| ') and not line.startswith('| Observation'):
            cells = [c.strip() for c in line.strip('|').split('|')]
            rows.setdefault(cells[0], cells[1:4])      # the first table of the section
    return rows


def _test_runs(args, run_dir):
    """Test the best checkpoint of every run; ``{(scenario, obs, seed): row}``."""
    results = {}
    for scenario in args.scenarios:
        for obs in args.observations:
            for seed in args.seeds:
                folder = run_dir(args.root, scenario, obs, seed)
                if not (folder / 'best.safetensors').exists():
                    print(f'highway-reproduce: {folder}: no best.safetensors, skipped')
                    continue
                policy = Policy.load(folder / 'best.safetensors')
                test, _ = evaluate_policy(policy, scenario, obs, args.episodes, TEST_SEED_BASE)
                done = folder / 'done'
                results[(scenario, obs, seed)] = {
                    'test': test.as_dict(), 'folder': folder,
                    'step': (policy.metadata.get('eval') or {}).get('step', ''),
                    'trained': (json.loads(done.read_text())['total_steps']
                                if done.exists() else None),
                    'curve': read_progress(folder / 'progress.csv')}
                print(f'  {scenario:8s} {obs:7s} seed {seed}: {test.completion_pct:5.1f} % '
                      f'completed, {test.collision_pct:4.1f} % collisions, '
                      f'{test.mean_speed_mps:5.2f} m/s')
    return results


def _table(args, results, scenario, paper, today):
    """One scenario: the project's, the paper-as-printed and the paper's figures."""
    title, keys, heads = TABLES[scenario]
    lines = [f'### {title}', '',
             '| Observation | ' + ' | '.join(f'{h} ({who})' for who in
                                          ('project', 'paper as printed', 'paper')
                                          for h in heads) + ' |',
             '|---|' + '---:|' * 9]
    for obs in args.observations:
        runs = [results[(scenario, obs, s)] for s in args.seeds if (scenario, obs, s) in results]
        if not runs:
            continue
        best = max(runs, key=lambda r: selection_key(r['test']))
        cells = []
        for key in keys:
            digits = 0 if key == 'mean_return' else (1 if key.endswith('pct') else 2)
            mean = float(np.mean([r['test'][key] for r in runs]))
            cells.append(f"{best['test'][key]:.{digits}f} ({mean:.{digits}f})")
        label = OBS_LABEL[obs]
        lines.append(f'| {label} | ' + ' | '.join(today.get(label, ['-'] * 3)) + ' | '
                     + ' | '.join(cells) + ' | ' + ' | '.join(paper[obs]) + ' |')
    return lines + ['']


def _every_run(args, results):
    missing = [f'{s}-{o}-s{seed}' for s in args.scenarios for o in args.observations
               for seed in args.seeds if (s, o, seed) not in results]
    lines = ['### Every paper-as-printed agent on the test episodes', '',
             '| scenario | observation | seed | env steps trained | completion % | '
             'collision % | timeout % | avg. reward | avg. velocity m/s | selected at step |',
             '|---|---|---:|---:|---:|---:|---:|---:|---:|---:|']
    for (scenario, obs, seed), r in sorted(results.items()):
        t = r['test']
        trained = f"{r['trained']:,}" if r['trained'] else \
            f"{int(r['curve']['step'][-1]):,} (stopped)"
        lines.append(f'| {scenario} | {obs} | {seed} | {trained} | {t["completion_pct"]:.0f} | '
                     f'{t["collision_pct"]:.0f} | {t["timeout_pct"]:.0f} | '
                     f'{t["mean_return"]:.0f} | {t["mean_speed_mps"]:.2f} | {r["step"]} |')
    if missing:
        lines += ['', f'Not trained (no checkpoint yet, not in the tables): {", ".join(missing)}.']
    return lines + ['']


def end_condition_figure(path):
    """Figure 3's counterpart for the free and the zero-curvature path end, one row each."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from highway_gym.options import END_CONDITIONS, env_options

    fig, axes = plt.subplots(2, 2, figsize=(12, 7.0))
    for (ax_y, ax_a), end in zip(axes, END_CONDITIONS):
        trajectory_panels(ax_y, ax_a, env_options({'end_condition': end})['planner_params'])
        ax_y.set_title(f'{end}: lane change at 120 km/h, x_T = v d')
        ax_a.set_title(f"{end}: v^2 y'', bound 5 m/s^2 (dashed)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _intro(args):
    return [SECTION, '',
            'Produced by `make reproduce-paper` (`highway-reproduce run --target paper`, then '
            '`report --target paper`) into its own root (`runs/reproduce-paper`); these '
            'policies are not shipped. Preset `paper_strict`: Table II exactly (a target sync '
            'every 20,000 env steps, one-step targets, a constant learning rate, the collision '
            'penalty of 5,000, 100 evaluation episodes) with every option switched to the '
            "paper's text: the path's zero-curvature end (six boundary conditions), the other "
            'cars on eq. 10 (sec. III.A) and r3 = +0.1 mean(v_i^2) over the other cars (eq. 13 '
            "with the sign the text gives). The project's env-step budgets (400,000, and "
            '1,500,000 for the oncoming full and limited runs; the table of every agent gives '
            'what each run had) and selection, tested on the same '
            f'{args.episodes} test episodes (seeds {TEST_SEED_BASE} + 0..{args.episodes - 1}), '
            'each agent in the environment it was trained in: the reward column is the '
            "printed reward, not the project's. Best of the 3 seeds, mean in brackets. "
            'What each option changes is measured in `docs/paper_conformance.md`.', '']


def write_paper_report(args, paper_iii, paper_iv, run_dir):
    """Test the paper-as-printed runs; write their section of results.md and the figures."""
    docs = pathlib.Path(args.docs)
    figures = docs / 'figures'
    figures.mkdir(parents=True, exist_ok=True)
    results = _test_runs(args, run_dir)
    old = (docs / 'results.md').read_text() if (docs / 'results.md').exists() else ''
    kept = old.partition(SECTION)[0].rstrip('\n')
    lines = _intro(args)
    for scenario, paper in (('overtake', paper_iii), ('oncoming', paper_iv)):
        if scenario not in args.scenarios:
            continue
        lines += _table(args, results, scenario, paper,
                        project_figures(kept, TABLES[scenario][0]))
        curves = {o: [r['curve'] for (s, o2, _), r in results.items() if s == scenario
                      and o2 == o] for o in args.observations}
        name = f'training_paper_{scenario}.png'
        _training_figure(curves, f'{scenario} (paper as printed)', figures / name, 100)
        lines += [f'![training, {scenario}, paper as printed](figures/{name})', '']
    lines += _every_run(args, results)
    end_condition_figure(figures / 'trajectories_end_conditions.png')
    lines += ['![trajectories for both end conditions]'
              '(figures/trajectories_end_conditions.png)', '',
              "Fig. 3 counterpart for both path ends at 120 km/h. Top: the project's free end "
              '(d = 2 peaks at 4.96 m/s^2 and ends at -4.38 m/s^2, where the lateral '
              "acceleration jumps to 0). Bottom: the paper's six conditions (zero lateral "
              'acceleration at x_T): d = 2 peaks at 5.05 m/s^2 and is rejected by the 5 m/s^2 '
              'bound (dotted), so at top speed the shortest feasible lane change is d = 3.', '']
    (docs / 'results.md').write_text(kept + '\n\n' + '\n'.join(lines))
    print(f'highway-reproduce: wrote the paper-as-printed section of {docs / "results.md"}')
    return 0
