"""Q-ensembles: written from checkpoints, loaded as one policy acting on the mean Q."""

import json

import numpy as np
import pytest
from safetensors import safe_open
from safetensors.numpy import load_file, save_file
import torch

from decision_node.agent import (CheckpointError, NetworkSpec, Policy, QNetwork,
                                 save_checkpoint)
from decision_node.distil import save_with_head
from decision_node.ensemble import main, write_ensemble
from decision_node.evaluation import evaluate_policy
from highway_gym.shield import ShieldParams

CONFIG = {'scenario': 'overtake', 'observation': 'full', 'vehicle_capacity': -1}


def member(tmp_path, name, seed, spec=NetworkSpec((13,), 11), config=CONFIG):
    torch.manual_seed(seed)
    path = tmp_path / f'{name}.safetensors'
    save_checkpoint(path, QNetwork(spec), {'config': dict(config), 'trained_in': name})
    return path


def test_the_ensemble_acts_on_the_mean_of_its_members_q_values(tmp_path):
    # Members of different widths: the mean is per action, whatever the hidden layers.
    paths = [member(tmp_path, 'a', 0), member(tmp_path, 'b', 1),
             member(tmp_path, 'c', 2, NetworkSpec((13,), 11, hidden_units=32))]
    entry = write_ensemble(tmp_path / 'ens.safetensors', paths, note='three seeds')
    assert entry['members'] == 3 and [s['file'] for s in entry['sources']] == \
        ['a.safetensors', 'b.safetensors', 'c.safetensors']
    ens = Policy.load(tmp_path / 'ens.safetensors')
    singles = [Policy.load(p) for p in paths]
    obs = np.random.default_rng(0).normal(size=(64, 13)).astype(np.float32)
    mean = np.mean([p.q_values(obs) for p in singles], axis=0)
    np.testing.assert_allclose(ens.q_values(obs), mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(ens.act(obs), mean.argmax(axis=1))
    valid = np.zeros((64, 11), bool)
    valid[:, [2, 7]] = True
    np.testing.assert_array_equal(ens.act(obs, valid=valid),
                                  np.where(valid, mean, -np.inf).argmax(axis=1))
    # The first member's metadata is the ensemble's.
    assert ens.metadata['config'] == CONFIG and ens.metadata['trained_in'] == 'a'
    assert ens.metadata['ensemble']['note'] == 'three seeds'


def test_an_ensemble_of_copies_drives_as_the_single_network(tmp_path):
    path = member(tmp_path, 'a', 0)
    write_ensemble(tmp_path / 'ens.safetensors', [path, path])
    single, ens = Policy.load(path), Policy.load(tmp_path / 'ens.safetensors')
    a, _ = evaluate_policy(single, 'overtake', 'full', 4, shield_params=ShieldParams())
    b, _ = evaluate_policy(ens, 'overtake', 'full', 4, shield_params=ShieldParams())
    assert a.as_dict() == b.as_dict()


@pytest.mark.parametrize('bad, needle', [
    ({'spec': NetworkSpec((17,), 11)}, 'network input (17,)'),
    ({'spec': NetworkSpec((13,), 16)}, '16 actions'),
    ({'config': {**CONFIG, 'far_log': True}}, "'far_log'"),
    ({'config': {**CONFIG, 'list_layout': 'lanes'}}, "'list_layout'"),
    ({'config': {**CONFIG, 'oncoming_last': True}}, "'oncoming_last'"),
    ({'config': {**CONFIG, 'observation': 'limited'}}, "'observation'"),
    ({'config': {**CONFIG, 'traffic_model': 'eq10'}}, "'traffic_model'"),
])
def test_members_that_read_another_observation_are_refused(tmp_path, bad, needle):
    good, other = member(tmp_path, 'a', 0), member(tmp_path, 'b', 1, **bad)
    with pytest.raises(CheckpointError, match='b.safetensors') as err:
        write_ensemble(tmp_path / 'ens.safetensors', [good, other])
    assert needle in str(err.value)
    assert not (tmp_path / 'ens.safetensors').exists()


def test_fields_a_config_lacks_read_as_the_defaults_it_was_trained_with(tmp_path):
    # A checkpoint written before a field existed (no far_log, no oncoming_last) beside one
    # that states the defaults: the same observation; the stated capacity (-1: the
    # scenario's count) is the network's input either way.
    old = member(tmp_path, 'old', 0, config={'scenario': 'overtake', 'observation': 'full'})
    new = member(tmp_path, 'new', 1, config={**CONFIG, 'far_log': False,
                                             'oncoming_last': False, 'vehicle_capacity': 2})
    assert write_ensemble(tmp_path / 'ens.safetensors', [old, new])['members'] == 2


def test_one_member_an_ensemble_member_or_a_foreign_file_is_refused(tmp_path, capsys):
    a, b = member(tmp_path, 'a', 0), member(tmp_path, 'b', 1)
    with pytest.raises(CheckpointError, match='at least 2'):
        write_ensemble(tmp_path / 'e.safetensors', [a])
    write_ensemble(tmp_path / 'e.safetensors', [a, b])
    with pytest.raises(CheckpointError, match="'ensemble'"):
        write_ensemble(tmp_path / 'f.safetensors', [a, tmp_path / 'e.safetensors'])
    (tmp_path / 'foreign.safetensors').write_bytes(b'\x08\x00\x00\x00\x00\x00\x00\x00{}      ')
    assert main([str(tmp_path / 'g.safetensors'), str(a),
                 str(tmp_path / 'foreign.safetensors')]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('highway-ensemble: ') and 'foreign.safetensors' in err
    assert len(err.splitlines()) == 1
    # A safety head would drop the members: refused.
    with pytest.raises(CheckpointError, match='ensemble'):
        save_with_head(tmp_path / 'h.safetensors', Policy.load(tmp_path / 'e.safetensors'),
                       None, {})


def test_a_damaged_ensemble_gives_a_clear_error(tmp_path):
    path = tmp_path / 'e.safetensors'
    write_ensemble(path, [member(tmp_path, 'a', 0), member(tmp_path, 'b', 1)])
    tensors = load_file(path)
    with safe_open(path, 'np') as f:
        meta = f.metadata()
    # A member's weight missing.
    name = sorted(k for k in tensors if k.startswith('ensemble.2.q.'))[0]
    save_file({k: v for k, v in tensors.items() if k != name}, tmp_path / 'cut.safetensors',
              metadata=meta)
    with pytest.raises(CheckpointError, match='member 2'):
        Policy.load(tmp_path / 'cut.safetensors')
    # The entry's member count disagreeing with its specs.
    entry = json.loads(meta['ensemble'])
    save_file(tensors, tmp_path / 'count.safetensors',
              metadata={**meta, 'ensemble': json.dumps({**entry, 'members': 5})})
    with pytest.raises(CheckpointError, match='5'):
        Policy.load(tmp_path / 'count.safetensors')
    # A member's weights not finite.
    bad = dict(tensors)
    bad[name] = np.full_like(tensors[name], np.nan)
    save_file(bad, tmp_path / 'nan.safetensors', metadata=meta)
    with pytest.raises(CheckpointError, match='not finite'):
        Policy.load(tmp_path / 'nan.safetensors')


def test_an_ensemble_is_tested_and_shipped_with_its_figures(tmp_path, monkeypatch):
    # Two copies of a shipped paper policy: tested on its scenario's held-out seeds and on
    # the paper's two, shipped with a sidecar of those figures; a second call reuses them.
    from decision_node import ensemble_ship
    from decision_node.registry import load_policy, resolve_policy
    src = resolve_policy('overtake-full')
    out, shipped = tmp_path / 'ens.safetensors', tmp_path / 'policies'
    shipped.mkdir()
    argv = [str(out), str(src), str(src), '--ship', 'overtake-full-ensemble',
            '--episodes', '3', '--paper-episodes', '2', '--policy-dir', str(shipped)]
    assert main(argv) == 0
    result = json.loads(ensemble_ship.result_file(out).read_text())
    single, _, _ = load_policy(src)
    alone = evaluate_policy(single, 'overtake', 'full', 3, ensemble_ship.TEST_SEED_BASE)[0]
    assert result['test'] == alone.as_dict() and not result['shield']
    assert result['oncoming']['episodes'] == 2
    sidecar = json.loads((shipped / 'overtake-full-ensemble.json').read_text())
    assert sidecar['test']['completion_pct'] == alone.completion_pct
    assert sidecar['ensemble']['members'] == 2 and sidecar['scenario'] == 'overtake'
    policy, scenario, _ = load_policy(shipped / 'overtake-full-ensemble.safetensors')
    assert scenario == 'overtake' and policy.metadata['config'] == sidecar['config']
    monkeypatch.setattr(ensemble_ship, 'evaluate_policy', None)   # not called again
    assert main(argv[:3] + ['--test', '--episodes', '3', '--paper-episodes', '2']) == 0


def test_a_shielded_ensemble_below_the_papers_best_is_not_shipped(tmp_path, capsys):
    from decision_node import ensemble_ship
    config = dict(CONFIG, shield=True)
    paths = [member(tmp_path, 'a', 0, config=config), member(tmp_path, 'b', 1, config=config)]
    out = tmp_path / 'ens.safetensors'
    write_ensemble(out, paths)
    figures = {'completion_pct': 100.0, 'collision_pct': 0.0, 'episodes': 10}
    result = {'shield': True, 'test': figures, 'overtake': figures,
              'oncoming': dict(figures, completion_pct=99.9)}
    with pytest.raises(ValueError, match="99.9 % on oncoming, below the paper's best"):
        ensemble_ship.ship_ensemble(out, 'x', result, paths, tmp_path)
    assert not (tmp_path / 'x.json').exists() and not (tmp_path / 'x.safetensors').exists()
    for bad, needle in ((['--test', '--episodes', '0'], 'must be at least 1'),
                        (['--ship', '../elsewhere'], 'a policy name is letters')):
        with pytest.raises(SystemExit) as exit_:
            main([str(out), *map(str, paths), *bad])
        assert exit_.value.code == 2 and needle in capsys.readouterr().err


def test_unreadable_kept_figures_are_tested_again_and_a_task_policy_is_refused(tmp_path):
    from decision_node import ensemble_ship
    kept = tmp_path / 'ens.test.json'
    for text in ('{not json', '[]', '{"test": {"episodes": 3}}', '{"test": 1}'):
        kept.write_text(text)
        assert ensemble_ship._known(kept) is None, text
    config = {'env_id': 'CartPole-v1', 'observation': 'full'}
    paths = [member(tmp_path, k, s, NetworkSpec((4,), 2), config) for k, s in (('a', 0), ('b', 1))]
    write_ensemble(tmp_path / 'ens.safetensors', paths)
    with pytest.raises(ValueError, match='Gymnasium-task policy'):
        ensemble_ship.evaluate_ensemble(tmp_path / 'ens.safetensors', 3, 2)
