"""The random initial state of an episode of a scenario (``highway_common.scenarios``).

Episode k of an environment seeded s is a pure function of (s, k), drawn from a
counter-based random stream in compiled code, so the same seed gives the same episodes
whatever the batch size and the position in the batch, and resetting many environments costs
no Python loop.
"""

import numpy as np

from highway_common.jit import kernel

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


@kernel
def sample_episode(seed, episode, args, x_m, y_m, vx_mps):
    """Draw the non-ego vehicles of episode ``episode`` of the stream ``seed`` into arrays.

    Relative to an ego at x = 0: first the slow cars in the ego's lane, then the oncoming cars
    (negative ``vx``) in the oncoming lane. ``args`` is :func:`sampling_args`. The draw is a
    pure function of (seed, episode): a counter-based stream, so any environment of any batch
    draws the same episode for the same pair.
    """
    (n_slow, n_onc, gap_min, init_range, slow_spacing, slow_v_min, slow_v_max, onc_min, onc_max,
     onc_spacing, onc_v_min, onc_v_max, ego_lane_y, onc_lane_y) = args
    state = _mix64(np.uint64(seed) * _GOLDEN + np.uint64(episode))
    state = _spaced_uniform(state, n_slow, gap_min, init_range, slow_spacing, x_m, 0)
    for i in range(n_slow):
        state, u = _uniform(state)
        vx_mps[i] = slow_v_min + u * (slow_v_max - slow_v_min)
        y_m[i] = ego_lane_y
    state = _spaced_uniform(state, n_onc, onc_min, onc_max, onc_spacing, x_m, n_slow)
    for i in range(n_slow, n_slow + n_onc):
        state, u = _uniform(state)
        vx_mps[i] = -(onc_v_min + u * (onc_v_max - onc_v_min))
        y_m[i] = onc_lane_y


def sampling_args(params):
    """The scenario values :func:`sample_episode` needs, as a tuple."""
    p = params
    return (int(p.n_slow), int(p.n_oncoming), float(p.init_min_gap_m), float(p.init_range_m),
            float(p.slow_min_spacing_m), float(p.slow_v_min_mps), float(p.slow_v_max_mps),
            float(p.oncoming_range_min_m), float(p.oncoming_range_max_m),
            float(p.oncoming_min_spacing_m), float(p.oncoming_v_min_mps),
            float(p.oncoming_v_max_mps), float(p.lane_center_m(p.ego_lane)),
            float(p.lane_center_m(p.oncoming_lane)))


def check_seed(seed):
    """Return ``seed`` as an int in [0, MAX_SEED], or raise ValueError."""
    if isinstance(seed, (bool, np.bool_)) or int(seed) != seed or not 0 <= seed <= MAX_SEED:
        raise ValueError(f'seeds must be integers in [0, 2**63), got {seed!r}')
    return int(seed)


def sample_vehicles(seed, episode, params):
    """Draw the non-ego vehicles of one episode relative to an ego at x = 0.

    Returns ``(x_m, y_m, vx_mps, v_desired_mps)``, each of shape (n_vehicles,): first the slow
    cars in the ego's lane, then the oncoming cars (negative ``vx``) in the oncoming lane.
    """
    n = params.n_vehicles
    x, y, v = np.zeros(n), np.zeros(n), np.zeros(n)
    sample_episode(check_seed(seed), int(episode), sampling_args(params), x, y, v)
    return x, y, v, v.copy()
