"""The node and bag tests' ROS domains are leased: two holders never share one."""

import importlib.util
import pathlib

import pytest


def _conftest():
    """The tests' conftest module (the importlib import mode does not put it on the path)."""
    path = pathlib.Path(__file__).with_name('conftest.py')
    spec = importlib.util.spec_from_file_location('tests_conftest', path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


leased_domain = _conftest().leased_domain


def test_a_held_domain_is_not_leased_again_until_it_is_released():
    with leased_domain(240, 2) as first:
        with leased_domain(240, 2) as second:
            assert {first, second} == {240, 241}
            with pytest.raises(RuntimeError, match='240..241 is held'):
                with leased_domain(240, 2):
                    pass
        with leased_domain(240, 2) as again:          # the second one's is free again
            assert again != first
