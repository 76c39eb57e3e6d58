"""``highway-sweep SPACE.yaml``: a hyperparameter search over TrainConfig on Ray Tune.

The search space is a YAML file (``docs/sweeps.md``; the example measured there:
``docs/sweep_overtake_limited.yaml``)::

    preset: fast                  # the highway-train --preset the trials start from
    base: {scenario: overtake, observation: limited, total_steps: 40000, eval_every: 5000}
    space:                        # any TrainConfig field: one distribution each
      learning_rate: {loguniform: [1.0e-4, 3.0e-3]}
      target_update_steps: {int: [500, 8000]}
      n_step: {choice: [1, 3, 5]}
    seeds: [0, 1]                 # every trial trains one run per seed
    objective: completion_minus_collisions

Optuna's TPE proposes each trial's values through Ray Tune's search interface
(``OptunaSearch``); a trial trains one run per seed, in parallel (one Ray task each, in
process through :func:`~decision_node.train.train`), and reports the mean over the seeds at
each periodic evaluation; ASHA (or the median stopping rule) stops the trials that lag.
A trial's objective is the mean over its seeds of the objective of each seed's best
evaluation so far (the checkpoint the trainer keeps, chosen by the paper's selection key).
The preset itself is trained first on the same seeds as the baseline (``--no-baseline``
skips it). Written to ``--out``: ``results.csv`` and ``results.md`` (a row per trial),
``objective.png`` (against each parameter), ``best.yaml`` (the best trial's configuration:
``highway-train --config best.yaml``), ``summary.json``, and each run under ``trials/``.
"""

import argparse
import dataclasses
from dataclasses import dataclass, field
import pathlib
import sys
import time

import yaml

from .config import PRESETS, TrainConfig
from .evaluation import selection_key

OBJECTIVES = {
    'completion_minus_collisions': lambda r: r['completion_pct'] - r['collision_pct'],
    'selection': lambda r: (r['completion_pct'] - r['collision_pct'] - 1e-3 * r['collision_pct']
                            + 1e-6 * r['mean_speed_mps']),
    'completion_pct': lambda r: r['completion_pct'],
    'collision_free_pct': lambda r: 100.0 - r['collision_pct'],
    'mean_speed_mps': lambda r: r['mean_speed_mps'],
    'mean_return': lambda r: r['mean_return'],
}
"""The objectives a sweep may maximise, of one evaluation's figures: completion minus collision
percentage (the first selection key), ``selection`` (the same with the selection key's next
keys, fewer collisions then speed, as small tie-breaks), and single figures."""

DISTRIBUTIONS = ('uniform', 'loguniform', 'int', 'logint', 'choice')
"""The distributions of the space: ``{uniform: [low, high]}``, ``loguniform``, ``int`` and
``logint`` (integers, both bounds included), ``{choice: [values...]}``."""

NOT_SEARCHED = ('seed', 'out_dir', 'progress', 'env_id')
"""TrainConfig fields a sweep sets itself (or that change what is trained, not how)."""


