"""The page of ``highway-generalize report``: the train/test table, the plot, shipping."""

import json
import pathlib
import shutil

import numpy as np
import yaml

from .agent import Policy
from .evaluation import TEST_SEED_BASE, selection_key
from .generalize import tested_weights
from .reproduce import PAPER_TABLE_III, PAPER_TABLE_IV, below_paper_best

OBSERVATIONS = ('full', 'limited', 'grid')
INF = '∞'


def _label(n):
    return INF if n == 0 else str(n)


def _groups(rows, mode):
    """{(observation, N): [row, ...]} of the runs of ``mode`` (plain, shield, taught)."""
    out = {}
    for r in rows.values():
        obs, n, _, m = r['parsed']
        if m == mode:
            out.setdefault((obs, n), []).append(r)
    return out


def _best_mean(rs, part, key, digits=1):
    """'best (mean)' of figure ``key`` of ``part`` over the seeds; best by selection key."""
    vals = [r[part][key] for r in rs if part in r]
    if not vals:
        return '-'
    best = max((r for r in rs if part in r), key=lambda r: selection_key(r[part]))
    return f'{best[part][key]:.{digits}f} ({np.mean(vals):.{digits}f})'


def _counts(rs):
    """Episode counts of a group's tests: held-out / train / each paper scenario."""
    def one(part):
        vals = sorted({r[part]['episodes'] for r in rs if part in r})
        return '/'.join(f'{v:,}' for v in vals) or '-'
    return f"{one('test')} / {one('train')} / {one('overtake')}"


def _table(groups, with_train):
    head = ['observation', 'N', 'seeds', 'episodes (held-out / train / paper)']
    if with_train:
        head += ['train done %', 'train crash %']
    head += ['held-out done %', 'held-out crash %', 'held-out v m/s', 'overtake done %',
             'oncoming done %', 'oncoming crash %']
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for (obs, n) in sorted(groups, key=lambda k: (OBSERVATIONS.index(k[0]), k[1] or 10**9)):
        rs = groups[(obs, n)]
        cells = [obs, _label(n), str(len(rs)), _counts(rs)]
        if with_train:
            cells += [_best_mean(rs, 'train', 'completion_pct'),
                      _best_mean(rs, 'train', 'collision_pct', 2)]
        cells += [_best_mean(rs, 'test', 'completion_pct'),
                  _best_mean(rs, 'test', 'collision_pct', 2),
                  _best_mean(rs, 'test', 'mean_speed_mps', 2),
                  _best_mean(rs, 'overtake', 'completion_pct'),
                  _best_mean(rs, 'oncoming', 'completion_pct'),
                  _best_mean(rs, 'oncoming', 'collision_pct', 2)]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return lines


def _plot(groups, path):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, obs in enumerate(OBSERVATIONS):
        ns = sorted((n for (o, n) in groups if o == obs), key=lambda n: n or 10**9)
        if not ns:
            continue
        xs = np.arange(len(ns))
        for ax, key in zip(axes, ('completion_pct', 'collision_pct')):
            for part, style in (('test', '-o'), ('train', ':x')):
                ys = [np.mean([r[part][key] for r in groups[(obs, n)] if part in r] or [np.nan])
                      for n in ns]
                ax.plot(xs, ys, style, color=f'C{k}',
                        label=f'{obs}, {"held-out" if part == "test" else "train"}')
            ax.set_xticks(xs, [_label(n) for n in ns])
    for ax, title in zip(axes, ('completion % (mean of seeds)', 'collision % (mean of seeds)')):
        ax.set_xlabel('training configurations N')
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _generalist_lines(groups):
    lines = ['| observation | seeds | episodes (held-out / paper) | held-out done % | '
             'held-out crash % | held-out crashes, all seeds | held-out v m/s | '
             'overtake done % (paper best) | oncoming done % (paper best) | oncoming crash % |',
             '|---|---|---|---|---|---|---|---|---|---|']
    for obs in OBSERVATIONS:
        rs = groups.get((obs, 0))
        if not rs:
            continue
        counts = _counts(rs).replace(' / - /', ' /')
        lines.append(f'| {obs} | {len(rs)} | {counts} | '
                     f'{_best_mean(rs, "test", "completion_pct")} | '
                     f'{_best_mean(rs, "test", "collision_pct", 2)} | {_crashes(rs)} | '
                     f'{_best_mean(rs, "test", "mean_speed_mps", 2)} | '
                     f'{_best_mean(rs, "overtake", "completion_pct")} '
                     f'({PAPER_TABLE_III[obs][0].split()[0]}) | '
                     f'{_best_mean(rs, "oncoming", "completion_pct")} '
                     f'({PAPER_TABLE_IV[obs][0].split()[0]}) | '
                     f'{_best_mean(rs, "oncoming", "collision_pct", 2)} |')
    return lines


