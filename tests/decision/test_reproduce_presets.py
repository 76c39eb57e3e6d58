"""The presets of ``make reproduce``: every view on the fast ones, the shipped ones kept."""

import json
import pathlib

import pytest

from decision_node import reproduce
from decision_node.config import config_from_args

POLICIES = pathlib.Path(reproduce.__file__).parent / 'policies'


def test_every_view_trains_on_the_fast_presets():
    assert [reproduce.run_preset('project', s, o) for s in ('overtake', 'oncoming')
            for o in ('full', 'limited', 'grid')] == [
        'fast', 'fast', 'fast', 'oncoming_fast', 'oncoming_fast', 'oncoming_fast']
    assert {reproduce.run_preset('paper', s, o) for s in reproduce.SCENARIOS
            for o in reproduce.OBSERVATIONS} == {'paper_strict'}
    argv = reproduce.train_argv('runs/x', 'oncoming', 'limited', 2, 1000)
    assert argv[:2] == ['--preset', 'oncoming_fast']
    config = config_from_args(argv)
    assert config_from_args(reproduce.train_argv('runs/x', 'oncoming', 'grid', 0, 1)).learner \
        == 'auto'                                    # the compiled CNN
    assert (config.num_envs, config.train_every, config.batch_size, config.learner,
            config.eval_episodes, config.eval_confirm_episodes, config.n_step) == (
        64, 16, 32, 'auto', 100, 500, 10)


@pytest.mark.parametrize('name', [f'{s}-{o}' for s in ('overtake', 'oncoming')
                                  for o in ('full', 'limited', 'grid')])
def test_the_shipped_policies_configs_are_their_presets(name):
    # The old presets still give what the shipped policies (docs/results.md) were trained with.
    sidecar = json.loads((POLICIES / f'{name}.json').read_text())
    saved = sidecar['config']
    config = config_from_args([
        '--preset', reproduce.SHIPPED_PRESET[saved['scenario']], '--scenario',
        saved['scenario'], '--observation', saved['observation'], '--seed', str(saved['seed']),
        '--total-steps', str(saved['total_steps']), '--out-dir', saved['out_dir'],
        '--no-progress']).as_dict()
    differ = {k: (v, config[k]) for k, v in saved.items() if k in config and config[k] != v}
    assert not differ, differ