@dataclass
class SweepConfig:
    """One search. The YAML file's keys, and the flags that override them."""

    space: dict = field(default_factory=dict, metadata={
        'help': 'TrainConfig field -> distribution ({loguniform: [low, high]}, int, logint, '
                'uniform, choice)'})
    preset: str = field(default='fast', metadata={
        'help': 'highway-train preset the trials start from'})
    base: dict = field(default_factory=dict, metadata={
        'help': 'TrainConfig fields fixed for every trial (after the preset)'})
    seeds: list = field(default_factory=lambda: [0, 1], metadata={
        'help': 'run seeds trained by every trial (the objective is their mean)'})
    objective: str = field(default='completion_minus_collisions', metadata={
        'help': 'what is maximised: ' + ', '.join(OBJECTIVES)})
    num_samples: int = field(default=16, metadata={'help': 'trials (configurations) to try'})
    scheduler: str = field(default='asha', metadata={
        'help': "early stopping on the evaluations: 'asha', 'median' or 'none'"})
    grace_steps: int = field(default=10_000, metadata={
        'help': 'env steps a trial trains before it may be stopped'})
    reduction_factor: int = field(default=2, metadata={
        'help': 'ASHA: the share of trials kept at each rung is 1 / this'})
    startup_trials: int = field(default=5, metadata={
        'help': "random trials before Optuna's TPE models the results"})
    search_seed: int = field(default=0, metadata={'help': "seed of Optuna's sampler"})
    cpus_per_run: float = field(default=1.0, metadata={
        'help': 'Ray CPUs per training run (a trial takes one per seed)'})
    baseline: bool = field(default=True, metadata={
        'help': 'train the preset (with base) on the same seeds first, for comparison'})
    out: str = field(default='runs/sweeps/sweep', metadata={
        'help': 'folder of the results, plots, best.yaml and the runs'})

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise ValueError(f'SweepConfig.preset must be one of {sorted(PRESETS)}, '
                             f'got {self.preset!r}')
        if self.objective not in OBJECTIVES:
            raise ValueError(f'SweepConfig.objective must be one of {sorted(OBJECTIVES)}, '
                             f'got {self.objective!r}')
        if self.scheduler not in ('asha', 'median', 'none'):
            raise ValueError("SweepConfig.scheduler must be 'asha', 'median' or 'none', "
                             f'got {self.scheduler!r}')
        for name in ('num_samples', 'grace_steps', 'startup_trials'):
            if getattr(self, name) < 1:
                raise ValueError(f'SweepConfig.{name} must be >= 1, got {getattr(self, name)}')
        if self.reduction_factor < 2:
            raise ValueError('SweepConfig.reduction_factor must be >= 2')
        if not self.seeds or not all(isinstance(s, int) for s in self.seeds):
            raise ValueError(f'SweepConfig.seeds must be a list of integers, got {self.seeds!r}')
        if not self.space:
            raise ValueError('SweepConfig.space must name at least one TrainConfig field')
        self.base_config()                         # the fixed part must be a valid config
        for name, spec in self.space.items():
            check_distribution(name, spec, self.base_values())

    def base_values(self):
        """The fixed TrainConfig values of every trial: the preset, then ``base``."""
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        for name in self.base:
            if name not in known:
                raise ValueError(f'base.{name}: not a TrainConfig field')
        return {**PRESETS[self.preset], **self.base, 'progress': False}

    def base_config(self, **values):
        """A TrainConfig of the fixed values and ``values``; ValueError names a bad field."""
        try:
            return TrainConfig(**{**self.base_values(), **values})
        except TypeError as exc:
            raise ValueError(f'SweepConfig.base: {exc}') from None


def check_distribution(name, spec, base):
    """Check one entry of the space (ValueError: ``space.<field>: ...``)."""
    types = {f.name: type(f.default) for f in dataclasses.fields(TrainConfig)}
    if name not in types or name in NOT_SEARCHED:
        raise ValueError(f'space.{name}: not a TrainConfig field a sweep can search')
    if not isinstance(spec, dict) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
        raise ValueError(f'space.{name}: expected one of {{{", ".join(DISTRIBUTIONS)}: ...}}, '
                         f'got {spec!r}')
    kind, args = next(iter(spec.items()))
    if kind == 'choice':
        if not isinstance(args, list) or not args:
            raise ValueError(f'space.{name}: choice needs a non-empty list of values')
        samples = args
    else:
        if not (isinstance(args, list) and len(args) == 2 and args[0] < args[1]):
            raise ValueError(f'space.{name}: {kind} needs [low, high] with low < high')
        if kind in ('int', 'logint') and types[name] is not int:
            raise ValueError(f'space.{name}: {kind} is for integer fields, {name} is '
                             f'{types[name].__name__}')
        samples = args
    for value in samples:
        try:
            TrainConfig(**{**base, name: typed(name, value)})
        except (TypeError, ValueError) as exc:
            raise ValueError(f'space.{name}: {value!r} is not a valid value ({exc})') from None


