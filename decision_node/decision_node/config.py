"""The configuration of a training run: :class:`TrainConfig`, its presets and its CLI.

:class:`TrainConfig` is one run (defaults: the paper's Table II), with a help text per field
that is also the field's ``--flag`` help in :func:`train_args` (plain text: it is what
``highway-train --help`` shows). ``PRESETS`` are named
sets of overrides (``highway-train --preset oncoming``). A checkpoint carries
:meth:`TrainConfig.as_dict`, so a run's folder says how it was trained.
"""

import argparse
import dataclasses
from dataclasses import dataclass, field
import pathlib
import textwrap

import yaml

from highway_gym import ENV_IDS
from highway_gym.options import END_CONDITIONS, R3_FORMS, TRAFFIC_MODELS

from .scenario_flags import scenario_overrides
from .task_presets import TASK_PRESETS, task_preset


def _check_choice(name, value, choices):
    """Reject a value of a string field that is not one of ``choices``, naming the field."""
    if value not in choices:
        raise ValueError(f'TrainConfig.{name} must be one of {choices}, got {value!r}')


def _f(default, help_text):
    """A field with its help text, which is also its ``--flag`` help."""
    return field(default=default, metadata={'help': help_text})


@dataclass
class TrainConfig:
    """One training run. Defaults follow the paper's Table II where it gives a value."""

    scenario: str = _f('overtake', "scenario: 'overtake', 'oncoming' (the paper's), 'highway' "
                                   "or 'mixed'")
    scenario_overrides: dict = field(default_factory=dict, metadata={
        'help': 'ScenarioParams fields to change (ranges as [low, high]); set with '
                '--scenario-config FILE.yaml and --scenario-set FIELD=VALUE'})
    train_configs: int = _f(0, "train on this many fixed configurations of the scenario's "
                               'distribution (0: a new one every episode)')
    observation: str = _f('limited', "observation: 'full', 'limited' or 'grid'")
    oncoming_last: bool = _f(False, 'list observations: the oncoming cars after the '
                                    'same-direction ones')
    vehicle_capacity: int = _f(-1, "list observations: vehicle slots K (the K nearest cars; "
                                   "-1: the scenario's most cars)")
    lane_capacity: int = _f(-1, "lanes of the grid and of the actions (-1: the scenario's "
                                'most lanes)')
    road_features: bool = _f(False, "list observations: append the ego's road-edge distances")
    far_log: bool = _f(False, 'list observations: distances beyond 150 m grow with their log')
    list_layout: str = _f('nearest', "list slots: the K 'nearest' cars, or 'lanes' (per lane)")
    time_features: bool = _f(False, 'list observations: append the time and distance left')
    timeout_terminal: bool = _f(False, 'end the TD target at the time limit as at a terminal '
                                       'state (the deadline is part of the task; needs '
                                       '--time-features, which shows the time left)')
    env_id: str = _f('', 'any Gymnasium env id (Box obs, Discrete actions) instead of the '
                         'highway scenario')
    seed: int = _f(0, 'run seed: networks, exploration and training episodes')
    total_steps: int = _f(1_000_000, 'environment steps to train for (summed over envs)')
    num_envs: int = _f(16, 'environments stepped together')
    learning_rate: float = _f(1e-3, 'Adam learning rate (Table II)')
    learning_rate_end: float = _f(0.0, 'learning rate reached linearly at --total-steps '
                                       '(0: a constant --learning-rate, as in Table II)')
    gamma: float = _f(0.99, 'discount factor (Table II)')
    n_step: int = _f(1, 'steps summed in the TD target before bootstrapping (1: the '
                        "paper's one-step target)")
    epsilon_start: float = _f(1.0, 'initial exploration rate (Table II: 1)')
    epsilon_end: float = _f(0.1, 'final exploration rate (Table II: 0.1)')
    epsilon_steps: int = _f(150_000, 'env steps of the linear epsilon decay (Table II)')
    target_update_steps: int = _f(20_000, 'env steps between target network syncs (Table II)')
    batch_size: int = _f(32, 'minibatch size (Table II)')
    buffer_size: int = _f(100_000, 'replay buffer capacity in transitions (Table II)')
    learning_starts: int = _f(5_000, 'env steps collected before the first update')
    train_every: int = _f(16, 'env steps per gradient step (16 envs: one update per step)')
    hidden_units: int = _f(50, 'units per hidden layer (Table II)')
    hidden_layers: int = _f(3, 'hidden layers (Table II)')
    car_encoder: int = _f(0, 'list observations: units of the per-car encoder (two layers '
                             'shared by the vehicle slots, a max over them; 0: none)')
    dueling: bool = _f(True, 'dueling head V + A - mean(A)')
    double: bool = _f(True, 'double DQN target (online net picks, target net evaluates)')
    reward_scale: float = _f(0.01, 'rewards are multiplied by this before learning')
    collision_penalty: float = _f(5000.0, 'reward subtracted in training on a collision or '
                                          'leaving the road (the evaluations report the '
                                          'default reward)')
    max_grad_norm: float = _f(10.0, 'gradient norm clip')
    eval_every: int = _f(25_000, 'env steps between greedy evaluations')
    eval_episodes: int = _f(100, 'episodes per evaluation (fixed seeds, as in the paper)')
    eval_confirm_episodes: int = _f(0, 'episodes of a second evaluation of a checkpoint '
                                       'whose evaluation beats the best so far, on the same '
                                       'seeds and more; the best checkpoint is chosen on it '
                                       '(0: none, the best is chosen on --eval-episodes)')
    checkpoint_every: int = _f(100_000, 'env steps between resumable checkpoints')
    out_dir: str = _f('', 'run folder (default: runs/<scenario>-<observation>-s<seed>, '
                          'runs/<env-id>-s<seed> with --env-id)')
    torch_threads: int = _f(1, 'torch and BLAS CPU threads (small networks run best on one)')
    threads: int = _f(0, "threads of the compiled kernels that spread over the cores (the "
                         "shield's masks, large batches); 0: every core. Trainings that "
                         'share the machine run best with their share each (docs/benchmarks.md)')
    learner: str = _f('torch', "TD learner: 'torch' (the reference), 'numba' (the same "
                               'update compiled, MLP and grid CNN, several times faster on '
                               "these small networks; CPU only) or 'auto' (numba on the "
                               'CPU, torch on --device cuda)')
    device: str = _f('cpu', "torch device of the torch learner: 'cpu' or 'cuda'")
    progress: bool = _f(True, 'show a progress bar')
    shield: bool = _f(False, 'safety shield (not in the paper): mask unsafe actions in the '
                             'epsilon-greedy choice, the double-DQN target and the evaluations')
    unsafe_penalty: float = _f(0.0, 'reward subtracted in training for an action the shield '
                                    'marks unsafe while a safe one was there (the shield as '
                                    'a teacher: it restricts nothing; 0: off)')
    end_condition: str = _f('free_curvature', "planner's path end: 'free_curvature' (the "
                                              "project's) or 'zero_curvature' (the paper's "
                                              'six boundary conditions)')
    traffic_model: str = _f('idm', "other cars' longitudinal model: 'idm' or 'eq10' (the "
                                   "paper's sec. III.A)")
    r3_form: str = _f('shortfall', "reward term r3: 'shortfall' (the others' squared speed "
                                   "shortfall), 'speed' (eq. 13 as printed, +0.1 mean v^2: "
                                   "the others' speed rewarded) or 'speed_negative' (the "
                                   'printed minus sign)')

    def __post_init__(self):
        if not self.env_id and self.scenario not in ENV_IDS:
            raise ValueError(f'TrainConfig.scenario must be one of {sorted(ENV_IDS)}, '
                             f'got {self.scenario!r}')
        if not isinstance(self.scenario_overrides, dict):
            raise ValueError('TrainConfig.scenario_overrides must be a mapping of '
                             'ScenarioParams fields')
        for name in ('train_configs', 'threads'):
            if getattr(self, name) < 0:
                raise ValueError(f'TrainConfig.{name} must be >= 0, got {getattr(self, name)}')
        for name in ('vehicle_capacity', 'lane_capacity'):
            if getattr(self, name) < 1 and getattr(self, name) != -1:
                raise ValueError(f"TrainConfig.{name} must be >= 1 (or -1: the scenario's), "
                                 f'got {getattr(self, name)}')
        if self.observation not in ('full', 'limited', 'grid'):
            raise ValueError(f"TrainConfig.observation must be 'full', 'limited' or 'grid', "
                             f'got {self.observation!r}')
        for name in ('total_steps', 'num_envs', 'n_step', 'epsilon_steps',
                     'target_update_steps', 'batch_size', 'buffer_size', 'train_every',
                     'eval_every', 'eval_episodes', 'checkpoint_every', 'torch_threads'):
            if getattr(self, name) < 1:
                raise ValueError(f'TrainConfig.{name} must be >= 1, got {getattr(self, name)}')
        for name in ('epsilon_start', 'epsilon_end'):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f'TrainConfig.{name} must be in [0, 1]')
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f'TrainConfig.gamma must be in (0, 1], got {self.gamma}')
        if self.eval_confirm_episodes < 0:
            raise ValueError('TrainConfig.eval_confirm_episodes must be >= 0, got '
                             f'{self.eval_confirm_episodes}')
        if self.learning_rate_end < 0:
            raise ValueError('TrainConfig.learning_rate_end must be >= 0, got '
                             f'{self.learning_rate_end}')
        if self.learning_rate <= 0 or self.reward_scale <= 0 or self.max_grad_norm <= 0:
            raise ValueError('TrainConfig.learning_rate, reward_scale and max_grad_norm '
                             'must be > 0')
        if not 0.0 <= self.collision_penalty < float('inf'):
            raise ValueError('TrainConfig.collision_penalty must be finite and >= 0, got '
                             f'{self.collision_penalty}')
        if self.learner not in ('torch', 'numba', 'auto'):
            raise ValueError(f"TrainConfig.learner must be 'torch', 'numba' or 'auto', "
                             f'got {self.learner!r}')
        if self.device not in ('cpu', 'cuda'):
            raise ValueError(f"TrainConfig.device must be 'cpu' or 'cuda', got {self.device!r}")
        if self.learner == 'numba' and self.device != 'cpu':
            raise ValueError("TrainConfig.learner 'numba' runs on the CPU; use --learner torch "
                             'for --device cuda')
        _check_choice('end_condition', self.end_condition, END_CONDITIONS)
        _check_choice('traffic_model', self.traffic_model, TRAFFIC_MODELS)
        _check_choice('r3_form', self.r3_form, R3_FORMS)
        if (self.shield or self.unsafe_penalty) and self.env_id:
            raise ValueError('TrainConfig.shield and unsafe_penalty need a highway scenario, '
                             'not env_id')
        _check_extras(self)
        if not self.out_dir:
            name = (self.env_id.replace('/', '_') if self.env_id
                    else f'{self.scenario}-{self.observation}')
            self.out_dir = f'runs/{name}-s{self.seed}'

    def as_dict(self):
        """The configuration as a plain dict (what checkpoints and ``config.yaml`` carry).

        A run on a Gymnasium env id leaves out the fields that only the highway scenarios
        read (:data:`HIGHWAY_ONLY`), so that its config names the env and nothing else.
        """
        values = dataclasses.asdict(self)
        if self.env_id:
            for name in HIGHWAY_ONLY:
                values.pop(name, None)
        return values


