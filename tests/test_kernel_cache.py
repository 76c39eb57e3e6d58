"""The kernel cache is keyed on what compiled code can depend on, and on nothing else."""

import pathlib
import shutil

from highway_common import jit

ROOT = pathlib.Path(__file__).resolve().parents[1]
FOLDERS = {name: name for name in jit.CORE_PACKAGES}


def copy_sources(tmp_path):
    """{module: path} of a copy of every core package's sources under ``tmp_path``."""
    modules = {}
    for name, path in jit._package_modules().items():
        target = tmp_path / path.relative_to(ROOT)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, target)
        modules[name] = target
    return modules


def edited(modules, module, text='\n# an edit\n'):
    with open(modules[module], 'a') as f:
        f.write(text)
    return jit.source_digest(modules)


def test_the_cache_folder_is_named_after_the_kernel_sources():
    assert jit.CACHE_DIR is None or jit.CACHE_DIR.endswith(jit.source_digest())
    sources = jit.kernel_sources()
    # Kernel modules of four packages, and what they import (the world's column numbers).
    for module in ('sim_node.simulator', 'planner_node.quintic', 'controller_node.longitudinal',
                   'highway_gym.step', 'highway_common.world', 'highway_common.path'):
        assert module in sources
    for module in ('decision_node.train', 'decision_node.report', 'decision_node.agent',
                   'sim_node.highway_sim_node', 'highway_gym.params_file'):
        assert module not in sources


def test_editing_the_trainer_or_a_node_keeps_the_cache(tmp_path):
    modules = copy_sources(tmp_path)
    before = jit.source_digest(modules)
    assert before == jit.source_digest()             # the copy hashes like the original
    assert edited(modules, 'decision_node.train') == before
    assert edited(modules, 'decision_node.dqn_policy_node') == before
    assert edited(modules, 'sim_node.highway_sim_node') == before


def test_editing_a_kernel_or_what_it_imports_invalidates_the_cache(tmp_path):
    modules = copy_sources(tmp_path)
    digests = {jit.source_digest(modules)}
    for module in ('sim_node.idm', 'highway_common.world', 'highway_gym.reward'):
        digests.add(edited(modules, module))
    assert len(digests) == 4


def test_a_new_import_of_a_kernel_module_brings_the_imported_module_in(tmp_path):
    modules = copy_sources(tmp_path)
    assert 'decision_node.evaluation' not in jit.kernel_sources(modules)
    edited(modules, 'sim_node.idm', '\nfrom decision_node import evaluation  # noqa\n')
    assert 'decision_node.evaluation' in jit.kernel_sources(modules)
