"""MOBIL lane changes and the lateral motion of the other cars, on hand-made scenes."""

import numpy as np
import pytest

from highway_common.path import eval_quintic
from highway_common.world import (VEH_COLUMNS, VEH_LENGTH, VEH_TARGET_Y, VEH_VDES, VEH_VX,
                                  VEH_VY, VEH_WIDTH, VEH_X, VEH_Y)
from sim_node.idm import IDMParams, idm_accel, sort_by_x
from sim_node.mobil import EGO, NO_CAR, MobilParams, _neighbours, lateral_step, mobil_decide
from sim_node.simulator import ego_band

IDM = IDMParams().kernel_args()
LANE_W_M = 3.5
LENGTH_M, WIDTH_M = 5.0, 2.0
DT_S = 0.2
EVERY_STEP = MobilParams(decision_interval_steps=1)
FAR_EGO = (-1000.0, 0.5 * LANE_W_M, 0.0)      # the ego parked far behind, out of every scene


def lane_y(lane):
    return (lane + 0.5) * LANE_W_M


def scene(*cars, n=None):
    """(veh, present) of cars given as (x, lane, vx, v_desired), each on its lane centre."""
    veh = np.zeros((n or len(cars), VEH_COLUMNS))
    present = np.zeros(veh.shape[0], dtype=bool)
    for i, (x, lane, vx, v_des) in enumerate(cars):
        veh[i, [VEH_X, VEH_Y, VEH_VX, VEH_VDES, VEH_LENGTH, VEH_WIDTH]] = (
            x, lane_y(lane), vx, v_des, LENGTH_M, WIDTH_M)
        veh[i, VEH_TARGET_Y] = veh[i, VEH_Y]
        present[i] = True
    return veh, present


def decide(veh, present, mobil=EVERY_STEP, step=0, usable_lanes=2, ego=FAR_EGO,
           ego_v_des=30.0, ego_target_y=None):
    """MOBIL's decisions on a scene; the ego's path ends in its own lane unless told."""
    ex, ey, ev = ego
    ety = ey if ego_target_y is None else ego_target_y
    return mobil_decide(step, ex, ey, ety, ev, LENGTH_M, WIDTH_M, ego_v_des, veh, present,
                        usable_lanes, LANE_W_M, IDM, mobil.kernel_args())


def target_lane(veh, i):
    return int(np.floor(veh[i, VEH_TARGET_Y] / LANE_W_M))


# Car 0 drives at 20 m/s; car 1, 40 m behind it (bumper to bumper) in lane 0, wants 30 m/s.
SLOW_LEADER = (45.0, 0, 20.0, 20.0)
FAST_FOLLOWER = (0.0, 0, 30.0, 30.0)
# Its turn, not the leader's (which would move over to let it pass, politely).
FOLLOWER_TURN = {'mobil': MobilParams(), 'step': 4}


def test_a_car_behind_a_slower_one_changes_to_the_free_left_lane():
    veh, present = scene(SLOW_LEADER, FAST_FOLLOWER)
    assert decide(veh, present, **FOLLOWER_TURN) == 1
    assert veh[1, VEH_TARGET_Y] == lane_y(1)
    assert veh[1, VEH_Y] == lane_y(0)                # it only heads there: no jump
    assert veh[0, VEH_TARGET_Y] == lane_y(0)


@pytest.mark.parametrize('x_m', [0.0, 4.0, -5.0])
def test_no_change_next_to_a_car_in_the_left_lane(x_m):
    veh, present = scene(SLOW_LEADER, FAST_FOLLOWER, (x_m, 1, 30.0, 30.0))
    assert decide(veh, present, **FOLLOWER_TURN) == 0
    assert veh[1, VEH_TARGET_Y] == lane_y(0)


def test_no_change_next_to_the_ego():
    veh, present = scene(SLOW_LEADER, FAST_FOLLOWER)
    assert decide(veh, present, ego=(2.0, lane_y(1), 30.0), **FOLLOWER_TURN) == 0
    assert decide(veh, present, ego=(200.0, lane_y(1), 30.0), **FOLLOWER_TURN) == 1


