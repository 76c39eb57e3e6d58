"""The IDM of the other cars: the leader each car follows, against a scan of every pair."""

import numpy as np

from highway_common.world import VEH_COLUMNS, VEH_LENGTH, VEH_TARGET_Y, VEH_VDES, VEH_WIDTH, \
    VEH_Y
from sim_node.idm import (IDMParams, free_terms, idm_accel, idm_accels, idm_accels_sorted,
                          sort_by_x, traffic_accel)

IDM = IDMParams().kernel_args()
EQ10 = IDMParams(model='eq10').kernel_args()
EGO_LENGTH_M, EGO_WIDTH_M = 5.0, 2.0


def random_cars(rng, n):
    """(x, v, veh, present): lanes of 3.5 m, cars mid-change (a third of them heading for a
    neighbouring lane), trucks, oncoming, absent cars; a third of the x on a 10 m grid, so
    that cars stand level and gaps tie."""
    veh = np.zeros((n, VEH_COLUMNS))
    lane = rng.integers(0, 4, n)
    veh[:, VEH_Y] = 1.75 + 3.5 * lane + np.where(
        rng.random(n) < 0.2, rng.uniform(-1.75, 1.75, n), 0.0)
    veh[:, VEH_TARGET_Y] = np.where(rng.random(n) < 0.3,
                                    1.75 + 3.5 * np.clip(lane + rng.choice([-1, 1], n), 0, 3),
                                    veh[:, VEH_Y])
    veh[:, VEH_LENGTH] = rng.choice([4.5, 5.0, 12.0], n)
    veh[:, VEH_WIDTH] = rng.choice([1.7, 2.0, 2.5], n)
    veh[:, VEH_VDES] = np.where(rng.random(n) < 0.05, 0.0, rng.uniform(15.0, 35.0, n))
    x = np.where(rng.random(n) < 0.3, 10.0 * rng.integers(0, 30, n), rng.uniform(0, 300, n))
    v = np.where(rng.random(n) < 0.15, -25.0, rng.uniform(0.0, 35.0, n))
    present = rng.random(n) < 0.9
    return x, v, veh, present


def bands_meet(a, b, reach):
    """Whether the intervals spanned by the pairs ``a`` and ``b`` come closer than ``reach``
    (an interval test written independently of the kernel's distance form)."""
    a_lo, a_hi = sorted(a)
    b_lo, b_hi = sorted(b)
    if a_lo == a_hi and b_lo == b_hi:
        return abs(a_lo - b_lo) < reach
    return a_lo < b_hi + reach and b_lo < a_hi + reach


def reference_accels(ex, ey, ety, ev, x, v, veh, present, params):
    """Every pair looked at, in plain Python: the nearest car ahead whose lateral band (y to
    target y; the ego's from ``ey`` to ``ety``) meets the car's own (bumper to bumper; on
    equal gaps the ego, then the lower slot), then the IDM."""
    margin = params[6]
    acc = np.zeros(len(x))
    for i in range(len(x)):
        if not present[i] or v[i] < 0.0:
            continue
        band, wi, li = (veh[i, VEH_Y], veh[i, VEH_TARGET_Y]), veh[i, VEH_WIDTH], veh[i, VEH_LENGTH]
        gap, v_lead = np.inf, 0.0
        if ev >= 0.0 and ex > x[i] and bands_meet((ey, ety), band,
                                                   0.5 * (EGO_WIDTH_M + wi) + margin):
            gap, v_lead = ex - x[i] - 0.5 * (EGO_LENGTH_M + li), ev
        for j in range(len(x)):
            if j == i or not present[j] or v[j] < 0.0 or x[j] <= x[i]:
                continue
            if not bands_meet((veh[j, VEH_Y], veh[j, VEH_TARGET_Y]), band,
                              0.5 * (veh[j, VEH_WIDTH] + wi) + margin):
                continue
            g = x[j] - x[i] - 0.5 * (veh[j, VEH_LENGTH] + li)
            if g < gap:
                gap, v_lead = g, v[j]
        acc[i] = idm_accel(v[i], veh[i, VEH_VDES], gap, v_lead, params)
    return acc


