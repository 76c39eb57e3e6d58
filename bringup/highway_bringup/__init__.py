"""Bringup of the highway DQN graph: params file, launch file, runner, recorder and player."""

import os
import pathlib

PACKAGE = 'highway_bringup'


def share_dir():
    """The package's share folder: the colcon/ament install, else the source tree."""
    for prefix in filter(None, os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)):
        candidate = pathlib.Path(prefix) / 'share' / PACKAGE
        if (candidate / 'config' / 'highway.yaml').is_file():
            return candidate
    return pathlib.Path(__file__).resolve().parents[1]


def params_file():
    """Path of the shipped params YAML (``config/highway.yaml``)."""
    return share_dir() / 'config' / 'highway.yaml'
