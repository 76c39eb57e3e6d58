"""SIGINT ends every node cleanly, whether the graph runs or stalls: exit 0, no traceback."""

import contextlib
import signal
import subprocess
import sys
import time

import pytest

from highway_bringup import params_file
from highway_bringup.run import NODES, graph_environment, node_command

BAD_LINES = ('Traceback', 'context is invalid', 'Unable to convert', 'Error')


def start(names, tmp_path, domain_id, **overrides):
    """Start the named nodes of the graph as highway-run does; their logs go to tmp_path."""
    procs = {}
    for name in names:
        log = open(tmp_path / f'{name}.log', 'wb')        # noqa: SIM115 (closed by the OS)
        command = node_command(name, params_file(), overrides.get(name, {}))
        # faulthandler: a node that hangs writes every thread's stack on SIGABRT (see below).
        procs[name] = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                       env={**graph_environment(domain_id),
                                            'PYTHONFAULTHANDLER': '1'})
    return procs


def interrupt_all(procs, tmp_path):
    """SIGINT every node at once; return {name: exit status} and {name: log text}."""
    for proc in procs.values():
        proc.send_signal(signal.SIGINT)
    codes = {}
    for name, proc in procs.items():
        try:
            codes[name] = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            # Where it hangs goes to its log: faulthandler dumps the stacks on SIGABRT.
            proc.send_signal(signal.SIGABRT)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            codes[name] = 'hung'
    return codes, {name: (tmp_path / f'{name}.log').read_text() for name in procs}


@contextlib.contextmanager
def graph(names, tmp_path, domain_id, **overrides):
    """The started nodes (see :func:`start`); whatever is still alive at the end is killed."""
    procs = start(names, tmp_path, domain_id, **overrides)
    try:
        yield procs
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()


def wait_for(predicate, procs, timeout_s=90.0):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        dead = {n: p.returncode for n, p in procs.items() if p.poll() is not None}
        assert not dead and time.monotonic() < deadline, f'nodes gone or too slow: {dead}'
        time.sleep(0.05)


def wait_on_graph(names, domain_id):
    """Wait until every named node is on the graph, so built: the simulator starts without a
    late node, so a running graph does not mean that every node is up, and one still being
    built (numba's warm-up) stops only once it is built."""
    watch = subprocess.run(
        [sys.executable, '-m', 'highway_bringup.graph_watch_node', '--expect',
         ','.join(names), '--timeout', '90'], capture_output=True, text=True,
        env=graph_environment(domain_id), timeout=120)
    assert watch.returncode == 0, watch.stdout + watch.stderr


def assert_clean(codes, logs):
    assert codes == {name: 0 for name in codes}, (
        codes, {name: logs[name][-8000:] for name in codes if codes[name] != 0})
    for name, text in logs.items():
        bad = [line for line in text.splitlines() if any(b in line for b in BAD_LINES)]
        assert not bad, (name, bad)


@pytest.mark.flaky(reruns=2, reruns_delay=5)  # races on 2 busy cores: 3 fails in a row = a bug
def test_sigint_to_a_running_graph(tmp_path, domain_id):
    decisions = tmp_path / 'decisions.jsonl'
    with graph(NODES, tmp_path, domain_id, highway_sim={'episodes': 0},   # until stopped
               dqn_policy={'decision_log': str(decisions)}) as procs:
        wait_on_graph(NODES, domain_id)
        wait_for(lambda: decisions.exists() and decisions.read_text().count('\n') > 30, procs)
        codes, logs = interrupt_all(procs, tmp_path)
    assert_clean(codes, logs)


@pytest.mark.parametrize('missing', ['longitudinal_controller', 'highway_sim'])
def test_sigint_to_a_stalled_graph(tmp_path, domain_id, missing):
    """Without the controller the simulator repeats tick 0 forever; without the simulator
    the others wait for a first message that never comes."""
    names = [n for n in NODES if n != missing]
    up = ('highway_sim', 'repeating it') if missing != 'highway_sim' else (
        'dqn_policy', 'safety shield')
    with graph(names, tmp_path, domain_id,
               highway_sim={'tick_timeout_s': 0.3, 'start_timeout_s': 0.5}) as procs:
        # The nodes up and waiting (the start-up line logged), the stall going on.
        wait_for(lambda: up[1] in (tmp_path / f'{up[0]}.log').read_text(), procs)
        wait_on_graph(names, domain_id)
        time.sleep(1.5)
        codes, logs = interrupt_all(procs, tmp_path)
    assert_clean(codes, logs)
    if missing != 'highway_sim':
        assert 'repeating it' in logs['highway_sim']             # it was stalled


def test_sigint_while_a_node_is_being_built(tmp_path, domain_id):
    log = tmp_path / 'dqn_policy.log'
    with graph(['dqn_policy'], tmp_path, domain_id) as procs:
        # The policy is loaded; the node is warming up its kernels and has not spun yet.
        wait_for(lambda: 'policy oncoming' in log.read_text(), procs)
        codes, logs = interrupt_all(procs, tmp_path)
    assert_clean(codes, logs)


@pytest.mark.parametrize('name', ['dqn_policy', 'highway_sim'])
def test_sigint_while_a_node_still_imports(tmp_path, domain_id, name):
    """Ctrl-C reaches every process of a launch at once, some still importing torch or
    numba: those end as quietly as the running ones (``highway_ros.entry``)."""
    with graph([name], tmp_path, domain_id) as procs:
        time.sleep(0.3)                      # python is up, rclpy, numba and torch are not
        codes, logs = interrupt_all(procs, tmp_path)
    assert_clean(codes, logs)
    assert f'{name}: stopped by SIGINT while starting' in logs[name]


@pytest.mark.parametrize('delay_s', [0.2, 1.5])
def test_sigint_while_the_recorder_starts(tmp_path, domain_id, delay_s):
    """``highway-run`` starts the recorder beside the nodes, so Ctrl-C reaches it as it starts:
    it ends as quietly, and a bag it began is finished (readable by rosbags)."""
    from rosbags.highlevel import AnyReader
    log, bag = tmp_path / 'recorder.log', tmp_path / 'bag'
    with open(log, 'wb') as out:
        proc = subprocess.Popen([sys.executable, '-m', 'highway_ros.entry', 'highway-record',
                                 '-o', str(bag)], stdout=out, stderr=subprocess.STDOUT,
                                env=graph_environment(domain_id))
        time.sleep(delay_s)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=20)
    text = log.read_text()
    assert code == 0 and 'Traceback' not in text, text
    if bag.exists():
        with AnyReader([bag]) as reader:
            assert list(reader.messages()) == []
    else:
        assert 'highway-record: stopped by SIGINT while starting' in text, text


def test_the_entry_module_names_its_executables(capsys):
    from highway_ros import entry
    assert entry.main(['entry', 'no_such_node']) == 2
    assert 'dqn_policy' in capsys.readouterr().err
    for executable in entry.EXECUTABLES.values():             # every target resolves
        module, _, function = executable.partition(':')
        assert callable(getattr(__import__(module, fromlist=[function]), function))
