"""Core tests of the batched highway simulator: determinism, IDM, collisions, episode status."""

import numpy as np
import pytest

from controller_node.longitudinal import LongitudinalController
from highway_common.path import QuinticPath
from highway_common.scenarios import KMH, ScenarioParams, get_scenario
from highway_common.world import (EGO_AX, EGO_AY, EGO_LENGTH, EGO_VX, EGO_VY, EGO_X, EGO_Y,
                                  VEH_LENGTH, VEH_TARGET_Y, VEH_VX, VEH_X, EpisodeStatus)
from highway_gym.envs import HighwayCore, HighwayVecEnv
from planner_node.quintic import plan_batch
from sim_node.idm import IDMParams
from sim_node.simulator import HighwaySim

LANE_0_M = 1.75
LANE_1_M = 5.25
HALF_LENGTHS_M = 5.0          # half the ego's plus half a car's length, bumper to bumper
DT_S = 0.2


def make_sim(batch_size=1, **overrides):
    """A simulator of a custom scenario that does not time out unless asked to."""
    params = ScenarioParams(**{'max_duration_s': 10_000.0, **overrides})
    return HighwaySim(params, batch_size), params


def place_ego(sim, x_m, y_m, vx_mps, b=0):
    """Put the ego of environment ``b`` at (x, y) with a straight path along y."""
    st = sim.state
    st.ego[b, EGO_X] = x_m
    st.ego[b, EGO_Y] = y_m
    st.ego[b, EGO_VX] = vx_mps
    sim.set_paths([b], QuinticPath.straight([x_m], [y_m]))


def place_car(sim, i, x_m, y_m, vx_mps, v_desired_mps=None, b=0):
    """Put car ``i`` of environment ``b`` at (x, y) at speed vx (desired speed: vx), keeping
    its lane (its target y is its y)."""
    st = sim.state
    st.vehicles[b, i, :4] = (x_m, y_m, vx_mps, vx_mps if v_desired_mps is None
                             else v_desired_mps)
    st.vehicles[b, i, VEH_TARGET_Y] = y_m
    st.present[b, i] = True


def bumper_gap(st, i_front, i_back, b=0):
    """Bumper-to-bumper gap [m] from car ``i_back`` to car ``i_front`` (5 m cars)."""
    return st.vehicles[b, i_front, VEH_X] - st.vehicles[b, i_back, VEH_X] - HALF_LENGTHS_M


# -- determinism ----------------------------------------------------------------------------

SEED = 1234
BATCH_SEEDS = [5, 6, 7, 8, SEED, 9, 10]       # SEED at position 4


def test_same_seed_same_episode_at_any_batch_position():
    params = get_scenario('oncoming', max_duration_s=10_000.0)
    single, batch = HighwaySim(params, 1), HighwaySim(params, 7)
    single.reset(seeds=[SEED])
    batch.reset(seeds=BATCH_SEEDS)
    assert np.array_equal(single.state.vehicles[0], batch.state.vehicles[4])
    assert not np.array_equal(batch.state.vehicles[3], batch.state.vehicles[4])
    rng = np.random.default_rng(0)
    for k in range(60):
        if k == 10:           # a lane change in every environment, planned from its own state
            st = batch.state
            path, ok = plan_batch(st.ego[:, EGO_X], st.ego[:, EGO_Y], 0.0, 0.0,
                                  st.ego[:, EGO_X] + 3.0 * st.ego[:, EGO_VX], LANE_1_M,
                                  st.ego[:, EGO_VX])
            assert ok.all()
            batch.set_paths(np.arange(7), path)
            single.set_paths([0], path[4])
        accel = rng.uniform(-4.0, 2.0, size=7)
        status = batch.step(accel)
        status_single = single.step(accel[4:5])
        assert status[4] == status_single[0]
        assert np.array_equal(batch.state.ego[4], single.state.ego[0])
        assert np.array_equal(batch.state.vehicles[4], single.state.vehicles[0])
        assert batch.state.step[4] == single.state.step[0] == k + 1
    # The next episode, drawn without a seed from each environment's own generator.
    single.reset()
    batch.reset([4])
    assert np.array_equal(single.state.vehicles[0], batch.state.vehicles[4])


