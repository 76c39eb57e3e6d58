"""The report of ``highway-reproduce report``: tables, figures and the shipped policies."""

import csv
import json
import pathlib

import numpy as np

from .agent import Policy
from .evaluation import (TEST_SEED_BASE, env_options, evaluate_policy, observation_params_of,
                         policy_config, selection_key)

OBS_LABEL = {'full': 'Fully observable', 'limited': 'Limited view', 'grid': 'Grid'}
OBS_COLOR = {'full': 'tab:blue', 'limited': 'tab:green', 'grid': 'tab:red'}

KEPT_SECTION = '## Safety shield'
"""The part of docs/results.md from this heading on is not written by the report."""


def read_progress(path):
    """The evaluation rows of a run's progress.csv as a dict of float arrays."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    keys = ['step', 'wall_s', 'eval/completion_pct', 'eval/collision_pct',
            'eval/mean_speed_mps', 'eval/mean_return']
    return {k: np.array([float(r[k]) if r[k] not in ('', None) else np.nan for r in rows])
            for k in keys}


def _fmt(best, mean, digits):
    return f'{best:.{digits}f} ({mean:.{digits}f})'


def _training_figure(curves, scenario, path, episodes):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    panels = [('eval/mean_return', 'average reward'),
              ('eval/mean_speed_mps', 'average velocity [m/s]'),
              ('eval/completion_pct', 'completed episodes [%]')]
    for obs, runs in curves.items():
        if not runs:
            continue
        n = min(len(r['step']) for r in runs)
        steps = runs[0]['step'][:n] / 1e3
        for ax, (key, label) in zip(axes, panels):
            values = np.stack([r[key][:n] for r in runs])
            mean, std = values.mean(0), values.std(0)
            ax.plot(steps, mean, color=OBS_COLOR[obs], label=OBS_LABEL[obs])
            ax.fill_between(steps, mean - std, mean + std, color=OBS_COLOR[obs], alpha=0.2)
            ax.set_xlabel('env steps [thousands]')
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    axes[0].legend(loc='lower right', fontsize=8)
    fig.suptitle(f'Training, {scenario} scenario: greedy evaluation on {episodes} fixed episodes, '
                 f'mean and one standard deviation across 3 seeds')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _trajectory_figure(path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from planner_node.quintic import PlannerParams

    fig, (ax_y, ax_a) = plt.subplots(1, 2, figsize=(12, 3.6))
    trajectory_panels(ax_y, ax_a, PlannerParams())
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def trajectory_panels(ax_y, ax_a, params):
    """Fig. 3: the lane change at 120 km/h for d = 1..5 and its lateral acceleration."""
    from dataclasses import replace

    from planner_node.quintic import plan_batch

    v = 120.0 / 3.6
    for d in range(1, 6):
        x_t = v * d
        path_d, feasible = plan_batch(0.0, 1.75, 0.0, 0.0, x_t, 5.25, v, params)
        free, _ = plan_batch(0.0, 1.75, 0.0, 0.0, x_t, 5.25, v,
                             replace(params, lat_accel_max_mps2=1e9))
        shown = path_d if feasible[0] else free
        x = np.linspace(0.0, 180.0, 400)
        y, _, ddy = shown.evaluate(x[None, :])
        style = '-' if feasible[0] else ':'
        label = f'd = {d}' + ('' if feasible[0] else ' (infeasible)')
        ax_y.plot(x, y[0], style, label=label)
        ax_a.plot(x, ddy[0] * v * v, style, label=label)
    ax_a.axhline(params.lat_accel_max_mps2, color='k', lw=0.8, ls='--')
    ax_a.axhline(-params.lat_accel_max_mps2, color='k', lw=0.8, ls='--')
    ax_y.set(xlabel='x [m]', ylabel='y [m]', title='lane change at 120 km/h, x_T = v d')
    ax_a.set(xlabel='x [m]', ylabel='lateral acceleration [m/s^2]', ylim=(-8, 8),
             title="v^2 y'', bound 5 m/s^2 (dashed)")
    for ax in (ax_y, ax_a):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)


def _agent_paths(policies, scenario, seed):
    """Drive one test episode per agent; return {obs: (x, y, status)}."""
    from highway_gym.envs import HighwayEnv

    out = {}
    for obs, policy in policies.items():
        env = HighwayEnv(scenario, obs, observation_params=observation_params_of(policy, obs),
                         **env_options(policy_config(policy)))
        o, _ = env.reset(seed=seed)
        xs, ys = [0.0], [env.core.sim.world().ego_y_m[0]]
        while True:
            o, _, term, trunc, info = env.step(int(policy.act(o)[0]))
            w = env.core.sim.world()
            xs.append(float(w.ego_x_m[0]))
            ys.append(float(w.ego_y_m[0]))
            if term or trunc:
                break
        out[obs] = (np.array(xs), np.array(ys), info['status'])
    return out


def _agents_figure(paths_by_scenario, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from highway_common.world import EpisodeStatus

    fig, axes = plt.subplots(len(paths_by_scenario), 1, figsize=(12, 2.6 * len(paths_by_scenario)),
                             squeeze=False)
    for ax, (scenario, paths) in zip(axes[:, 0], paths_by_scenario.items()):
        for obs, (x, y, status) in paths.items():
            ax.plot(x, y, color=OBS_COLOR[obs],
                    label=f'{OBS_LABEL[obs]} ({EpisodeStatus(status).name.lower()})')
        for lane_y in (0.0, 3.5, 7.0):
            ax.axhline(lane_y, color='k', lw=0.8)
        ax.axhline(3.5, color='k', lw=0.8, ls='--')
        ax.set(xlabel='x [m]', ylabel='y [m]', ylim=(0, 7),
               title=f'{scenario}: ego path of each best agent, test episode {TEST_SEED_BASE}')
        ax.legend(fontsize=8, loc='upper right')
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _overtake_frames(policy, scenario, observation, seed, path):
    from highway_gym.envs import HighwayEnv
    from sim_node.render import label, save_png

    from .demo import filmstrip

    env = HighwayEnv(scenario, observation, render_mode='rgb_array',
                     observation_params=observation_params_of(policy, observation),
                     **env_options(policy_config(policy)))
    o, _ = env.reset(seed=seed)
    frames = []
    step = 0
    while True:
        if step % 15 == 0:
            frames.append(label(env.render(), f't = {step * 0.2:.1f} s'))
        o, _, term, trunc, info = env.step(int(policy.act(o)[0]))
        step += 1
        if term or trunc:
            frames.append(label(env.render(), f't = {step * 0.2:.1f} s (end)'))
            break
    save_png(filmstrip(frames, max_frames=8), path)


def write_report(args, paper_iii, paper_iv, run_dir, shutil):
    """Evaluate every run, write docs/results.md and the figures, ship the best policies."""
    docs = pathlib.Path(args.docs)
    figures = docs / 'figures'
    figures.mkdir(parents=True, exist_ok=True)
    results, curves, best = {}, {}, {}
    for scenario in args.scenarios:
        curves[scenario] = {}
        for obs in args.observations:
            curves[scenario][obs] = []
            for seed in args.seeds:
                folder = run_dir(args.root, scenario, obs, seed)
                if not (folder / 'best.safetensors').exists():
                    print(f'highway-reproduce: {folder}: no best.safetensors, skipped')
                    continue
                curves[scenario][obs].append(read_progress(folder / 'progress.csv'))
                policy = Policy.load(folder / 'best.safetensors')
                test, _ = evaluate_policy(policy, scenario, obs, args.episodes, TEST_SEED_BASE)
                results[(scenario, obs, seed)] = {'test': test.as_dict(), 'policy': policy,
                                                  'train_eval': policy.metadata.get('eval'),
                                                  'folder': folder}
                print(f'  {scenario:8s} {obs:7s} seed {seed}: {test.completion_pct:5.1f} % '
                      f'completed, {test.collision_pct:4.1f} % collisions, '
                      f'{test.mean_speed_mps:5.2f} m/s')
            runs = [results[(scenario, obs, s)] for s in args.seeds
                    if (scenario, obs, s) in results]
            if runs:
                best[(scenario, obs)] = max(runs, key=lambda r: selection_key(r['test']))
        counts = sorted({(r['policy'].metadata.get('config') or {}).get('eval_episodes', 100)
                         for (s, _, _), r in results.items() if s == scenario})
        _training_figure(curves[scenario], scenario, figures / f'training_{scenario}.png',
                         '/'.join(map(str, counts)) or '100')
    _trajectory_figure(figures / 'trajectories_distance_factor.png')
    paths = {s: _agent_paths({o: best[(s, o)]['policy'] for o in args.observations
                              if (s, o) in best}, s, TEST_SEED_BASE)
             for s in args.scenarios}
    _agents_figure(paths, figures / 'agent_trajectories.png')
    if ('oncoming', 'limited') in best:
        _overtake_frames(best[('oncoming', 'limited')]['policy'], 'oncoming', 'limited',
                         TEST_SEED_BASE, figures / 'overtake_oncoming_limited.png')
    if args.ship:
        _ship(best, shutil)
    text = _markdown(args, results, best, curves, paper_iii, paper_iv)
    # Sections measured by other tools (bench/shield_eval.py) are kept from the old file.
    old = docs / 'results.md'
    kept = old.read_text().partition(KEPT_SECTION)[1:] if old.exists() else ('', '')
    if kept[0]:
        text = text.rstrip('\n') + '\n\n' + ''.join(kept)
    (docs / 'results.md').write_text(text)
    print(f'highway-reproduce: wrote {docs / "results.md"} and {figures}/')
    return 0


def _ship(best, shutil):
    target = pathlib.Path(__file__).resolve().parent / 'policies'
    target.mkdir(exist_ok=True)
    for (scenario, obs), r in best.items():
        name = f'{scenario}-{obs}'
        shutil.copyfile(r['folder'] / 'best.safetensors', target / f'{name}.safetensors')
        sidecar = {'name': name, 'scenario': scenario, 'observation': obs,
                   'trained_in': str(r['folder']), 'config': r['policy'].metadata.get('config'),
                   'selection_eval': r['train_eval'],
                   'test': dict(r['test'], seeds=f'{TEST_SEED_BASE} + 0..'
                                f'{r["test"]["episodes"] - 1}')}
        (target / f'{name}.json').write_text(json.dumps(sidecar, indent=2) + '\n')


def _oncoming_summary(args, best):
    """The paragraph under Table IV: who reaches the paper's best, and the larger test."""
    perfect = [OBS_LABEL[o] for o in args.observations if (('oncoming', o) in best
               and best[('oncoming', o)]['test']['completion_pct'] == 100.0
               and best[('oncoming', o)]['test']['collision_pct'] == 0.0)]
    lines = [f"Best agent at the paper's 100 % completion and 0 % collisions on the "
             f"{args.episodes} test episodes: {', '.join(perfect) or 'none'}. The oncoming "
             'runs train with 10-step returns, a decaying learning rate, a training collision '
             'penalty of 20,000 and the oncoming cars listed after the same-direction ones '
             '(`highway-train --preset oncoming_fast`, with 64 environments per policy call '
             'on the compiled learner; the measurements behind each '
             'choice are in `docs/paper_conformance.md`). With the 150 m limited view an '
             'oncoming car closing at 40-56 m/s is seen 3-4 s before it arrives, less than a '
             'pass takes, so that agent can only be as safe as its guesses about what it '
             'cannot see.', '']
    big = 1000
    rows = []
    for obs in args.observations:
        if ('oncoming', obs) not in best:
            continue
        r = best[('oncoming', obs)]
        test, _ = evaluate_policy(r['policy'], 'oncoming', obs, big, TEST_SEED_BASE)
        rows.append(f'| {OBS_LABEL[obs]} | {r["folder"].name} | {test.completion_pct:.1f} | '
                    f'{test.collision_pct:.1f} | {test.timeout_pct:.1f} | '
                    f'{test.mean_speed_mps:.2f} |')
    lines += [f'The same best agents on {big:,} test episodes (seeds {TEST_SEED_BASE} + '
              f'0..{big - 1}, the first {args.episodes} being those of the table):', '',
              '| Observation | run | completion % | collision % | timeout % | avg. velo m/s |',
              '|---|---|---:|---:|---:|---:|', *rows, '']
    return lines


