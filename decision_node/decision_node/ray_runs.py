"""Training runs as Ray Tune trials: the engine of ``highway-reproduce --engine ray``.

Ray is optional (the extra ``tune`` of this package: ``ray[tune]`` and ``optuna``): nothing here
imports it at import time, and :func:`require_ray` turns its absence into one line naming the
package to install. :func:`start_ray` joins a cluster (``--address``) or starts an embedded
local Ray with the machine's cores.

A trial is one training run, in process, through :func:`~decision_node.train.train` in the
folder it writes today (``runs/reproduce/<scenario>-<observation>-s<seed>``). Every
evaluation is reported to Tune (the trainer's ``on_eval`` hook); an evaluation that follows a
new trainer checkpoint carries it as the Tune checkpoint: the trainer's ``checkpoint/``
folder with ``config.yaml``, ``best.safetensors`` and ``progress.csv``. When a trial's worker
or node dies, Tune starts the trial again (``FailureConfig``), on any node, and hands it that
checkpoint back (:func:`tune.get_checkpoint`): it is copied into the run folder and the run
resumes from it, taking the same steps as a run that never stopped.
"""

import json
import os
import pathlib
import shutil
import tempfile
import time

RAY_INSTALL = "pip install 'ray[tune]==2.60.0' 'optuna==5.0.0'"
"""The command that installs the optional engine (pinned as in requirements.txt)."""

CHECKPOINT_FILES = ('config.yaml', 'best.safetensors', 'progress.csv')
"""The run files a Tune checkpoint carries besides the trainer's ``checkpoint/`` folder."""


class EngineError(RuntimeError):
    """The Ray engine cannot run (one line: what is missing and what to do)."""


def require_ray(tool='highway-reproduce --engine ray'):
    """Import and return ``ray`` (with ``ray.tune``), or raise :class:`EngineError`."""
    try:
        import ray
        import ray.tune  # noqa: F401
    except ImportError as exc:
        raise EngineError(f'{tool} needs Ray Tune, which is not installed ({exc.name} is '
                          f'missing): {RAY_INSTALL}') from None
    return ray


def start_ray(address=None, num_cpus=None, tool='highway-reproduce --engine ray'):
    """Connect to the cluster at ``address``, or start a local Ray with ``num_cpus`` cores.

    ``num_cpus`` defaults to the machine's cores. Does nothing when Ray is already
    initialised in this process (a test's cluster, or a caller's ``ray.init``).
    """
    ray = require_ray(tool)
    if ray.is_initialized():
        return ray
    # Tune would otherwise change each trial's working directory; run folders are absolute.
    os.environ.setdefault('RAY_CHDIR_TO_TRIAL_DIR', '0')
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=num_cpus or os.cpu_count(), include_dashboard=False,
                 log_to_driver=False)
    return ray


def plain_figures(result):
    """The numeric figures of an evaluation dict (what Tune's metrics may hold)."""
    return {k: float(v) for k, v in result.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool)}


class TuneReporter:
    """The trainer's ``on_eval`` hook in a Tune trial: each evaluation to ``tune.report``.

    An evaluation made after a new trainer checkpoint (its ``state.json`` step grew) carries
    that checkpoint, staged in a temporary folder that Tune copies to its storage.
    ``extra`` is added to every report (the node the trial runs on).
    """

    def __init__(self, out, extra=None):
        self.out = pathlib.Path(out)
        self.extra = dict(extra or {})
        self.checkpoint_step = _checkpoint_step(self.out)

    def __call__(self, step, result):
        from ray import tune

        metrics = dict(plain_figures(result), step=step, **self.extra)
        saved = _checkpoint_step(self.out)
        if saved <= self.checkpoint_step:
            tune.report(metrics)
            return
        with tempfile.TemporaryDirectory(prefix='highway-tune-') as tmp:
            stage_checkpoint(self.out, pathlib.Path(tmp))
            tune.report(dict(metrics, checkpoint_step=saved),
                        checkpoint=tune.Checkpoint.from_directory(tmp))
        self.checkpoint_step = saved


def _checkpoint_step(out):
    """The env step of the trainer checkpoint in run folder ``out`` (-1: none)."""
    state = out / 'checkpoint' / 'state.json'
    return json.loads(state.read_text())['step'] if state.exists() else -1


