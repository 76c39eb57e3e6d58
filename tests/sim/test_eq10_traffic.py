"""The other cars on the paper's eq. 10 (IDMParams.model = 'eq10') on hand-made scenes."""

import numpy as np
import pytest

from controller_node.longitudinal import ControllerParams, eq10_accel
from highway_common.path import QuinticPath
from highway_common.scenarios import KMH, ScenarioParams
from highway_common.world import EGO_VX, EGO_X, EGO_Y, VEH_TARGET_Y, VEH_VX, VEH_X
from sim_node.idm import IDMParams, eq10_traffic_accel, idm_accel
from sim_node.simulator import HighwaySim

EQ10 = IDMParams(model='eq10')
LANE_0_M = 1.75
HALF_LENGTHS_M = 5.0
DT_S = 0.2


def make_sim(n_slow):
    params = ScenarioParams(max_duration_s=10_000.0, n_slow=n_slow)
    sim = HighwaySim(params, 1, EQ10)
    st = sim.state
    st.ego[0, [EGO_X, EGO_Y, EGO_VX]] = 0.0, LANE_0_M, 0.0     # parked behind, out of the way
    sim.set_paths([0], QuinticPath.straight([0.0], [LANE_0_M]))
    st.present[0] = False
    return sim


def place_car(sim, i, x_m, vx_mps, v_desired_mps):
    sim.state.vehicles[0, i, :4] = (x_m, LANE_0_M, vx_mps, v_desired_mps)
    sim.state.vehicles[0, i, VEH_TARGET_Y] = LANE_0_M                  # it keeps its lane
    sim.state.present[0, i] = True


def test_follower_settles_at_the_eq10_safety_distance_behind_a_slower_leader():
    sim = make_sim(2)
    st = sim.state
    v_lead, v_des = 15.0, 84.0 * KMH
    place_car(sim, 0, 120.0, v_lead, v_lead)
    place_car(sim, 1, 60.0, v_des, v_des)                  # 55 m behind, 8.3 m/s faster
    gaps, speeds = [], []
    for _ in range(600):                                   # 120 s
        sim.step(0.0)
        gaps.append(st.vehicles[0, 0, VEH_X] - st.vehicles[0, 1, VEH_X] - HALF_LENGTHS_M)
        speeds.append(st.vehicles[0, 1, VEH_VX])
    d_s = EQ10.eq10_standstill_gap_m + EQ10.eq10_time_gap_s * v_lead     # 20 m
    assert st.vehicles[0, 0, VEH_VX] == v_lead
    assert speeds[-1] == pytest.approx(v_lead, abs=1e-3)
    assert gaps[-1] == pytest.approx(d_s, abs=0.01)
    # Overdamped (poles -1 and -0.25 1/s): the gap closes onto d_s without undershooting it.
    assert min(gaps) >= d_s - 0.01
    # The IDM keeps a longer gap at this speed (26.9 m): the two models differ.
    assert abs(gaps[-1] - 26.9) > 5.0


def test_free_road_to_the_desired_speed_at_the_eq10_rate():
    sim = make_sim(1)
    v_des = 80.0 * KMH
    place_car(sim, 0, 60.0, 10.0, v_des)
    speeds = []
    for _ in range(300):
        sim.step(0.0)
        speeds.append(sim.state.vehicles[0, 0, VEH_VX])
    speeds = np.array(speeds)
    # alpha (v_des - v) = 12.2 m/s^2 is clipped to the 2 m/s^2 limit at first.
    assert speeds[0] == pytest.approx(10.0 + DT_S * EQ10.eq10_accel_max_mps2)
    assert np.all(np.diff(speeds) >= 0.0) and speeds.max() <= v_des + 1e-12
    assert speeds[-1] == pytest.approx(v_des, abs=1e-6)


def test_the_traffic_law_is_the_controllers_eq10():
    ctrl = ControllerParams()
    rng = np.random.default_rng(0)
    for _ in range(2000):
        v, v_des, v_lead = rng.uniform(0.0, 35.0, 3)
        gap = np.inf if rng.random() < 0.2 else rng.uniform(-2.0, 150.0)
        expected = eq10_accel(v, v_des, gap, v_lead, ctrl.kernel_args())
        assert idm_accel(v, v_des, gap, v_lead, EQ10.kernel_args()) == expected
        assert eq10_traffic_accel(v, v_des, gap, v_lead, EQ10.kernel_args()) == expected


def test_the_default_model_is_the_idm_and_a_bad_model_names_the_field():
    assert IDMParams().model == 'idm' and IDMParams().kernel_args()[7] == 0
    assert idm_accel(20.0, 23.0, np.inf, 0.0, IDMParams().kernel_args()) == pytest.approx(
        1.5 * (1.0 - (20.0 / 23.0) ** 4))
    with pytest.raises(ValueError, match='IDMParams.model'):
        IDMParams(model='gipps')
    with pytest.raises(ValueError, match='IDMParams.eq10_time_gap_s'):
        IDMParams(eq10_time_gap_s=-1.0)
