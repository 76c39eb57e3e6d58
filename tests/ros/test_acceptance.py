"""Tick acceptance and message plausibility, as the nodes apply them (no DDS needed)."""

import math

import numpy as np
import pytest

from highway_common.scenarios import get_scenario
from highway_common.world import VEH_X
from highway_ros.conversions import MessageBounds, MessageError, ego_of_odometry, odometry_msg
from highway_ros.ticks import DuplicateStamp, TickSync, TickWindow
from highway_ros.traffic import cloud_msg, vehicles_of_cloud

DT = 200_000_000


def window_at(now_ns, **kwargs):
    return TickWindow(DT, clock_ns=lambda: now_ns, **kwargs)


def test_the_window_takes_the_current_and_the_next_tick_and_two_behind():
    window = window_at(10 * DT)
    for k in (8, 9, 10, 11):
        window.check('ego/odometry', k * DT)
    for k in (7, 12, 10_000_000_000):
        with pytest.raises(MessageError, match='ego/odometry: stamp .* outside the accepted'):
            window.check('ego/odometry', k * DT)
    with pytest.raises(MessageError, match='not on the tick grid'):
        window.check('ego/odometry', 10 * DT + 1)
    assert window.capacity == 4


def test_before_the_first_clock_only_the_first_ticks_are_taken():
    window = window_at(0)
    window.check('traffic/objects', 0)
    window.check('traffic/objects', DT)
    with pytest.raises(MessageError):
        window.check('traffic/objects', 2145916800 * 10**9)       # 2038
    with pytest.raises(MessageError, match='negative'):
        window.check('traffic/objects', -DT)                      # inside [-2, +1] ticks


def test_without_sim_time_the_grid_is_still_checked():
    window = TickWindow(DT)
    window.check('x', 10**9 * DT)
    with pytest.raises(MessageError, match='grid'):
        window.check('x', 3)


def test_a_different_second_message_of_a_stamp_is_a_duplicate_and_the_first_is_kept():
    sync = TickSync(('a', 'b'), depth=4)
    assert sync.add('a', DT, (1.0, 2.0), same=lambda x, y: x == y) is None
    with pytest.raises(DuplicateStamp, match='first one received is kept'):
        sync.add('a', DT, (9.0, 9.0), same=lambda x, y: x == y)
    assert sync.add('a', DT, (1.0, 2.0), same=lambda x, y: x == y) is None   # a repeat
    assert sync.add('b', DT, 'B') == {'a': (1.0, 2.0), 'b': 'B'}


def test_the_sync_keeps_at_most_depth_stamps_per_topic():
    sync = TickSync(('a', 'b'), depth=2)
    for k in range(5):
        sync.add('a', k * DT, k)
    assert sync.add('b', 4 * DT, 'x') == {'a': 4, 'b': 'x'}
    assert sync.add('b', 2 * DT, 'x') is None            # tick 2 was evicted, and forgotten


def scenario_cloud(x=100.0, y=1.75, vx=20.0, length=5.0, width=2.0):
    vehicles = np.zeros((2, 6))
    vehicles[0] = (x, y, vx, vx, length, width)
    return cloud_msg(0, vehicles, np.array([True, False]))


@pytest.mark.parametrize('change, field', [
    ({'x': 1e300}, r'point 0\.x is implausible'),
    ({'y': 40.0}, r'point 0\.y is implausible'),
    ({'vx': 500.0}, r'point 0 \(vx, vy\) is implausible'),
    ({'length': 80.0}, 'length/width are implausible'),
])
def test_implausible_clouds_are_rejected_naming_the_field(change, field):
    bounds = MessageBounds.for_scenario(get_scenario('oncoming'))
    vehicles, present = vehicles_of_cloud(scenario_cloud(), 2, bounds)
    assert present[0] and vehicles[0, VEH_X] == 100.0
    with pytest.raises(MessageError, match=field):
        vehicles_of_cloud(scenario_cloud(**change), 2, bounds)


def test_row_step_is_checked_for_height_one_and_big_clouds_are_refused_unread():
    msg = scenario_cloud()
    msg.row_step += 1
    with pytest.raises(MessageError, match='row_step 65 does not equal point_step'):
        vehicles_of_cloud(msg, 2)
    big = scenario_cloud()
    big.width = 100_000
    with pytest.raises(MessageError, match='100000 points, at most 2 vehicles'):
        vehicles_of_cloud(big, 2)


def test_implausible_odometry_is_rejected():
    bounds = MessageBounds.for_scenario(get_scenario('overtake'))
    assert ego_of_odometry(odometry_msg(0, 10.0, 1.75, 30.0, 0.0), bounds)[0] == 10.0
    for args, field in (((1e300, 1.75, 30.0, 0.0), 'pose.position.x'),
                        ((0.0, -50.0, 30.0, 0.0), 'pose.position.y'),
                        ((0.0, 1.75, 1e4, 0.0), 'twist.linear')):
        with pytest.raises(MessageError, match=field):
            ego_of_odometry(odometry_msg(0, *args), bounds)
    assert math.isclose(MessageBounds().road_width_m, 7.0)
