"""Scenario parameters (paper Table I): the road, the traffic and the episode, as distributions.

Two scenarios are the paper's: ``overtake`` (slower cars ahead in the ego's lane: pass them and
return to the initial lane) and ``oncoming`` (the same with oncoming traffic in the passing
lane). Two go beyond it: ``highway`` (3-4 lanes of same-direction traffic that changes lanes;
the ego must reach a distance goal) and ``mixed`` (a mixture of overtake, oncoming and highway
variants). Every package reads the road's geometry from here; the simulator draws each
episode's initial state from these parameters (``sim_node.sampling``).

A field of :data:`RANGE_FIELDS` is a fixed value or a range ``(low, high)`` (a list in YAML),
drawn uniformly per episode (integers: every value in [low, high] equally likely). A scenario
with ``variants`` is a mixture: each episode first picks a variant by ``variant_weights``,
then draws that variant's ranges. The paper's scenarios have fixed values only, and their
episodes are the same as before ranges existed.
"""

from dataclasses import dataclass, fields, replace
import math

import numpy as np

KMH = 1.0 / 3.6
"""Conversion factor from km/h to m/s."""

RANGE_FIELDS = ('n_lanes', 'ego_v0_mps', 'n_slow', 'slow_lanes', 'slow_v_min_mps',
                'slow_v_max_mps', 'init_range_m', 'init_min_gap_m', 'slow_min_spacing_m',
                'n_oncoming', 'oncoming_v_min_mps', 'oncoming_v_max_mps',
                'oncoming_range_min_m', 'oncoming_range_max_m', 'oncoming_min_spacing_m',
                'goal_distance_m')
"""Fields that may be ranges ``(low, high)`` drawn per episode."""

COMMON_FIELDS = ('lane_width_m', 'ego_lane', 'v_max_mps', 'vehicle_length_m',
                 'vehicle_width_m', 'max_duration_s', 'dt_s', 'substeps',
                 'completion_margin_m', 'completion_lateral_tol_m')
"""Fields every variant of a mixture takes from the mixture (fixed, never ranges)."""

MAX_LANES = 8
"""Most lanes a road may have."""