def _rollout(env, env_index, actions):
    """Step ``env`` with ``actions`` (T, num_envs); return env ``env_index``'s trajectory."""
    obs, _ = env.reset(seed=BATCH_SEEDS if env.num_envs == 7 else [SEED])
    out = {'obs': [obs[env_index]], 'reward': [], 'terminated': [], 'truncated': [],
           'final_obs': []}
    for acts in actions:
        obs, reward, terminated, truncated, info = env.step(acts[:env.num_envs])
        out['obs'].append(obs[env_index])
        out['reward'].append(reward[env_index])
        out['terminated'].append(terminated[env_index])
        out['truncated'].append(truncated[env_index])
        if terminated[env_index] or truncated[env_index]:
            out['final_obs'].append(info['final_obs'][env_index])
    return {k: np.array(v) for k, v in out.items()}


def test_vec_env_same_seed_same_trajectory_at_any_batch_position():
    env1 = HighwayVecEnv(1, scenario='oncoming')
    env7 = HighwayVecEnv(7, scenario='oncoming')
    n_actions = env1.single_action_space.n
    actions = np.random.default_rng(1).integers(0, n_actions, size=(250, 7))
    actions[:, 0] = actions[:, 4]             # the single env gets env 4's actions
    got1 = _rollout(env1, 0, actions)
    got7 = _rollout(env7, 4, actions)
    for key in got1:
        assert got1[key].shape == got7[key].shape, key
        assert np.array_equal(got1[key], got7[key]), key
    # The run covered at least one autoreset (the next episode is drawn identically too).
    assert (got1['terminated'] | got1['truncated']).sum() >= 1


def test_vec_env_int_seed_seeds_env_i_with_seed_plus_i():
    obs7, _ = HighwayVecEnv(7, scenario='oncoming').reset(seed=100)
    obs1, _ = HighwayVecEnv(1, scenario='oncoming').reset(seed=104)
    assert np.array_equal(obs7[4], obs1[0])
    assert not np.array_equal(obs7[3], obs1[0])


# -- IDM traffic ----------------------------------------------------------------------------

def _idm_equilibrium_gap_m(v_mps, v_desired_mps, idm=IDMParams()):
    """Bumper gap at which an IDM car at speed v keeps v behind a leader at v."""
    s_star = idm.standstill_gap_m + v_mps * idm.time_gap_s
    return s_star / np.sqrt(1.0 - (v_mps / v_desired_mps) ** idm.delta)


def test_idm_follower_settles_behind_slower_car():
    sim, _ = make_sim(n_slow=2)
    st = sim.state
    place_ego(sim, 0.0, LANE_0_M, 0.0)                      # parked behind, out of the way
    v_lead, v_des = 15.0, 84.0 * KMH
    place_car(sim, 0, 100.0, LANE_0_M, v_lead)
    place_car(sim, 1, 60.0, LANE_0_M, v_des)                # faster, 35 m behind the leader
    gaps, speeds = [], []
    for _ in range(500):                                    # 100 s
        status = sim.step(0.0)
        assert status[0] == EpisodeStatus.RUNNING
        gaps.append(bumper_gap(st, 0, 1))
        speeds.append(st.vehicles[0, 1, VEH_VX])
    idm = IDMParams()
    s_e = _idm_equilibrium_gap_m(v_lead, v_des)
    assert st.vehicles[0, 0, VEH_VX] == v_lead              # the leader kept its speed
    assert speeds[-1] == pytest.approx(v_lead, abs=0.01)
    assert gaps[-1] == pytest.approx(s_e, abs=0.1)          # 26.9 m
    assert gaps[-1] >= idm.standstill_gap_m + idm.time_gap_s * v_lead
    assert min(gaps) > idm.standstill_gap_m                 # never closer than the jam gap
    assert max(speeds) <= v_des


