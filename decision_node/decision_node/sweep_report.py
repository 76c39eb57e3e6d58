"""The results of ``highway-sweep``: the table, the plots and the best configuration.

:func:`write_results` writes into the sweep's folder ``results.csv`` and ``results.md`` (a
row per trial, best first, the baseline on top), ``objective.png`` (the objective against
each searched field, a panel each: finished trials as dots, stopped ones as crosses, the
baseline as a line) and ``best.yaml``: the TrainConfig fields of the best finished trial
that differ from the defaults (the preset's, the sweep's base and the searched values; not
the seed and the run folder), which ``highway-train --config best.yaml`` takes.
"""

import csv
import dataclasses
import pathlib

import yaml

from .config import TrainConfig

FIXED_COLUMNS = ('trial', 'status', 'step', 'objective', 'completion_pct', 'collision_pct',
                 'wall_s')
"""The columns of ``results.csv`` before the searched fields."""


def write_results(sweep, rows, baseline, out, timing):
    """Write the table, plots and ``best.yaml`` of a finished sweep; the summary dict."""
    out = pathlib.Path(out)
    ranked = sorted(rows, key=lambda r: (r['objective'] is None, -(r['objective'] or 0.0)))
    columns = list(FIXED_COLUMNS) + list(sweep.space)
    with open(out / 'results.csv', 'w', newline='') as f:
        writer = csv.DictWriter(f, fieldnames=columns, extrasaction='ignore')
        writer.writeheader()
        for row in ([dict(baseline, trial='baseline')] if baseline else []) + ranked:
            writer.writerow(row)
    (out / 'results.md').write_text(results_table(sweep, ranked, baseline))
    plot = str(plot_objective(sweep, rows, baseline, out))
    finished = [r for r in ranked if r['status'] == 'finished' and r['objective'] is not None]
    best = finished[0] if finished else None
    if best is not None:
        (out / 'best.yaml').write_text(yaml.safe_dump(best_values(sweep, best),
                                                      sort_keys=False))
    return {'trials': len(rows), 'finished': len(finished),
            'pruned': sum(r['status'] == 'stopped' for r in rows),
            'failed': sum(r['status'] == 'failed' for r in rows),
            'objective': sweep.objective,
            'best_objective': best['objective'] if best else float('nan'),
            'best': {name: best[name] for name in sweep.space} if best else None,
            'baseline_objective': baseline['objective'] if baseline else None,
            'plot': plot, **timing}


def best_values(sweep, row):
    """The fields of the best trial's TrainConfig that differ from the defaults."""
    config = sweep.base_config(**{name: row[name] for name in sweep.space})
    defaults = TrainConfig()
    return {f.name: getattr(config, f.name) for f in dataclasses.fields(TrainConfig)
            if f.name not in ('seed', 'out_dir', 'progress')
            and getattr(config, f.name) != getattr(defaults, f.name)}


def results_table(sweep, ranked, baseline):
    """The Markdown table of the trials (best first), the baseline's row on top."""
    names = list(sweep.space)
    head = ['trial', 'status', 'env steps', sweep.objective, 'completion %', 'collision %',
            *names]
    # completion and collision: the means over the seeds of each one's kept (best) evaluation
    lines = ['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
    for row in ([dict(baseline, trial=f'baseline ({sweep.preset})')] if baseline else []) + ranked:
        cells = [row['trial'], row['status'], f"{row['step']:,}", _num(row['objective']),
                 _num(row['completion_pct']), _num(row['collision_pct']),
                 *[_num(row.get(name)) for name in names]]
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines) + '\n'


def _num(value):
    if value is None:
        return ''
    if isinstance(value, bool) or isinstance(value, str):
        return str(value)
    if isinstance(value, int):
        return f'{value:,}'
    return f'{value:.4g}' if abs(value) < 0.01 else f'{value:.2f}'


def plot_objective(sweep, rows, baseline, out):
    """``objective.png``: the objective against each searched field, a panel each."""
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    names = list(sweep.space)
    fig, axes = plt.subplots(1, len(names), figsize=(3.6 * len(names), 3.3), dpi=120,
                             sharey=True, squeeze=False)
    for ax, name in zip(axes[0], names):
        for status, marker in (('finished', 'o'), ('stopped', 'x')):
            pts = [(r[name], r['objective']) for r in rows
                   if r['status'] == status and r['objective'] is not None and name in r]
            if pts:
                ax.scatter(*zip(*pts), marker=marker, label=f'{status} ({len(pts)})')
        if baseline is not None and baseline['objective'] is not None:
            ax.axhline(baseline['objective'], color='grey', linestyle='--',
                       label=f'baseline ({sweep.preset})')
        if next(iter(sweep.space[name])) in ('loguniform', 'logint'):
            ax.set_xscale('log')
            ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(name)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(f'{sweep.objective}\n(mean of {len(sweep.seeds)} seeds)')
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    path = pathlib.Path(out) / 'objective.png'
    fig.savefig(path)
    plt.close(fig)
    return path