@dataclass(frozen=True)
class ScenarioParams:
    """Road, traffic and episode parameters of one scenario (defaults: Table I, overtake)."""

    name: str = 'overtake'
    """Scenario name, used in logs and file names."""

    n_lanes: int = 2
    """Number of lanes; lane i has its centre at y = (i + 1/2) * lane_width_m (eq. 6). A range
    draws the lane count per episode."""

    lane_width_m: float = 3.5
    """Width of one lane [m] (w_road of eq. 6)."""

    ego_lane: int = 0
    """Lane the ego starts in and must return to (0 is the rightmost lane)."""

    ego_v0_mps: float = 120.0 * KMH
    """Initial ego speed [m/s] (Table I: 120 km/h)."""

    v_max_mps: float = 120.0 * KMH
    """Speed limit of the ego [m/s]; v_max of the reward eq. 11 and the controller."""

    n_slow: int = 2
    """Number of slower cars ahead of the ego (Table I: 2 non-ego cars)."""

    slow_lanes: int = 1
    """Lanes the slow cars are spread over: the ego's lane, then the next same-direction lanes
    to its left (wrapping to those right of it), never the oncoming lane; at most the road's
    same-direction lanes. 1: all in the ego's lane (the paper). Positions are drawn per lane
    within [init_min_gap_m, init_range_m], slow_min_spacing_m apart."""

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
    """Lane of the oncoming traffic; -1: the leftmost lane of each episode's road."""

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

    goal_distance_m: float = 0.0
    """0: the episode completes when the ego has passed every slow car and is back in its
    lane (the paper). > 0: it completes when the ego reaches this distance from its start
    [m], in any lane (highway driving: success is the goal within the time limit)."""

    lane_changes: bool = False
    """Same-direction cars change lanes (MOBIL, ``sim_node.mobil``); never into the oncoming
    lane, which must then be the leftmost (oncoming_lane = -1 or the top lane)."""

    variants: tuple = ()
    """A mixture: ScenarioParams to draw each episode from (none: this one). Each variant
    takes the mixture's COMMON_FIELDS (time limit, lane width, sizes, ...) and has no variants
    of its own."""

    variant_weights: tuple = ()
    """Relative probability of each variant (empty: equal)."""

    def __post_init__(self):
        for f in fields(self):
            if f.name in ('variants', 'variant_weights', 'name'):
                continue
            value = getattr(self, f.name)
            if f.name in RANGE_FIELDS and isinstance(value, (list, tuple)):
                value = _range_value(f.name, value, f.type)
                object.__setattr__(self, f.name, value)
            else:
                _check_scalar(f.name, value, f.type)
        common = {name: getattr(self, name) for name in COMMON_FIELDS}
        object.__setattr__(self, 'variants', tuple(
            replace(v, **common) if isinstance(v, ScenarioParams) and any(
                getattr(v, k) != c for k, c in common.items()) else v for v in self.variants))
        object.__setattr__(self, 'variant_weights',
                           tuple(float(w) for w in self.variant_weights))
        if self.variants:
            _check_mixture(self)
        else:
            _check_single(self)

    def low(self, name):
        """Smallest value field ``name`` takes (over the variants of a mixture)."""
        if self.variants:
            return min(v.low(name) for v in self.variants)
        value = getattr(self, name)
        return value[0] if isinstance(value, tuple) else value

    def high(self, name):
        """Largest value field ``name`` takes (over the variants of a mixture)."""
        if self.variants:
            return max(v.high(name) for v in self.variants)
        value = getattr(self, name)
        return value[1] if isinstance(value, tuple) else value

    @property
    def is_fixed(self):
        """Whether every episode has the same road and car counts (no ranges, no variants)."""
        return not self.variants and not any(isinstance(getattr(self, n), tuple)
                                             for n in RANGE_FIELDS)

    @property
    def n_vehicles(self):
        """Number of non-ego vehicle slots: the most cars an episode can have."""
        if self.variants:
            return max(v.n_vehicles for v in self.variants)
        return int(self.high('n_slow') + self.high('n_oncoming'))

    @property
    def max_lanes(self):
        """The most lanes an episode's road can have."""
        return int(self.high('n_lanes'))

    @property
    def max_steps(self):
        """Episode length limit in decision steps."""
        return int(round(self.max_duration_s / self.dt_s))

    def lane_center_m(self, lane):
        """Return the y coordinate [m] of the centre of lane index ``lane`` (eq. 6)."""
        return (np.asarray(lane) + 0.5) * self.lane_width_m

    @property
    def road_width_m(self):
        """Width of the widest road an episode can have [m]."""
        return self.max_lanes * self.lane_width_m


ScenarioParams.RANGE_FIELDS = RANGE_FIELDS       # read by highway_common.params.build


def _check_scalar(name, value, kind):
    """Reject a fixed value of the wrong type or a non-finite one, naming the field."""
    if kind is bool:
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f'ScenarioParams.{name} must be a bool, got {value!r}')
        return
    if kind is str:
        return
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.number)):
        what = 'a number or a range (low, high)' if name in RANGE_FIELDS else 'a single number'
        raise ValueError(f'ScenarioParams.{name} must be {what}, got {value!r}')
    if kind is int and int(value) != value:
        raise ValueError(f'ScenarioParams.{name} must be an integer, got {value!r}')
    if kind is float and not math.isfinite(value):
        raise ValueError(f'ScenarioParams.{name} must be finite, got {value!r}')


def _range_value(name, value, kind):
    """A range ``(low, high)`` checked: two numbers of the field's type, low <= high."""
    if len(value) != 2:
        raise ValueError(f'ScenarioParams.{name}: a range is (low, high), got {list(value)!r}')
    for bound in value:
        _check_scalar(name, bound, kind)
    low, high = (kind(b) for b in value)
    if low > high:
        raise ValueError(f'ScenarioParams.{name}: range low {low:g} > high {high:g}')
    return (low, high)


