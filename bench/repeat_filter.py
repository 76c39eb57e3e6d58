"""Cost of the recorder's ``--skip-repeats`` per message: the repeat filter against decoding.

For messages shaped as the graph's heaviest ones (a path of 51 poses, a marker array of
``--cars`` + 1 markers, odometry, a traffic cloud), the time to tell a new tick's message
from the topic's last one, with :class:`highway_bringup.repeats.RepeatFilter` (its stamp test)
and by decoding both and comparing (what the recorder did before the filter). A copy whose
padding differs is decoded either way and is not measured. Medians of ``--repeats`` rounds
of ``--number`` calls each.

    .venv/bin/python bench/repeat_filter.py [--cars 24] [--number 500] [--repeats 5]
"""

import argparse
import statistics
import time


def messages(cars):
    """(name, a message of tick 1, the same message at tick 2) for each measured type."""
    from builtin_interfaces.msg import Time
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Odometry, Path
    from sensor_msgs.msg import PointCloud2, PointField
    from visualization_msgs.msg import Marker, MarkerArray

    def at(sec):
        stamp = Time(sec=sec, nanosec=200_000_000)
        path = Path()
        path.header.stamp, path.header.frame_id = stamp, 'map'
        path.poses = [PoseStamped() for _ in range(51)]
        for k, pose in enumerate(path.poses):
            pose.header.stamp, pose.header.frame_id = stamp, 'map'
            pose.pose.position.x = float(k)
        array = MarkerArray()
        array.markers = [Marker() for _ in range(cars + 1)]
        for k, marker in enumerate(array.markers):
            marker.header.stamp, marker.header.frame_id = stamp, 'map'
            marker.ns, marker.id, marker.pose.position.x = 'traffic', k, float(k)
        odom = Odometry()
        odom.header.stamp, odom.header.frame_id, odom.child_frame_id = stamp, 'map', 'ego'
        cloud = PointCloud2()
        cloud.header.stamp, cloud.header.frame_id = stamp, 'map'
        cloud.fields = [PointField(name=n, offset=8 * i, datatype=8, count=1)
                        for i, n in enumerate(('id', 'x', 'y', 'vx', 'vy', 'length', 'width',
                                               'v_desired'))]
        cloud.height, cloud.width, cloud.point_step = 1, cars, 64
        cloud.row_step, cloud.data = 64 * cars, bytes(64 * cars)
        return {'planning/trajectory (51 poses)': path,
                f'viz/markers ({cars + 1} markers)': array,
                'ego/odometry': odom, f'traffic/objects ({cars} cars)': cloud}

    first, second = at(1), at(2)
    return [(name, first[name], second[name]) for name in first]


def median_us(call, number, repeats):
    rounds = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            call()
        rounds.append((time.perf_counter() - t0) / number * 1e6)
    return statistics.median(rounds)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--cars', type=int, default=24, help='cars of the traffic messages')
    parser.add_argument('--number', type=int, default=500, help='calls per round')
    parser.add_argument('--repeats', type=int, default=5, help='rounds (the median is shown)')
    args = parser.parse_args(argv)
    from rclpy.serialization import deserialize_message, serialize_message

    from highway_bringup.repeats import RepeatFilter
    print(f"{'message':34s} {'bytes':>6s} {'filter, new [us]':>17s} {'decoded, new [us]':>18s}")
    for name, old, new in messages(args.cars):
        cls, a, b = type(old), serialize_message(old), serialize_message(new)
        repeats = RepeatFilter()

        def filtered():
            repeats.last['t'] = a
            repeats.is_repeat('t', b, cls)

        def decoded():
            return deserialize_message(a, cls) == deserialize_message(b, cls)

        print(f'{name:34s} {len(b):6d} {median_us(filtered, args.number, args.repeats):17.2f} '
              f'{median_us(decoded, args.number, args.repeats):18.1f}')


if __name__ == '__main__':
    main()