def test_no_change_into_the_lane_the_ego_is_changing_to():
    # 3 lanes; the ego is in lane 0 beside car 1 (lane 2), on a path to lane 1. Car 1, behind a
    # slow car, would move into lane 1, the ego's target lane, 2 m ahead of the ego's front.
    leader, chooser = (45.0, 2, 20.0, 20.0), (0.0, 2, 30.0, 30.0)
    ego = (-7.0, lane_y(0), 30.0)
    veh, present = scene(leader, chooser)
    assert decide(veh, present, usable_lanes=3, ego=ego, **FOLLOWER_TURN) == 1  # ego stays
    veh, present = scene(leader, chooser)
    assert decide(veh, present, usable_lanes=3, ego=ego, ego_target_y=lane_y(1),
                  **FOLLOWER_TURN) == 0
    assert veh[1, VEH_TARGET_Y] == lane_y(2)
    # Halfway across, with a path back to lane 0: the ego still holds lane 1.
    veh, present = scene(leader, chooser)
    assert decide(veh, present, usable_lanes=3, ego=(ego[0], lane_y(0.5), 30.0),
                  ego_target_y=lane_y(0), **FOLLOWER_TURN) == 0
    # Far behind, its change does not matter to car 1.
    veh, present = scene(leader, chooser)
    assert decide(veh, present, usable_lanes=3, ego=(-300.0, lane_y(0), 30.0),
                  ego_target_y=lane_y(1), **FOLLOWER_TURN) == 1


def swing_path(y0, length_m=50.0):
    """Coefficients of a lane change reversed half-way: from y0, still heading left (slope
    0.06), back to y0 - 0.95 m, which it reaches flat; it swings out 0.455 m first."""
    c = np.zeros(6)
    c[1] = 0.06 * length_m
    c[3], c[4], c[5] = np.linalg.solve([[1, 1, 1], [3, 4, 5], [6, 12, 20]],
                                       [-0.95 - c[1], -c[1], 0.0])
    return c


def test_the_egos_band_covers_where_its_path_swings_out_before_it_returns():
    x0, length, y0 = 100.0, 50.0, 6.2
    c = swing_path(y0, length)
    ys = np.array([eval_quintic(x0 + s * length, x0, length, y0, c)[0]
                   for s in np.linspace(0.0, 1.0, 2001)])
    peak = ys.max()
    assert peak > y0 + 0.3 and abs(ys[-1] - 5.25) < 1e-9
    lo, hi = ego_band(x0, y0, x0, length, y0, c, LANE_W_M)
    assert lo == 5.25
    assert peak - 1e-9 <= hi <= peak + 1e-6       # the extremum itself, refined
    # Past the peak the rest of the path goes straight to its end.
    x_late = x0 + 0.8 * length
    y_late = eval_quintic(x_late, x0, length, y0, c)[0]
    assert ego_band(x_late, y_late, x0, length, y0, c, LANE_W_M) == (5.25, 5.25)


def test_no_change_into_the_lane_the_egos_path_swings_into():
    # 3 lanes; the ego, 0.95 m left of lane 0's centre and still moving left, is on a path
    # back to lane 0 that swings out to 1.4 m left of it first. Car 1 (lane 2, beside it,
    # behind a slow car) would move into lane 1: the path's end alone leaves lane 1 free, the
    # band over the path (as the simulator gives it) does not.
    leader, chooser = (45.0, 2, 20.0, 20.0), (0.0, 2, 30.0, 30.0)
    x0, length, y0 = -7.0, 50.0, lane_y(0) + 0.95
    c = swing_path(y0, length)
    veh, present = scene(leader, chooser)
    assert decide(veh, present, usable_lanes=3, ego=(x0, y0, 30.0), ego_target_y=lane_y(0),
                  **FOLLOWER_TURN) == 1
    lo, hi = ego_band(x0, y0, x0, length, y0, c, LANE_W_M)
    assert lo == lane_y(0) and hi > y0 + 0.4
    veh, present = scene(leader, chooser)
    assert decide(veh, present, usable_lanes=3, ego=(x0, min(y0, lo), 30.0),
                  ego_target_y=max(y0, hi), **FOLLOWER_TURN) == 0
    assert veh[1, VEH_TARGET_Y] == lane_y(2)