def test_idm_free_road_reaches_desired_speed():
    sim, _ = make_sim(n_slow=1)
    st = sim.state
    place_ego(sim, 0.0, LANE_0_M, 0.0)
    v_des = 80.0 * KMH
    place_car(sim, 0, 60.0, LANE_0_M, 10.0, v_des)
    speeds = []
    for _ in range(400):
        sim.step(0.0)
        speeds.append(st.vehicles[0, 0, VEH_VX])
    speeds = np.array(speeds)
    assert speeds[0] == pytest.approx(10.0 + DT_S * 1.5 * (1.0 - (10.0 / v_des) ** 4))
    assert np.all(np.diff(speeds) >= 0.0)
    assert speeds.max() <= v_des
    assert speeds[-1] == pytest.approx(v_des, abs=0.05)


def test_idm_car_with_zero_desired_speed_stays_parked():
    sim, _ = make_sim(n_slow=1)
    st = sim.state
    place_ego(sim, 0.0, LANE_0_M, 0.0)
    place_car(sim, 0, 60.0, LANE_0_M, 0.0)
    for _ in range(20):
        sim.step(0.0)
        assert st.vehicles[0, 0, VEH_VX] == 0.0 and st.vehicles[0, 0, VEH_X] == 60.0
    place_car(sim, 0, 60.0, LANE_0_M, 10.0, 0.0)            # told to stop: it brakes to 0
    speeds = []
    for _ in range(40):                                     # at a_max = 1.5 m/s^2: 6.7 s
        sim.step(0.0)
        speeds.append(st.vehicles[0, 0, VEH_VX])
    assert np.all(np.diff(speeds) <= 0.0) and speeds[-1] == 0.0


def test_oncoming_cars_keep_constant_speed_and_are_no_leaders():
    sim, _ = make_sim(n_slow=2, n_oncoming=2)
    st = sim.state
    place_ego(sim, 0.0, LANE_0_M, 0.0)
    place_car(sim, 0, 100.0, LANE_0_M, 20.0)
    place_car(sim, 1, 200.0, LANE_1_M, 20.0)                # faces oncoming car 2
    place_car(sim, 2, 400.0, LANE_1_M, -23.0)
    place_car(sim, 3, 300.0, LANE_0_M, -18.0)               # faces car 0, in its lane
    x0 = st.vehicles[0, :, VEH_X].copy()
    for k in range(1, 21):
        sim.step(0.0)
        assert st.vehicles[0, 2, VEH_VX] == -23.0 and st.vehicles[0, 3, VEH_VX] == -18.0
        np.testing.assert_allclose(st.vehicles[0, 2:, VEH_X],
                                   x0[2:] + np.array([-23.0, -18.0]) * DT_S * k, atol=1e-9)
    # Same-direction cars do not brake for oncoming cars in their lane (they ignore them).
    assert st.vehicles[0, 0, VEH_VX] == 20.0 and st.vehicles[0, 1, VEH_VX] == 20.0


@pytest.mark.parametrize('ego_lane_y, brakes', [(LANE_0_M, True), (LANE_1_M, False)])
def test_car_behind_ego_brakes_for_ego(ego_lane_y, brakes):
    sim, _ = make_sim(n_slow=1)
    st = sim.state
    place_ego(sim, 0.0, ego_lane_y, 15.0)
    place_car(sim, 0, -30.0, LANE_0_M, 30.0)                # 25 m gap, 15 m/s faster
    sim.step(0.0)
    if not brakes:
        assert st.vehicles[0, 0, VEH_VX] == 30.0            # no leader in its lane
        return
    assert st.vehicles[0, 0, VEH_VX] < 30.0 - 1.0
    for _ in range(300):
        status = sim.step(0.0)
        assert status[0] != EpisodeStatus.COLLISION
        assert st.ego[0, EGO_X] - st.vehicles[0, 0, VEH_X] > HALF_LENGTHS_M
    assert st.vehicles[0, 0, VEH_VX] == pytest.approx(15.0, abs=0.05)
    assert st.ego[0, EGO_X] - st.vehicles[0, 0, VEH_X] - HALF_LENGTHS_M == pytest.approx(
        _idm_equilibrium_gap_m(15.0, 30.0), abs=0.2)


# -- collisions -----------------------------------------------------------------------------

