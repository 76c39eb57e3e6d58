"""The training log: ``progress.csv``, TensorBoard scalars under ``tb/``, the progress bar.

One row per evaluation, with CleanRL's key names: the mean return and speed of the training
episodes that ended since the last row, the evaluation figures, the mean TD loss and Q-value
of the updates since then, the exploration rate and env steps per second. TensorBoard is
optional (CSV only when it is not installed), and so is the bar (``--no-progress``).
"""

import csv
import pathlib
import time

import numpy as np

COLUMNS = ['step', 'wall_s', 'charts/episodic_return', 'charts/episodic_speed_mps',
           'eval/completion_pct', 'eval/collision_pct', 'eval/mean_speed_mps',
           'eval/mean_return', 'losses/td_loss', 'losses/q_values', 'charts/epsilon',
           'charts/sps']
"""The columns of ``progress.csv`` (and the TensorBoard tags, but ``step``)."""


class TrainLogger:
    """Collects episode ends and TD updates, and writes them at each evaluation.

    A context manager: the files close when the run ends. A resumed run (``step`` > 0 and a
    ``progress.csv`` there) appends to the CSV; a new run starts it afresh. ``on_eval(step,
    result)``, if given, hears of each evaluation at the end of its loop iteration (in
    :meth:`advance`, after the checkpoint that the same step may have written): the hook of
    Ray Tune's reports (``decision_node.ray_runs``).
    """

    def __init__(self, out, config, step, on_eval=None):
        log_path = pathlib.Path(out) / 'progress.csv'
        new_log = not log_path.exists() or step == 0
        self._file = open(log_path, 'w' if new_log else 'a', newline='')
        self._csv = csv.DictWriter(self._file, fieldnames=COLUMNS)
        if new_log:
            self._csv.writeheader()
        self._writer = _tensorboard(pathlib.Path(out))
        self._returns, self._speeds, self._losses, self._qs = [], [], [], []
        self._start, self._start_step = time.perf_counter(), step
        self._bar = _progress(config, step)
        self._on_eval, self._pending = on_eval, None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.close()
        self._file.close()
        if self._writer is not None:
            self._writer.close()

    def record_episodes(self, info):
        """Note the episodes that ended in a vector step (RecordEpisodeStatistics ``info``)."""
        if 'episode' not in info:
            return
        mask = info['_episode']
        self._returns += list(np.asarray(info['episode']['r'])[mask])
        if 'v' in info['episode']:
            self._speeds += list(np.asarray(info['episode']['v'])[mask])

    def record_update(self, loss, q_mean):
        """Note one TD update's loss and mean Q-value."""
        self._losses.append(loss)
        self._qs.append(q_mean)

    def write(self, step, result, epsilon):
        """Write a row for the evaluation ``result`` at ``step``, and start collecting anew."""
        elapsed = time.perf_counter() - self._start
        row = {'step': step, 'wall_s': round(elapsed, 2),
               'charts/episodic_return': _mean(self._returns),
               'charts/episodic_speed_mps': _mean(self._speeds),
               'eval/completion_pct': result.get('completion_pct'),
               'eval/collision_pct': result.get('collision_pct'),
               'eval/mean_speed_mps': result.get('mean_speed_mps'),
               'eval/mean_return': result.get('mean_return'),
               'losses/td_loss': _mean(self._losses), 'losses/q_values': _mean(self._qs),
               'charts/epsilon': epsilon,
               'charts/sps': round((step - self._start_step) / max(elapsed, 1e-9), 1)}
        self._csv.writerow(row)
        self._file.flush()                   # a killed run keeps every row written so far
        if self._writer is not None:
            for key, value in row.items():
                if key != 'step' and value is not None:
                    self._writer.add_scalar(key, value, step)
        self._returns, self._speeds, self._losses, self._qs = [], [], [], []
        self._pending = (step, result)
        if self._bar is not None:
            self._bar.set_postfix(_postfix(result, row['charts/sps']))

    def advance(self, steps):
        """End of a loop iteration: the evaluation hook, then the bar on by ``steps``."""
        if self._pending is not None and self._on_eval is not None:
            self._on_eval(*self._pending)
        self._pending = None
        if self._bar is not None:
            self._bar.update(steps)


def _mean(values):
    return round(float(np.mean(values)), 4) if values else None


def _postfix(result, sps):
    if 'completion_pct' in result:
        return {'done%': f"{result['completion_pct']:.0f}",
                'crash%': f"{result['collision_pct']:.0f}",
                'v': f"{result['mean_speed_mps']:.1f}", 'sps': f'{sps:,.0f}'}
    return {'return': f"{result['mean_return']:.1f}", 'sps': f'{sps:,.0f}'}


def _progress(config, step):
    if not config.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=config.total_steps, initial=step, unit='step', unit_scale=True,
                dynamic_ncols=True, desc=pathlib.Path(config.out_dir).name)


def _tensorboard(out):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:                      # tensorboard not installed: CSV only
        return None
    return SummaryWriter(str(out / 'tb'))
