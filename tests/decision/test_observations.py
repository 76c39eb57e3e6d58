"""Observations on hand-made scenes: shapes, contents, the 150 m view, the grid."""

import numpy as np
import pytest

from highway_common.world import (EGO_LENGTH, EGO_VX, EGO_VY, EGO_WIDTH, EGO_X, EGO_Y, VEH_LENGTH,
                                  VEH_VDES, VEH_VX, VEH_WIDTH, VEH_X, VEH_Y, WorldState)
from highway_gym.observations import EGO_FEATURES, VEHICLE_FEATURES, ObservationParams, observe

LANE_W = 3.5
V_MAX = 120.0 / 3.6


def scene(cars, ego_x=100.0, ego_y=1.75, ego_v=30.0, ego_vy=0.0, target=(200.0, 1.75)):
    """One world: ego plus cars given as (x, y, vx); absent slots are padding."""
    world = WorldState.empty(1, max(len(cars), 1) + 1)
    world.ego[0, [EGO_X, EGO_Y, EGO_VX, EGO_VY, EGO_LENGTH, EGO_WIDTH]] = (
        ego_x, ego_y, ego_v, ego_vy, 5.0, 2.0)
    for j, (x, y, v) in enumerate(cars):
        world.vehicles[0, j, [VEH_X, VEH_Y, VEH_VX, VEH_VDES, VEH_LENGTH, VEH_WIDTH]] = (
            x, y, v, abs(v), 5.0, 2.0)
        world.present[0, j] = True
    world.target_x_m[0], world.target_y_m[0] = target
    return world


def obs_of(world, kind, **kw):
    return observe(world, ObservationParams(kind=kind, **kw), 2, LANE_W, 0)[0]


def test_list_shapes_and_features():
    world = scene([(250.0, 1.75, 20.0), (130.0, 5.25, -22.0)])
    obs = obs_of(world, 'full')
    n = world.n_vehicles
    assert obs.shape == (n * VEHICLE_FEATURES + EGO_FEATURES,) and obs.dtype == np.float32
    rows = obs[:n * VEHICLE_FEATURES].reshape(n, VEHICLE_FEATURES)
    # Nearest first: the oncoming car 30 m ahead, then the slow car 150 m ahead, then padding.
    np.testing.assert_allclose(rows[0], [1.0, 30.0 / 150.0, 3.5 / LANE_W, (-22.0 - 30.0) / V_MAX],
                               rtol=1e-6)
    np.testing.assert_allclose(rows[1], [1.0, 150.0 / 150.0, 0.0, (20.0 - 30.0) / V_MAX],
                               rtol=1e-6)
    np.testing.assert_array_equal(rows[2], 0.0)
    ego = obs[n * VEHICLE_FEATURES:]
    np.testing.assert_allclose(ego, [0.0, 0.0, 30.0 / V_MAX, 100.0 / 150.0, 0.0], rtol=1e-6)


def test_oncoming_last_keeps_one_kind_of_car_per_slot():
    # An oncoming car 30 m ahead, slow cars 150 m ahead and 20 m behind, an oncoming car
    # 400 m ahead (out of the limited view).
    cars = [(130.0, 5.25, -22.0), (250.0, 1.75, 20.0), (80.0, 1.75, 22.0), (500.0, 5.25, -20.0)]
    world = scene(cars)
    rows = obs_of(world, 'full', oncoming_last=True)[:4 * VEHICLE_FEATURES].reshape(4, -1)
    np.testing.assert_allclose(rows[:, 1] * 150.0, [-20.0, 150.0, 30.0, 400.0], rtol=1e-6)
    nearest = obs_of(world, 'full')[:4 * VEHICLE_FEATURES].reshape(4, -1)
    np.testing.assert_allclose(nearest[:, 1] * 150.0, [-20.0, 30.0, 150.0, 400.0], rtol=1e-6)
    # The limited view drops the far car; unseen slots stay at the end.
    rows = obs_of(world, 'limited', oncoming_last=True)[:4 * VEHICLE_FEATURES].reshape(4, -1)
    np.testing.assert_allclose(rows[:3, 1] * 150.0, [-20.0, 150.0, 30.0], rtol=1e-6)
    np.testing.assert_array_equal(rows[3], 0.0)