def _check_single(p):
    """The checks of one scenario (a variant, or a scenario without variants)."""
    lo, hi = p.low, p.high
    for name in ('n_lanes', 'lane_width_m', 'v_max_mps', 'init_range_m', 'vehicle_length_m',
                 'vehicle_width_m', 'max_duration_s', 'dt_s', 'substeps', 'slow_lanes'):
        if lo(name) <= 0:
            raise ValueError(f'ScenarioParams.{name} must be > 0, got {lo(name)}')
    for name in ('n_slow', 'n_oncoming', 'ego_v0_mps', 'completion_margin_m',
                 'completion_lateral_tol_m', 'init_min_gap_m', 'slow_min_spacing_m',
                 'oncoming_min_spacing_m', 'slow_v_min_mps', 'oncoming_v_min_mps',
                 'goal_distance_m'):
        if lo(name) < 0:
            raise ValueError(f'ScenarioParams.{name} must be >= 0, got {lo(name)}')
    if hi('n_lanes') > MAX_LANES:
        raise ValueError(f'ScenarioParams.n_lanes must be <= {MAX_LANES}, got {hi("n_lanes")}')
    if not 0 <= p.ego_lane < lo('n_lanes'):
        raise ValueError(f'ScenarioParams.ego_lane must be in [0, n_lanes), got {p.ego_lane} '
                         f'with n_lanes={lo("n_lanes")}')
    if p.oncoming_lane != -1 and not 0 <= p.oncoming_lane < lo('n_lanes'):
        raise ValueError(f'ScenarioParams.oncoming_lane must be -1 (the leftmost) or in '
                         f'[0, n_lanes), got {p.oncoming_lane} with n_lanes={lo("n_lanes")}')
    if hi('ego_v0_mps') > p.v_max_mps:
        raise ValueError('ScenarioParams.ego_v0_mps must be <= v_max_mps')
    for low, high in (('slow_v_min_mps', 'slow_v_max_mps'),
                      ('oncoming_v_min_mps', 'oncoming_v_max_mps'),
                      ('oncoming_range_min_m', 'oncoming_range_max_m'),
                      ('init_min_gap_m', 'init_range_m')):
        if lo(high) < hi(low):
            raise ValueError(f'ScenarioParams.{high} must be >= {low} (for every value of '
                             f'their ranges), got {lo(high):g} < {hi(low):g}')
    if hi('n_oncoming') > 0:
        top = p.oncoming_lane in (-1, hi('n_lanes') - 1) and (
            p.oncoming_lane == -1 or lo('n_lanes') == hi('n_lanes'))
        if p.ego_lane == p.oncoming_lane or (p.oncoming_lane == -1 and lo('n_lanes') == 1):
            raise ValueError('ScenarioParams.oncoming_lane must differ from ego_lane')
        if p.lane_changes and not top:
            raise ValueError('ScenarioParams.oncoming_lane must be the leftmost lane (-1) '
                             'with lane_changes')
    _check_fit(p)


def _check_fit(p):
    """Reject counts of cars that cannot be placed at their spacing, naming the field."""
    lo, hi = p.low, p.high
    onc_lanes = 1 if hi('n_oncoming') > 0 else 0
    lanes = max(1, min(lo('slow_lanes'), lo('n_lanes') - onc_lanes))
    per_lane = math.ceil(hi('n_slow') / lanes)
    span = lo('init_range_m') - hi('init_min_gap_m')
    if span < max(per_lane - 1, 0) * hi('slow_min_spacing_m'):
        raise ValueError(f'ScenarioParams.init_range_m is too short for n_slow = '
                         f'{hi("n_slow")} cars ({per_lane} in a lane) at slow_min_spacing_m = '
                         f'{hi("slow_min_spacing_m"):g} m apart beyond init_min_gap_m '
                         f'(init_range_m - init_min_gap_m = {span:g} m)')
    span = lo('oncoming_range_max_m') - hi('oncoming_range_min_m')
    if span < max(hi('n_oncoming') - 1, 0) * hi('oncoming_min_spacing_m'):
        raise ValueError(f'ScenarioParams.oncoming_range_max_m is too short for n_oncoming = '
                         f'{hi("n_oncoming")} cars at oncoming_min_spacing_m = '
                         f'{hi("oncoming_min_spacing_m"):g} m apart (oncoming_range_max_m - '
                         f'oncoming_range_min_m = {span:g} m)')


def _check_mixture(p):
    """A mixture's variants: plain scenarios sharing the common fields, weights that fit."""
    for k, v in enumerate(p.variants):
        if not isinstance(v, ScenarioParams):
            raise ValueError(f'ScenarioParams.variants[{k}] must be a ScenarioParams, '
                             f'got {type(v).__name__}')
        if v.variants:
            raise ValueError(f'ScenarioParams.variants[{k}] has variants of its own')
    weights = p.variant_weights
    if weights and (len(weights) != len(p.variants)
                    or not all(math.isfinite(w) and w >= 0 for w in weights)
                    or sum(weights) <= 0):
        raise ValueError('ScenarioParams.variant_weights must be one non-negative weight per '
                         'variant, not all 0')
    if not 0 <= p.ego_lane < p.low('n_lanes'):
        raise ValueError('ScenarioParams.ego_lane must be in [0, n_lanes) of every variant')