def test_no_change_when_the_new_follower_would_brake_harder_than_b_safe():
    fast_behind = (-17.0, 1, 36.0, 36.0)                 # a 12 m gap, 6 m/s faster
    a_after = idm_accel(36.0, 36.0, 12.0, 30.0, IDM)
    assert a_after < -MobilParams().safe_decel_mps2
    veh, present = scene(SLOW_LEADER, FAST_FOLLOWER, fast_behind)
    assert decide(veh, present, **FOLLOWER_TURN) == 0
    # The same car far enough back leaves a safe gap.
    veh, present = scene(SLOW_LEADER, FAST_FOLLOWER, (-150.0, 1, 36.0, 36.0))
    assert decide(veh, present, **FOLLOWER_TURN) == 1


@pytest.mark.parametrize('gap_m, changes', [(50.0, 0), (55.0, 0), (80.0, 1), (100.0, 1)])
def test_no_change_that_makes_the_changer_brake_harder_than_b_safe(gap_m, changes):
    # Car 1, 26 m/s (wants 30) in lane 1, is 7 m behind a 10 m/s car: staying, it brakes at
    # b_max. Lane 0 has a 17 m/s car ahead of it, gap_m bumper to bumper, and no follower.
    # Changing in behind that car brakes it less, so the incentive is positive at every gap;
    # MOBIL refuses the change while the braking there would exceed b_safe.
    a_stay = idm_accel(26.0, 30.0, 7.0, 10.0, IDM)
    a_change = idm_accel(26.0, 30.0, gap_m, 17.0, IDM)
    assert a_change > a_stay + MobilParams().threshold_mps2
    assert (a_change >= -MobilParams().safe_decel_mps2) == bool(changes)
    cars = ((gap_m + LENGTH_M, 0, 17.0, 17.0), (0.0, 1, 26.0, 30.0), (12.0, 1, 10.0, 10.0))
    veh, present = scene(*cars)
    assert decide(veh, present, **FOLLOWER_TURN) == changes        # car 1's turn only
    assert target_lane(veh, 1) == 1 - changes


def test_politeness_weighs_the_new_followers_braking():
    # Lane 0: car 1 at 25 m/s (wants 30) 55 m behind a 25 m/s car; lane 1: car 2, 25 m/s,
    # 30 m behind car 1 (bumper to bumper). Changing frees car 1 a little and makes car 2 brake.
    cars = ((60.0, 0, 25.0, 25.0), (0.0, 0, 25.0, 30.0), (-35.0, 1, 25.0, 25.0))
    own_gain = idm_accel(25.0, 30.0, np.inf, 0.0, IDM) - idm_accel(25.0, 30.0, 55.0, 25.0, IDM)
    follower_gain = idm_accel(25.0, 25.0, 30.0, 25.0, IDM) - 0.0
    left_threshold = MobilParams().threshold_mps2 + MobilParams().keep_right_bias_mps2
    assert -MobilParams().safe_decel_mps2 < follower_gain < -0.5     # moderate braking
    assert own_gain > left_threshold > own_gain + follower_gain
    for politeness, changes in ((0.0, 1), (1.0, 0)):
        veh, present = scene(*cars)
        mobil = MobilParams(politeness=politeness, decision_interval_steps=3)
        assert decide(veh, present, mobil, step=2) == changes, politeness    # car 1's turn
        assert target_lane(veh, 1) == changes


def test_keep_right_a_car_on_a_free_road_returns_to_the_right_lane():
    biased = MobilParams(threshold_mps2=0.1, keep_right_bias_mps2=0.3,
                         decision_interval_steps=1)
    veh, present = scene((0.0, 1, 30.0, 30.0))
    assert decide(veh, present, biased) == 1
    assert target_lane(veh, 0) == 0
    # With a_bias <= a_th (the defaults) a free road gives no reason to move.
    veh, present = scene((0.0, 1, 30.0, 30.0))
    assert decide(veh, present, EVERY_STEP) == 0
    # A slow leader close ahead in the right lane keeps it where it is.
    veh, present = scene((0.0, 1, 30.0, 30.0), (30.0, 0, 20.0, 20.0))
    assert decide(veh, present, biased, step=0) == 0
    assert target_lane(veh, 0) == 1