def test_head_on_swept_collision_with_one_substep():
    """At 56 m/s closing the cars pass through each other within one step: still a hit."""
    sim, params = make_sim(batch_size=2, n_slow=1, n_oncoming=1, substeps=1)
    st = sim.state
    v_ego, v_onc = 28.0, -28.0
    dx0 = 5.6                                 # 0.6 m apart at the start, 0.6 m after passing
    for b, car_y in enumerate((LANE_1_M, LANE_0_M)):        # same lane; different lanes
        place_ego(sim, 0.0, LANE_1_M, v_ego, b=b)
        place_car(sim, 0, 500.0, LANE_0_M, 20.0, b=b)
        place_car(sim, 1, dx0, car_y, v_onc, b=b)
    status = sim.step(0.0)
    dx1 = st.vehicles[:, 1, VEH_X] - st.ego[:, EGO_X]
    np.testing.assert_allclose(dx1, dx0 - (v_ego - v_onc) * DT_S)      # -5.6 m
    assert np.all(np.abs(dx1) > HALF_LENGTHS_M) and dx0 > HALF_LENGTHS_M
    assert status[0] == EpisodeStatus.COLLISION
    assert status[1] == EpisodeStatus.RUNNING


def test_head_on_detected_at_the_step_of_contact():
    sim, _ = make_sim(n_slow=1, n_oncoming=1)
    place_ego(sim, 0.0, LANE_1_M, 120.0 * KMH)
    place_car(sim, 0, 500.0, LANE_0_M, 20.0)
    place_car(sim, 1, 60.0, LANE_1_M, -84.0 * KMH)          # 56.7 m/s closing
    statuses = [sim.step(0.0)[0] for _ in range(5)]
    # Contact when 55 m have closed: 0.97 s, within the fifth step.
    assert statuses == [EpisodeStatus.RUNNING] * 4 + [EpisodeStatus.COLLISION]


def test_rear_end_collision():
    sim, _ = make_sim(batch_size=2, n_slow=1)
    for b, car_y in enumerate((LANE_0_M, LANE_1_M)):
        place_ego(sim, 0.0, LANE_0_M, 30.0, b=b)
        place_car(sim, 0, 12.0, car_y, 10.0, b=b)           # 7 m gap, closing at 20 m/s
    first = sim.step(0.0).copy()                             # centres 8 m apart
    second = sim.step(0.0).copy()                            # 4 m: overlap
    assert first[0] == EpisodeStatus.RUNNING and second[0] == EpisodeStatus.COLLISION
    assert first[1] != EpisodeStatus.COLLISION and second[1] != EpisodeStatus.COLLISION


def test_collision_lateral_overlap_boundary():
    sim, _ = make_sim(batch_size=2, n_slow=1)
    for b, dy in enumerate((1.99, 2.01)):                   # cars are 2 m wide
        place_ego(sim, 0.0, 3.0, 20.0, b=b)
        place_car(sim, 0, 0.0, 3.0 + dy, 20.0, b=b)         # side by side
    status = sim.step(0.0)
    assert status[0] == EpisodeStatus.COLLISION
    assert status[1] != EpisodeStatus.COLLISION


# -- episode status -------------------------------------------------------------------------

def _smoothstep_path(x0_m, y0_m, length_m, y_end_m):
    """A path y(x) from y0 to y_end over length_m (zero slope and curvature at both ends)."""
    h = y_end_m - y0_m
    return QuinticPath([x0_m], [length_m], [y0_m], [[0.0, 0.0, 0.0, 10.0 * h, -15.0 * h,
                                                     6.0 * h]])


@pytest.mark.parametrize('y_end_m, outside', [(-3.0, lambda y: y - 1.0 < 0.0),
                                              (10.0, lambda y: y + 1.0 > 7.0)])
def test_off_road_when_path_leaves_the_road(y_end_m, outside):
    sim, _ = make_sim(n_slow=1)
    st = sim.state
    place_ego(sim, 0.0, LANE_0_M, 25.0)
    place_car(sim, 0, 900.0, LANE_0_M, 20.0)
    sim.set_paths([0], _smoothstep_path(0.0, LANE_0_M, 80.0, y_end_m))
    for _ in range(30):
        status = sim.step(0.0)[0]
        if status != EpisodeStatus.RUNNING:
            break
        assert not outside(st.ego[0, EGO_Y])
    assert status == EpisodeStatus.OFF_ROAD
    assert outside(st.ego[0, EGO_Y])