def test_lanes_layout_gives_each_lane_its_own_slots_nearest_first():
    # Lane 0: cars 30 m behind, 60 m and 10 m ahead (the lane's two nearest fit); lane 1: an
    # oncoming car 400 m ahead; lane 2: a car changing lanes whose y is still in lane 2;
    # lane 3 (another lane of the capacity): none.
    cars = [(70.0, 1.75, 25.0), (160.0, 1.75, 20.0), (110.0, 1.75, 28.0), (500.0, 5.25, -20.0),
            (140.0, 7.2, 30.0)]
    world = scene(cars)
    obs = obs_of(world, 'full', list_layout='lanes', vehicle_capacity=8, lane_capacity=4,
                 road_features=True)
    assert obs.shape == (8 * VEHICLE_FEATURES + EGO_FEATURES + 2,)
    rows = obs[:8 * VEHICLE_FEATURES].reshape(4, 2, VEHICLE_FEATURES)   # lane, rank, feature
    np.testing.assert_allclose(rows[0, :, 1] * 150.0, [10.0, -30.0], rtol=1e-6)
    np.testing.assert_allclose(rows[1, 0], [1.0, 400.0 / 150.0, 1.0, -50.0 / V_MAX], rtol=1e-6)
    np.testing.assert_allclose(rows[2, 0], [1.0, 40.0 / 150.0, (7.2 - 1.75) / LANE_W, 0.0],
                               rtol=1e-6)
    np.testing.assert_array_equal(rows[1, 1], 0.0)
    np.testing.assert_array_equal(rows[2, 1], 0.0)
    np.testing.assert_array_equal(rows[3], 0.0)
    # The same features as the nearest-first list, for the cars both show.
    nearest = obs_of(world, 'full', vehicle_capacity=8, lane_capacity=4, road_features=True)
    flat = {tuple(r) for r in nearest[:8 * VEHICLE_FEATURES].reshape(8, -1) if r[0]}
    assert {tuple(r) for r in rows.reshape(8, -1) if r[0]} <= flat
    np.testing.assert_array_equal(obs[8 * VEHICLE_FEATURES:], nearest[8 * VEHICLE_FEATURES:])
    # The limited view drops the far oncoming car from its lane's slots.
    limited = obs_of(world, 'limited', list_layout='lanes', vehicle_capacity=8,
                     lane_capacity=4)[:8 * VEHICLE_FEATURES].reshape(4, 2, -1)
    np.testing.assert_array_equal(limited[1], 0.0)
    np.testing.assert_array_equal(limited[[0, 2]], rows[[0, 2]])


def test_lanes_layout_with_the_scenario_capacity_and_bad_values():
    params = ObservationParams(list_layout='lanes').resolved(n_vehicles=7, n_lanes=3)
    assert (params.vehicle_capacity, params.lane_capacity) == (9, 3)    # whole lanes
    with pytest.raises(ValueError, match='vehicle_capacity=10 must be a multiple of '
                                         'lane_capacity=4'):
        ObservationParams(list_layout='lanes', vehicle_capacity=10, lane_capacity=4)
    with pytest.raises(ValueError, match='list_layout must be one of'):
        ObservationParams(list_layout='by_lane')


def test_time_block_shows_the_time_and_the_distance_left():
    world = scene([(250.0, 1.75, 20.0)])
    world.step[0] = 90
    plain = obs_of(world, 'full', road_features=True)
    with pytest.raises(ValueError, match='time_features needs the time_limit'):
        obs_of(world, 'full', time_features=True)
    params = ObservationParams(kind='full', road_features=True, time_features=True)
    no_goal = observe(world, params, 2, LANE_W, 0, time_limit=(350, 0.2))[0]
    np.testing.assert_array_equal(no_goal[:-3], plain)          # appended after the road block
    np.testing.assert_allclose(no_goal[-3:], [260 / 350, 0.0, 0.0], rtol=1e-6)
    world.goal_x_m[0] = 1900.0                                    # 1,800 m ahead of the ego
    goal = observe(world, params, 2, LANE_W, 0, time_limit=(350, 0.2))[0]
    np.testing.assert_allclose(goal[-3:], [260 / 350, 1.0, 1800.0 / (V_MAX * 0.2 * 350)],
                               rtol=1e-6)
    world.step[0], world.ego[0, EGO_X] = 400, 2000.0            # past the limit and the goal
    late = observe(world, params, 2, LANE_W, 0, time_limit=(350, 0.2))[0]
    np.testing.assert_array_equal(late[-3:], [0.0, 1.0, 0.0])