def test_decisions_are_staggered_over_the_slots():
    mobil = MobilParams(decision_interval_steps=5)
    log = []
    for step in range(10):
        veh, present = scene(SLOW_LEADER, FAST_FOLLOWER, n=6)    # slots 2-5 empty
        log.append((decide(veh, present, mobil, step=step), target_lane(veh, 0),
                    target_lane(veh, 1)))
    # Slot 1 (the fast follower) changes on steps 4 and 9 only; slot 0 (the slow leader) on 0
    # and 5, when it moves over to let the follower pass (politeness, the default p = 0.3).
    assert [s for s, (_, _, lane) in enumerate(log) if lane == 1] == [4, 9]
    assert [s for s, (_, lane, _) in enumerate(log) if lane == 1] == [0, 5]
    assert [s for s, (n, _, _) in enumerate(log) if n] == [0, 4, 5, 9]


def test_lateral_motion_is_rate_limited_first_order_and_ends_on_the_lane_centre():
    mobil = MobilParams()
    veh, present = scene(SLOW_LEADER, FAST_FOLLOWER)
    assert decide(veh, present, **FOLLOWER_TURN) == 1
    ys, vys = [veh[1, VEH_Y]], []
    for _ in range(200):
        lateral_step(veh, present, DT_S, mobil.kernel_args())
        ys.append(veh[1, VEH_Y])
        vys.append(veh[1, VEH_VY])
    dy = np.diff(ys)
    assert np.all(dy >= 0.0) and np.all(dy <= mobil.lateral_speed_mps * DT_S + 1e-12)
    assert vys[0] == mobil.lateral_speed_mps                # 3.5 m away: the rate limit
    assert ys[-1] == lane_y(1) and vys[-1] == 0.0
    # 1 m/s while gain * error >= 1 m/s (13 steps take it from 3.5 m to 0.9 m off), then
    # first order: the error shrinks by 1 - gain * dt = 0.8 a step.
    assert np.all(np.array(vys[:13]) == mobil.lateral_speed_mps)
    assert lane_y(1) - ys[13] == pytest.approx(0.9)
    assert lane_y(1) - ys[13 + 15] == pytest.approx(0.9 * 0.8 ** 15, rel=1e-9)
    assert veh[0, VEH_Y] == lane_y(0) and veh[0, VEH_VY] == 0.0


def test_a_stiff_lateral_gain_never_overshoots_the_lane_centre():
    mobil = MobilParams(lateral_gain_per_s=20.0, lateral_speed_mps=3.0)    # gain * dt = 4
    veh, present = scene(SLOW_LEADER, FAST_FOLLOWER)
    veh[1, VEH_TARGET_Y] = lane_y(1)
    ys = [veh[1, VEH_Y]]
    for _ in range(5):
        lateral_step(veh, present, DT_S, mobil.kernel_args())
        ys.append(veh[1, VEH_Y])
    assert ys == pytest.approx([1.75, 2.35, 2.95, 3.55, 4.15, 4.75])     # at 3 m/s
    for _ in range(3):
        lateral_step(veh, present, DT_S, mobil.kernel_args())
        ys.append(veh[1, VEH_Y])
    assert ys[-3] == ys[-1] == lane_y(1)                # 0.5 m left: it lands, does not jump
    assert veh[1, VEH_VY] == 0.0


def random_scene(rng):
    """Up to 20 cars on 2-4 lanes, same-direction in the usable lanes, oncoming above them."""
    n_lanes = int(rng.integers(2, 5))
    usable = int(rng.integers(1, n_lanes + 1))
    n = int(rng.integers(1, 21))
    veh = np.zeros((n, VEH_COLUMNS))
    present = rng.random(n) < 0.9
    oncoming = (rng.random(n) < 0.2) & (usable < n_lanes)
    oncoming_lane = usable + rng.integers(0, max(n_lanes - usable, 1), n)
    lanes = np.where(oncoming, oncoming_lane, rng.integers(0, usable, n))
    veh[:, VEH_X] = rng.uniform(-100.0, 300.0, n)
    veh[:, VEH_Y] = lane_y(lanes)
    veh[:, VEH_VDES] = rng.uniform(15.0, 35.0, n)
    veh[:, VEH_VX] = np.where(oncoming, -veh[:, VEH_VDES], rng.uniform(10.0, 35.0, n))
    veh[:, VEH_LENGTH] = rng.uniform(4.0, 6.0, n)
    veh[:, VEH_WIDTH] = rng.uniform(1.6, 2.2, n)
    veh[:, VEH_TARGET_Y] = veh[:, VEH_Y]
    ego = (rng.uniform(-100.0, 300.0), lane_y(rng.integers(0, n_lanes)), rng.uniform(0, 30))
    return veh, present, usable, ego