def _crashes(rs):
    """'k in n': the held-out collisions of a group's runs, counted over all its seeds."""
    crashes = sum(round(r['test']['collision_pct'] * r['test']['episodes'] / 100) for r in rs)
    return f"{crashes:,} in {sum(r['test']['episodes'] for r in rs):,}"


def _variant_lines(rows):
    """The best seeds' held-out figures on each variant of the mixture alone."""
    tested = sorted((r for r in rows.values() if 'variants' in r),
                    key=lambda r: (r['parsed'][3] != 'plain', r['parsed'][3],
                                   OBSERVATIONS.index(r['parsed'][0])))
    if not tested:
        return []
    names = [k for k in tested[0]['variants'] if k != 'episodes']
    lines = ['', '## Per variant (best seeds, held-out configurations of each variant alone)', '',
             f"{tested[0]['variants']['episodes']:,} episodes per variant; done / crash / "
             'time-out %.', '',
             '| run | ' + ' | '.join(names) + ' |', '|---|' + '---|' * len(names)]
    for r in tested:
        cells = [f"{r['variants'][n]['completion_pct']:.1f} / "
                 f"{r['variants'][n]['collision_pct']:.2f} / "
                 f"{r['variants'][n]['timeout_pct']:.1f}" for n in names]
        lines.append(f"| {r['run']} | " + ' | '.join(cells) + ' |')
    return lines


def _recipe(groups, runs):
    """One line of how a section's runs trained (read from their ``config.yaml``)."""
    seen, chosen = {}, []
    for (obs, _), rs in groups.items():
        for r in rs:
            record = runs / r['run'] / 'selection.json'
            if record.exists():
                chosen.append(json.loads(record.read_text()))
            path = runs / r['run'] / 'config.yaml'
            c = yaml.safe_load(path.read_text()) if path.exists() else None
            if isinstance(c, dict):
                seen.setdefault(obs, set()).add(
                    (c.get('total_steps'), c.get('hidden_units'), c.get('hidden_layers'),
                     c.get('buffer_size'), c.get('eval_every')))
    if not seen:
        return ''
    shapes = sorted({f'{u} x {n}' for v in seen.values() for _, u, n, _, _ in v})
    buffers = sorted({b for v in seen.values() for *_, b, _ in v})
    evals = sorted({e for v in seen.values() for *_, e in v})
    steps = '; '.join(f"{obs} {', '.join(f'{t:,}' for t in sorted({v[0] for v in seen[obs]}))}"
                      for obs in OBSERVATIONS if obs in seen)
    return (f"Networks {' / '.join(shapes)} (units x hidden layers), replay buffer "
            f"{' / '.join(f'{b:,}' for b in buffers)}; env steps per run: {steps}; the best "
            f"checkpoint chosen on evaluations every {' / '.join(f'{e:,}' for e in evals)} "
            f'env steps.{_selection(chosen, sum(len(rs) for rs in groups.values()))}\n\n')