def test_completed_only_when_all_passed_and_back_in_lane():
    """Each environment sets up one case; cars drive at the ego's speed, so little moves."""
    sim, params = make_sim(batch_size=6, n_slow=2, n_oncoming=1)
    st = sim.state
    m = params.completion_margin_m
    v = 25.0
    cases = [  # (ego y, passed distance of car 1 beyond the margin, oncoming ahead?)
        (LANE_0_M, 0.5, False),          # 0: passed both, in lane: COMPLETED
        (LANE_0_M + 0.25, 0.5, False),   # 1: within the lateral tolerance: COMPLETED
        (LANE_0_M + 0.35, 0.5, False),   # 2: outside the tolerance: RUNNING
        (LANE_1_M, 0.5, False),          # 3: still in the passing lane: RUNNING
        (LANE_0_M, -0.5, False),         # 4: car 1 not passed by the margin: RUNNING
        (LANE_0_M, 0.5, True),           # 5: an oncoming car ahead does not matter: COMPLETED
    ]
    for b, (ego_y, extra, oncoming_ahead) in enumerate(cases):
        place_ego(sim, 1000.0, ego_y, v, b=b)
        rear = 1000.0 - 2.5
        place_car(sim, 0, rear - m - 2.5 - 40.0, LANE_0_M, v, b=b)     # well passed
        place_car(sim, 1, rear - m - 2.5 - extra, LANE_0_M, v, b=b)
        place_car(sim, 2, 1200.0 if oncoming_ahead else 0.0, LANE_1_M, -20.0, b=b)
    status = sim.step(0.0)
    # The premises after the step (car 1 may have braked a little for the ego).
    passed_by = (st.ego[:, EGO_X] - 0.5 * st.ego[:, EGO_LENGTH]
                 - st.vehicles[:, 1, VEH_X] - 0.5 * st.vehicles[:, 1, VEH_LENGTH])
    assert np.all(passed_by[[0, 1, 2, 3, 5]] > m) and passed_by[4] < m
    np.testing.assert_allclose(st.ego[:, EGO_Y], [c[0] for c in cases])
    expected = [EpisodeStatus.COMPLETED, EpisodeStatus.COMPLETED, EpisodeStatus.RUNNING,
                EpisodeStatus.RUNNING, EpisodeStatus.RUNNING, EpisodeStatus.COMPLETED]
    assert list(status) == expected


def test_timeout_at_max_steps():
    params = ScenarioParams()                               # 70 s at 0.2 s
    assert params.max_steps == 350
    sim = HighwaySim(params)
    sim.state.ego[0, EGO_VX] = 0.0                          # parked: never completes
    statuses = [sim.step(0.0)[0] for _ in range(params.max_steps)]
    assert statuses[:-1] == [EpisodeStatus.RUNNING] * (params.max_steps - 1)
    assert statuses[-1] == EpisodeStatus.TIMEOUT
    assert sim.state.step[0] == 350
    sim.reset()
    assert sim.status[0] == EpisodeStatus.RUNNING and sim.state.step[0] == 0


# -- the ego -------------------------------------------------------------------------------

