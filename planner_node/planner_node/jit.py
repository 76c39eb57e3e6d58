"""The numba decorator every core kernel uses, with a cache that cannot go stale.

numba's ``cache=True`` keys a cached function on its own source file only. The fused training
step compiles the planner, controller, simulator and reward functions of four packages into
one kernel, so an edit to ``idm.py`` would leave a stale compiled ``envs`` kernel running the
old code. :func:`kernel` therefore puts the cache into a folder named after a hash of every
core package's sources: any edit selects a fresh folder and recompiles. The folder lives under
``$XDG_CACHE_HOME/highway_dqn/numba`` (default ``~/.cache``), which is writable even when the
packages are installed read-only; a user-set ``NUMBA_CACHE_DIR`` wins.
"""

import dataclasses
import hashlib
import importlib.util
import os
import pathlib

import numba
from numba import njit

CORE_PACKAGES = ('planner_node', 'sim_node', 'controller_node', 'decision_node')
"""Packages whose kernels are compiled into each other."""


ROS_MODULE_SUFFIXES = ('_node.py', 'dqn_policy.py')
"""Node modules (and modules named ros_*) import rclpy and hold no compiled code."""


def is_ros_module(filename):
    """Whether a module file of a package is a node or ROS helper module, not a core."""
    return filename.endswith(ROS_MODULE_SUFFIXES) or filename.startswith('ros_')


def _source_digest():
    digest = hashlib.sha256()
    for name in CORE_PACKAGES:
        spec = importlib.util.find_spec(name)     # does not import the package
        if spec is None or not spec.submodule_search_locations:
            continue
        for root in spec.submodule_search_locations:
            for path in sorted(pathlib.Path(root).rglob('*.py')):
                if is_ros_module(path.name):
                    continue              # node modules hold no kernels
                digest.update(str(path.relative_to(root)).encode())
                digest.update(path.read_bytes())
    digest.update(numba.__version__.encode())
    return digest.hexdigest()[:16]


def _configure_cache():
    if os.environ.get('NUMBA_CACHE_DIR'):
        return os.environ['NUMBA_CACHE_DIR']
    base = pathlib.Path(os.environ.get('XDG_CACHE_HOME') or pathlib.Path.home() / '.cache')
    folder = base / 'highway_dqn' / 'numba' / _source_digest()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None                               # no writable cache: compile every run
    numba.config.CACHE_DIR = str(folder)
    return str(folder)


CACHE_DIR = _configure_cache()
"""Where compiled kernels are cached (None: not cached)."""


def kernel(func):
    """Compile ``func`` with numba in nopython mode, cached in :data:`CACHE_DIR`."""
    return njit(cache=CACHE_DIR is not None)(func)


def float_fields(params):
    """A frozen parameter dataclass's fields as a float tuple, in declaration order.

    Compiled kernels take parameters as tuples (numba cannot take dataclasses); each kernel
    unpacks them in the same order as the dataclass declares its fields.
    """
    return tuple(float(v) for v in dataclasses.astuple(params))