def test_the_environment_counts_the_time_block_down():
    from highway_gym.envs import HighwayVecEnv
    env = HighwayVecEnv(2, 'highway', 'full', observation_params=ObservationParams(
        road_features=True, time_features=True))
    obs, _ = env.reset(seed=[0, 1])
    steps = env.core.scenario.max_steps
    np.testing.assert_allclose(obs[:, -3], 1.0)
    np.testing.assert_array_equal(obs[:, -2], 1.0)               # highway: a distance goal
    keep = np.full(2, env.core.codec.keep_action)
    for _ in range(3):
        obs, *_ = env.step(keep)
    np.testing.assert_allclose(obs[:, -3], 1.0 - 3 / steps, rtol=1e-6)


def test_far_log_keeps_near_distances_and_compresses_far_ones():
    # Cars 30 m, 150 m (the edge), 400 m ahead and 1,650 m behind the ego.
    world = scene([(130.0, 5.25, -22.0), (250.0, 1.75, 20.0), (500.0, 1.75, 22.0),
                   (-1550.0, 1.75, 25.0)])
    linear = obs_of(world, 'full')[:4 * VEHICLE_FEATURES].reshape(4, -1)
    logged = obs_of(world, 'full', far_log=True)[:4 * VEHICLE_FEATURES].reshape(4, -1)
    np.testing.assert_allclose(linear[:, 1] * 150.0, [30.0, 150.0, 400.0, -1650.0], rtol=1e-6)
    d = linear[:, 1]
    np.testing.assert_allclose(logged[:, 1], [d[0], 1.0, 1.0 + np.log(d[2]),
                                              -1.0 - np.log(-d[3])], rtol=1e-6)
    np.testing.assert_array_equal(np.delete(logged, 1, axis=1), np.delete(linear, 1, axis=1))
    # Continuous at the edge, monotone beyond it.
    edge = [obs_of(scene([(100.0 + dx, 1.75, 20.0)]), 'full', far_log=True)[1]
            for dx in (149.99, 150.01, 300.0, 600.0)]
    assert abs(edge[1] - edge[0]) < 1e-3 and edge[1] < edge[2] < edge[3]


def test_ego_block_sees_the_lateral_state_and_target():
    world = scene([], ego_y=3.5, ego_vy=1.0, target=(160.0, 5.25))
    ego = obs_of(world, 'full')[-EGO_FEATURES:]
    np.testing.assert_allclose(ego, [(3.5 - 1.75) / LANE_W, 0.5, 30.0 / V_MAX, 60.0 / 150.0,
                                     (5.25 - 3.5) / LANE_W], rtol=1e-6)
    paper = obs_of(world, 'full', ego_features=False)
    assert paper.shape == (world.n_vehicles * VEHICLE_FEATURES,)


@pytest.mark.parametrize('dx, seen', [(150.0, True), (151.0, False), (-150.0, True),
                                      (-151.0, False)])
def test_limited_view_range(dx, seen):
    world = scene([(100.0 + dx, 1.75, 20.0)])
    limited = obs_of(world, 'limited')
    assert bool(limited[0]) == seen
    full = obs_of(world, 'full')
    assert full[0] == 1.0                     # the full list sees every car
    if not seen:
        np.testing.assert_array_equal(limited[:VEHICLE_FEATURES * world.n_vehicles], 0.0)


