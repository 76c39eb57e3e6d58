"""Test publisher: N messages of six interface types, their CDR bytes written to a JSON file.

Usage: publisher.py COUNT OUT.json [--period S]. Prints 'ready', waits (deadline) for a
subscriber on every topic, publishes, waits until the messages are acknowledged, prints
'published N' and exits 0 (3: no subscriber in time).
"""

import sys
import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import AccelStamped, PoseStamped
from nav_msgs.msg import Odometry, Path
import rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from script_io import finish
from sensor_msgs.msg import PointCloud2, PointField


def stamp(msg, i):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i * 200_000_000, 1_000_000_000)
    msg.header.frame_id = 'map'


def make(topic, i):
    if topic == '/clock':
        m = Clock()
        m.clock.sec, m.clock.nanosec = divmod(i * 200_000_000, 1_000_000_000)
    elif topic == 'ego/odometry':
        m = Odometry()
        stamp(m, i)
        m.child_frame_id = 'base_link'
        m.pose.pose.position.x = 33.3 * i
        m.pose.pose.position.y = 1.75 + 0.01 * i
        m.pose.covariance[7] = 0.5 * i
        m.twist.twist.linear.x = 30.0 + i / 7.0
    elif topic == 'traffic/objects':
        m = PointCloud2()
        stamp(m, i)
        m.fields = [PointField(name=n, offset=8 * k, datatype=8, count=1)
                    for k, n in enumerate(('id', 'x', 'y'))]
        m.height, m.width, m.point_step, m.row_step = 1, 2, 24, 48
        m.is_dense = True
        import struct
        m.data = struct.pack('<6d', 0.0, 100.0 + i, 1.75, 1.0, 250.0 - i, 5.25)
    elif topic == 'planning/trajectory':
        m = Path()
        stamp(m, i)
        for k in range(3):
            p = PoseStamped()
            stamp(p, i)
            p.pose.position.x = float(10 * k + i)
            m.poses.append(p)
    elif topic == 'control/command':
        m = AccelStamped()
        stamp(m, i)
        m.header.frame_id = 'base_link'
        m.accel.linear.x = -0.25 * i
    else:
        m = DiagnosticStatus(name='highway_sim/episode', hardware_id='overtake',
                             message='running', level=b'\x00')
        m.values = [KeyValue(key='stamp_ns', value=str(i * 200_000_000)),
                    KeyValue(key='step', value=str(i))]
    return m


TYPES = {'/clock': Clock, 'ego/odometry': Odometry, 'traffic/objects': PointCloud2,
         'planning/trajectory': Path, 'control/command': AccelStamped,
         'sim/episode': DiagnosticStatus}


def main():
    count, out = int(sys.argv[1]), sys.argv[2]
    period = float(sys.argv[sys.argv.index('--period') + 1]) if '--period' in sys.argv else 0.002
    rclpy.init()
    node = rclpy.create_node('test_publisher')
    # Every message stays in the writer's history until acknowledged: a recorder's reader
    # that matches this writer a little after the writer matched it is repaired from it.
    qos = QoSProfile(depth=max(10, count), reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(cls, t, qos) for t, cls in TYPES.items()}
    print('ready', flush=True)
    deadline = time.monotonic() + 30.0
    while any(p.get_subscription_count() == 0 for p in pubs.values()):
        if time.monotonic() > deadline:
            print('no subscriber', flush=True)
            return 3
        time.sleep(0.01)
    sent = []
    for i in range(count):
        for topic, pub in pubs.items():
            data = serialize_message(make(topic, i))
            pub.publish(data)
            sent.append(['/' + topic.lstrip('/'), data.hex()])
        time.sleep(period)
    for pub in pubs.values():
        pub.wait_for_all_acked(Duration(seconds=10))
    return finish(node, out, sent, f'published {len(sent)}')


if __name__ == '__main__':
    sys.exit(main())