def test_random_scenes_no_car_leaves_the_road_and_none_teleports():
    rng = np.random.default_rng(11)
    mobil = MobilParams(politeness=0.1, threshold_mps2=0.05, keep_right_bias_mps2=0.1)
    args = mobil.kernel_args()
    bound = mobil.lateral_speed_mps * DT_S + 1e-12
    changes = 0
    for _ in range(200):
        veh, present, usable, ego = random_scene(rng)
        same = present & (veh[:, VEH_VX] >= 0.0)
        fixed = veh[~same].copy()
        ex = ego[0]
        for step in range(500):
            y_before = veh[:, VEH_Y].copy()
            changes += mobil_decide(step, ex, ego[1], ego[1], ego[2], LENGTH_M, WIDTH_M, 30.0,
                                    veh,
                                    present, usable, LANE_W_M, IDM, args)
            lateral_step(veh, present, DT_S, args)
            veh[:, VEH_X] += veh[:, VEH_VX] * DT_S                  # constant speeds
            ex += ego[2] * DT_S
            lanes = np.floor(veh[same, VEH_TARGET_Y] / LANE_W_M)
            assert np.all((lanes >= 0) & (lanes < usable))
            y = veh[same, VEH_Y]
            assert np.all((y >= lane_y(0)) & (y <= lane_y(usable - 1)))
            assert np.all(np.abs(veh[:, VEH_Y] - y_before) <= bound)
        moved = veh[~same]
        assert np.array_equal(moved[:, [VEH_Y, VEH_TARGET_Y, VEH_VY]],
                              fixed[:, [VEH_Y, VEH_TARGET_Y, VEH_VY]])
    assert changes > 200                                   # the scenes did change lanes


@pytest.mark.parametrize('field, value', [('politeness', -0.1), ('lateral_speed_mps', 0.0),
                                          ('decision_interval_steps', 0),
                                          ('decision_interval_steps', 2.5),
                                          ('min_gap_m', float('nan')),
                                          ('lateral_gain_per_s', -1.0)])
def test_bad_parameters_name_the_field(field, value):
    with pytest.raises(ValueError, match=f'MobilParams.{field}'):
        MobilParams(**{field: value})


def test_kernel_args_follow_the_declaration_order():
    args = MobilParams(politeness=0.5, decision_interval_steps=3).kernel_args()
    assert args == (0.5, 0.2, 4.0, 0.2, 1.0, 1.0, 2.0, 3)
    assert isinstance(args[-1], int)


def test_sort_by_x_orders_the_present_same_direction_cars_from_any_start():
    rng = np.random.default_rng(3)
    for _ in range(300):
        n = int(rng.integers(0, 30))
        x = np.where(rng.random(n) < 0.3, 10.0 * rng.integers(0, 5, n), rng.uniform(0, 100, n))
        v = np.where(rng.random(n) < 0.2, -20.0, rng.uniform(0.0, 30.0, n))
        length = rng.uniform(4.0, 12.0, n)
        present = rng.random(n) < 0.8
        order = rng.permutation(n)
        m, longest = sort_by_x(x, v, length, present, order)
        cars = present & (v >= 0.0)
        assert sorted(order.tolist()) == list(range(n))            # still a permutation
        assert m == cars.sum() and set(order[:m]) == set(np.flatnonzero(cars))
        assert np.all(np.diff(x[order[:m]]) >= 0.0)
        assert longest == (length[cars].max() if m else 0.0)
        slot_order = np.arange(n)                              # from the slots: a stable sort
        sort_by_x(x, v, length, present, slot_order)
        want = np.flatnonzero(cars)[np.argsort(x[cars], kind='stable')]
        assert np.array_equal(slot_order[:m], want)


