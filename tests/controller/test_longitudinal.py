"""Core tests of the longitudinal controller (paper eq. 10): hand values and closed loop."""

import math

import numpy as np
import pytest

from controller_node.longitudinal import (ControllerParams, LongitudinalController, eq10_accel,
                                          front_vehicle)
from highway_common.scenarios import KMH, ScenarioParams
from highway_common.world import EGO_VX, EGO_X, VEH_LENGTH, VEH_VDES, VEH_VX, VEH_X, EpisodeStatus
from sim_node.simulator import HighwaySim

LANE_WIDTH_M = 3.5
LANE_0_M = 1.75
LANE_1_M = 5.25
V_MAX_MPS = 120.0 * KMH
HALF_CORRIDOR_M = 0.5 * LANE_WIDTH_M + ControllerParams().lane_capture_m


# -- eq. 10 by hand -------------------------------------------------------------------------

def test_eq10_follow_term_by_hand():
    params = ControllerParams(alpha_per_s=0.8, standstill_gap_m=4.0, time_gap_s=1.2)
    v, v_front, gap = 30.0, 25.0, 45.0
    d_s = 4.0 + 1.2 * v                                     # 40 m
    expected = 0.8 * (v_front - v) + 0.25 * 0.8**2 * (gap - d_s)     # -4 + 0.8 = -3.2
    assert expected == pytest.approx(-3.2)
    # The free-road term alpha (v_max - v) = 2.67 is larger, so eq. 10 wins.
    got = eq10_accel(v, V_MAX_MPS, gap, v_front, params.kernel_args())
    assert got == pytest.approx(expected, abs=1e-12)


def test_eq10_positive_follow_term_by_hand():
    """Eq. 10 also accelerates towards a faster front car while below the free-road term."""
    params = ControllerParams(alpha_per_s=0.5)
    v, v_front, gap = 20.0, 22.0, 26.0                      # d_s = 25 m
    expected = 0.5 * 2.0 + 0.25 * 0.25 * 1.0                # 1.0625 < 0.5 * (33.3 - 20)
    got = eq10_accel(v, V_MAX_MPS, gap, v_front, params.kernel_args())
    assert got == pytest.approx(expected, abs=1e-12)


def test_eq10_free_road_term_wins_when_smaller():
    params = ControllerParams()                             # alpha = 1
    v = 32.0
    # The car ahead is far and faster: eq. 10 asks for more than alpha (v_max - v) = 1.33.
    got = eq10_accel(v, V_MAX_MPS, 200.0, 30.0, params.kernel_args())
    assert got == pytest.approx(V_MAX_MPS - v, abs=1e-12)


@pytest.mark.parametrize('v, expected', [(32.0, V_MAX_MPS - 32.0),     # inside the limits
                                         (10.0, 2.0),                  # clipped to accel_max
                                         (36.0, V_MAX_MPS - 36.0)])    # above v_max: slows
def test_eq10_free_road(v, expected):
    got = eq10_accel(v, V_MAX_MPS, np.inf, 0.0, ControllerParams().kernel_args())
    assert got == pytest.approx(expected, abs=1e-12)


def test_eq10_clipped_to_limits():
    params = ControllerParams(accel_max_mps2=1.5, decel_max_mps2=6.0)
    # Far too close to a much slower car: eq. 10 gives -20 + 0.25 (5 - 35) = -27.5.
    assert eq10_accel(30.0, V_MAX_MPS, 5.0, 10.0, params.kernel_args()) == -6.0
    # Faster car far ahead, slow ego: both terms above accel_max.
    assert eq10_accel(5.0, V_MAX_MPS, 300.0, 30.0, params.kernel_args()) == 1.5


# -- front_vehicle --------------------------------------------------------------------------

def _cars(*rows):
    """Arrays (x, y, vx, length, present) from rows (x, y, vx[, present])."""
    x = np.array([r[0] for r in rows], dtype=np.float64)
    y = np.array([r[1] for r in rows], dtype=np.float64)
    vx = np.array([r[2] for r in rows], dtype=np.float64)
    present = np.array([r[3] if len(r) > 3 else True for r in rows], dtype=np.bool_)
    return x, y, vx, np.full(len(rows), 5.0), present


def _front(ego_x, ego_y, target_y, cars):
    x, y, vx, length, present = cars
    return front_vehicle(ego_x, ego_y, target_y, 5.0, HALF_CORRIDOR_M, x, y, vx, length,
                         present)


