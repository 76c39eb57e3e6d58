"""The ROS 2 workspace builds with colcon into the layout `ros2 run` expects."""

import os
import pathlib
import shutil
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = {'sim_node': 'sim_node', 'planner_node': 'planner_node',
            'controller_node': 'controller_node', 'decision_node': 'decision_node',
            'bringup': 'highway_bringup'}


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


def test_colcon_build(tmp_path):
    colcon = shutil.which('colcon', path=str(pathlib.Path(sys.executable).parent))
    assert colcon, 'colcon is not installed in the venv'
    env = dict(os.environ, PATH=f'{pathlib.Path(sys.executable).parent}:{os.environ["PATH"]}')
    result = subprocess.run(
        [colcon, '--log-base', str(tmp_path / 'log'), 'build', '--build-base',
         str(tmp_path / 'build'), '--install-base', str(tmp_path / 'install')],
        cwd=ROOT / 'ros2_ws', env=env, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    install = tmp_path / 'install'
    for name in PACKAGES.values():
        marker = install / name / 'share' / 'ament_index' / 'resource_index' / 'packages' / name
        assert marker.exists(), marker
        assert (install / name / 'share' / name / 'package.xml').exists()
    demo = install / 'decision_node' / 'lib' / 'decision_node' / 'highway-demo'
    assert demo.exists() and os.access(demo, os.X_OK)
    run = subprocess.run([str(demo), '--help'], capture_output=True, text=True, timeout=120,
                         env=env)
    assert run.returncode == 0 and 'highway-demo' in run.stdout