def test_each_car_follows_the_nearest_overlapping_car_ahead_as_a_scan_of_every_pair():
    rng = np.random.default_rng(5)
    for params in (IDM, EQ10):
        for _ in range(300):
            n = int(rng.integers(0, 26))
            x, v, veh, present = random_cars(rng, n)
            ex, ey, ev = rng.uniform(0, 300), 1.75 + 3.5 * rng.integers(0, 4), rng.uniform(0, 35)
            ety = rng.choice([ey, ey + 3.5, ey - 3.5, ey + rng.uniform(-2.0, 2.0)])
            want = reference_accels(ex, ey, ety, ev, x, v, veh, present, params)
            acc = np.empty(n)
            idm_accels(ex, ey, ety, ev, EGO_LENGTH_M, EGO_WIDTH_M, x, v, veh, present, params,
                       acc)
            assert np.array_equal(acc, want)
            # The simulator's path: its order kept from an earlier step (any permutation).
            order = rng.permutation(n)
            m, longest = sort_by_x(x, v, veh[:, VEH_LENGTH], present, order)
            free = np.empty(n)
            free_terms(v, veh[:, VEH_VDES], order, m, params, free)
            acc_sorted = np.empty(n)
            idm_accels_sorted(ex, ey, ety, ev, EGO_LENGTH_M, EGO_WIDTH_M, x, v, veh, order, m,
                              longest, free, params, acc_sorted)
            assert np.array_equal(acc_sorted, want)


def test_the_free_term_split_gives_idm_accel_bit_for_bit():
    rng = np.random.default_rng(6)
    for params in (IDM, EQ10):
        for _ in range(2000):
            v, v_des = rng.uniform(-1.0, 40.0), rng.choice([0.0, rng.uniform(1.0, 40.0)])
            gap = rng.choice([np.inf, rng.uniform(-3.0, 200.0)])
            v_lead = rng.uniform(0.0, 40.0)
            order = np.zeros(1, dtype=np.int64)
            free = np.full(1, np.nan)
            free_terms(np.array([v]), np.array([v_des]), order, 1, params, free)
            assert traffic_accel(free[0], v, v_des, gap, v_lead, params) \
                == idm_accel(v, v_des, gap, v_lead, params)


def test_a_car_changing_lanes_follows_and_is_followed_in_both_lanes():
    """The held-out collision of docs/generalization_notes.md, by hand: a faster car 13 m
    behind the ego in the next lane, changing into the ego's lane, brakes for the ego; a car
    of the target lane behind the changer follows it; a car in the lane that the ego's path
    heads for follows the ego; with every band a point, the changer and that car see none."""
    lanes = (1.75, 5.25, 8.75)
    veh = np.zeros((4, VEH_COLUMNS))
    veh[:, VEH_LENGTH], veh[:, VEH_WIDTH], veh[:, VEH_VDES] = 5.0, 2.0, 30.0
    x = np.array([87.0, 60.0, 80.0, 300.0])
    v = np.array([27.0, 27.0, 27.0, 27.0])
    veh[:, VEH_Y] = (lanes[1], lanes[0], lanes[2], lanes[1])
    veh[:, VEH_TARGET_Y] = (lanes[0], lanes[0], lanes[2], lanes[1])
    present = np.array([True, True, True, False])          # the fourth: absent
    ex, ey, ev = 100.0, lanes[0], 17.0
    free = idm_accel(27.0, 30.0, np.inf, 0.0, IDM)
    for ety, follows_ego in ((lanes[0], False), (lanes[2], True)):
        acc = np.empty(4)
        idm_accels(ex, ey, ety, ev, EGO_LENGTH_M, EGO_WIDTH_M, x, v, veh, present, IDM, acc)
        assert acc[0] == idm_accel(27.0, 30.0, ex - x[0] - 5.0, ev, IDM) < -5.0
        assert acc[1] == idm_accel(27.0, 30.0, x[0] - x[1] - 5.0, 27.0, IDM)
        assert acc[2] == (idm_accel(27.0, 30.0, ex - x[2] - 5.0, ev, IDM) if follows_ego
                          else free)
    point = veh.copy()
    point[:, VEH_TARGET_Y] = point[:, VEH_Y]
    acc = np.empty(4)
    idm_accels(ex, ey, ey, ev, EGO_LENGTH_M, EGO_WIDTH_M, x, v, point, present, IDM, acc)
    assert acc[0] == acc[2] == free
    assert acc[1] == idm_accel(27.0, 30.0, ex - x[1] - 5.0, ev, IDM)     # the ego, 35 m on


def test_the_egos_band_ends_exactly_on_the_lane_centre_its_path_ends_near():
    from sim_node.simulator import LANE_SNAP_M, ego_band
    c = np.zeros(6)
    for y_end, want in ((5.25 + 2e-13, 5.25), (5.25 - 0.4 * LANE_SNAP_M, 5.25),
                        (1.75 - 1e-7, 1.75), (5.0, 5.0), (5.25 + 2 * LANE_SNAP_M, None)):
        c[:] = 0.0
        c[5] = y_end - 1.75                   # q(1) = c5: the path ends at y_end
        got = ego_band(10.0, 1.75, 10.0, 50.0, 1.75, c, 3.5)
        want = want if want is not None else 1.75 + c[5]
        assert got == (want, want), (y_end, got)

