"""The IDM of the other cars: the leader each car follows, against a scan of every pair."""

import numpy as np

from highway_common.world import VEH_COLUMNS, VEH_LENGTH, VEH_VDES, VEH_WIDTH, VEH_Y
from sim_node.idm import (IDMParams, free_terms, idm_accel, idm_accels, idm_accels_sorted,
                          sort_by_x, traffic_accel)

IDM = IDMParams().kernel_args()
EQ10 = IDMParams(model='eq10').kernel_args()
EGO_LENGTH_M, EGO_WIDTH_M = 5.0, 2.0


def random_cars(rng, n):
    """(x, v, veh, present): lanes of 3.5 m, cars mid-change, trucks, oncoming, absent cars;
    a third of the x on a 10 m grid, so that cars stand level and gaps tie."""
    veh = np.zeros((n, VEH_COLUMNS))
    veh[:, VEH_Y] = 1.75 + 3.5 * rng.integers(0, 4, n) + np.where(
        rng.random(n) < 0.2, rng.uniform(-1.75, 1.75, n), 0.0)
    veh[:, VEH_LENGTH] = rng.choice([4.5, 5.0, 12.0], n)
    veh[:, VEH_WIDTH] = rng.choice([1.7, 2.0, 2.5], n)
    veh[:, VEH_VDES] = np.where(rng.random(n) < 0.05, 0.0, rng.uniform(15.0, 35.0, n))
    x = np.where(rng.random(n) < 0.3, 10.0 * rng.integers(0, 30, n), rng.uniform(0, 300, n))
    v = np.where(rng.random(n) < 0.15, -25.0, rng.uniform(0.0, 35.0, n))
    present = rng.random(n) < 0.9
    return x, v, veh, present


def reference_accels(ex, ey, ev, x, v, veh, present, params):
    """Every pair looked at, in plain Python: the nearest laterally overlapping car ahead
    (bumper to bumper; on equal gaps the ego, then the lower slot), then the IDM."""
    margin = params[6]
    acc = np.zeros(len(x))
    for i in range(len(x)):
        if not present[i] or v[i] < 0.0:
            continue
        yi, wi, li = veh[i, VEH_Y], veh[i, VEH_WIDTH], veh[i, VEH_LENGTH]
        gap, v_lead = np.inf, 0.0
        if ev >= 0.0 and ex > x[i] and abs(ey - yi) < 0.5 * (EGO_WIDTH_M + wi) + margin:
            gap, v_lead = ex - x[i] - 0.5 * (EGO_LENGTH_M + li), ev
        for j in range(len(x)):
            if j == i or not present[j] or v[j] < 0.0 or x[j] <= x[i]:
                continue
            if abs(veh[j, VEH_Y] - yi) >= 0.5 * (veh[j, VEH_WIDTH] + wi) + margin:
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
            want = reference_accels(ex, ey, ev, x, v, veh, present, params)
            acc = np.empty(n)
            idm_accels(ex, ey, ev, EGO_LENGTH_M, EGO_WIDTH_M, x, v, veh, present, params, acc)
            assert np.array_equal(acc, want)
            # The simulator's path: its order kept from an earlier step (any permutation).
            order = rng.permutation(n)
            m, longest = sort_by_x(x, v, veh[:, VEH_LENGTH], present, order)
            free = np.empty(n)
            free_terms(v, veh[:, VEH_VDES], order, m, params, free)
            acc_sorted = np.empty(n)
            idm_accels_sorted(ex, ey, ev, EGO_LENGTH_M, EGO_WIDTH_M, x, v, veh, order, m,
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
