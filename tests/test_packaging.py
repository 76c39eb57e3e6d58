"""The ROS 2 workspace builds with colcon into the layout `ros2 run` expects."""

import os
import pathlib
import shutil
import signal
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

pytestmark = pytest.mark.dds

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = {'highway_common': 'highway_common', 'highway_ros': 'highway_ros',
            'sim_node': 'sim_node', 'planner_node': 'planner_node',
            'controller_node': 'controller_node', 'highway_gym': 'highway_gym',
            'decision_node': 'decision_node', 'bringup': 'highway_bringup'}


@pytest.mark.parametrize('folder, name', sorted(PACKAGES.items()))
def test_package_xml_is_valid_format_3(folder, name):
    root = ET.parse(ROOT / folder / 'package.xml').getroot()
    assert root.tag == 'package' and root.get('format') == '3'
    assert root.findtext('name') == name
    maintainer = root.find('maintainer')
    assert maintainer is not None and '@' in maintainer.get('email', '')
    user, _, domain = maintainer.get('email').partition('@')
    assert user and '.' in domain
    assert root.find('export/build_type').text == 'ament_python'
    assert (ROOT / folder / 'resource' / name).exists()
    link = ROOT / 'ros2_ws' / 'src' / folder
    assert link.is_symlink() and not os.path.isabs(os.readlink(link))
    assert link.resolve() == (ROOT / folder).resolve()


EXECUTABLES = {'sim_node': 'highway_sim', 'planner_node': 'trajectory_planner',
               'decision_node': 'dqn_policy', 'controller_node': 'longitudinal_controller'}
ENV = dict(os.environ, PATH=f'{pathlib.Path(sys.executable).parent}:{os.environ["PATH"]}')


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """ros2_ws built with the venv's colcon into a temporary folder."""
    base = tmp_path_factory.mktemp('colcon')
    colcon = shutil.which('colcon', path=str(pathlib.Path(sys.executable).parent))
    assert colcon, 'colcon is not installed in the venv'
    result = subprocess.run(
        [colcon, '--log-base', str(base / 'log'), 'build', '--build-base',
         str(base / 'build'), '--install-base', str(base / 'install')],
        cwd=ROOT / 'ros2_ws', env=ENV, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return base / 'install'


def test_colcon_build(install):
    env = ENV
    for name in PACKAGES.values():
        marker = install / name / 'share' / 'ament_index' / 'resource_index' / 'packages' / name
        assert marker.exists(), marker
        assert (install / name / 'share' / name / 'package.xml').exists()
    demo = install / 'decision_node' / 'lib' / 'decision_node' / 'highway-demo'
    assert demo.exists() and os.access(demo, os.X_OK)
    run = subprocess.run([str(demo), '--help'], capture_output=True, text=True, timeout=120,
                         env=env)
    assert run.returncode == 0 and 'highway-demo' in run.stdout


def test_colcon_built_executables_start_their_nodes(install, peer, domain_id, tmp_path):
    """What ``ros2 run <pkg> <exe>`` runs, after sourcing install/setup.bash, joins the graph."""
    procs = []
    for package, exe in EXECUTABLES.items():
        path = install / package / 'lib' / package / exe
        assert path.exists() and os.access(path, os.X_OK), path
        log = open(tmp_path / f'{exe}.log', 'wb')      # noqa: SIM115
        command = f'source {install}/setup.bash && exec {path} --ros-args -p episodes:=1'
        proc = subprocess.Popen(['bash', '-c', command], stdout=log, stderr=subprocess.STDOUT,
                                env={**ENV, 'ROS_DOMAIN_ID': str(domain_id)})
        proc.log_path = tmp_path / f'{exe}.log'
        procs.append(proc)
    try:
        # Each node creates its publishers after its core is built (and compiled): wait for
        # them, not just for the node names, before interrupting.
        outputs = ('ego/odometry', 'decision/target', 'planning/trajectory', 'control/command')
        peer.wait_for(lambda: set(EXECUTABLES.values()) <= set(peer.node.get_node_names())
                      and all(peer.node.count_publishers('/' + t) for t in outputs),
                      timeout_s=180, what='the four nodes in the graph', procs=procs)
        # The decision node found a shipped policy in the installed package.
        assert 'policy oncoming-' in (tmp_path / 'dqn_policy.log').read_text()
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        codes = [proc.wait(timeout=30) for proc in procs]
    logs = {p.log_path.name: p.log_path.read_text()[-1500:] for p in procs}
    assert codes == [0, 0, 0, 0], (codes, logs)     # a clean exit on SIGINT


def test_launch_file_starts_the_four_executables_with_the_params_file():
    """``launch`` is not on PyPI: check the file's structure instead of running it."""
    import ast
    source = (ROOT / 'bringup' / 'launch' / 'highway.launch.py').read_text()
    tree = ast.parse(source)
    assert any(isinstance(n, ast.FunctionDef) and n.name == 'generate_launch_description'
               for n in tree.body)
    nodes = [n for n in ast.walk(tree) if isinstance(n, ast.Call)
             and getattr(n.func, 'id', None) == 'Node']
    started = {(kw.value.value) for n in nodes for kw in n.keywords if kw.arg == 'executable'}
    # graph_watch: the bringup's own, started where the launch runs part of the graph.
    assert started == set(EXECUTABLES.values()) | {'graph_watch'}
    assert "'highway.yaml'" in source
    setup = (ROOT / 'bringup' / 'setup.py').read_text()
    assert "'launch/highway.launch.py'" in setup and "'config/highway.yaml'" in setup
    assert "'graph_watch = highway_ros.entry:graph_watch'" in setup
