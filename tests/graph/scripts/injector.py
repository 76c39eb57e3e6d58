"""A foreign publisher on the graph's world topics: imports rclpy and messages, nothing else.

Usage: ``injector.py OUT.json MODE [COUNT]``. It waits for the graph's first ``/clock`` and
for its publishers to match the graph's readers, then publishes COUNT messages of every kind
of the mode on ``ego/odometry`` and ``traffic/objects`` (round robin, about 20 a second, slow
enough for the readers' queues), and keeps listening to ``/diagnostics`` until SIGINT or
SIGTERM; then it writes OUT.json:
``{'sent': {kind: {topic: n}}, 'diagnostics': {node: {key: value}}}``.

Modes: ``malformed`` (every kind below that a node must reject), ``competing`` (valid-
looking messages of the current tick, from a second publisher).
"""

import json
import math
import pathlib
import signal
import struct
import sys
import threading
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import PointCloud2, PointField

QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                 reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
DT_NS = 200_000_000
FUTURE_NS = 2_145_916_800 * 10**9                     # 2038-01-01
FIELDS = ('id', 'x', 'y', 'vx', 'vy', 'length', 'width')
BIG = [(float(k), 100.0 + k, 1.75, 20.0, 0.0, 5.0, 2.0) for k in range(100_000)]
"""A cloud of 10^5 points (5.6 MB)."""


def stamp(ns):
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


def odometry(ns, x=100.0, y=1.75, v=30.0):
    msg = Odometry()
    msg.header.stamp, msg.header.frame_id, msg.child_frame_id = stamp(ns), 'map', 'base_link'
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.w = 1.0
    msg.twist.twist.linear.x = v
    return msg


def cloud(ns, points, row_step=None, width=None):
    msg = PointCloud2()
    msg.header.stamp, msg.header.frame_id = stamp(ns), 'map'
    msg.height, msg.width = 1, len(points) if width is None else width
    msg.fields = [PointField(name=n, offset=8 * k, datatype=PointField.FLOAT64, count=1)
                  for k, n in enumerate(FIELDS)]
    msg.point_step = 8 * len(FIELDS)
    msg.row_step = msg.point_step * msg.width if row_step is None else row_step
    msg.data = b''.join(struct.pack('<7d', *p) for p in points)
    msg.is_dense = True
    return msg


def car(x=200.0, y=1.75, vx=20.0):
    return (0.0, x, y, vx, 0.0, 5.0, 2.0)


def malformed_kinds(now):
    """{kind: (topic, message)} factories of everything a node must reject, at sim time now."""
    tick = now // DT_NS * DT_NS
    many = [car(x=100.0 + k) for k in range(2)]
    return {
        'future_stamp': lambda i: [('ego/odometry', odometry(FUTURE_NS)),
                                   ('traffic/objects', cloud(FUTURE_NS, [car()]))],
        'many_future_stamps': lambda i: [('traffic/objects',
                                          cloud(FUTURE_NS + i * DT_NS, [car(x=math.nan)]))],
        'past_stamp': lambda i: [('ego/odometry', odometry(max(tick - 10 * DT_NS, 0) - DT_NS))],
        'nan': lambda i: [('ego/odometry', odometry(tick, x=math.nan)),
                          ('traffic/objects', cloud(tick, [car(vx=math.nan)]))],
        'inf': lambda i: [('ego/odometry', odometry(tick, v=math.inf))],
        'huge': lambda i: [('ego/odometry', odometry(tick, x=1e300)),
                           ('traffic/objects', cloud(tick, [car(x=1e300)]))],
        'bad_row_step': lambda i: [('traffic/objects', cloud(tick, many, row_step=7))],
        'too_many_points': lambda i: [('traffic/objects', cloud(tick, BIG))],
        'off_grid_unpaired': lambda i: [('ego/odometry', odometry(tick + 1))],
    }


def competing_kinds(now):
    tick = now // DT_NS * DT_NS + DT_NS                     # the next tick, before the sim
    return {'competing': lambda i: [('ego/odometry', odometry(tick, x=50.0 + i)),
                                    ('traffic/objects', cloud(tick, [car(x=400.0 + i)]))]}


class Injector:
    def __init__(self, mode, count):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('foreign_injector', context=self.context)
        self.clock_ns = None
        self.diagnostics = {}
        self.lock = threading.Lock()
        self.mode, self.count = mode, count
        self.pubs = {'ego/odometry': self.node.create_publisher(Odometry, 'ego/odometry', QOS),
                     'traffic/objects': self.node.create_publisher(PointCloud2,
                                                                   'traffic/objects', QOS)}
        self.node.create_subscription(Clock, '/clock', self.on_clock, QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self.on_diag, QOS)
        self.sent = {}
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def on_clock(self, msg):
        with self.lock:
            self.clock_ns = msg.clock.sec * 10**9 + msg.clock.nanosec

    def on_diag(self, msg):
        with self.lock:
            for status in msg.status:
                self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}

    def run(self, stop):
        # Send nothing before every reader of the graph is matched (else it is lost unseen).
        readers = {'ego/odometry': 3, 'traffic/objects': 2}
        while not stop.is_set() and (
                self.clock_ns is None
                or any(self.pubs[t].get_subscription_count() < n for t, n in readers.items())):
            time.sleep(0.005)
        kinds = (malformed_kinds if self.mode == 'malformed' else competing_kinds)(0)
        for i in range(self.count):
            for kind in kinds:
                if stop.is_set():
                    return
                with self.lock:
                    now = self.clock_ns
                factory = (malformed_kinds if self.mode == 'malformed'
                           else competing_kinds)(now)[kind]
                for topic, msg in factory(i):
                    self.pubs[topic].publish(msg)
                    counts = self.sent.setdefault(kind, {})
                    counts[topic] = counts.get(topic, 0) + 1
                time.sleep(0.05)

    def write(self, path):
        with self.lock:
            data = {'sent': self.sent, 'diagnostics': self.diagnostics}
        pathlib.Path(path).write_text(json.dumps(data))

    def close(self):
        self.executor.shutdown()
        self.thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def main():
    out, mode = sys.argv[1], sys.argv[2]
    count = int(sys.argv[3]) if len(sys.argv) > 3 else 3
    stop = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: stop.set())
    injector = Injector(mode, count)
    worker = threading.Thread(target=injector.run, args=(stop,), daemon=True)
    worker.start()
    while not stop.is_set():
        injector.write(out + '.partial')
        time.sleep(0.1)
    injector.write(out)
    injector.close()


if __name__ == '__main__':
    main()