def stage_checkpoint(out, dest):
    """Copy the resumable part of run folder ``out`` into ``dest`` (a Tune checkpoint)."""
    shutil.copytree(out / 'checkpoint', dest / 'checkpoint')
    for name in CHECKPOINT_FILES:
        if (out / name).exists():
            shutil.copy2(out / name, dest / name)


def restore_checkpoint(src, out):
    """Put a Tune checkpoint (:func:`stage_checkpoint`) back into run folder ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    for name in ('checkpoint', 'checkpoint.old', 'checkpoint.tmp'):
        if (out / name).exists():
            shutil.rmtree(out / name)
    shutil.copytree(src / 'checkpoint', out / 'checkpoint')
    for name in CHECKPOINT_FILES:
        if (src / name).exists():
            shutil.copy2(src / name, out / name)


def reproduce_trial(param):
    """Tune trainable: one ``highway-train`` run (``param['job']['argv']``), resumed."""
    import ray
    from ray import tune

    from highway_common.jit import set_threads

    from .config import config_from_args
    from .train import train

    # Run folders relative to the driver's working directory, as in its config.yaml (on a
    # cluster: a filesystem every node mounts at the same path).
    os.chdir(param['job']['cwd'])
    config = config_from_args(param['job']['argv'])
    out = pathlib.Path(config.out_dir)
    restored = tune.get_checkpoint()
    if restored is not None:
        with restored.as_directory() as folder:
            restore_checkpoint(pathlib.Path(folder), out)
    context = ray.get_runtime_context()
    # The numba learner's parallel parts on the trial's own CPUs, not on every core.
    set_threads(context.get_assigned_resources().get('CPU', 1))
    node = context.get_node_id()
    start = time.perf_counter()
    best = train(config, resume=True, on_eval=TuneReporter(out, {'node_id': node}))
    wall = time.perf_counter() - start
    (out / 'done').write_text(json.dumps({'wall_s': wall, 'total_steps': config.total_steps}))
    tune.report({'finished': 1, 'wall_s': wall, 'node_id': node,
                 **{f'best/{k}': v for k, v in plain_figures(best or {}).items()}})


def run_trials(jobs, storage, address=None, num_cpus=None, cpus_per_trial=1.0, max_failures=3,
               callbacks=None):
    """Train ``jobs`` (``[(name, highway-train argv)]``) as Tune trials; the ResultGrid.

    ``storage`` is Tune's folder (its checkpoints and trial logs; on a cluster, a folder all
    nodes share or a cloud URI); ``max_failures`` restarts of a trial whose worker died;
    ``callbacks`` are Tune callbacks (the tests kill a node from one).
    """
    start_ray(address, num_cpus)
    from ray import tune

    cwd = os.getcwd()
    space = {'job': tune.grid_search([{'name': name, 'argv': list(argv), 'cwd': cwd}
                                      for name, argv in jobs])}
    names = lambda trial: trial.config['job']['name']  # noqa: E731
    tuner = tune.Tuner(
        tune.with_resources(reproduce_trial, {'cpu': cpus_per_trial}), param_space=space,
        tune_config=tune.TuneConfig(trial_name_creator=names, trial_dirname_creator=names),
        run_config=tune.RunConfig(
            name=time.strftime('reproduce-%Y%m%d-%H%M%S'), storage_path=_storage_path(storage),
            failure_config=tune.FailureConfig(max_failures=max_failures),
            checkpoint_config=tune.CheckpointConfig(num_to_keep=1), callbacks=callbacks,
            verbose=0))
    return tuner.fit()


def _storage_path(storage):
    """Tune's storage: a URI as given, a local folder made absolute."""
    text = str(storage)
    return text if '://' in text else str(pathlib.Path(text).resolve())


def trial_outcomes(grid):
    """``[(name, status, wall_s)]`` of a :func:`run_trials` ResultGrid."""
    outcomes = []
    for result in grid:
        name = result.config['job']['name']
        if result.error is not None:
            first = str(result.error).strip().splitlines() or ['error']
            outcomes.append((name, f'failed ({first[-1][:200]})', 0.0))
        else:
            outcomes.append((name, 'trained', float(result.metrics.get('wall_s', 0.0))))
    return outcomes
