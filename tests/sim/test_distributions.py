"""Scenarios as distributions: ranges drawn per episode, mixtures, fixed configuration sets."""

import numpy as np
import pytest

from highway_common.scenarios import KMH, SCENARIOS, get_scenario
from highway_common.world import (EGO_VX, EGO_X, EGO_Y, NO_GOAL, VEH_TARGET_Y, VEH_VX, VEH_X,
                                  VEH_Y, EpisodeStatus)
from highway_gym.envs import HighwayCore
from highway_gym.observations import ObservationParams
from sim_node.sampling import sample_vehicles
from sim_node.simulator import HighwaySim

RANGES = {'n_lanes': (2, 4), 'n_slow': (0, 6), 'slow_lanes': (1, 3), 'n_oncoming': (0, 3),
          'oncoming_lane': -1, 'ego_v0_mps': (25.0, 33.0), 'init_range_m': (250.0, 400.0),
          'slow_v_min_mps': (15.0, 17.0), 'slow_v_max_mps': (20.0, 23.0),
          'oncoming_min_spacing_m': (300.0, 400.0), 'goal_distance_m': (0.0, 1600.0)}


def test_every_draw_lies_in_its_ranges_and_every_integer_value_occurs():
    p = get_scenario('overtake', **RANGES)
    lanes, slow, onc = set(), set(), set()
    for k in range(600):
        x, y, v, _, present, road = sample_vehicles(11, k, p)
        n_lanes, ego_v0, goal = int(road[0]), road[1], road[2]
        lanes.add(n_lanes)
        same = present & (v >= 0)
        other = present & (v < 0)
        slow.add(int(same.sum()))
        onc.add(int(other.sum()))
        assert 2 <= n_lanes <= 4 and 25.0 <= ego_v0 <= 33.0
        assert goal == NO_GOAL or 0.0 < goal <= 1600.0
        # Slow cars ahead within the initiation range, in same-direction lanes of the road.
        assert np.all((x[same] >= p.init_min_gap_m) & (x[same] <= 400.0))
        assert np.all((v[same] >= 15.0) & (v[same] <= 23.0))
        lane_of = np.floor(y / p.lane_width_m).astype(int)
        assert np.all((lane_of[present] >= 0) & (lane_of[present] < n_lanes))
        if other.any():                       # oncoming in the leftmost lane, never a slow car
            assert np.all(lane_of[other] == n_lanes - 1)
            assert not np.any(lane_of[same] == n_lanes - 1)
        # Per lane, the slow cars keep their spacing.
        for lane in np.unique(lane_of[same]):
            xs = np.sort(x[same & (lane_of == lane)])
            assert np.all(np.diff(xs) >= p.slow_min_spacing_m - 1e-9)
        assert not np.any(x[~present]) and not np.any(v[~present])
    assert lanes == {2, 3, 4} and slow == set(range(7)) and onc == set(range(4))


def test_an_episode_is_the_same_whatever_the_batch_and_the_position():
    p = SCENARIOS['mixed']
    alone = HighwaySim(p, 1)
    alone.reset([0], [123])
    batch = HighwaySim(p, 7)
    batch.reset(np.arange(7), [5, 6, 7, 8, 9, 123, 1])
    for _ in range(3):                        # the next episodes of the seed too
        np.testing.assert_array_equal(alone.state.vehicles[0], batch.state.vehicles[5])
        np.testing.assert_array_equal(alone.state.present[0], batch.state.present[5])
        np.testing.assert_array_equal(alone.state.ego[0], batch.state.ego[5])
        assert alone.state.n_lanes[0] == batch.state.n_lanes[5]
        alone.reset([0])
        batch.reset([5])


def test_a_fixed_set_of_configurations_repeats_its_roads_with_new_traffic():
    p = SCENARIOS['mixed']
    one = [sample_vehicles(s, k, p, config_seeds=[77]) for s in range(3) for k in range(20)]
    counts = {(int(r[0]), int(pr.sum()), float(r[1])) for _, _, _, _, pr, r in one}
    assert len(counts) == 1                   # one configuration: same road, cars, ego speed
    assert len({tuple(x) for x, *_ in one}) > 50   # ... but new traffic each episode
    ten = {tuple(sample_vehicles(s, k, p, config_seeds=range(10))[5])
           for s in range(5) for k in range(60)}
    free = {tuple(sample_vehicles(s, k, p)[5]) for s in range(5) for k in range(60)}
    assert len(ten) <= 10 < len(free)