def _selection(records, n_runs):
    """A sentence on the runs whose weights ``highway-generalize select`` chose."""
    if not records:
        return ''
    episodes = sorted({r['episodes'] for r in records})
    finals = sum(r['chosen'] == 'final' for r in records)
    return (f' Tested: the better of the best and the final weights on '
            f"{' / '.join(f'{e:,}' for e in episodes)} evaluation episodes after those "
            f'(`highway-generalize select`) in {len(records)} of the {n_runs} runs, the final '
            f'ones in {finals}.')


def write_report(rows, args):
    """Write ``args.out`` (markdown) and ``args.figure`` from the tested runs."""
    plain, shielded, taught = (_groups(rows, m) for m in ('plain', 'shield', 'taught'))
    episodes = max((r['test']['episodes'] for r in rows.values()), default=0)
    _plot(plain, args.figure)
    text = INTRO.format(episodes=f'{episodes:,}', seeds=TEST_SEED_BASE,
                        figure=pathlib.Path('figures') / args.figure.name)
    text += _recipe(plain, args.runs) + '\n'.join(_table(plain, True)) + '\n\n' + SHIELD_INTRO
    text += _recipe(shielded, args.runs)
    text += '\n'.join(_generalist_lines(shielded) if shielded else ['(no shield-trained runs)'])
    if taught:
        text += TAUGHT_INTRO.format(penalty=_penalty(taught)) + _recipe(taught, args.runs)
        text += '\n'.join(_generalist_lines(taught))
    text += '\n' + '\n'.join(_variant_lines(rows)) + '\n' + FOOTER
    notes = args.out.with_name(args.out.stem + '_notes.md')
    if notes.exists():                     # the reading of these figures, written by hand
        text += '\n' + notes.read_text()
    args.out.write_text(text)
    print(f'highway-generalize: wrote {args.out} and {args.figure}')


def _penalty(groups):
    """The unsafe penalty the shield-taught runs trained with (read from a checkpoint)."""
    return '{:,.0f}'.format(float(next(iter(groups.values()))[0].get('unsafe_penalty', 0)))


def ship(rows, args, target=None):
    """Copy the best unlimited run of each observation into ``target`` (the shipped ones).

    ``mixed-<obs>`` is the best of the plain and the shield-taught runs (both drive without
    the shield), ``mixed-<obs>-shielded`` the best shield-trained one among those that reach
    the paper's best completion on both of its scenarios (all of them if none does).
    """
    target = target or pathlib.Path(__file__).resolve().parent / 'policies'
    for shield in (False, True):
        for obs in OBSERVATIONS:
            rs = [r for r in rows.values() if r['parsed'][0] == obs and r['parsed'][1] == 0
                  and (r['parsed'][3] == 'shield') == shield]
            if not rs:
                continue
            if shield:
                rs = [r for r in rs if not below_paper_best(r, obs)] or rs
            best = max(rs, key=lambda r: selection_key(r['test']))
            name = f'mixed-{obs}' + ('-shielded' if shield else '')
            folder = args.runs / best['run']
            weights = tested_weights(folder)
            shutil.copyfile(weights, target / f'{name}.safetensors')
            config = Policy.load(weights).metadata.get('config')
            seeds = f'{TEST_SEED_BASE} + 0..{best["test"]["episodes"] - 1}'
            sidecar = {'name': name, 'scenario': 'mixed', 'observation': obs,
                       'trained_in': str(folder), 'weights': weights.name, 'config': config,
                       'shield': shield,
                       'selection_eval': best.get('selection_eval'),
                       'test': dict(best['test'], seeds=seeds,
                                    configurations='held out: drawn from each test seed'),
                       'paper_scenarios': {s: best[s] for s in ('overtake', 'oncoming')}}
            (target / f'{name}.json').write_text(json.dumps(sidecar, indent=2) + '\n')
            print(f'highway-generalize: shipped {name} from {folder}')


