"""Every core module imports without ROS: the in-process mode never loads rclpy."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = {'sim_node': 'sim_node', 'planner_node': 'planner_node',
            'controller_node': 'controller_node', 'decision_node': 'decision_node',
            'bringup': 'highway_bringup'}
NODE_MODULE_SUFFIXES = ('_node.py', 'node.py', 'dqn_policy.py', 'conversions.py')


def core_modules():
    names = []
    for folder, package in PACKAGES.items():
        for path in sorted((ROOT / folder / package).rglob('*.py')):
            if path.name.endswith(NODE_MODULE_SUFFIXES) or path.name.startswith('ros_'):
                continue
            rel = path.relative_to(ROOT / folder).with_suffix('')
            names.append('.'.join(p for p in rel.parts if p != '__init__'))
    return names


def test_core_modules_do_not_import_rclpy():
    modules = core_modules()
    assert 'sim_node.simulator' in modules and 'decision_node.envs' in modules
    code = ('import importlib, sys\n'
            f'for name in {modules!r}:\n'
            '    importlib.import_module(name)\n'
            "bad = sorted(m for m in sys.modules if m == 'rclpy' or m.startswith('rclpy.')\n"
            "             or m.endswith('_msgs') or '_msgs.' in m)\n"
            "print(len(sys.modules)); assert not bad, bad\n")
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=300)
    assert result.returncode == 0, result.stderr