def _reference_neighbours(i, lane_centre, ex, ey, ety, veh, present, margin):
    """The documented rule, car by car, in plain Python: (leader, gap, follower, gap, blocked)."""
    xi, wi, li = veh[i, VEH_X], veh[i, VEH_WIDTH], veh[i, VEH_LENGTH]
    lead, lead_gap, fol, fol_gap, blocked = NO_CAR, np.inf, NO_CAR, np.inf, False
    reach = 0.5 * (WIDTH_M + wi) + margin
    if min(ey, ety) - reach < lane_centre < max(ey, ety) + reach:
        if ex > xi:
            lead, lead_gap = EGO, ex - xi - 0.5 * (LENGTH_M + li)
        else:
            fol, fol_gap = EGO, xi - ex - 0.5 * (LENGTH_M + li)
    for j in range(len(veh)):
        reach = 0.5 * (veh[j, VEH_WIDTH] + wi) + margin
        if not present[j] or j == i or (abs(veh[j, VEH_Y] - lane_centre) >= reach
                                        and abs(veh[j, VEH_TARGET_Y] - lane_centre) >= reach):
            continue
        half_l = 0.5 * (veh[j, VEH_LENGTH] + li)
        gap = abs(veh[j, VEH_X] - xi) - half_l
        if veh[j, VEH_VX] < 0.0:
            blocked |= veh[j, VEH_X] + half_l > xi
        elif veh[j, VEH_X] > xi and gap < lead_gap:
            lead, lead_gap = j, gap
        elif veh[j, VEH_X] <= xi and gap < fol_gap:
            fol, fol_gap = j, gap
    return lead, lead_gap, fol, fol_gap, blocked


def test_the_search_finds_each_lanes_neighbours_as_the_rule_says():
    # Random dense scenes: cars mid-change, trucks, oncoming and absent cars, the ego; cars
    # level with each other and equal gaps (x on a 10 m grid) for the tie rule; the x order
    # the search walks starts from a random permutation.
    rng = np.random.default_rng(0)
    n, lanes = 24, 4
    out = np.empty((3, 5))
    for _ in range(200):
        veh = np.zeros((n, VEH_COLUMNS))
        lane = rng.integers(0, lanes, n)
        veh[:, VEH_X] = np.where(rng.random(n) < 0.3, 10.0 * rng.integers(0, 40, n),
                                 rng.uniform(0.0, 400.0, n))
        veh[:, VEH_VX] = np.where(rng.random(n) < 0.1, -25.0, rng.uniform(15.0, 30.0, n))
        veh[:, VEH_Y] = lane_y(lane) + np.where(rng.random(n) < 0.2, rng.uniform(-1.5, 1.5, n), 0)
        veh[:, VEH_TARGET_Y] = lane_y(np.clip(lane + rng.integers(-1, 2, n), 0, lanes - 1))
        veh[:, VEH_LENGTH] = rng.choice([4.5, 5.0, 12.0], n)
        veh[:, VEH_WIDTH] = rng.choice([WIDTH_M, 1.7, 2.5], n)
        present = rng.random(n) < 0.9
        ex, ey = 200.0, rng.uniform(0.0, lanes * LANE_W_M)
        ety = lane_y(rng.integers(0, lanes)) if rng.random() < 0.5 else ey
        order = rng.permutation(n)
        m, longest = sort_by_x(veh[:, VEH_X], veh[:, VEH_VX], veh[:, VEH_LENGTH], present, order)
        for p, i in enumerate(order[:m]):
            centres = (veh[i, VEH_TARGET_Y], rng.uniform(0, 14), lane_y(rng.integers(0, lanes)))
            _neighbours(i, p, *centres, True, True, ex, ey, ety, LENGTH_M, WIDTH_M, veh, present,
                        order, m, longest, IDM[6], out)
            for k, centre in enumerate(centres):
                want = _reference_neighbours(i, centre, ex, ey, ety, veh, present, IDM[6])
                got = (int(out[k, 0]), out[k, 1], int(out[k, 2]), out[k, 3], out[k, 4] > 0)
                assert got == want, (i, k)