INTRO = """# Generalisation: trained on N configurations, tested on held-out ones

Written by `highway-generalize report` from the runs of `highway-generalize run` (both in
`decision_node/decision_node/generalize.py`). The distribution is the `mixed` scenario: a
mixture of overtake (1/3), oncoming (1/3) and highway (1/3) variants, each with ranges of
lanes (2-4), slow and oncoming car counts, speed bounds, initiation ranges and the ego's
initial speed. The overtake variants keep a lane free of slow cars (their cars never change
lanes); the highway variants have MOBIL traffic of 2-3 cars per lane within 400 m (3 lanes:
6-8 cars, 4 lanes: 8-12) and a 1,800 m distance goal within the 70 s
(`highway_common/scenarios.py`, `docs/traffic.md`). A *configuration* is one draw of those
ranges; each episode draws its traffic anew within its configuration.

A run with N configurations trains on the configurations of the seeds 3,000,000,000 + i,
i < N (`--train-configs N`; N = ∞: a new configuration every episode). Each run is
tested on up to {episodes} held-out episodes (the table gives each row's counts), seeds
{seeds} + k, whose configurations are drawn from their own seeds (no run trained on them),
on episodes of its training configurations (new traffic; "train") and on episodes of each
of the paper's two scenarios. The best checkpoint of a run was selected on its periodic
evaluation episodes (seeds 1,000,000,000 + k, configurations of their own, apart from the
test's). Figures are
"best (mean)" over the seeds; the best seed is the one with the best held-out completion
minus collisions. Training used the `mixed` preset (`decision_node/config.py`); list
observations see the 12 nearest cars (the mixture's most) with the road block, the grid has
4 lanes.

![completion and collisions against N]({figure})

## Without the shield

"""

SHIELD_INTRO = """

## With the shield (shield-trained generalists, unlimited configurations)

The safety shield (`highway_gym/shield.py`) masks the actions whose trajectory meets a
predicted car; trained and tested with it. Its model of the other cars: constant speed,
lane-keeping cars stay in their lane, a lane-changing car occupies the band from its y to
its target lane for the whole horizon; MOBIL starts no lane change that makes the new
follower, the ego included, brake harder than its safe deceleration (docs/traffic.md).
The paper's best completion (Tables III and IV) is in brackets.

"""

TAUGHT_INTRO = """

## Without the shield, taught by it (shield-taught generalists, unlimited configurations)

Trained without the shield: it restricts nothing, but each action it marks unsafe while a
safe one was there costs a penalty of {penalty} in the training reward
(`TrainConfig.unsafe_penalty`); tested without the shield, like the table above.

"""

FOOTER = """

Reproduce: `make generalize` (`highway-generalize run --taught 1000`: the plain and the
shield-taught runs, 1,000,000 env steps per list run and 500,000 per grid run;
`highway-generalize run --configs --shield --hidden-units 128 --buffer-size 1000000`
with `--observations full --total-steps 12000000 --eval-every 400000 --car-encoder 64
--time-features`, with `--observations limited --total-steps 12000000 --eval-every 400000`
and with `--observations grid --grid-steps 4000000 --eval-every 400000`: the shield-trained
runs;
`highway-generalize select --modes shield`: their best or final weights; then
`highway-generalize report --ship --variant-episodes 500`; then `highway-distil
generalists --ship`: the shield distilled into the shipped `mixed-<obs>` of the list views,
and into a plain 128 x 3 grid run of 2,000,000 env steps for the grid, with its threshold
chosen on evaluation episodes). The
shipped generalists are the best seeds of the unlimited runs: `mixed-{full,limited,grid}` of
the plain and the shield-taught runs together, `mixed-{full,limited,grid}-shielded` of the
shield-trained ones (among the seeds that reach the paper's best on its two scenarios, where
one does); their sidecars hold these held-out figures. `mixed-<obs>-distilled` is a plain
generalist with a safety head that predicts the shield's mask (docs/generalization_notes.md).
"""
