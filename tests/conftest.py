"""Fixtures of the node tests: a DDS domain per test, node processes, a scripted peer."""

import contextlib
import fcntl
import importlib.util
import itertools
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import threading
import time

import pytest

DDS_FOLDERS = ('graph', 'bags')
"""Test folders whose every test starts rclpy, a node or the graph (marker ``dds``)."""

os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
_DOMAINS = itertools.count()


def _load_bench(name):
    """The module of the benchmark script ``bench/<name>.py`` (bench/ is not a package)."""
    path = pathlib.Path(__file__).resolve().parents[1] / 'bench' / f'{name}.py'
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope='session')
def load_bench():
    """``load_bench(name)``: the module of ``bench/<name>.py``, for the tests of a benchmark."""
    return _load_bench


def pytest_collection_modifyitems(items):
    """Mark the tests of the DDS folders ``dds``, so that ``-m 'not dds'`` runs the cores."""
    for item in items:
        folder = pathlib.Path(str(item.fspath)).parent.name
        if folder in DDS_FOLDERS:
            item.add_marker(pytest.mark.dds)


DOMAIN_LOCKS = pathlib.Path(tempfile.gettempdir()) / 'highway-test-domains'
"""One lock file per ROS_DOMAIN_ID in use by a test of any pytest process on this machine."""


@contextlib.contextmanager
def leased_domain(first, count):
    """A ROS_DOMAIN_ID in ``first .. first + count - 1`` that no other test holds.

    Held until the block ends (an flock, which the OS also drops when the process dies), so
    that two test sessions run at once never share a domain. Each call starts its search past
    the last one, so a test does not get the domain that the test before it has just left.
    """
    DOMAIN_LOCKS.mkdir(exist_ok=True)
    start = os.getpid() * 7 + next(_DOMAINS)
    for k in range(count):
        domain = first + (start + k) % count
        lock = open(DOMAIN_LOCKS / f'{domain}.lock', 'a')     # noqa: SIM115 (closed below)
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock.close()
            continue
        try:
            yield domain
        finally:
            lock.close()
        return
    raise RuntimeError(f'every test ROS domain {first}..{first + count - 1} is held by '
                       f'another test (locks in {DOMAIN_LOCKS})')


@pytest.fixture
def domain_id():
    """The domain of this test (1..99)."""
    with leased_domain(1, 99) as domain:
        yield domain


@pytest.fixture
def bag_domain_id():
    """The domain of a bag test (100..229, apart from the node tests')."""
    with leased_domain(100, 130) as domain:
        yield domain


class NodeProcesses:
    """Node processes started by a test; all stopped (SIGINT, then SIGKILL) at its end."""

    def __init__(self, domain_id, tmp_path):
        self.env = {**os.environ, 'ROS_DOMAIN_ID': str(domain_id), 'PYTHONUNBUFFERED': '1',
                    'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST'}
        self.tmp_path = tmp_path
        self.procs = []

    def start(self, module, *ros_args, name=None):
        """Start ``python -m module --ros-args ros_args``; its output goes to a log file."""
        name = name or module.rsplit('.', 1)[-1]
        log = open(self.tmp_path / f'{name}.log', 'wb')      # noqa: SIM115
        proc = subprocess.Popen([sys.executable, '-m', module, '--ros-args', *ros_args],
                                stdout=log, stderr=subprocess.STDOUT, env=self.env)
        proc.log_path = self.tmp_path / f'{name}.log'
        self.procs.append(proc)
        return proc

    def stop(self):
        """Stop every process."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


@pytest.fixture
def nodes(domain_id, tmp_path):
    """Start node processes in this test's domain."""
    group = NodeProcesses(domain_id, tmp_path)
    yield group
    group.stop()


class Peer:
    """A scripted rclpy peer in the test process, spinning in a thread of its own context."""

    def __init__(self, domain_id):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node('test_peer', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.received = {}
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def publisher(self, msg_type, topic):
        """A publisher with the graph's QoS."""
        from highway_ros.qos import QOS
        return self.node.create_publisher(msg_type, topic, QOS)

    def subscribe(self, msg_type, topic):
        """Collect the messages of ``topic`` in ``self.received[topic]``."""
        from highway_ros.qos import QOS
        self.received[topic] = []

        def callback(msg):
            with self._lock:
                self.received[topic].append(msg)
        return self.node.create_subscription(msg_type, topic, callback, QOS)

    def messages(self, topic):
        """A copy of what ``topic`` delivered so far."""
        with self._lock:
            return list(self.received[topic])

    @staticmethod
    def wait_for(predicate, timeout_s=30.0, what='condition', procs=()):
        """Poll ``predicate`` until it is true; fail naming ``what`` after the deadline."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return
            for proc in procs:
                if proc.poll() is not None:
                    raise AssertionError(f'{what}: a node exited ({proc.returncode}):\n'
                                         f'{proc.log_path.read_text()[-3000:]}')
            time.sleep(0.01)
        logs = ''.join(f'\n--- {p.log_path}\n{p.log_path.read_text()[-2000:]}' for p in procs)
        raise AssertionError(f'timed out waiting for {what}{logs}')

    def close(self):
        """Shut the executor down and join its thread before shutting rclpy down."""
        import rclpy
        self.executor.shutdown()
        self._thread.join(timeout=5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture
def peer(domain_id):
    """A scripted peer in this test's domain."""
    p = Peer(domain_id)
    yield p
    p.close()
