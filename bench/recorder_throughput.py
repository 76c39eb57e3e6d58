"""Recorder throughput: a publisher process at a high rate, ``highway-record`` in another.

For each target rate, a publisher process sends pre-serialized messages of the graph's types
(``ego/odometry`` and ``traffic/objects`` with 8 cars, alternating; about 0.5 KB each) with the
interface QoS (reliable, volatile, keep-last 10) for ``--seconds``; the real ``highway-record``
CLI records them. The publisher then waits until its messages are acknowledged, the recorder
gets SIGINT and finishes the bag, and the bag is read back. Printed per rate: messages sent,
recorded, drops (sent - recorded), the recorder's throughput in messages/s and MB/s (recorded
messages and payload bytes over the span of their log times) and the bag size. Rate 0 means
as fast as the publisher can.

    .venv/bin/python bench/recorder_throughput.py [--rates 1000 5000 10000 0] [--seconds 3]
        [--compression zstd] [--json out/recorder.json]
"""

import argparse
import json
import os
import pathlib
import platform
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def publisher_main(rate, seconds, out):
    """The publisher process: send at ``rate`` msg/s (0: flat out) for ``seconds``."""
    from nav_msgs.msg import Odometry
    import rclpy
    from rclpy.duration import Duration
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import PointCloud2, PointField

    rclpy.init()
    node = rclpy.create_node('bench_publisher')
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    odom_pub = node.create_publisher(Odometry, 'ego/odometry', qos)
    cloud_pub = node.create_publisher(PointCloud2, 'traffic/objects', qos)
    odom = Odometry()
    odom.header.frame_id, odom.child_frame_id = 'map', 'base_link'
    odom.pose.pose.position.x = 1234.5
    cloud = PointCloud2()
    cloud.header.frame_id = 'map'
    names = ('id', 'x', 'y', 'vx', 'vy', 'length', 'width', 'v_desired')
    cloud.fields = [PointField(name=n, offset=8 * i, datatype=8, count=1)
                    for i, n in enumerate(names)]
    cloud.height, cloud.width, cloud.point_step, cloud.row_step = 1, 8, 64, 512
    cloud.data = struct.pack('<64d', *range(64))
    payloads = [(odom_pub, serialize_message(odom)), (cloud_pub, serialize_message(cloud))]
    deadline = time.monotonic() + 30.0
    while any(p.get_subscription_count() == 0 for p, _ in payloads):
        if time.monotonic() > deadline:
            raise SystemExit('no subscriber within 30 s')
        time.sleep(0.01)
    sent = nbytes = 0
    start = time.perf_counter()
    period = 1.0 / rate if rate > 0 else 0.0
    while True:
        now = time.perf_counter()
        if now - start >= seconds:
            break
        if period and now < start + sent * period:
            continue                       # busy pacing: sleep() is too coarse at 10 kHz
        pub, data = payloads[sent % 2]
        pub.publish(data)
        sent += 1
        nbytes += len(data)
    elapsed = time.perf_counter() - start
    acked = all(p.wait_for_all_acked(Duration(seconds=10)) for p, _ in payloads)
    pathlib.Path(out).write_text(json.dumps({'sent': sent, 'bytes': nbytes,
                                             'elapsed_s': elapsed, 'acked': acked}))
    node.destroy_node()
    rclpy.try_shutdown()


def record_cmd():
    script = shutil.which('highway-record', path=str(pathlib.Path(sys.executable).parent))
    return [script] if script else [sys.executable, '-m', 'highway_bringup.record']


def measure(rate, seconds, compression, qos_depth, workdir, env):
    """One run at ``rate``: returns a dict of figures."""
    from highway_bringup.rosbag import BagReader

    bag = workdir / f'bag_{rate}_{compression}'
    recorder = subprocess.Popen([*record_cmd(), '-o', str(bag), '--compression', compression,
                                 '--qos-depth', str(qos_depth), '--topics', 'ego/odometry',
                                 'traffic/objects'],
                                env=env, stderr=subprocess.PIPE, text=True)
    try:
        line = recorder.stderr.readline()
        if 'recording to' not in line:
            raise SystemExit(f'recorder did not start: {line}')
        out = workdir / f'pub_{rate}.json'
        subprocess.run([sys.executable, __file__, '--child-publisher', str(rate), str(seconds),
                        str(out)], env=env, check=True, timeout=seconds + 60)
        pub = json.loads(out.read_text())
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=60)
    finally:
        if recorder.poll() is None:
            recorder.kill()
    reader = BagReader(bag)
    times = []
    payload = 0
    for m in reader.messages():
        times.append(m.log_time_ns)
        payload += len(m.data)
    recorded = len(times)
    span_s = (max(times) - min(times)) * 1e-9 if recorded > 1 else float('nan')
    return {'target_rate': rate, 'compression': compression, 'sent': pub['sent'],
            'publish_rate': pub['sent'] / pub['elapsed_s'], 'recorded': recorded,
            'drops': pub['sent'] - recorded, 'acked': pub['acked'],
            'msgs_per_s': recorded / span_s, 'mb_per_s': payload / span_s / 1e6,
            'bag_bytes': reader.size_bytes, 'payload_bytes': payload}


def main():
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--rates', type=int, nargs='+', default=[1000, 5000, 10000, 0])
    p.add_argument('--seconds', type=float, default=3.0)
    p.add_argument('--compression', nargs='+', default=['zstd'],
                   choices=['none', 'zstd', 'lz4'])
    p.add_argument('--qos-depth', type=int, default=100)
    p.add_argument('--json', help='write the figures to this file')
    p.add_argument('--child-publisher', nargs=3, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child_publisher:
        rate, seconds, out = args.child_publisher
        publisher_main(int(rate), float(seconds), out)
        return
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(150 + os.getpid() % 50))
    print(f'machine: {platform.processor() or platform.machine()}, nproc {os.cpu_count()}, '
          f'Python {platform.python_version()}; {args.seconds:g} s per run, QoS depth '
          f'{args.qos_depth}')
    print(f'{"target/s":>8} {"compr.":>6} {"sent":>7} {"pub/s":>7} {"recorded":>8} '
          f'{"drops":>6} {"rec msg/s":>9} {"MB/s":>6} {"bag KiB":>8}')
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for compression in args.compression:
            for rate in args.rates:
                r = measure(rate, args.seconds, compression, args.qos_depth,
                            pathlib.Path(tmp), env)
                results.append(r)
                print(f'{rate or "max":>8} {compression:>6} {r["sent"]:>7} '
                      f'{r["publish_rate"]:>7.0f} {r["recorded"]:>8} {r["drops"]:>6} '
                      f'{r["msgs_per_s"]:>9.0f} {r["mb_per_s"]:>6.2f} '
                      f'{r["bag_bytes"] / 1024:>8.0f}', flush=True)
    if args.json:
        pathlib.Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(args.json).write_text(json.dumps(results, indent=2))


if __name__ == '__main__':
    main()