def _markdown(args, results, best, curves, paper_iii, paper_iv):
    """The text of docs/results.md (but the sections kept from the old file)."""
    lines = _intro()
    for scenario, title, paper, cols in (
            ('overtake', 'Table III: overtake scenario', paper_iii,
             ('completion_pct', 'mean_return', 'mean_speed_mps')),
            ('oncoming', 'Table IV: oncoming scenario', paper_iv,
             ('completion_pct', 'collision_pct', 'mean_speed_mps'))):
        if scenario not in args.scenarios:
            continue
        lines += _paper_table(args, results, best, scenario, title, paper, cols)
        lines += ['', f'![training, {scenario}](figures/training_{scenario}.png)', '']
        if scenario == 'oncoming':
            lines += _oncoming_summary(args, best)
    lines += _every_agent(results)
    lines += _first_solved(args, curves)
    lines += _figures_section(('oncoming', 'limited') in best)
    return '\n'.join(lines) + '\n'


def _intro():
    """The opening paragraph: how the agents were selected and tested."""
    return ['# Results', '',
            'Produced by `make reproduce` (`highway-reproduce run`, then `report`). Every agent '
            'is the best checkpoint of its run, selected on fixed evaluation episodes (100, '
            'and for the oncoming runs 500 repeating each evaluation of 100 that beat the '
            'best) during training '
            '(completions minus collisions, '
            'then collisions, speed, reward; '
            'the overtake runs were selected with an earlier key, completion first), then '
            'tested on 100 '
            f'fresh episodes (seeds {TEST_SEED_BASE} + 0..99) that no run saw. In the tables '
            'the first figure is the best of the 3 seeds, the mean across seeds is in '
            "brackets, as in the paper. Ours and the paper's are not the same simulator or "
            'reward scale (see `docs/paper_conformance.md`): compare the shape, not the '
            'digits of the reward.', '']


