"""Safety shield: mask the actions whose trajectory would meet another car (issue 6).

The paper has no shield; this module is this project's addition (docs/paper_conformance.md).
Before an action is executed, the shield does for every action of the
:class:`~highway_gym.actions.ActionCodec` what the environment step would do with it, and
looks ahead:

1. **Candidate path.** A target action is planned exactly as the decision step plans it: a
   quintic (:func:`~planner_node.quintic.solve_quintic`) from the ego's lateral state on its
   current path to the target point. The keep action keeps the current path. A target the
   planner rejects as infeasible would be executed as keep by the environment; with
   ``ShieldParams.mask_infeasible`` (the default) it is masked, because the action would not
   do what it names, otherwise it is judged as the keep action it turns into.
2. **Ego rollout.** The ego follows the candidate path in steps of ``time_step_s``; its
   speed comes from the longitudinal controller (eq. 10 towards the car ahead in its lane or
   in the path's target lane, :func:`front_vehicle` and :func:`eq10_accel`), integrated as
   the simulator does. The shield is re-run at every decision.
3. **Other cars.** Predicted at constant speed (``'constant_velocity'``, what a node knows from
   one snapshot) or with the IDM of the simulator (``'idm'``: same-direction cars follow the
   car ahead of them, the predicted ego included, towards the world's desired speeds;
   oncoming cars keep their speed). Laterally, a car keeping its lane stays in it, and a car
   changing lanes (``VEH_TARGET_Y`` differs from its y) occupies the whole band from its y
   to the centre of its target lane for the whole horizon. A lane change that starts later
   is seen at the next decision; MOBIL starts none that would make the car's new follower,
   the ego included, brake harder than its safe deceleration or that leaves less than its
   minimum gap, and none into a lane that the ego's current path enters, its swing out
   included (docs/traffic.md, "What the shield assumes").
4. **Conflict check.** At every step the ego's and each car's rectangles, enlarged by the
   longitudinal and lateral margins, are tested for overlap, swept over the step (the
   interval of relative x and the ego's lateral range within the step), so a head-on pass at
   56 m/s relative speed cannot slip through a step. Leaving the road is a conflict too.
5. **Commitment and escape.** The candidate path itself must stay clear for ``commit_s``
   (4 s); from the state reached then, it is enough that *one* continuation stays clear up to
   ``horizon_s`` (8 s): the path itself, or an escape, any target action planned from there
   as the decision step would plan it (usually the return to the own lane behind the slow
   car). A pull-out is thus allowed while it can still be abandoned, and is masked once
   following it would leave no way out; judging every path over the full horizon
   (``commit_s = horizon_s``) masks far more pull-outs, and time-outs grow (see
   docs/results.md). The latest first conflict over the continuations is kept (+inf: one
   stays clear).

An action is **safe** when it has no conflict within the horizon. When no action is safe, the
fallback is the action, or actions, whose first conflict comes **latest** (the most time for
the next decisions to resolve it). In lane keeping that is the keep action, which follows the
car in front with eq. 10 and cannot run into it; during a lane change towards an oncoming
car, keeping the current path runs into it, and the latest conflict is usually the return to
the own lane (braking behind the slow car if need be), which is the safe default there. Late
in a lane change the planner cannot reverse it any more (its corridor and lateral
acceleration bound reject every return), and keep is the only feasible action left. The
keep action is always feasible, so every row of a mask allows at least one action.

The per-environment work is one numba-compiled loop (:func:`shield_batch`) over the batch,
the actions and the horizon; :class:`Shield` wraps it for a ``WorldState`` and the current
``QuinticPath``. This module imports no ROS package.
"""

from dataclasses import dataclass
import math

import numpy as np

from controller_node.longitudinal import ControllerParams
from planner_node.quintic import PlannerParams
from sim_node.idm import IDMParams

from .actions import ActionCodec
from .shield_rollout import shield_batch, shield_batch_parallel

PARALLEL_MIN_ENVS = 64
"""Batches of at least this many environments are masked on every core (the same masks)."""

PREDICTIONS = ('constant_velocity', 'idm')
"""Prediction models of the other cars, by name."""


