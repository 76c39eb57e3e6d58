"""Scenario parameters (paper Table I): the road, the traffic and the episode.

Two scenarios are built in: ``overtake`` (slower cars ahead in the ego's lane: pass them and
return to the initial lane) and ``oncoming`` (the same with oncoming traffic in the passing
lane). Every package reads the road's geometry from here; the simulator draws each episode's
initial state from these parameters (``sim_node.sampling``).
"""

from dataclasses import dataclass, fields, replace

import numpy as np

KMH = 1.0 / 3.6
"""Conversion factor from km/h to m/s."""


@dataclass(frozen=True)
class ScenarioParams:
    """Road, traffic and episode parameters of one scenario (defaults: Table I, overtake)."""

    name: str = 'overtake'
    """Scenario name, used in logs and file names."""

    n_lanes: int = 2
    """Number of lanes; lane i has its centre at y = (i + 1/2) * lane_width_m (eq. 6)."""

    lane_width_m: float = 3.5
    """Width of one lane [m] (w_road of eq. 6)."""

    ego_lane: int = 0
    """Lane the ego starts in and must return to (0 is the rightmost lane)."""

    ego_v0_mps: float = 120.0 * KMH
    """Initial ego speed [m/s] (Table I: 120 km/h)."""

    v_max_mps: float = 120.0 * KMH
    """Speed limit of the ego [m/s]; v_max of the reward eq. 11 and the controller."""

    n_slow: int = 2
    """Number of slower cars ahead of the ego in its lane (Table I: 2 non-ego cars)."""

    slow_v_min_mps: float = 60.0 * KMH
    """Lowest desired speed of a slow car [m/s]."""

    slow_v_max_mps: float = 84.0 * KMH
    """Highest desired speed of a slow car [m/s] (Table I: non-ego velocity limit 84 km/h)."""

    init_range_m: float = 300.0
    """Slow cars start within this distance ahead of the ego [m] (Table I: initiation range)."""

    init_min_gap_m: float = 60.0
    """The nearest slow car starts at least this far ahead of the ego [m] (room to brake)."""

    slow_min_spacing_m: float = 30.0
    """Smallest initial distance between two slow cars [m]."""

    n_oncoming: int = 0
    """Number of oncoming cars in the passing lane (0 for overtake)."""

    oncoming_lane: int = 1
    """Lane of the oncoming traffic."""

    oncoming_v_min_mps: float = 60.0 * KMH
    """Lowest speed of an oncoming car [m/s] (they drive at constant speed)."""

    oncoming_v_max_mps: float = 84.0 * KMH
    """Highest speed of an oncoming car [m/s]."""

    oncoming_range_min_m: float = 150.0
    """Oncoming cars start at least this far ahead of the ego [m]."""

    oncoming_range_max_m: float = 1500.0
    """Oncoming cars start at most this far ahead of the ego [m]."""

    oncoming_min_spacing_m: float = 500.0
    """Smallest initial distance between two oncoming cars [m]."""

    vehicle_length_m: float = 5.0
    """Length of every car, ego included [m]."""

    vehicle_width_m: float = 2.0
    """Width of every car, ego included [m]."""

    max_duration_s: float = 70.0
    """Episode time limit [s] (Table I: 70 s; 350 decision steps at 5 Hz)."""

    dt_s: float = 0.2
    """Decision step [s] (5 Hz)."""

    substeps: int = 1
    """Integration substeps per decision step (collisions are swept, so 1 does not tunnel)."""

    completion_margin_m: float = 5.0
    """The ego's rear must be this far ahead of every slow car's front to have passed it [m]."""

    completion_lateral_tol_m: float = 0.3
    """Largest distance to the initial lane centre that counts as back in the lane [m]."""

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.type is int and (isinstance(value, bool) or int(value) != value):
                raise ValueError(f'ScenarioParams.{f.name} must be an integer, got {value!r}')
            if f.type is float and not np.isfinite(value):
                raise ValueError(f'ScenarioParams.{f.name} must be finite, got {value!r}')
        positive = ('n_lanes', 'lane_width_m', 'v_max_mps', 'init_range_m', 'vehicle_length_m',
                    'vehicle_width_m', 'max_duration_s', 'dt_s', 'substeps')
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f'ScenarioParams.{name} must be > 0, got {getattr(self, name)}')
        for name in ('n_slow', 'n_oncoming', 'ego_v0_mps', 'completion_margin_m',
                     'completion_lateral_tol_m', 'init_min_gap_m', 'slow_min_spacing_m',
                     'oncoming_min_spacing_m', 'slow_v_min_mps', 'oncoming_v_min_mps'):
            if getattr(self, name) < 0:
                raise ValueError(f'ScenarioParams.{name} must be >= 0, got {getattr(self, name)}')
        for name in ('ego_lane', 'oncoming_lane'):
            if not 0 <= getattr(self, name) < self.n_lanes:
                raise ValueError(f'ScenarioParams.{name} must be in [0, n_lanes), got '
                                 f'{getattr(self, name)} with n_lanes={self.n_lanes}')
        if self.ego_v0_mps > self.v_max_mps:
            raise ValueError('ScenarioParams.ego_v0_mps must be <= v_max_mps')
        if self.slow_v_max_mps < self.slow_v_min_mps:
            raise ValueError('ScenarioParams.slow_v_max_mps must be >= slow_v_min_mps')
        if self.oncoming_v_max_mps < self.oncoming_v_min_mps:
            raise ValueError('ScenarioParams.oncoming_v_max_mps must be >= oncoming_v_min_mps')
        span = self.init_range_m - self.init_min_gap_m
        if span < max(self.n_slow - 1, 0) * self.slow_min_spacing_m:
            raise ValueError('ScenarioParams.init_range_m is too short for n_slow cars at '
                             'slow_min_spacing_m apart beyond init_min_gap_m')
        span = self.oncoming_range_max_m - self.oncoming_range_min_m
        if span < max(self.n_oncoming - 1, 0) * self.oncoming_min_spacing_m:
            raise ValueError('ScenarioParams.oncoming_range_max_m is too short for n_oncoming '
                             'cars at oncoming_min_spacing_m apart')

    @property
    def n_vehicles(self):
        """Number of non-ego vehicles in every episode."""
        return self.n_slow + self.n_oncoming

    @property
    def max_steps(self):
        """Episode length limit in decision steps."""
        return int(round(self.max_duration_s / self.dt_s))

    def lane_center_m(self, lane):
        """Return the y coordinate [m] of the centre of lane index ``lane`` (eq. 6)."""
        return (np.asarray(lane) + 0.5) * self.lane_width_m

    @property
    def road_width_m(self):
        """Width of the road [m]."""
        return self.n_lanes * self.lane_width_m


SCENARIOS = {
    'overtake': ScenarioParams(name='overtake'),
    'oncoming': ScenarioParams(name='oncoming', n_oncoming=2),
}
"""The built-in scenarios by name."""


def get_scenario(name, **overrides):
    """Return the built-in scenario ``name`` with ``overrides`` applied (field names checked)."""
    if name not in SCENARIOS:
        raise ValueError(f'unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}')
    known = {f.name for f in fields(ScenarioParams)}
    for key in overrides:
        if key not in known:
            raise ValueError(f'unknown ScenarioParams field {key!r}')
    return replace(SCENARIOS[name], **overrides)