def _check_extras(c):
    """Check the options of ``TrainConfig`` ``c`` that are not in the paper."""
    if not 0.0 <= c.unsafe_penalty < float('inf'):
        raise ValueError('TrainConfig.unsafe_penalty must be finite and >= 0, got '
                         f'{c.unsafe_penalty}')
    if c.unsafe_penalty and c.shield:
        raise ValueError('TrainConfig.unsafe_penalty is for training without the shield: '
                         'with shield on, no unsafe action is ever taken')
    if c.timeout_terminal and not c.time_features:
        raise ValueError('TrainConfig.timeout_terminal needs time_features: without the time '
                         'left in the observation the time limit is not part of the state')
    if c.car_encoder < 0 or (c.car_encoder and (c.env_id or c.observation == 'grid')):
        raise ValueError('TrainConfig.car_encoder must be >= 0, and 0 but for the list '
                         f'observations of a highway scenario, got {c.car_encoder}')


HIGHWAY_ONLY = ('scenario', 'observation', 'oncoming_last', 'collision_penalty', 'shield',
                'unsafe_penalty', 'scenario_overrides', 'train_configs', 'vehicle_capacity',
                'lane_capacity', 'road_features', 'far_log', 'list_layout', 'time_features',
                'timeout_terminal', 'car_encoder')
