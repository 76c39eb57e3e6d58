"""Core tests of the scenario parameters and of the initial state of an episode."""

import dataclasses
import math

import numpy as np
import pytest

from highway_common.scenarios import KMH, SCENARIOS, ScenarioParams, get_scenario
from highway_common.world import (EGO_AX, EGO_LENGTH, EGO_VX, EGO_VY, EGO_WIDTH, EGO_X, EGO_Y,
                                  VEH_COLUMNS, VEH_LENGTH, VEH_VDES, VEH_VX, VEH_WIDTH, VEH_X,
                                  VEH_Y, EpisodeStatus)
from sim_node.sampling import sample_vehicles
from sim_node.simulator import HighwaySim

N_EPISODES = 400
ONCOMING_CARS = 2
"""Oncoming cars of the built-in ``oncoming`` scenario (``SCENARIOS['oncoming']``)."""
SPACING_EPS_M = 1e-9


# -- parameters -----------------------------------------------------------------------------

@pytest.mark.parametrize('field, value', [
    ('n_lanes', 0), ('lane_width_m', 0.0), ('lane_width_m', -3.5), ('lane_width_m', math.nan),
    ('v_max_mps', 0.0), ('init_range_m', -1.0), ('vehicle_length_m', 0.0),
    ('vehicle_width_m', -2.0), ('max_duration_s', 0.0), ('dt_s', 0.0), ('dt_s', math.inf),
    ('substeps', 0), ('n_slow', -1), ('n_oncoming', -1), ('ego_v0_mps', -1.0),
    ('completion_margin_m', -0.1), ('completion_lateral_tol_m', -0.1),
    ('init_min_gap_m', -1.0), ('slow_min_spacing_m', -1.0), ('oncoming_min_spacing_m', -1.0),
    ('slow_v_min_mps', -1.0), ('oncoming_v_min_mps', -1.0), ('ego_lane', 2),
    ('ego_lane', -1), ('oncoming_lane', 2), ('slow_v_max_mps', 10.0),
    ('oncoming_v_max_mps', 10.0), ('init_range_m', 80.0), ('oncoming_range_max_m', 500.0),
    ('completion_margin_m', math.nan)])
def test_params_reject_bad_values_naming_the_field(field, value):
    overrides = {field: value}
    if field == 'oncoming_range_max_m':
        overrides['n_oncoming'] = 3           # 3 cars 200 m apart need 400 m beyond 250 m
    with pytest.raises(ValueError, match=f'ScenarioParams.{field}'):
        ScenarioParams(**overrides)


def test_params_derived_values():
    p = ScenarioParams()
    assert p.max_steps == 350                               # 70 s at 5 Hz
    assert p.road_width_m == 7.0
    np.testing.assert_allclose(p.lane_center_m([0, 1]), [1.75, 5.25])
    assert p.ego_v0_mps == pytest.approx(120.0 / 3.6)
    assert p.slow_v_max_mps == pytest.approx(84.0 / 3.6)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.n_slow = 3


def test_builtin_scenarios_vehicle_counts():
    overtake, oncoming = get_scenario('overtake'), get_scenario('oncoming')
    assert set(SCENARIOS) == {'overtake', 'oncoming', 'highway', 'mixed'}
    # Table I: 2 non-ego cars to overtake; the oncoming scenario adds its oncoming cars.
    assert (overtake.n_slow, overtake.n_oncoming, overtake.n_vehicles) == (2, 0, 2)
    assert (oncoming.n_slow, oncoming.n_oncoming) == (2, ONCOMING_CARS)
    assert oncoming.n_vehicles == 2 + ONCOMING_CARS
    assert overtake.name == 'overtake' and oncoming.name == 'oncoming'
    assert HighwaySim(oncoming).state.vehicles.shape == (1, 2 + ONCOMING_CARS, VEH_COLUMNS)


def test_get_scenario_overrides_and_errors():
    p = get_scenario('oncoming', n_oncoming=1, max_duration_s=30.0)
    assert (p.n_oncoming, p.max_steps, p.n_slow) == (1, 150, 2)
    assert SCENARIOS['oncoming'].n_oncoming == ONCOMING_CARS    # the built-in is unchanged
    with pytest.raises(ValueError, match='unknown scenario'):
        get_scenario('merge')
    with pytest.raises(ValueError, match="unknown ScenarioParams field 'n_cars'"):
        get_scenario('overtake', n_cars=3)
    with pytest.raises(ValueError, match='ScenarioParams.n_slow'):
        get_scenario('overtake', n_slow=-2)


# -- initial state --------------------------------------------------------------------------

@pytest.fixture(scope='module', params=['overtake', 'oncoming'])
def reset_batch(request):
    params = get_scenario(request.param)
    return params, HighwaySim(params, batch_size=N_EPISODES)