def test_the_paper_scenarios_draw_nothing_for_their_configuration():
    for name in ('overtake', 'oncoming'):
        p = SCENARIOS[name]
        a = sample_vehicles(5, 3, p)
        b = sample_vehicles(5, 3, p, config_seeds=[1, 2, 3])   # no range: nothing to draw
        for u, w in zip(a, b):
            np.testing.assert_array_equal(u, w)
        assert a[4].all() and a[5][0] == 2 and a[5][2] == NO_GOAL and a[5][3] == 0


@pytest.mark.parametrize('change, field', [
    ({'n_slow': (5, 3)}, 'ScenarioParams.n_slow: range low 5 > high 3'),
    ({'ego_v0_mps': [30.0, 20.0]}, 'ScenarioParams.ego_v0_mps: range low'),
    ({'n_slow': 12}, 'ScenarioParams.init_range_m is too short for n_slow = 12'),
    ({'n_oncoming': (0, 5)}, 'ScenarioParams.oncoming_range_max_m is too short'),
    ({'n_lanes': (1, 9)}, 'ScenarioParams.n_lanes'),
    ({'n_lanes': (2, 3, 4)}, r'ScenarioParams.n_lanes: a range is \(low, high\)'),
    ({'n_slow': (1.5, 3)}, 'ScenarioParams.n_slow must be an integer'),
    ({'vehicle_length_m': (4.0, 16.0)}, 'ScenarioParams.vehicle_length_m must be a single'),
    ({'lane_changes': True, 'n_oncoming': 1, 'oncoming_lane': 0, 'ego_lane': 1},
     'ScenarioParams.oncoming_lane must be the leftmost'),
    ({'slow_v_max_mps': (10.0, 30.0), 'slow_v_min_mps': 20.0}, 'ScenarioParams.slow_v_max_mps'),
    ({'variants': [{'n_slow': (2, 1)}]}, 'ScenarioParams.n_slow: range low 2 > high 1'),
    ({'variant_weights': (1.0,)}, None),
    ({'n_lane': 3}, "unknown ScenarioParams field 'n_lane'"),
])
def test_bad_scenarios_are_refused_naming_the_field(change, field):
    base = 'mixed' if 'variant_weights' in change else 'overtake'
    with pytest.raises(ValueError, match=field or 'ScenarioParams.variant_weights'):
        get_scenario(base, **change)


def test_the_variants_of_a_mixture_take_its_time_limit_and_road():
    p = get_scenario('mixed', max_duration_s=20.0, lane_width_m=3.0)
    assert {(v.max_duration_s, v.lane_width_m) for v in p.variants} == {(20.0, 3.0)}
    assert p.max_steps == 100 and p.variants[-1].name == 'highway_4'


@pytest.mark.parametrize('change, field', [
    ({'vehicle_capacity': 0}, 'ObservationParams.vehicle_capacity must be an integer >= 1'),
    ({'lane_capacity': -3}, 'ObservationParams.lane_capacity'),
])
def test_bad_capacities_are_refused_naming_the_field(change, field):
    with pytest.raises(ValueError, match=field):
        ObservationParams(**change)


def test_a_lane_capacity_below_the_scenarios_lanes_is_refused_for_training():
    with pytest.raises(ValueError, match='ObservationParams.lane_capacity=2 is below the '
                                         "scenario's 4 lanes"):
        HighwayCore(1, 'highway', 'grid', observation_params=ObservationParams(lane_capacity=2))
    # A policy of fewer lanes may still drive there (it sees and targets its own lanes).
    core = HighwayCore(1, 'highway', 'grid', observation_params=ObservationParams(
        lane_capacity=2), fewer_lanes_ok=True)
    assert core.obs_shape[1] == 2 and core.codec.n_actions == 11


def test_a_distance_goal_completes_the_episode_in_any_lane():
    p = get_scenario('highway', n_slow=0, n_lanes=3, ego_v0_mps=30.0, goal_distance_m=300.0)
    sim = HighwaySim(p, 1)
    steps = 0
    while True:
        status = sim.step(0.0)[0]
        steps += 1
        if status != EpisodeStatus.RUNNING:
            break
    assert status == EpisodeStatus.COMPLETED
    assert sim.state.ego[0, EGO_X] >= 300.0 and steps == int(np.ceil(300.0 / 30.0 / 0.2))