"""The TrainConfig fields that a run on ``env_id`` ignores (left out of its config)."""


_FAST = {'target_update_steps': 2_000, 'eval_every': 10_000}
_ONCOMING = {**_FAST, 'n_step': 10, 'learning_rate_end': 1e-5, 'collision_penalty': 20_000.0,
             'reward_scale': 0.0005, 'oncoming_last': True, 'eval_episodes': 200}

PRESETS = {
    'paper': {},
    'fast': {**_FAST, 'learner': 'auto', 'num_envs': 64, 'batch_size': 128, 'train_every': 64},
    'overtake': _FAST,
    'oncoming': _ONCOMING,
    'oncoming_fast': {**_ONCOMING, 'learner': 'auto', 'num_envs': 64, 'train_every': 16,
                      'batch_size': 32, 'eval_episodes': 100, 'eval_confirm_episodes': 500},
    **TASK_PRESETS,
    'mixed': {**_FAST, 'learner': 'auto', 'num_envs': 64, 'batch_size': 128, 'train_every': 64,
              'scenario': 'mixed', 'road_features': True, 'oncoming_last': True, 'n_step': 10,
              'learning_rate_end': 1e-5, 'collision_penalty': 20_000.0,
              'reward_scale': 0.0005, 'eval_episodes': 200, 'total_steps': 2_000_000},
    'paper_strict': {'end_condition': 'zero_curvature', 'traffic_model': 'eq10',
                     'r3_form': 'speed'},
}
"""Named sets of TrainConfig overrides. ``paper`` is Table II. ``fast`` syncs the target network
every 2,000 instead of 20,000 env steps: with 16 environments and one update per 16 env steps,
Table II's interval leaves too few syncs for the completion bonus, ~150 steps away, to reach
the decision to overtake within a few minutes of training; it also steps 64 environments per
policy call, with one update of batch 128 per 64 env steps (Table II's two samples per env
step), on the compiled learner where it applies (``learner: auto``): 3-27 times the env steps/s
of 16 environments and batch 32 on the torch learner (docs/benchmarks.md, a loaded machine),
with the first evaluation at 100 % completion about as early in env steps on each of 3 seeds.
``overtake`` (it made the shipped overtake policies and docs/results.md) is ``fast`` as it was
before that: the 2,000-step target sync on 16 environments, batch 32 and the torch learner.
``oncoming`` (it made the shipped oncoming policies) adds 10-step returns (the crash that
follows a late pull-out reaches that decision in one update), a learning rate decaying linearly
to 1e-5 (the evaluations stop swinging between never overtaking and crashing), a training
collision penalty of 20,000 (with 5,000, saving 10 s behind a car at 20 m/s, about 1,300 of
reward, is worth a pull-out with a 20 % risk of crashing), rewards scaled by 0.0005 (the
penalty is -10 in the loss), list observations with the oncoming cars after the same-direction
ones, and 200 evaluation episodes (100 cannot tell 1 % collisions from none).
docs/paper_conformance.md has the measurements. ``oncoming_fast`` (the oncoming runs of ``make
reproduce`` since) is ``oncoming`` acting on 64 environments per policy call, on the compiled
learner, with the same updates per env step, batch and target-sync spacing in updates (one
update of batch 32 per 16 env steps, a sync every 2,000 env steps = 125 updates), and
evaluations of 100 episodes, each one that beats the best so far repeated on 500
(``eval_confirm_episodes``) to choose the best on. The presets named by a Gymnasium env id
(``CartPole-v1``...) are :data:`TASK_PRESETS`, which ``--env-id`` picks by itself.

``mixed`` trains the generalists on the ``mixed`` distribution: ``fast``'s batching and the
``oncoming`` preset's learning settings (the oncoming cars are in the mixture), the road block
in the list observations (the lane count varies), 2,000,000 env steps (docs/generalization.md).

``paper_strict`` is the paper as printed: Table II exactly, and every option that departs from
its text switched to the text: the zero-curvature path end, the other cars on eq. 10, and
r3 = +0.1 mean(v^2) (``highway-reproduce run --target paper``)."""


