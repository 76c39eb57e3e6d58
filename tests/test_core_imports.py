"""Every core module imports without ROS: the in-process mode never loads rclpy."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = {'highway_common': 'highway_common', 'sim_node': 'sim_node',
            'planner_node': 'planner_node', 'controller_node': 'controller_node',
            'highway_gym': 'highway_gym', 'decision_node': 'decision_node',
            'bringup': 'highway_bringup'}
"""Every package but ``highway_ros``, the graph's ROS runtime, which no core may import."""


def core_modules():
    names = []
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder / package).rglob('*.py')):
            if path.name.endswith('_node.py'):        # node modules: the only ROS users
                continue
            rel = path.relative_to(ROOT / folder).with_suffix('')
            names.append('.'.join(p for p in rel.parts if p != '__init__'))
    return names


def test_core_modules_do_not_import_rclpy():
    modules = core_modules()
    assert 'sim_node.simulator' in modules and 'highway_gym.envs' in modules
    code = ('import importlib, sys\n'
            f'for name in {modules!r}:\n'
            '    importlib.import_module(name)\n'
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'highway_ros')\n"
            "             or m.endswith('_msgs') or '_msgs.' in m)\n"
            "print(len(sys.modules)); assert not bad, bad\n")
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
