"""A run's resumable state: its progress counters, the checkpoint folder, and Ctrl-C.

Every ``checkpoint_every`` env steps, and when the run stops, :func:`save_run` writes the
whole run to ``<out_dir>/checkpoint/``: the learner's state (``learner.pt`` of the torch
learner: networks, optimiser, torch random state, loaded with ``weights_only=True``;
``learner.npz`` of the numba learner), ``buffer.npz`` (the filled replay buffer and the
pending n-step transitions), ``envs.npz`` (the current observations and the compiled
environments' state) and ``state.json`` (:class:`RunProgress` and the numpy generator).
:func:`load_run` restores all of it, so a resumed run takes the same steps as one that never
stopped. :class:`StopRequest` turns Ctrl-C into a request the loop honours after saving.
:func:`prepare_run_dir` decides what an existing run folder becomes: continued (an explicit
resume with the same configuration), refused (:class:`RunDirError`), or cleared (overwrite).
"""

from dataclasses import dataclass, field
import json
import shutil
import signal
import threading

import numpy as np
import yaml

from .config import config_differences, flag_of
from .evaluation import selection_key

RUN_FILES = ('checkpoint', 'checkpoint.old', 'checkpoint.tmp', 'best.safetensors',
             'final.safetensors', 'progress.csv', 'tb', 'config.yaml', 'done')
"""What a run writes to its folder (``done``: highway-reproduce's mark), removed by overwrite."""


class RunDirError(ValueError):
    """An existing run folder that the command may not continue or replace (one line)."""


def prepare_run_dir(out, config, resume, overwrite):
    """Make the run folder ``out`` ready; returns whether its checkpoint is to be resumed.

    ``overwrite`` removes the run's files (:data:`RUN_FILES`) and starts from scratch. Else a
    folder holding a checkpoint is continued only with ``resume`` and a saved ``config.yaml``
    equal to ``config`` (but :data:`~decision_node.config.RESUME_MAY_CHANGE`); otherwise
    :class:`RunDirError` says why, naming the folder, the flags and the fields that differ.
    """
    if overwrite:
        for name in RUN_FILES:
            path = out / name
            if path.is_dir():
                shutil.rmtree(path)
            elif path.exists():
                path.unlink()
    out.mkdir(parents=True, exist_ok=True)
    if not recover_run(out / 'checkpoint'):
        if resume and not overwrite:
            print(f'highway-train: no checkpoint in {out}; starting a new run')
        return False
    if not resume:
        raise RunDirError(f'{out} holds the checkpoint of an earlier run: pass --resume to '
                          'continue it, or --overwrite to start again from scratch')
    saved_path = out / 'config.yaml'
    saved = yaml.safe_load(saved_path.read_text()) if saved_path.exists() else None
    if not isinstance(saved, dict):
        raise RunDirError(f'{out}: no readable config.yaml to check --resume against; pass '
                          '--overwrite to start again from scratch')
    differ = config_differences(saved, config)
    if differ:
        fields = ', '.join(f'{flag_of(name)} {old!r} saved, {new!r} now'
                           for name, old, new in differ)
        raise RunDirError(f'{out}: --resume with a different configuration ({fields}); pass '
                          'the saved values, or --overwrite to start again from scratch')
    return True


@dataclass
class RunProgress:
    """Where a run stands: the counters and evaluations a resumed run continues from."""

    step: int = 0
    """Environment steps taken, summed over the environments."""
    updates: int = 0
    """Gradient steps taken."""
    syncs: int = 0
    """Target network syncs so far, as step // target_update_steps at the last one."""
    best_key: tuple | None = None
    """:func:`~decision_node.evaluation.selection_key` of the best evaluation so far."""
    best: dict | None = None
    """The best evaluation so far, with the step it was made at."""
    last_eval: dict = field(default_factory=dict)
    """The latest evaluation (what ``final.safetensors`` carries)."""

    def beats_best(self, result):
        """Whether evaluation figures ``result`` rank above the best so far."""
        return self.best_key is None or selection_key(result) > self.best_key

    def record_eval(self, result):
        """Note an evaluation; True if it is the best so far (the policy to keep)."""
        self.last_eval = result
        key = selection_key(result)
        if self.beats_best(result):
            self.best_key, self.best = key, dict(result, step=self.step)
            return True
        return False

    def as_state(self):
        """The counters as written to ``state.json`` (after ``step`` and the generator)."""
        return {'best_key': self.best_key, 'best': self.best, 'last_eval': self.last_eval,
                'updates': self.updates, 'syncs': self.syncs}

    @classmethod
    def from_state(cls, state):
        """Rebuild from a loaded ``state.json`` (JSON turned the key's tuple into a list)."""
        key = state.get('best_key')
        return cls(state['step'], state['updates'], state['syncs'],
                   None if key is None else tuple(key), state.get('best'),
                   state.get('last_eval') or {})