def test_lanes_an_episode_lacks_are_off_road_and_their_targets_infeasible():
    p = get_scenario('highway', n_lanes=(2, 4), n_slow=2)
    core = HighwayCore(64, scenario_params=p, observation='grid')
    core.reset(seeds=list(range(64)))
    lanes = core.sim.state.n_lanes
    assert set(lanes) == {2, 3, 4}
    obs = core.observe()
    for b in range(64):                       # rows past the road are occupied end to end
        assert np.all(obs[b, 0, lanes[b]:] == 1.0) and np.all(obs[b, 1, lanes[b]:] == 0.0)
        assert not np.any(np.all(obs[b, 0, :lanes[b]] == 1.0, axis=1))   # the road's are not
    target = core.codec.encode(2, 5)          # lane 2 exists on 3- and 4-lane roads only
    mask = core.action_mask()
    assert not np.any(mask[lanes < 3, target]) and np.any(mask[lanes >= 3, target])
    _, _, _, info = core.step(np.full(64, target))
    np.testing.assert_array_equal(info['infeasible'], lanes < 3)


def test_a_policy_of_k_slots_sees_the_k_nearest_cars():
    p = get_scenario('overtake', n_slow=5, init_range_m=400.0)
    k3 = HighwayCore(1, scenario_params=p, observation='full',
                     observation_params=ObservationParams(vehicle_capacity=3))
    assert k3.obs_shape == (3 * 4 + 5,)
    k3.reset(seeds=[4])
    obs = k3.observe()[0]
    st = k3.sim.state
    nearest = np.sort(np.abs(st.vehicles[0, :, VEH_X] - st.ego[0, EGO_X]))[:3]
    np.testing.assert_allclose(np.abs(obs[[1, 5, 9]]) * 150.0, nearest, rtol=1e-6)
    assert np.all(obs[[0, 4, 8]] == 1.0)
    k8 = HighwayCore(1, scenario_params=p, observation='full',
                     observation_params=ObservationParams(vehicle_capacity=8))
    k8.reset(seeds=[4])
    obs8 = k8.observe()[0]
    np.testing.assert_array_equal(obs8[:20], np.concatenate([obs[:12], obs8[12:20]]))
    assert not np.any(obs8[20:32])            # three absent slots, zero
    np.testing.assert_array_equal(obs8[32:], obs[12:])


def test_a_car_that_cuts_in_is_caught_by_the_swept_collision_check():
    p = get_scenario('highway', n_slow=1, n_lanes=3, ego_v0_mps=30.0, init_min_gap_m=0.0,
                     init_range_m=100.0)
    sim = HighwaySim(p, 1)
    st = sim.state
    w = p.lane_width_m
    st.vehicles[0, 0, [VEH_X, VEH_Y, VEH_VX]] = (2.0, 1.5 * w, 30.0)   # beside, in lane 1
    st.vehicles[0, 0, 3] = 30.0
    st.vehicles[0, 0, VEH_TARGET_Y] = 0.5 * w                          # cutting into lane 0
    ys, status = [], EpisodeStatus.RUNNING
    for _ in range(30):
        y_before = st.vehicles[0, 0, VEH_Y]
        status = sim.step(0.0)[0]
        ys.append(st.vehicles[0, 0, VEH_Y])
        assert abs(ys[-1] - y_before) <= sim.mobil_params.lateral_speed_mps * p.dt_s + 1e-9
        if status != EpisodeStatus.RUNNING:
            break
    assert status == EpisodeStatus.COLLISION
    # It hit while the car was still between the lanes: a swept hit, not a teleport.
    overlap = 0.5 * (p.vehicle_width_m + p.vehicle_width_m)
    assert ys[-1] - st.ego[0, EGO_Y] <= overlap + sim.mobil_params.lateral_speed_mps * 0.2
    assert ys[-1] > 0.5 * w + 0.1


def test_highway_traffic_changes_lanes_continuously_and_stays_on_the_road():
    p = SCENARIOS['highway']
    sim = HighwaySim(p, 32)
    sim.reset(np.arange(32), list(range(32)))
    changes = 0
    lat = sim.mobil_params.lateral_speed_mps
    for _ in range(200):
        y0 = sim.state.vehicles[:, :, VEH_Y].copy()
        target0 = sim.state.vehicles[:, :, VEH_TARGET_Y].copy()
        sim.step(np.zeros(32))
        y1 = sim.state.vehicles[:, :, VEH_Y]
        present = sim.state.present
        assert np.all(np.abs(y1 - y0)[present] <= lat * p.dt_s + 1e-9)
        road = sim.state.n_lanes[:, None] * p.lane_width_m
        assert np.all(((y1 > 0) & (y1 < road))[present])
        changes += int(np.sum((sim.state.vehicles[:, :, VEH_TARGET_Y] != target0) & present))
    assert changes > 50
    assert np.all(sim.state.ego[:, EGO_VX] >= 0.0) and np.all(sim.state.ego[:, EGO_Y] > 0)
    assert 60.0 * KMH <= p.low('slow_v_min_mps') and not np.any(
        sim.state.vehicles[:, :, VEH_VX][sim.state.present] < 0)