def _paper_table(args, results, best, scenario, title, paper, cols):
    """Table III or IV: ours (best seed, mean across seeds) next to the paper's figures."""
    head = ('Completion %', 'Avg. reward', 'Avg. velo in m/s') if scenario == 'overtake' \
        else ('Completion %', 'Collision %', 'Avg. velo in m/s')
    lines = [f'## {title}', '',
             '| Observation | ' + ' | '.join(f'{h} (ours)' for h in head) + ' | '
             + ' | '.join(f'{h} (paper)' for h in head) + ' |',
             '|---|' + '---:|' * 6]
    for obs in args.observations:
        if (scenario, obs) not in best:
            continue
        ours = []
        for key in cols:
            vals = [results[(scenario, obs, s)]['test'][key] for s in args.seeds
                    if (scenario, obs, s) in results]
            ours.append(_fmt(best[(scenario, obs)]['test'][key], float(np.mean(vals)),
                             0 if key == 'mean_return' else (1 if key.endswith('pct') else 2)))
        lines.append(f'| {OBS_LABEL[obs]} | ' + ' | '.join(ours) + ' | '
                     + ' | '.join(paper[obs]) + ' |')
    return lines


def _every_agent(results):
    """One row per run: its test figures, training length and selection step."""
    lines = ['## Every agent on the test episodes', '',
             '| scenario | observation | seed | env steps trained | completion % | '
             'collision % | timeout % | avg. reward | avg. velocity m/s | selected at step |',
             '|---|---|---:|---:|---:|---:|---:|---:|---:|---:|']
    for (scenario, obs, seed), r in sorted(results.items()):
        t = r['test']
        step = (r['train_eval'] or {}).get('step', '')
        done = r['folder'] / 'done'
        # A run without its done file (stopped, or still running) has no final step count.
        trained = f"{json.loads(done.read_text())['total_steps']:,}" if done.exists() else '-'
        lines.append(f'| {scenario} | {obs} | {seed} | {trained} | {t["completion_pct"]:.0f} | '
                     f'{t["collision_pct"]:.0f} | {t["timeout_pct"]:.0f} | '
                     f'{t["mean_return"]:.0f} | {t["mean_speed_mps"]:.2f} | {step} |')
    return lines