def test_ego_follows_its_path_exactly():
    sim, _ = make_sim(batch_size=3)
    st = sim.state
    st.present[:] = False
    v0 = st.ego[:, EGO_VX].copy()
    path, ok = plan_batch(0.0, LANE_0_M, 0.0, 0.0, v0 * np.array([2.0, 3.0, 5.0]), LANE_1_M,
                          v0)
    assert ok.all()
    sim.set_paths(np.arange(3), path)
    accel = np.array([1.0, -2.0, 0.0])
    for _ in range(40):
        sim.step(accel)
        x, vx, ax = st.ego[:, EGO_X], st.ego[:, EGO_VX], st.ego[:, EGO_AX]
        y, dy, ddy = path.evaluate(x)
        np.testing.assert_allclose(st.ego[:, EGO_Y], y, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(st.ego[:, EGO_VY], dy * vx, rtol=0.0, atol=1e-9)
        np.testing.assert_allclose(st.ego[:, EGO_AY], ddy * vx**2 + dy * ax, rtol=0.0,
                                   atol=1e-9)
        np.testing.assert_allclose(ax, accel, atol=1e-9)
    assert np.all(st.ego[:, EGO_X] > path.end_x_m)          # every path is finished:
    np.testing.assert_allclose(st.ego[:, EGO_Y], LANE_1_M, atol=1e-9)   # on the lane centre
    np.testing.assert_allclose(st.ego[:, EGO_VY], 0.0, atol=1e-12)
    np.testing.assert_allclose(st.target_y_m, LANE_1_M)
    # Longitudinal motion: constant acceleration, trapezoidal integration.
    t = 40 * DT_S
    np.testing.assert_allclose(st.ego[:, EGO_X], v0 * t + 0.5 * accel * t**2, rtol=1e-12)


def test_ego_stops_and_does_not_reverse():
    sim, _ = make_sim(n_slow=1)
    st = sim.state
    place_ego(sim, 0.0, LANE_0_M, 5.0)
    xs = []
    for _ in range(10):
        sim.step(-8.0)
        xs.append(st.ego[0, EGO_X])
        assert st.ego[0, EGO_VX] >= 0.0
    assert st.ego[0, EGO_VX] == 0.0 and st.ego[0, EGO_AX] == 0.0
    assert np.all(np.diff(xs) >= 0.0)
    assert xs[-1] == pytest.approx(5.0**2 / (2 * 8.0), abs=0.2)   # braking distance


def test_step_rejects_bad_input():
    sim, _ = make_sim(batch_size=2)
    with pytest.raises(ValueError, match='ego_accel_mps2'):
        sim.step([0.0, np.nan])
    with pytest.raises(ValueError, match='batch_size'):
        HighwaySim(ScenarioParams(), batch_size=0)
    with pytest.raises(ValueError, match='seeds'):
        sim.reset([0, 1], seeds=[1])


def _lane_change_case(substeps, x_start_m, y_from_m, dx0_m):
    """Ego at x = 0 on a 60 m smoothstep lane change begun at ``x_start_m``, 28 m/s; an
    oncoming car in lane 1 (-28 m/s) ``dx0_m`` ahead. Returns the status after one step."""
    sim, _ = make_sim(n_slow=1, n_oncoming=1, substeps=substeps)
    st = sim.state
    y_to_m = LANE_0_M if y_from_m == LANE_1_M else LANE_1_M
    path = _smoothstep_path(x_start_m, y_from_m, 60.0, y_to_m)
    sim.set_paths([0], path)
    st.ego[0, EGO_X] = 0.0
    st.ego[0, EGO_Y] = path.evaluate(0.0)[0][0]
    st.ego[0, EGO_VX] = 28.0
    place_car(sim, 0, 900.0, LANE_0_M, 20.0)
    place_car(sim, 1, dx0_m, LANE_1_M, -28.0)
    y_start = st.ego[0, EGO_Y]
    status = sim.step(0.0)[0]
    return status, y_start, st.ego[0, EGO_Y]


def test_swept_collision_while_leaving_the_lane():
    """Lateral overlap at the start, none at the end; the cars meet early in the step."""
    status, y0, y1 = _lane_change_case(1, -30.0, LANE_1_M, 5.6)
    assert abs(y0 - LANE_1_M) < 2.0 < abs(y1 - LANE_1_M)    # 1.75 m, then 2.35 m apart
    assert status == EpisodeStatus.COLLISION
    assert _lane_change_case(100, -30.0, LANE_1_M, 5.6)[0] == EpisodeStatus.COLLISION


def test_no_collision_entering_the_lane_after_the_car_went_by():
    """Side by side at the start, the car is gone along x before the ego reaches its lane."""
    status, y0, y1 = _lane_change_case(1, -24.4, LANE_0_M, -4.0)
    assert abs(y0 - LANE_1_M) > 2.0 > abs(y1 - LANE_1_M)    # 2.35 m, then 1.75 m apart
    assert status != EpisodeStatus.COLLISION
    assert _lane_change_case(100, -24.4, LANE_0_M, -4.0)[0] != EpisodeStatus.COLLISION


# -- the fused training step runs this simulator --------------------------------------------

def test_fused_env_step_runs_the_same_simulator():
    """``HighwayCore.step`` (one compiled kernel for plan, control and sim) must advance the
    world exactly as ``HighwaySim.step`` with the acceleration it commanded.

    The case is the lane-leaving collision above, whose outcome depends on the collision
    check. Besides the physics this catches a stale numba cache: a cached fused kernel is not
    recompiled when a function it calls from another module changes (numba only checks the
    file of the cached function itself); then delete the ``__pycache__/*.nbi`` files.
    """
    params = ScenarioParams(n_slow=1, n_oncoming=1, max_duration_s=10_000.0)
    core = HighwayCore(1, scenario_params=params)
    twin = HighwaySim(params)
    path = _smoothstep_path(-30.0, LANE_1_M, 60.0, LANE_0_M)
    for sim in (core.sim, twin):
        st = sim.state
        sim.set_paths([0], path)
        st.ego[0, EGO_X] = 0.0
        st.ego[0, EGO_Y] = path.evaluate(0.0)[0][0]
        st.ego[0, EGO_VX] = 28.0
        place_car(sim, 0, 900.0, LANE_0_M, 20.0)
        place_car(sim, 1, 5.6, LANE_1_M, -28.0)
    expected_accel = LongitudinalController(core.controller_params).command(
        twin.world(), params.v_max_mps, params.lane_width_m)
    _, terminated, _, info = core.step([core.codec.keep_action])
    assert info['accel_mps2'][0] == expected_accel[0]
    status = twin.step(info['accel_mps2'])
    assert np.array_equal(core.sim.state.ego, twin.state.ego)
    assert np.array_equal(core.sim.state.vehicles, twin.state.vehicles)
    assert status[0] == EpisodeStatus.COLLISION
    assert info['status'][0] == EpisodeStatus.COLLISION and terminated[0]


def test_fused_env_step_matches_components_on_random_rollout():
    """Random actions over many environments: after each fused step, the separate planner,
    controller and simulator reproduce its state bitwise from the state before it."""
    core = HighwayCore(16, scenario='oncoming')
    core.reset(seeds=list(range(16)))
    twin = HighwaySim(core.scenario, 16)
    ctrl = LongitudinalController(core.controller_params)
    rng = np.random.default_rng(2)
    st, tw = core.sim.state, twin.state
    all_envs = np.arange(16)
    for _ in range(60):
        for name in ('ego', 'vehicles', 'present', 'step'):
            getattr(tw, name)[:] = getattr(st, name)
        twin.set_paths(all_envs, core.sim.path)
        actions = rng.integers(0, core.codec.n_actions, size=16)
        # The planner on its own: a path to each action's target from the ego's lateral state.
        x_t, y_t, keep = core.codec.target(actions, tw.ego[:, EGO_X], tw.ego[:, EGO_VX],
                                           core.scenario.lane_width_m)
        _, dy, ddy = twin.path.evaluate(tw.ego[:, EGO_X])
        plan, ok = plan_batch(tw.ego[:, EGO_X], tw.ego[:, EGO_Y], dy, ddy,
                              np.where(keep, 0.0, x_t), np.where(keep, 0.0, y_t),
                              tw.ego[:, EGO_VX], core.planner_params)
        replan = ~keep & ok
        twin.set_paths(all_envs[replan], plan[replan])
        _, _, _, info = core.step(actions)
        assert np.array_equal(info['infeasible'], ~keep & ~ok)
        assert np.array_equal(twin.path.coeffs, core.sim.path.coeffs)
        assert np.array_equal(twin.path.x0_m, core.sim.path.x0_m)
        assert np.array_equal(twin.path.length_m, core.sim.path.length_m)
        accel = ctrl.command(twin.world(), core.scenario.v_max_mps, core.scenario.lane_width_m)
        assert np.array_equal(accel, info['accel_mps2'])
        status = twin.step(accel)
        assert np.array_equal(status, info['status'])
        assert np.array_equal(tw.ego, st.ego) and np.array_equal(tw.vehicles, st.vehicles)
        done = np.flatnonzero(status != EpisodeStatus.RUNNING)
        if done.size:
            core.reset(done)