_HIGHWAY = dict(n_lanes=(3, 4), n_slow=(6, 12), slow_lanes=4, slow_v_min_mps=70.0 * KMH,
                slow_v_max_mps=100.0 * KMH, init_range_m=400.0, init_min_gap_m=40.0,
                slow_min_spacing_m=25.0, ego_v0_mps=(90.0 * KMH, 120.0 * KMH),
                goal_distance_m=1800.0, lane_changes=True, oncoming_lane=-1)

_MIXED_OVERTAKE = dict(n_slow=(1, 4), slow_v_min_mps=55.0 * KMH, slow_v_max_mps=90.0 * KMH,
                       init_range_m=(250.0, 400.0), ego_v0_mps=(100.0 * KMH, 120.0 * KMH))

SCENARIOS = {
    'overtake': ScenarioParams(name='overtake'),
    'oncoming': ScenarioParams(name='oncoming', n_oncoming=2),
    'highway': ScenarioParams(name='highway', **_HIGHWAY),
    'mixed': ScenarioParams(name='mixed', n_lanes=(2, 4), variants=(
        # Overtaking needs a lane to overtake in: these cars never change lanes, so slow cars
        # side by side in every lane would be a wall that nothing in the episode opens.
        ScenarioParams(name='overtake_2', n_lanes=2, **_MIXED_OVERTAKE),
        ScenarioParams(name='overtake_3', n_lanes=3, slow_lanes=(1, 2), **_MIXED_OVERTAKE),
        ScenarioParams(name='oncoming', n_lanes=(2, 3), n_slow=(1, 3), n_oncoming=(1, 4),
                       oncoming_lane=-1, slow_v_min_mps=55.0 * KMH, slow_v_max_mps=90.0 * KMH,
                       init_range_m=(250.0, 350.0), oncoming_range_max_m=(1800.0, 2200.0),
                       oncoming_min_spacing_m=(300.0, 450.0),
                       oncoming_v_max_mps=(84.0 * KMH, 100.0 * KMH)),
        # Highway traffic of 2-3 cars per lane within the 400 m: denser roads leave no driver
        # a way to beat the flow to the goal (the named ``highway`` keeps 3 lanes of 12 cars).
        ScenarioParams(name='highway_3', **{**_HIGHWAY, 'n_lanes': 3, 'n_slow': (6, 8)}),
        ScenarioParams(name='highway_4', **{**_HIGHWAY, 'n_lanes': 4, 'n_slow': (8, 12)}),
    ), variant_weights=(1.0, 1.0, 2.0, 1.0, 1.0)),
}
"""The built-in scenarios by name: the paper's two, ``highway`` and the ``mixed`` mixture."""


def scenario_from_dict(values, base):
    """``base`` (a ScenarioParams) with the fields of ``values`` (plain YAML values) applied.

    Lists become ranges; ``variants`` is a list of mappings, each with an optional ``base``
    (a scenario name, default: the mixture's base) and fields to change. Unknown fields
    raise ValueError naming them.
    """
    known = {f.name for f in fields(ScenarioParams)}
    changes = {}
    for key, value in (values or {}).items():
        if key not in known:
            raise ValueError(f'unknown ScenarioParams field {key!r}')
        if key == 'variants':
            value = tuple(_variant(k, v, base) for k, v in enumerate(value or ()))
        elif isinstance(value, list):
            value = tuple(value)
        changes[key] = value
    return replace(base, **changes)


def _variant(k, values, base):
    if isinstance(values, ScenarioParams):
        return values
    if not isinstance(values, dict):
        raise ValueError(f'ScenarioParams.variants[{k}] must be a mapping of fields')
    values = dict(values)
    name = values.pop('base', None)
    start = SCENARIOS[_known(name)] if name else replace(base, variants=(), variant_weights=())
    return scenario_from_dict(values, start)


def _known(name):
    if name not in SCENARIOS:
        raise ValueError(f'unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}')
    return name


def get_scenario(name, **overrides):
    """Return the built-in scenario ``name`` with ``overrides`` applied (field names checked).

    Overrides may give ranges (2-item lists or tuples) and ``variants`` (see
    :func:`scenario_from_dict`).
    """
    return scenario_from_dict(overrides, SCENARIOS[_known(name)])