def _first_solved(args, curves):
    """When each overtake/limited run first completed every evaluation episode."""
    first = []
    for seed in args.seeds:
        runs = curves.get('overtake', {}).get('limited', [])
        if seed < len(runs):
            hit = np.flatnonzero(runs[seed]['eval/completion_pct'] >= 100.0)
            if hit.size:
                first.append((seed, runs[seed]['step'][hit[0]], runs[seed]['wall_s'][hit[0]]))
    lines = ['', '## Time to the first evaluation at 100 % completion (overtake, limited view)',
             '']
    if not first:
        return lines + ['No overtake/limited run reached 100 % on the evaluation episodes.']
    lines += ['| seed | env steps | wall time of the run [s] |', '|---:|---:|---:|']
    lines += [f'| {s} | {int(st):,} | {w:.0f} |' for s, st, w in first]
    return lines + ['', 'Two runs trained at a time on the 2-core machine, so each had about '
                    'one core; the wall time includes the periodic evaluations.']


def _figures_section(with_overtake_frames):
    """The figures and their captions (the filmstrip only where its agent was trained)."""
    lines = ['', '## Figures', '',
             '![trajectories per distance factor](figures/trajectories_distance_factor.png)', '',
             'Fig. 3 counterpart: the planned lane change from lane keeping at 120 km/h for '
             'each distance factor d, and its lateral acceleration. d = 1 needs ~20 m/s^2 and '
             'is rejected by the planner (dotted: the unconstrained optimum).', '',
             '![agent trajectories](figures/agent_trajectories.png)', '',
             'Fig. 6 counterpart: the ego path of the best agent of each observation on the '
             'same test episode.', '']
    if with_overtake_frames:
        lines += ['![overtake](figures/overtake_oncoming_limited.png)', '',
                  'Fig. 7 counterpart: the best limited-view agent in the oncoming scenario, '
                  'one frame every 3 s (red: ego, blue: slower cars, orange: oncoming, yellow: '
                  'planned path).', '']
    return lines