def test_initial_slow_cars(reset_batch):
    p, sim = reset_batch
    st = sim.state
    slow = st.vehicles[:, :p.n_slow]
    x = slow[:, :, VEH_X]
    assert np.all(x >= p.init_min_gap_m) and np.all(x <= p.init_range_m)
    assert np.all(np.diff(x, axis=1) >= p.slow_min_spacing_m - SPACING_EPS_M)
    assert np.all(slow[:, :, VEH_Y] == p.lane_center_m(p.ego_lane))
    v = slow[:, :, VEH_VX]
    assert np.all(v >= 60.0 * KMH) and np.all(v <= 84.0 * KMH)
    assert np.array_equal(slow[:, :, VEH_VDES], v)          # they start at their desired speed
    # The draws really spread over the ranges (not a constant placement).
    assert x[:, 0].min() < p.init_min_gap_m + 20.0 and x[:, -1].max() > p.init_range_m - 20.0
    assert v.min() < 62.0 * KMH and v.max() > 82.0 * KMH


def test_initial_oncoming_cars(reset_batch):
    p, sim = reset_batch
    onc = sim.state.vehicles[:, p.n_slow:]
    assert onc.shape[1] == p.n_oncoming
    if p.n_oncoming == 0:
        return
    x = onc[:, :, VEH_X]
    assert np.all(x >= p.oncoming_range_min_m) and np.all(x <= p.oncoming_range_max_m)
    assert np.all(np.diff(x, axis=1) >= p.oncoming_min_spacing_m - SPACING_EPS_M)
    assert np.all(onc[:, :, VEH_Y] == p.lane_center_m(p.oncoming_lane))
    v = onc[:, :, VEH_VX]
    assert np.all(v <= -p.oncoming_v_min_mps) and np.all(v >= -p.oncoming_v_max_mps)


def test_initial_ego_and_common_fields(reset_batch):
    p, sim = reset_batch
    st = sim.state
    assert np.all(st.ego[:, EGO_X] == 0.0)
    assert np.all(st.ego[:, EGO_Y] == 1.75)                 # lane 0
    np.testing.assert_allclose(st.ego[:, EGO_VX], 120.0 * KMH)
    assert np.all(st.ego[:, [EGO_VY, EGO_AX]] == 0.0)
    assert np.all(st.ego[:, EGO_LENGTH] == 5.0) and np.all(st.ego[:, EGO_WIDTH] == 2.0)
    assert np.all(st.vehicles[:, :, VEH_LENGTH] == 5.0)
    assert np.all(st.vehicles[:, :, VEH_WIDTH] == 2.0)
    assert st.present.all()
    assert np.all(st.step == 0) and np.all(sim.status == EpisodeStatus.RUNNING)
    assert np.all(st.target_y_m == 1.75)                    # lane-keeping path


def test_sample_vehicles_reproducible_and_ordered():
    p = get_scenario('oncoming')
    a = sample_vehicles(3, 0, p)
    b = sample_vehicles(3, 0, p)
    c = sample_vehicles(4, 0, p)
    d = sample_vehicles(3, 1, p)             # the next episode of the same seed
    for u, w in zip(a, b):
        assert np.array_equal(u, w)
    assert not np.array_equal(a[0], c[0])
    assert not np.array_equal(a[0], d[0])
    vx = a[2]
    assert np.all(vx[:p.n_slow] > 0) and np.all(vx[p.n_slow:] < 0)


def test_seeds_are_checked():
    p = get_scenario('overtake')
    for bad in (-1, 2 ** 63, 1.5):
        with pytest.raises(ValueError, match='seeds must be integers'):
            sample_vehicles(bad, 0, p)


def test_episode_draws_are_uniform_enough():
    # The counter-based stream: positions of the nearest slow car over 2000 episodes fill
    # their range without gaps or bias (mean of U[60, 270] ~ 130 for 2 cars 30 m apart).
    p = get_scenario('overtake')
    x = np.array([sample_vehicles(7, k, p)[0] for k in range(2000)])
    assert x[:, 0].min() < 62.0 and x[:, 1].max() > 298.0
    hist, _ = np.histogram(x[:, 1] - x[:, 0] - 30.0, bins=10, range=(0.0, 210.0))
    assert hist.min() > 0
    speeds = np.array([sample_vehicles(7, k, p)[2] for k in range(2000)]).ravel()
    assert abs(speeds.mean() - 0.5 * (p.slow_v_min_mps + p.slow_v_max_mps)) < 0.15


def test_tight_range_still_respected():
    """Cars packed at exactly the minimum spacing fit the range (boundary of the check)."""
    p = ScenarioParams(n_slow=5, init_min_gap_m=60.0, init_range_m=180.0,
                       slow_min_spacing_m=30.0)
    for seed in range(20):
        x = sample_vehicles(seed, 0, p)[0]
        np.testing.assert_allclose(x, [60.0, 90.0, 120.0, 150.0, 180.0])


@pytest.mark.parametrize('field, value', [('substeps', 1.5), ('n_slow', 1.5), ('n_lanes', True),
                                          ('ego_v0_mps', 40.0)])
def test_integer_fields_and_initial_speed_are_checked(field, value):
    with pytest.raises(ValueError, match=f'ScenarioParams.{field}'):
        ScenarioParams(**{field: value})