def test_grid_layers():
    params = ObservationParams(kind='grid')
    world = scene([(112.0, 5.25, 20.0), (40.0, 1.75, 25.0), (300.0, 1.75, 20.0)])
    grid = observe(world, params, 2, LANE_W, 0)[0]
    cells = params.grid_cells
    assert grid.shape == (2, 2, cells) and cells == 61
    centre = cells // 2
    # Car 12 m ahead in lane 1, 5 m long: rear at 9.5 m, front at 14.5 m -> cells +2 and +3.
    occupied = np.flatnonzero(grid[0, 1] > 0) - centre
    np.testing.assert_array_equal(occupied, [2, 3])
    np.testing.assert_allclose(grid[1, 1, centre + 2], (20.0 - 30.0) / V_MAX, rtol=1e-6)
    # Car 60 m behind in lane 0: rear at -62.5 m, front at -57.5 m -> cells -12 and -11.
    behind = np.flatnonzero(grid[0, 0] > 0) - centre
    np.testing.assert_array_equal(behind, [-12, -11])
    # The car 200 m ahead is beyond the 150 m view.
    assert grid[0, 0, centre + 1:].max() == 0.0
    # The ego marks its own lane (negative), centred in lane 0.
    assert grid[0, 0, centre] == -1.0 and grid[0, 1, centre] == 0.0


def test_grid_marks_an_ego_between_lanes_in_both():
    params = ObservationParams(kind='grid')
    grid = observe(scene([], ego_y=3.5), params, 2, LANE_W, 0)[0]
    centre = params.grid_cells // 2
    np.testing.assert_allclose(grid[0, :, centre], [-0.5, -0.5])


def test_bad_parameters_name_the_field():
    with pytest.raises(ValueError, match='kind'):
        ObservationParams(kind='camera')
    with pytest.raises(ValueError, match='view_range_m'):
        ObservationParams(view_range_m=0.0)


@pytest.mark.parametrize('kind, oncoming_last', [('full', False), ('limited', True)])
def test_the_order_cache_changes_no_observation(kind, oncoming_last):
    # Random worlds with cars level with each other (equal keys keep the slot order), from
    # caches holding random permutations, step after step; a bad cache is refused.
    rng = np.random.default_rng(4)
    params = ObservationParams(kind=kind, oncoming_last=oncoming_last)
    world = WorldState.empty(64, 12)
    order = np.stack([rng.permutation(12) for _ in range(64)])
    for _ in range(5):
        world.ego[:, [EGO_X, EGO_Y, EGO_VX, EGO_LENGTH, EGO_WIDTH]] = (100.0, 1.75, 30.0, 5.0,
                                                                      2.0)
        world.vehicles[:, :, VEH_X] = np.where(rng.random((64, 12)) < 0.4,
                                               100.0 + 20.0 * rng.integers(-10, 10, (64, 12)),
                                               rng.uniform(-200.0, 400.0, (64, 12)))
        world.vehicles[:, :, VEH_Y] = 1.75 + 3.5 * rng.integers(0, 2, (64, 12))
        world.vehicles[:, :, VEH_VX] = rng.choice([-20.0, 25.0], (64, 12))
        world.present[:] = rng.random((64, 12)) < 0.8
        want = observe(world, params, 2, LANE_W, 0)
        np.testing.assert_array_equal(observe(world, params, 2, LANE_W, 0, order=order), want)
        assert all(sorted(row) == list(range(12)) for row in order.tolist())
    with pytest.raises(ValueError, match='order must be int64 of shape'):
        observe(world, params, 2, LANE_W, 0, order=order[:, :5].copy())


@pytest.mark.parametrize('kind', ['full', 'limited', 'grid'])
def test_a_road_without_cars_has_one_empty_slot_and_steps(kind):
    from highway_common.scenarios import get_scenario
    from highway_gym.envs import HighwayVecEnv
    params = get_scenario('highway', n_slow=0)
    assert params.n_vehicles == 0
    assert ObservationParams(kind='full').resolved(0, 4).vehicle_capacity == 1
    env = HighwayVecEnv(3, 'highway', kind, scenario_params=params)
    obs, _ = env.reset(seed=0)
    for _ in range(5):
        obs, _, terminated, truncated, info = env.step([env.single_action_space.n - 1] * 3)
    assert obs.shape == (3, *env.single_observation_space.shape)
    assert np.all(info['status'] == 0)                      # driving on, nothing to hit
    if kind != 'grid':
        np.testing.assert_array_equal(obs[:, :VEHICLE_FEATURES], 0.0)    # the empty slot