class RunStopped(Exception):
    """A run stopped on request (SIGINT/SIGTERM) after saving its checkpoint: resume it.

    Raised by ``train`` so that a caller with more runs to go (``highway-generalize run``)
    stops too instead of starting the next one.
    """


class StopRequest:
    """Turns SIGINT/SIGTERM into a flag the loop checks, so that it can save first.

    Only in the main thread (where Python delivers signals): a run in another thread (a Ray
    Tune trial) keeps the handlers its process has.
    """

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        if threading.current_thread() is not threading.main_thread():
            return self
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:                       # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def save_run(path, run, learner, buffer, envs, obs, rng, nstep=None):
    """Write a resumable checkpoint folder (atomically: a temp folder renamed at the end).

    ``run`` is the :class:`RunProgress`, ``learner`` the :class:`~decision_node.td.Learner` (or
    :class:`~decision_node.fast_learner.NumbaLearner`),
    ``obs`` the observations the next action is chosen from, ``rng`` the numpy generator of
    exploration and sampling, ``nstep`` the :class:`~decision_node.buffers.NStepAccumulator`
    (or None).
    """
    tmp = path.with_name(path.name + '.tmp')
    tmp.mkdir(parents=True, exist_ok=True)
    learner.save(tmp)
    np.savez(tmp / 'buffer.npz', **buffer.state(), **(nstep.state() if nstep else {}))
    arrays = {'obs': obs}
    core = getattr(envs.unwrapped, 'core', None)
    if core is not None:
        arrays.update({f'env_{k}': v for k, v in core.get_state().items()})
    np.savez(tmp / 'envs.npz', **arrays)
    state = {'step': run.step, 'rng': rng.bit_generator.state, **run.as_state()}
    (tmp / 'state.json').write_text(json.dumps(state, default=float))
    if path.exists():
        # Renames only: the folder under this name is never half written (the old one moves
        # aside, the new one moves in, then the old one is deleted).
        old = path.with_name(path.name + '.old')
        if old.exists():                  # left by a kill while it was being deleted
            shutil.rmtree(old)
        path.replace(old)
        tmp.replace(path)
        for f in old.iterdir():
            f.unlink()
        old.rmdir()
    else:
        tmp.replace(path)


def recover_run(path):
    """Bring back the last complete checkpoint of a run killed in the middle of a save.

    Between :func:`save_run`'s two renames only ``<path>.old`` (complete) and ``<path>.tmp``
    exist; the old one is moved back. Returns whether ``path`` holds a checkpoint.
    """
    old = path.with_name(path.name + '.old')
    if not path.exists() and (old / 'state.json').exists():
        old.replace(path)
    return (path / 'state.json').exists()


def load_run(path, learner, buffer, envs, rng, nstep=None):
    """Restore a :func:`save_run` folder in place; returns ``(RunProgress, observations)``.

    Raises ValueError when an n-step run would resume a one-step checkpoint (its pending
    transitions are missing).
    """
    learner.load(path)
    with np.load(path / 'buffer.npz') as data:
        arrays = {k: data[k] for k in data.files}
    buffer.load_state(arrays)
    if nstep is not None:
        if 'nstep_t' not in arrays:
            raise ValueError(f'{path}: checkpoint of a one-step run; resume it with '
                             'the n_step it was trained with')
        nstep.load_state(arrays)
    with np.load(path / 'envs.npz') as data:
        obs = data['obs']
        core = getattr(envs.unwrapped, 'core', None)
        if core is not None:
            core.set_state({k[4:]: data[k] for k in data.files if k.startswith('env_')})
    state = json.loads((path / 'state.json').read_text())
    rng.bit_generator.state = state['rng']
    return RunProgress.from_state(state), obs
