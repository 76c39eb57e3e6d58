"""The random initial state of an episode of a scenario (``highway_common.scenarios``).

Episode k of an environment seeded s is a pure function of (s, k), drawn from a
counter-based random stream in compiled code, so the same seed gives the same episodes
whatever the batch size and the position in the batch, and resetting many environments costs
no Python loop. A scenario with ranges or variants first draws the episode's configuration
(lanes, counts, speed bounds, ...) from a second stream keyed by a configuration seed, then
the traffic from (s, k) as before; a fixed set of configuration seeds makes a training set
of N configurations.
"""

import math

import numpy as np

from highway_common.jit import kernel
from highway_common.scenarios import RANGE_FIELDS

MAX_SEED = 2 ** 63 - 1
"""Largest accepted episode seed."""

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


@kernel
def _mix64(z):
    """SplitMix64's finaliser: a bijective 64-bit hash."""
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@kernel
def _uniform(state):
    """Advance a SplitMix64 stream; return (state, a float uniform in [0, 1))."""
    state = state + _GOLDEN
    return state, float(_mix64(state) >> np.uint64(11)) * (1.0 / 9007199254740992.0)


@kernel
def _spaced_uniform(state, n, low, high, spacing, out, offset):
    """Draw ``n`` sorted positions in [low, high], at least ``spacing`` apart, uniformly.

    Uniform over such configurations: sort n uniforms in the free length, then add i * spacing.
    """
    free = (high - low) - (n - 1) * spacing
    for i in range(n):
        state, u = _uniform(state)
        value = u * free
        j = offset + i
        while j > offset and out[j - 1] > value:       # insertion sort, n is small
            out[j] = out[j - 1]
            j -= 1
        out[j] = value
    for i in range(n):
        out[offset + i] += low + i * spacing
    return state


CONFIG_FIELDS = RANGE_FIELDS + ('oncoming_lane', 'lane_changes')
"""Columns of a drawn configuration (:func:`draw_config`): the range fields, then the
variant's oncoming lane and lane-change switch."""
(CFG_LANES, CFG_EGO_V0, CFG_SLOW, CFG_SLOW_LANES, CFG_SLOW_VMIN, CFG_SLOW_VMAX, CFG_RANGE,
 CFG_GAP, CFG_SLOW_SPACING, CFG_ONC, CFG_ONC_VMIN, CFG_ONC_VMAX, CFG_ONC_MIN, CFG_ONC_MAX,
 CFG_ONC_SPACING, CFG_GOAL, CFG_ONC_LANE, CFG_LANE_CHANGES) = range(len(CONFIG_FIELDS))

ROAD_COLUMNS = 4
"""Columns of an episode's road (:func:`sample_episode`): lanes, ego speed [m/s], goal x [m]
(+inf: none) and the lanes lane-changing cars may use (0: lane changes off)."""

_CONFIG_SALT = np.uint64(0xD1B54A32D192ED03)


def distribution_table(params):
    """``(table (V, F, 3), cumulative weights (V,))`` of a scenario for :func:`draw_config`.

    Row v is variant v (a scenario without variants has one), column f the field
    ``CONFIG_FIELDS[f]`` as (low, high, integer?).
    """
    variants = params.variants or (params,)
    table = np.zeros((len(variants), len(CONFIG_FIELDS), 3))
    for v, variant in enumerate(variants):
        for f, name in enumerate(CONFIG_FIELDS):
            value = getattr(variant, name)
            low, high = value if isinstance(value, tuple) else (value, value)
            table[v, f] = (float(low), float(high), float(not isinstance(low, float)))
    weights = np.asarray(params.variant_weights or [1.0] * len(variants), dtype=np.float64)
    return table, np.cumsum(weights / weights.sum())


@kernel
def config_seed_of(seed, episode, config_seeds):
    """The configuration seed of episode ``episode`` of stream ``seed``.

    With no ``config_seeds`` (an int64 array) every episode has its own configuration (from
    a stream apart from the traffic's); else the episode uses one of them, picked by a hash
    of (seed, episode): training on a fixed set of N configurations.
    """
    z = _mix64(_mix64(np.uint64(seed) * _GOLDEN + np.uint64(episode)) + _CONFIG_SALT)
    if config_seeds.shape[0] == 0:
        return z
    return np.uint64(config_seeds[int(z % np.uint64(config_seeds.shape[0]))])


@kernel
def draw_config(config_seed, table, cum_weights, cfg):
    """Draw the configuration of ``config_seed`` into ``cfg`` (F,); return the variant index.

    A fixed field draws nothing, so a scenario without ranges and variants consumes no
    random numbers here.
    """
    state = _mix64(np.uint64(config_seed) ^ _CONFIG_SALT)
    v = 0
    if table.shape[0] > 1:
        state, u = _uniform(state)
        while v < table.shape[0] - 1 and u >= cum_weights[v]:
            v += 1
    for f in range(table.shape[1]):
        low, high, integer = table[v, f, 0], table[v, f, 1], table[v, f, 2]
        if high > low:
            state, u = _uniform(state)
            if integer:
                cfg[f] = min(low + math.floor(u * (high - low + 1.0)), high)
            else:
                cfg[f] = low + u * (high - low)
        else:
            cfg[f] = low
    return v