def typed(name, value):
    """A sampled value as its TrainConfig field's Python type (Tune samples numpy numbers)."""
    kind = {f.name: type(f.default) for f in dataclasses.fields(TrainConfig)}[name]
    if hasattr(value, 'item'):
        value = value.item()
    return kind(value) if kind in (int, float, bool) else value


def tune_space(space):
    """The YAML space as Ray Tune distributions (which ``OptunaSearch`` translates)."""
    from ray import tune

    make = {'uniform': lambda a: tune.uniform(*a), 'loguniform': lambda a: tune.loguniform(*a),
            'int': lambda a: tune.randint(a[0], a[1] + 1),
            'logint': lambda a: tune.lograndint(a[0], a[1] + 1),
            'choice': lambda a: tune.choice(a)}
    return {name: make[kind](args) for name, spec in space.items()
            for kind, args in spec.items()}


def load_sweep(path, overrides=None):
    """A :class:`SweepConfig` from a YAML file and flag overrides (ValueError names the key)."""
    data = yaml.safe_load(pathlib.Path(path).read_text()) or {}
    if not isinstance(data, dict):
        raise ValueError(f'{path}: expected a mapping of sweep settings')
    known = {f.name for f in dataclasses.fields(SweepConfig)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ValueError(f'{path}: unknown sweep setting {unknown[0]!r} (known: '
                         f'{", ".join(sorted(known))})')
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return SweepConfig(**data)


def parse_args(argv=None):
    """The command line: ``(space file, overrides)``."""
    parser = argparse.ArgumentParser(prog='highway-sweep', description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('space_file', type=pathlib.Path, help='the YAML search space')
    for f in dataclasses.fields(SweepConfig):
        if f.name in ('space', 'base'):
            continue
        flag = '--' + f.name.replace('_', '-')
        kind = type(f.default) if f.default is not dataclasses.MISSING else list
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None,
                                help=f"{f.metadata['help']} (YAML: {f.name})")
        elif f.name == 'seeds':
            parser.add_argument(flag, nargs='+', type=int, default=None,
                                help=f"{f.metadata['help']} (YAML: seeds)")
        else:
            parser.add_argument(flag, type=kind, default=None,
                                help=f"{f.metadata['help']} (YAML: {f.name}; default: "
                                     f'{f.default})')
    parser.add_argument('--address', default=None,
                        help="Ray cluster to join ('auto' or host:port); default: a local Ray")
    parser.add_argument('--num-cpus', type=int, default=None,
                        help="the local Ray's cores (default: the machine's)")
    args = parser.parse_args(argv)
    overrides = {k: v for k, v in vars(args).items()
                 if k not in ('space_file', 'address', 'num_cpus')}
    return args, overrides


def main(argv=None):
    """Entry point of ``highway-sweep``."""
    args, overrides = parse_args(argv)
    try:
        sweep = load_sweep(args.space_file, overrides)
    except (OSError, ValueError, yaml.YAMLError) as exc:
        print(f'highway-sweep: {exc}', file=sys.stderr)
        return 2
    from .ray_runs import EngineError
    from .sweep_run import run_sweep

    start = time.perf_counter()
    try:
        summary = run_sweep(sweep, args.address, args.num_cpus)
    except EngineError as exc:
        print(f'highway-sweep: {exc}', file=sys.stderr)
        return 2
    print(f'highway-sweep: {summary["trials"]} trials ({summary["pruned"]} stopped early) in '
          f'{time.perf_counter() - start:.0f} s; best {sweep.objective} '
          f'{summary["best_objective"]:.2f} (baseline {summary.get("baseline_objective")}); '
          f'{pathlib.Path(sweep.out) / "best.yaml"}')
    return 0


def objective_of(name, result):
    """The objective ``name`` of one evaluation's figures."""
    return float(OBJECTIVES[name](result))


def best_so_far(results, step):
    """Of a seed's ``{step: figures}``, the figures selected (selection key) up to ``step``."""
    seen = [r for s, r in results.items() if s <= step]
    return max(seen, key=selection_key) if seen else None


if __name__ == '__main__':
    sys.exit(main())