def test_front_vehicle_nearest_ahead_in_ego_lane():
    cars = _cars((150.0, LANE_0_M, 20.0), (80.0, LANE_0_M, 22.0), (300.0, LANE_0_M, 18.0))
    gap, v = _front(10.0, LANE_0_M, LANE_0_M, cars)
    assert gap == pytest.approx(80.0 - 2.5 - 12.5)          # bumper to bumper
    assert v == 22.0


def test_front_vehicle_target_lane_counts():
    cars = _cars((150.0, LANE_0_M, 20.0), (60.0, LANE_1_M, 25.0))
    # Keeping lane 0: the car in lane 1 is ignored.
    gap, v = _front(0.0, LANE_0_M, LANE_0_M, cars)
    assert (gap, v) == (pytest.approx(145.0), 20.0)
    # Changing to lane 1: the nearer car in the target lane is followed.
    gap, v = _front(0.0, LANE_0_M, LANE_1_M, cars)
    assert (gap, v) == (pytest.approx(55.0), 25.0)


def test_front_vehicle_ignores_behind_oncoming_absent_and_other_lanes():
    ignored = [(-20.0, LANE_0_M, 30.0),                     # behind
               (40.0, LANE_0_M, -20.0),                     # oncoming in the ego lane
               (50.0, LANE_0_M, 20.0, False),               # absent slot
               (60.0, LANE_1_M, 20.0)]                      # neither ego nor target lane
    gap, v = _front(0.0, LANE_0_M, LANE_0_M, _cars(*ignored))
    assert gap == np.inf and v == 0.0
    # A three-lane road: ego in lane 0 heading for lane 2, a car in lane 1 is ignored and
    # the car in lane 2 behind the ignored ones is followed.
    gap, v = _front(0.0, LANE_0_M, 8.75, _cars(*ignored, (200.0, 8.75, 15.0)))
    assert gap == pytest.approx(195.0) and v == 15.0


def test_front_vehicle_stopped_car_is_followed():
    """A stopped car (vx = 0) is traffic in the ego's direction, not an oncoming car."""
    gap, v = _front(0.0, LANE_0_M, LANE_0_M, _cars((50.0, LANE_0_M, 0.0)))
    assert gap == pytest.approx(45.0) and v == 0.0


def test_front_vehicle_none():
    x, y, vx, length, present = _cars((10.0, LANE_0_M, 20.0))
    gap, v = front_vehicle(0.0, LANE_0_M, LANE_0_M, 5.0, HALF_CORRIDOR_M, x[:0], y[:0],
                           vx[:0], length[:0], present[:0])
    assert gap == np.inf and v == 0.0


# -- closed loop with the simulator ---------------------------------------------------------

def _following_sim(lead_x_m, lead_v_mps, ego_v_mps=V_MAX_MPS):
    """One ego in lane 0 (straight path) behind one car at constant speed."""
    params = ScenarioParams(n_slow=1, max_duration_s=10_000.0)
    sim = HighwaySim(params)
    st = sim.state
    st.vehicles[0, 0, VEH_X] = lead_x_m
    st.vehicles[0, 0, VEH_VX] = lead_v_mps
    st.vehicles[0, 0, VEH_VDES] = lead_v_mps               # the IDM keeps its speed
    st.ego[0, EGO_VX] = ego_v_mps
    return sim, params


@pytest.mark.parametrize('lead_x_m, lead_v_mps', [(60.0, 60.0 * KMH),   # closest, slowest
                                                  (80.0, 20.0),
                                                  (250.0, 84.0 * KMH),
                                                  (20.0, 20.0)])         # cut-in distance
def test_follows_slower_car_at_safety_distance(lead_x_m, lead_v_mps):
    sim, params = _following_sim(lead_x_m, lead_v_mps)
    ctrl = LongitudinalController()
    st = sim.state
    gaps = []
    for _ in range(300):                                    # 60 s
        accel = ctrl.command(sim.world(), params.v_max_mps, params.lane_width_m)
        status = sim.step(accel)
        assert status[0] == EpisodeStatus.RUNNING
        gaps.append(st.vehicles[0, 0, VEH_X] - 0.5 * st.vehicles[0, 0, VEH_LENGTH]
                    - st.ego[0, EGO_X] - 2.5)
    d_s = ctrl.params.safety_distance_m(lead_v_mps)
    assert st.vehicles[0, 0, VEH_VX] == lead_v_mps          # the lead really was constant
    assert gaps[-1] == pytest.approx(d_s, abs=1.0)
    assert st.ego[0, EGO_VX] == pytest.approx(lead_v_mps, abs=0.1)
    assert min(gaps) > 0.0