RESUME_MAY_CHANGE = ('total_steps', 'progress', 'torch_threads', 'threads')
"""The fields a resumed run may change: how far to train, the bar, the threads. Any other
difference from the run's saved ``config.yaml`` refuses ``--resume``."""

HELP = """Train a double + dueling DQN on the highway environments (in process, no ROS).

Every hyperparameter is a flag below; the defaults are the paper's Table II. Values are
layered: the --preset, then the --config YAML file, then the flags given. The run folder
(--out-dir) gets best.safetensors (the best evaluation so far), final.safetensors,
progress.csv, tb/ (TensorBoard) and config.yaml.

The whole run is saved to <out-dir>/checkpoint/ every --checkpoint-every env steps and when
it stops (Ctrl-C saves first). To continue it, run the same command with --resume: it
continues only when the saved config.yaml equals the new configuration (--total-steps,
--progress and --torch-threads may change). A folder that holds a checkpoint is refused
without --resume; --overwrite starts again from scratch and removes the old checkpoint.

Any Gymnasium environment with a Box observation and Discrete actions works too
(--env-id Acrobot-v1). The env ids with a preset of their own (CartPole-v1, Acrobot-v1,
MountainCar-v0, LunarLander-v3) get it without --preset; --preset names another.
"""
"""The ``--help`` text of ``highway-train`` (plain text: no markup, only flags that exist)."""


def flag_of(name):
    """The command-line flag of a TrainConfig field: ``total_steps`` -> ``--total-steps``."""
    return '--' + name.replace('_', '-')


