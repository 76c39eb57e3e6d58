"""``highway-plot``: a PNG of one training run's curves, from its ``progress.csv``.

One panel per figure of the log (``logger.COLUMNS``): the evaluations' completion and
collision rates, the mean return (training episodes and evaluation), the TD loss, the
exploration rate and the env steps per second, against env steps. A way to look at a single
run without TensorBoard.
"""

import argparse
import csv
import pathlib
import sys

from .logger import COLUMNS

PANELS = (
    ('evaluation [%]', (('eval/completion_pct', 'completion'),
                        ('eval/collision_pct', 'collision'))),
    ('return', (('charts/episodic_return', 'training episodes'),
                ('eval/mean_return', 'evaluation'))),
    ('TD loss', (('losses/td_loss', 'TD loss'),)),
    ('epsilon', (('charts/epsilon', 'epsilon'),)),
    ('env steps / s', (('charts/sps', 'sps'),)),
)
"""The panels: a title and the (column, label) curves drawn in it."""


def read_progress(path):
    """The columns of a ``progress.csv`` as lists of floats (None where a cell is empty)."""
    with open(path, newline='') as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f'{path}: no rows yet (the first is written at the first evaluation)')
    missing = [c for c in ('step', 'eval/completion_pct') if c not in rows[0]]
    if missing:
        raise ValueError(f'{path}: not a highway-train progress.csv (no column {missing[0]})')
    return {c: [float(r[c]) if r.get(c) not in (None, '') else None for r in rows]
            for c in COLUMNS if c in rows[0]}


def plot_progress(columns, title, path):
    """Draw the panels of :data:`PANELS` from ``columns`` into the PNG ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    steps = columns['step']
    fig, axes = plt.subplots(len(PANELS), 1, figsize=(8, 2.2 * len(PANELS)), sharex=True)
    for ax, (name, curves) in zip(axes, PANELS):
        for column, label in curves:
            points = [(s, v) for s, v in zip(steps, columns.get(column, [])) if v is not None]
            if points:
                ax.plot(*zip(*points), marker='.', label=label)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
        if len(curves) > 1:
            ax.legend(loc='best', fontsize='small')
    axes[-1].set_xlabel('env steps')
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None):
    """Entry point of ``highway-plot``."""
    parser = argparse.ArgumentParser(
        prog='highway-plot', description='Draw the training curves of one highway-train run '
        '(its progress.csv) into a PNG: evaluation completion and collision %, return, TD '
        'loss, epsilon and env steps per second.')
    parser.add_argument('run', type=pathlib.Path, metavar='RUN_DIR_OR_PROGRESS_CSV',
                        help='a run folder (with progress.csv) or a progress.csv file')
    parser.add_argument('-o', '--output', type=pathlib.Path, metavar='PNG',
                        help='the PNG to write (default: progress.png beside progress.csv)')
    args = parser.parse_args(argv)
    csv_path = args.run / 'progress.csv' if args.run.is_dir() else args.run
    try:
        columns = read_progress(csv_path)
    except (OSError, ValueError, csv.Error) as exc:
        print(f'highway-plot: {exc}', file=sys.stderr)
        return 2
    out = args.output or csv_path.with_name('progress.png')
    plot_progress(columns, csv_path.parent.name or str(csv_path), out)
    print(f'highway-plot: {len(columns["step"])} evaluations drawn into {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