@dataclass(frozen=True)
class ShieldParams:
    """Parameters of the safety shield (one source of truth for node, training, evaluation)."""

    enabled: bool = True
    """Whether the shield masks anything; False allows every action (paper-faithful runs)."""

    horizon_s: float = 8.0
    """Look-ahead over which a candidate trajectory (with its escape) must stay clear [s]."""

    commit_s: float = 4.0
    """Time the candidate path itself must stay clear [s]. Up to horizon_s, the action also
    counts as safe when, after commit_s on its path, some action planned from there (an
    escape: any lane, any d) stays clear; commit_s = horizon_s judges the path alone. 4 s:
    with 2 s an escape that exists 2 s ahead need not be taken by the next decisions, and
    agents trained with the shield drove into such dead ends (20 collisions in 9,000 test
    episodes; 0 with 4 s, docs/results.md)."""

    time_step_s: float = 0.2
    """Time resolution of the rollout [s]; at the decision period (0.2 s) the ego rollout is
    the simulator's own integration, with eq. 10 evaluated once per step."""

    longitudinal_margin_m: float = 2.0
    """Added to the half lengths of the ego and a car in the overlap test [m]."""

    lateral_margin_m: float = 0.3
    """Added to the half widths of the ego and a car in the overlap test [m]; below 1.5 m,
    so that two cars centred in adjacent 3.5 m lanes do not conflict."""

    prediction: str = 'constant_velocity'
    """Motion model of the other cars: 'constant_velocity' or 'idm'."""

    mask_infeasible: bool = True
    """Mask targets the planner rejects (else they count as the keep action they become)."""

    def __post_init__(self):
        """Reject values the shield cannot use, naming the field."""
        for name in ('enabled', 'mask_infeasible'):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ValueError(f'ShieldParams.{name} must be a bool, '
                                 f'got {getattr(self, name)!r}')
        for name in ('horizon_s', 'commit_s', 'time_step_s', 'longitudinal_margin_m',
                     'lateral_margin_m'):
            value = getattr(self, name)
            if (isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float))
                    or not math.isfinite(value)):
                raise ValueError(f'ShieldParams.{name} must be a finite number, got {value!r}')
            if value < 0.0:
                raise ValueError(f'ShieldParams.{name} must be >= 0, got {value!r}')
        for name in ('horizon_s', 'commit_s', 'time_step_s'):
            if getattr(self, name) <= 0.0:
                raise ValueError(f'ShieldParams.{name} must be > 0, got {getattr(self, name)!r}')
        if self.time_step_s > self.horizon_s:
            raise ValueError(f'ShieldParams.time_step_s must be <= horizon_s, got '
                             f'{self.time_step_s} > {self.horizon_s}')
        if self.commit_s > self.horizon_s:
            raise ValueError(f'ShieldParams.commit_s must be <= horizon_s, got '
                             f'{self.commit_s} > {self.horizon_s}')
        if self.prediction not in PREDICTIONS:
            raise ValueError(f'ShieldParams.prediction must be one of {PREDICTIONS}, '
                             f'got {self.prediction!r}')

    @property
    def n_steps(self):
        """Number of rollout steps, ceil(horizon_s / time_step_s)."""
        return max(1, math.ceil(self.horizon_s / self.time_step_s - 1e-9))

    @property
    def n_commit(self):
        """Rollout steps on the candidate path before an escape may take over (>= 1)."""
        return min(self.n_steps, max(1, math.ceil(self.commit_s / self.time_step_s - 1e-9)))

    def kernel_args(self):
        """What :func:`shield_batch` needs, as a tuple."""
        return (int(self.n_steps), int(self.n_commit), float(self.time_step_s),
                float(self.longitudinal_margin_m), float(self.lateral_margin_m),
                int(PREDICTIONS.index(self.prediction)), bool(self.mask_infeasible))


class Shield:
    """Core of the safety shield: one call per decision, from a world snapshot to a mask."""

    def __init__(self, scenario_params, planner_params=PlannerParams(),
                 controller_params=ControllerParams(), shield_params=ShieldParams(), d_max=5,
                 idm_params=IDMParams(), lane_capacity=None):
        """Build the shield of one scenario (its road, speed limit and action codec).

        ``idm_params`` are used by the 'idm' prediction (the simulator's by default);
        ``lane_capacity`` is the policy's (eq. 5's L; default the scenario's most lanes).
        """
        self.scenario = scenario_params
        self.params = shield_params
        self.codec = ActionCodec(lane_capacity or scenario_params.max_lanes, d_max)
        self._args = (planner_params.kernel_args(), controller_params.kernel_args(),
                      idm_params.kernel_args(), shield_params.kernel_args())

    @property
    def n_actions(self):
        """Number of actions of the codec (11 with two lanes and d_max = 5)."""
        return self.codec.n_actions

    def check(self, world, path):
        """Return ``(mask, conflict_s)``, both (B, n_actions): allowed actions, conflict times.

        ``world`` is a ``WorldState``, ``path`` the ego's current ``QuinticPath`` (batch B).
        ``conflict_s`` is the time of the first predicted conflict of each action [s] (+inf:
        none within the horizon; -inf: a masked infeasible target). With the shield disabled
        every action is allowed and the conflict times are +inf.
        """
        b = world.batch_size
        if len(path.x0_m) != b:
            raise ValueError(f'path has {len(path.x0_m)} rows, the world {b}')
        mask = np.ones((b, self.n_actions), dtype=np.bool_)
        conflict = np.full((b, self.n_actions), np.inf)
        if not self.params.enabled:
            return mask, conflict
        s = self.scenario
        batch = shield_batch_parallel if b >= PARALLEL_MIN_ENVS else shield_batch
        batch(self.codec.keep_action, self.codec.d_max, float(s.lane_width_m),
                     world.n_lanes, float(s.v_max_mps), world.ego, world.vehicles,
                     world.present, path.x0_m, path.length_m, path.y0_m, path.coeffs,
                     world.target_y_m, *self._args, mask, conflict)
        return mask, conflict

    def mask(self, world, path):
        """Safe-action mask (B, n_actions) bool; every row allows at least one action."""
        return self.check(world, path)[0]

    def filter(self, actions, mask, q_values=None):
        """Replace each masked action of ``actions`` (B,) by an allowed one.

        The replacement is the allowed action of highest Q-value when ``q_values`` (B, A) are
        given (the greedy choice restricted to the mask), else the keep action when it is
        allowed, else the first allowed action. Allowed actions are returned unchanged.
        """
        acts = np.asarray(actions, dtype=np.int64).reshape(-1).copy()
        mask = np.asarray(mask, dtype=np.bool_)
        rows = np.arange(len(acts))
        bad = ~mask[rows, acts]
        if not bad.any():
            return acts
        if q_values is not None:
            q = np.where(mask[bad], np.asarray(q_values, dtype=np.float64)[bad], -np.inf)
            acts[bad] = q.argmax(axis=1)
        else:
            keep = self.codec.keep_action
            acts[bad] = np.where(mask[bad, keep], keep, mask[bad].argmax(axis=1))
        return acts
