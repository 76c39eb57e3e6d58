"""Test subscriber: raw messages of the given topics, in arrival, written to a JSON file.

Usage: subscriber.py OUT.json EXPECTED TOPIC=pkg/msg/Type ... Prints 'ready', collects until
EXPECTED messages arrived (or 30 s passed), writes [topic, hex, source_timestamp] lists.
"""

import importlib
import sys
import time

import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from script_io import finish


def main():
    out, expected = sys.argv[1], int(sys.argv[2])
    rclpy.init()
    node = rclpy.create_node('test_subscriber')
    got = []
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    for spec in sys.argv[3:]:
        topic, type_name = spec.split('=')
        pkg, _, name = type_name.split('/')
        cls = getattr(importlib.import_module(f'{pkg}.msg'), name)

        def callback(data, info, topic=topic):
            got.append([topic, data.hex(), info['source_timestamp']])

        node.create_subscription(cls, topic, callback, qos, raw=True)
    print('ready', flush=True)
    deadline = time.monotonic() + 30.0
    while len(got) < expected and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    return finish(node, out, got, f'received {len(got)}')


if __name__ == '__main__':
    sys.exit(main())