def test_approach_does_not_undershoot_safety_distance():
    """Starting far behind, the gap never falls more than 0.1 m below d_s (no overshoot)."""
    sim, params = _following_sim(150.0, 60.0 * KMH)
    ctrl = LongitudinalController()
    st = sim.state
    d_s = ctrl.params.safety_distance_m(60.0 * KMH)
    for _ in range(300):
        sim.step(ctrl.command(sim.world(), params.v_max_mps, params.lane_width_m))
        gap = st.vehicles[0, 0, VEH_X] - st.ego[0, EGO_X] - 5.0
        assert gap > d_s - 0.1


def test_stops_behind_parked_car_at_standstill_gap():
    sim, params = _following_sim(100.0, 0.0, ego_v_mps=25.0)   # desired speed 0: parked
    ctrl = LongitudinalController()
    st = sim.state
    for _ in range(300):
        status = sim.step(ctrl.command(sim.world(), params.v_max_mps, params.lane_width_m))
        assert status[0] == EpisodeStatus.RUNNING
    assert st.vehicles[0, 0, VEH_X] == 100.0                # it stayed parked
    gap = st.vehicles[0, 0, VEH_X] - st.ego[0, EGO_X] - 5.0
    assert gap == pytest.approx(ctrl.params.standstill_gap_m, abs=0.05)
    assert st.ego[0, EGO_VX] == pytest.approx(0.0, abs=0.01)


def test_free_road_reaches_v_max_without_exceeding():
    sim, params = _following_sim(500.0, 20.0, ego_v_mps=20.0)
    sim.state.present[0, 0] = False                         # nobody ahead
    ctrl = LongitudinalController()
    speeds = []
    for _ in range(300):
        accel = ctrl.command(sim.world(), params.v_max_mps, params.lane_width_m)
        assert accel[0] <= ctrl.params.accel_max_mps2
        sim.step(accel)
        speeds.append(sim.state.ego[0, EGO_VX])
    speeds = np.array(speeds)
    assert speeds.max() <= params.v_max_mps
    assert np.all(np.diff(speeds) >= 0.0)
    assert speeds[-1] == pytest.approx(params.v_max_mps, abs=0.05)
    # The first seconds are at the acceleration limit: 2 m/s^2 for 0.2 s per step.
    assert speeds[0] == pytest.approx(20.4)


def test_command_batch_matches_per_env_values():
    sim, params = _following_sim(80.0, 20.0)
    sim2 = HighwaySim(ScenarioParams(n_slow=1, max_duration_s=10_000.0), batch_size=3)
    sim2.state.vehicles[:] = sim.state.vehicles[0]
    sim2.state.ego[:] = sim.state.ego[0]
    sim2.state.ego[1, EGO_VX] = 25.0
    sim2.state.present[2] = False
    out = LongitudinalController().command(sim2.world(), params.v_max_mps, LANE_WIDTH_M)
    args = ControllerParams().kernel_args()
    gap = 80.0 - 5.0
    assert out[0] == eq10_accel(V_MAX_MPS, V_MAX_MPS, gap, 20.0, args)
    assert out[1] == eq10_accel(25.0, V_MAX_MPS, gap, 20.0, args)
    assert out[2] == 0.0                                    # free road at v_max


# -- parameters -----------------------------------------------------------------------------

@pytest.mark.parametrize('field, value', [('alpha_per_s', 0.0), ('alpha_per_s', -1.0),
                                          ('accel_max_mps2', 0.0), ('decel_max_mps2', -8.0),
                                          ('standstill_gap_m', -1.0), ('time_gap_s', -0.1),
                                          ('lane_capture_m', -0.5), ('time_gap_s', math.nan),
                                          ('alpha_per_s', math.inf), ('standstill_gap_m', '5')])
def test_params_reject_bad_values(field, value):
    with pytest.raises(ValueError, match=f'ControllerParams.{field}'):
        ControllerParams(**{field: value})


def test_params_defaults_and_safety_distance():
    p = ControllerParams()
    assert p.safety_distance_m(20.0) == pytest.approx(p.standstill_gap_m + p.time_gap_s * 20.0)
    assert len(p.kernel_args()) == 6
