"""Reward terms (eqs. 11-13) on hand-made states."""

import numpy as np
import pytest

from highway_common.world import EGO_AX, EGO_AY, EGO_VX, EGO_Y, VEH_VDES, VEH_VX, VEH_Y, WorldState
from highway_gym.reward import RewardParams, lane_distance_m, reward_terms

V_MAX = 120.0 / 3.6
LANE_W = 3.5


def world_with(ego_y=1.75, v=V_MAX, ax=0.0, ay=0.0, others=()):
    world = WorldState.empty(1, max(len(others), 1))
    world.ego[0, [EGO_Y, EGO_VX, EGO_AX, EGO_AY]] = ego_y, v, ax, ay
    for j, (vx, v_des) in enumerate(others):
        world.vehicles[0, j, [VEH_Y, VEH_VX, VEH_VDES]] = 1.75, vx, v_des
        world.present[0, j] = True
    return world


def terms(world, completed=False, crashed=False, params=RewardParams()):
    out = reward_terms(world, V_MAX, LANE_W, np.array([completed]), np.array([crashed]), params)
    return {k: float(v[0]) for k, v in out.items()}


def test_ideal_driving_earns_the_lane_centre_reward_only():
    t = terms(world_with())
    assert t == pytest.approx({'r1': 0.0, 'r2': 5.0, 'r3': 0.0, 'bonus': 0.0, 'total': 5.0})


def test_r1_penalises_accelerations_and_speed_shortfall():
    t = terms(world_with(v=30.0, ax=-1.5, ay=2.0))
    assert t['r1'] == pytest.approx(-0.12 * 4.0 - 2.0 * (V_MAX - 30.0) - 2.25)


@pytest.mark.parametrize('offset, expected', [(0.0, 5.0), (1.0, 1.375 - 6.25 + 5.0),
                                              (1.75, 1.375 * 1.75 ** 2 - 6.25 * 1.75 + 5.0)])
def test_r2_lane_centring(offset, expected):
    assert terms(world_with(ego_y=1.75 + offset))['r2'] == pytest.approx(expected)
    # The distance is to the nearest centre: 1.75 m above lane 0 is 1.75 m below lane 1.
    assert lane_distance_m(1.75 + offset, LANE_W) == pytest.approx(offset)


def test_r3_penalises_slowing_the_other_cars():
    # One car 3 m/s below its desired speed, one at it, one oncoming (not counted).
    t = terms(world_with(others=[(20.0, 23.0), (22.0, 22.0), (-20.0, 20.0)]))
    assert t['r3'] == pytest.approx(-0.1 * (9.0 + 0.0) / 2)


def test_completion_bonus_and_collision_penalty():
    assert terms(world_with(), completed=True)['bonus'] == 1000.0
    assert terms(world_with(), crashed=True)['total'] == pytest.approx(5.0 - 5000.0)


def test_a_collision_costs_more_than_any_continuation():
    # Stuck at 60 km/h behind a slow car, the discounted value of going on is about
    # r / (1 - gamma) = (-2 * (v_max - v) + 5) * 100: the penalty must be worse, or ending the
    # episode in a crash is the better deal.
    stuck = terms(world_with(v=60.0 / 3.6))['total']
    assert stuck / (1.0 - 0.99) > -RewardParams().collision_penalty


def test_bad_weights_name_the_field():
    with pytest.raises(ValueError, match='speed_weight'):
        RewardParams(speed_weight=float('nan'))


def test_r3_as_printed_rewards_the_others_speed_over_every_other_car():
    # Eq. 13's 0.1 mean(v_non^2) over all other cars, oncoming ones included: (400+484+400)/3.
    others = [(20.0, 23.0), (22.0, 22.0), (-20.0, 20.0)]
    speed = terms(world_with(others=others), params=RewardParams(r3_form='speed'))
    assert speed['r3'] == pytest.approx(0.1 * (400.0 + 484.0 + 400.0) / 3)     # 42.8
    literal = terms(world_with(others=others), params=RewardParams(r3_form='speed_negative'))
    assert literal['r3'] == pytest.approx(-42.8)
    assert speed['total'] == pytest.approx(5.0 + 42.8)


def test_a_small_slowdown_costs_about_4_per_step_as_printed_against_0_2_as_a_shortfall():
    # One car at its desired 15 m/s, then 1.41 m/s slower (sqrt(2): 0.2 as a shortfall).
    slow = 15.0 - np.sqrt(2.0)
    before = terms(world_with(others=[(15.0, 15.0)]), params=RewardParams(r3_form='speed'))
    after = terms(world_with(others=[(slow, 15.0)]), params=RewardParams(r3_form='speed'))
    assert before['r3'] - after['r3'] == pytest.approx(0.1 * (225.0 - slow**2))   # 4.04
    assert before['r3'] - after['r3'] == pytest.approx(4.04, abs=0.01)
    assert terms(world_with(others=[(slow, 15.0)]))['r3'] == pytest.approx(-0.2)


def test_the_default_r3_is_the_shortfall_and_a_bad_form_names_the_field():
    assert RewardParams().r3_form == 'shortfall' and RewardParams().kernel_args()[-1] == 0
    with pytest.raises(ValueError, match='RewardParams.r3_form'):
        RewardParams(r3_form='speed_squared')