@kernel
def _slow_lane(k, ego_lane, n_lanes, onc_lane):
    """Lane of the k-th lane of the slow cars: the ego's, then leftwards, wrapping around."""
    lane = ego_lane
    found = 0
    for step in range(2 * n_lanes):
        lane = (ego_lane + step) % n_lanes
        if lane == onc_lane:
            continue
        if found == k:
            return lane
        found += 1
    return ego_lane


@kernel
def sample_episode(seed, episode, cfg, ego_lane, lane_w, x_m, y_m, vx_mps, present, road):
    """Draw the non-ego vehicles of episode ``episode`` of ``seed`` in configuration ``cfg``.

    Relative to an ego at x = 0: first the slow cars lane by lane, then the oncoming cars
    (negative ``vx``) in the oncoming lane; slots past them are absent. Writes the episode's
    road into ``road`` (ROAD_COLUMNS,). The draw is a pure function of (seed, episode, cfg):
    a counter-based stream, so any environment of any batch draws the same episode for the
    same pair; with one slow-car lane the draws are those of the paper's scenarios.
    """
    n_lanes = int(cfg[CFG_LANES])
    n_slow, n_onc = int(cfg[CFG_SLOW]), int(cfg[CFG_ONC])
    onc_lane = int(cfg[CFG_ONC_LANE])
    if onc_lane < 0:
        onc_lane = n_lanes - 1
    if n_onc == 0:
        onc_lane = -1
    same_lanes = n_lanes - (1 if onc_lane >= 0 else 0)
    k_lanes = max(1, min(int(cfg[CFG_SLOW_LANES]), same_lanes))
    state = _mix64(np.uint64(seed) * _GOLDEN + np.uint64(episode))
    offset = 0
    if k_lanes > 1:
        state, u = _uniform(state)
        offset = int(u * k_lanes)
    slot = 0
    for k in range(k_lanes):
        count = 0
        for i in range(n_slow):
            if (i + offset) % k_lanes == k:
                count += 1
        state = _spaced_uniform(state, count, cfg[CFG_GAP], cfg[CFG_RANGE],
                                cfg[CFG_SLOW_SPACING], x_m, slot)
        lane_y = (_slow_lane(k, ego_lane, n_lanes, onc_lane) + 0.5) * lane_w
        for i in range(slot, slot + count):
            y_m[i] = lane_y
        slot += count
    v_min, v_max = cfg[CFG_SLOW_VMIN], cfg[CFG_SLOW_VMAX]
    for i in range(n_slow):
        state, u = _uniform(state)
        vx_mps[i] = v_min + u * (v_max - v_min)
    state = _spaced_uniform(state, n_onc, cfg[CFG_ONC_MIN], cfg[CFG_ONC_MAX],
                            cfg[CFG_ONC_SPACING], x_m, n_slow)
    v_min, v_max = cfg[CFG_ONC_VMIN], cfg[CFG_ONC_VMAX]
    for i in range(n_slow, n_slow + n_onc):
        state, u = _uniform(state)
        vx_mps[i] = -(v_min + u * (v_max - v_min))
        y_m[i] = (onc_lane + 0.5) * lane_w
    for i in range(x_m.shape[0]):
        present[i] = i < n_slow + n_onc
        if not present[i]:
            x_m[i] = 0.0
            y_m[i] = 0.0
            vx_mps[i] = 0.0
    road[0] = n_lanes
    road[1] = cfg[CFG_EGO_V0]
    road[2] = cfg[CFG_GOAL] if cfg[CFG_GOAL] > 0.0 else np.inf
    road[3] = same_lanes if cfg[CFG_LANE_CHANGES] > 0.0 else 0


def check_seed(seed):
    """Return ``seed`` as an int in [0, MAX_SEED], or raise ValueError."""
    if isinstance(seed, (bool, np.bool_)) or int(seed) != seed or not 0 <= seed <= MAX_SEED:
        raise ValueError(f'seeds must be integers in [0, 2**63), got {seed!r}')
    return int(seed)


def sample_vehicles(seed, episode, params, config_seeds=()):
    """Draw the non-ego vehicles of one episode relative to an ego at x = 0.

    Returns ``(x_m, y_m, vx_mps, v_desired_mps, present, road)``: (n_vehicles,) arrays (slow
    cars first, then the oncoming cars with negative ``vx``; absent slots zero) and the
    episode's road (ROAD_COLUMNS,).
    """
    n = params.n_vehicles
    x, y, v = np.zeros(n), np.zeros(n), np.zeros(n)
    present = np.zeros(n, dtype=np.bool_)
    road = np.zeros(ROAD_COLUMNS)
    table, weights = distribution_table(params)
    cfg = np.zeros(len(CONFIG_FIELDS))
    seeds = np.asarray(config_seeds, dtype=np.int64).reshape(-1)
    seed = check_seed(seed)
    draw_config(np.uint64(config_seed_of(seed, int(episode), seeds)), table, weights, cfg)
    sample_episode(seed, int(episode), cfg, int(params.ego_lane), float(params.lane_width_m),
                   x, y, v, present, road)
    return x, y, v, v.copy(), present, road
