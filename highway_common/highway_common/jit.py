"""The numba decorator every core kernel uses, with a cache that cannot go stale.

numba's ``cache=True`` keys a cached function on its own source file only. The fused training
step compiles the planner, controller, simulator and reward functions of several packages into
one kernel, and kernels read constants of other modules (the world's column numbers), so an
edit to ``idm.py`` would leave a stale compiled ``envs`` kernel running the old code.
:func:`kernel` therefore puts the cache into a folder named after a hash of the sources that
compiled code can depend on: every module that defines a kernel (``@kernel``) and every
project module those import, transitively. Any edit there selects a fresh folder and
recompiles; an edit of a module outside that set (the trainer, the CLIs, the nodes) keeps the
cache. The folder lives under ``$XDG_CACHE_HOME/highway_dqn/numba`` (default ``~/.cache``),
which is writable even when the packages are installed read-only; a user-set
``NUMBA_CACHE_DIR`` wins.
"""

import ast
import dataclasses
import hashlib
import importlib.util
import os
import pathlib

import numba
from numba import njit, prange  # noqa: F401  (prange: for the parallel kernels)

CORE_PACKAGES = ('highway_common', 'sim_node', 'planner_node', 'controller_node', 'highway_gym',
                 'decision_node')
"""Packages whose modules may define kernels."""

KERNEL_MARKER = '@kernel'
"""How a module that defines compiled code is recognised (the decorator of this module)."""


def _package_modules():
    """{module name: source path} of every module of the core packages (nothing imported)."""
    modules = {}
    for name in CORE_PACKAGES:
        spec = importlib.util.find_spec(name)     # does not import the package
        if spec is None or not spec.submodule_search_locations:
            continue
        for root in spec.submodule_search_locations:
            for path in sorted(pathlib.Path(root).rglob('*.py')):
                parts = path.relative_to(root).with_suffix('').parts
                module = '.'.join((name,) + tuple(p for p in parts if p != '__init__'))
                modules[module] = path
    return modules


def _imports_of(module, path, known):
    """The modules of ``known`` that ``module`` (source ``path``) imports."""
    tree = ast.parse(path.read_bytes(), filename=str(path))
    package = module if path.name == '__init__.py' else module.rpartition('.')[0]
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:
                head = package.split('.')
                head = head[:len(head) - (node.level - 1)]
                base = '.'.join(head + ([base] if base else []))
            names = [base] + [f'{base}.{alias.name}' for alias in node.names]
        else:
            continue
        for name in names:
            while name and name not in known:
                name = name.rpartition('.')[0]
            if name:
                found.add(name)
    return found


def kernel_sources(modules=None):
    """{module: path} of the sources compiled code depends on: kernel modules and their imports.

    ``modules`` ({module name: path}) defaults to the installed core packages.
    """
    modules = _package_modules() if modules is None else modules
    pending = [m for m, path in modules.items() if KERNEL_MARKER in path.read_text()]
    selected = {}
    while pending:
        module = pending.pop()
        if module in selected:
            continue
        selected[module] = modules[module]
        pending.extend(_imports_of(module, modules[module], modules))
    return dict(sorted(selected.items()))


def source_digest(modules=None):
    """Hash of :func:`kernel_sources` and the numba version: the name of the cache folder."""
    digest = hashlib.sha256()
    for module, path in kernel_sources(modules).items():
        digest.update(module.encode())
        digest.update(path.read_bytes())
    digest.update(numba.__version__.encode())
    return digest.hexdigest()[:16]


def _configure_cache():
    if os.environ.get('NUMBA_CACHE_DIR'):
        return os.environ['NUMBA_CACHE_DIR']
    base = pathlib.Path(os.environ.get('XDG_CACHE_HOME') or pathlib.Path.home() / '.cache')
    folder = base / 'highway_dqn' / 'numba' / source_digest()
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


def parallel_kernel(func):
    """:func:`kernel` with numba's ``parallel``: ``prange`` loops run on every core.

    For the batch loops of large batches; numba's default threading layer, as many threads
    as cores (``NUMBA_NUM_THREADS``).
    """
    return njit(cache=CACHE_DIR is not None, parallel=True)(func)


def set_threads(count):
    """Run the parallel kernels called from this thread on ``count`` threads.

    At most numba's pool (``NUMBA_NUM_THREADS``, default: the cores), at least one: a process
    that shares the machine with other trainings sets its share of the cores.
    """
    numba.set_num_threads(max(1, min(int(count), numba.config.NUMBA_NUM_THREADS)))


def float_fields(params):
    """A frozen parameter dataclass's fields as a float tuple, in declaration order.

    Compiled kernels take parameters as tuples (numba cannot take dataclasses); each kernel
    unpacks them in the same order as the dataclass declares its fields.
    """
    return tuple(float(v) for v in dataclasses.astuple(params))