def config_differences(saved, config):
    """The fields of ``config`` that differ from a saved ``config.yaml`` (a dict).

    Fields in :data:`RESUME_MAY_CHANGE` are not compared; a field the saved file lacks (a run
    of an older version) counts at its default. Returns ``[(name, saved, new), ...]``.
    """
    defaults = TrainConfig(out_dir=config.out_dir).as_dict()
    new = config.as_dict()
    return [(name, saved.get(name, defaults[name]), value) for name, value in new.items()
            if name not in RESUME_MAY_CHANGE and saved.get(name, defaults[name]) != value]


def _preset_help():
    """The presets as the flags they set."""
    def flag(name, value):
        if isinstance(value, bool):
            return flag_of(name) if value else flag_of('no_' + name)
        return f'{flag_of(name)} {value}'

    def flags(overrides):
        return ' '.join(flag(k, v) for k, v in overrides.items()) or 'Table II'
    return ("named overrides applied before --config and the flags (default: the env id's "
            'own preset with --env-id where it has one, else paper): '
            + '; '.join(f'{name}: {flags(v)}' for name, v in PRESETS.items()))


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """The description as written; the flags' help wrapped without splitting ``--a-flag``."""

    def _split_lines(self, text, width):
        return textwrap.wrap(' '.join(text.split()), width, break_on_hyphens=False)


def train_args(argv=None, prog='highway-train', description=HELP):
    """Parse the command line: ``(TrainConfig, options)``.

    Every TrainConfig field is a flag (``--total-steps``; booleans also as ``--no-...``). The
    values are layered: the ``--preset``, then the ``--config`` YAML, then the flags given.
    ``options`` carries ``resume`` and ``overwrite`` (how to treat an existing run folder).
    """
    parser = argparse.ArgumentParser(prog=prog, description=description,
                                     formatter_class=_HelpFormatter)
    parser.add_argument('--config', type=pathlib.Path,
                        help='YAML file of configuration fields, named like the flags with '
                             'underscores (the flags given win)')
    parser.add_argument('--preset', choices=sorted(PRESETS), default=None,
                        help=_preset_help())
    parser.add_argument('--resume', action='store_true',
                        help='continue the run in --out-dir from its checkpoint (its saved '
                             'config.yaml must equal this configuration); starts a new run '
                             'when there is no checkpoint')
    parser.add_argument('--overwrite', action='store_true',
                        help='start again from scratch in --out-dir, removing the old '
                             'checkpoint, policies and logs')
    parser.add_argument('--scenario-config', type=pathlib.Path,
                        help='YAML mapping of ScenarioParams fields applied to --scenario '
                             '(ranges as [low, high], variants as a list of mappings)')
    parser.add_argument('--scenario-set', action='append', default=[], metavar='FIELD=VALUE',
                        help='one ScenarioParams field, VALUE in YAML (n_slow=[1,4]); '
                             'repeatable, applied after --scenario-config')
    for f in dataclasses.fields(TrainConfig):
        if f.name == 'scenario_overrides':
            continue
        default = '' if f.default == '' else f' (default: {f.default})'
        if type(f.default) is bool:
            parser.add_argument(flag_of(f.name), action=argparse.BooleanOptionalAction,
                                default=None, help=f"{f.metadata['help']}{default}")
        else:
            parser.add_argument(flag_of(f.name), type=type(f.default), default=None,
                                help=f"{f.metadata['help']}{default}")
    args = parser.parse_args(argv)
    loaded = {}
    if args.config is not None:
        loaded = yaml.safe_load(args.config.read_text()) or {}
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(loaded) - known)
        if unknown:
            parser.error(f'{args.config}: unknown TrainConfig fields {unknown}')
    options = ('config', 'preset', 'resume', 'overwrite', 'scenario_config', 'scenario_set')
    given = {k: v for k, v in vars(args).items() if v is not None and k not in options}
    overrides = scenario_overrides(parser, args, loaded.get('scenario_overrides'))
    if overrides:
        given['scenario_overrides'] = overrides
    # Without --preset, an env id with a task preset picks it; else Table II.
    preset = args.preset or task_preset(given.get('env_id', loaded.get('env_id', '')))
    values = {**PRESETS[preset or 'paper'], **loaded, **given}
    try:
        return TrainConfig(**values), argparse.Namespace(resume=args.resume,
                                                         overwrite=args.overwrite)
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))


def config_from_args(argv=None, prog='highway-train', description=HELP):
    """Build a :class:`TrainConfig` from the command line (see :func:`train_args`)."""
    return train_args(argv, prog, description)[0]
