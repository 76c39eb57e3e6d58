"""Shield distillation: the safety head's file format, how a policy acts with it, its fit."""

import json
import pathlib

import numpy as np
import pytest
import torch

from decision_node.agent import CheckpointError, NetworkSpec, Policy, QNetwork, \
    read_checkpoint, save_checkpoint
from decision_node.distil import DISTIL_SEED_BASE, collect, distil, fit, main
from decision_node.distil_tune import calibrated_threshold, driven_threshold, refine
from decision_node.safety_head import META_KEY, SafetyHead, head_from_checkpoint, \
    head_grid_shape, head_tensors, safe_mask
from decision_node.evaluation import EVAL_SEED_BASE, TEST_SEED_BASE, evaluate_policy, \
    selection_key
from decision_node.registry import load_policy, resolve_policy
from highway_gym.envs import HighwayVecEnv
from highway_gym.shield import ShieldParams


def head_with_safe(n_obs, safe, threshold_bias=8.0):
    """A head that calls exactly the actions ``safe`` (bools) safe, whatever it sees."""
    head = SafetyHead(n_obs, len(safe), hidden=4, layers=1)
    with torch.no_grad():
        for p in head.parameters():
            p.zero_()
        head.net[-1].bias.copy_(torch.tensor([threshold_bias if s else -threshold_bias
                                              for s in safe]))
    return head


def saved(tmp_path, head, threshold=0.5, **info):
    spec = NetworkSpec((13,), 5)
    torch.manual_seed(0)
    network = QNetwork(spec)
    path = tmp_path / 'p.safetensors'
    meta = dict(head.shape, threshold=threshold, **info)
    save_checkpoint(path, network, {'config': {}, META_KEY: meta}, head_tensors(head))
    return path, network


def test_a_policy_with_a_head_acts_among_the_actions_it_deems_safe(tmp_path):
    safe = [False, True, False, True, False]
    path, network = saved(tmp_path, head_with_safe(13, safe))
    policy = Policy.load(path)
    plain = Policy(network)
    obs = np.random.default_rng(0).normal(size=(64, 13)).astype(np.float32)
    q = plain.q_values(obs)
    want = np.where(safe, q, -np.inf).argmax(axis=1)
    assert np.array_equal(policy.act(obs), want)
    assert not np.array_equal(plain.act(obs), want)          # the head changed the choice
    # A shield mask, when given, decides alone.
    valid = np.zeros((64, 5), dtype=bool)
    valid[:, 0] = True
    assert np.all(policy.act(obs, valid=valid) == 0)
    assert read_checkpoint(path)[1][META_KEY]['threshold'] == 0.5


def test_with_no_action_above_the_threshold_the_most_probably_safe_one_is_taken():
    head = head_with_safe(13, [False] * 5)
    with torch.no_grad():
        head.net[-1].bias[2] = -1.0                 # p = 0.27, below 0.5, above the others
    valid = safe_mask(head, np.zeros((3, 13), np.float32), 0.5)
    assert valid.tolist() == [[False, False, True, False, False]] * 3


@pytest.mark.parametrize('change, field', [
    ({'threshold': 1.5}, 'threshold'), ({'threshold': 'x'}, 'threshold'),
    ({'n_actions': 7}, 'actions'), ({'hidden': 0}, 'hidden'), ({'obs_dim': 12}, 'inputs')])
def test_a_bad_head_in_a_checkpoint_is_an_error_naming_the_field(tmp_path, change, field):
    head = head_with_safe(13, [True] * 5)
    spec = NetworkSpec((13,), 5)
    meta = dict(head.shape, threshold=0.5)
    meta.update(change)
    path = tmp_path / 'bad.safetensors'
    save_checkpoint(path, QNetwork(spec), {META_KEY: meta}, head_tensors(head))
    with pytest.raises(CheckpointError, match=field):
        Policy.load(path)


def test_missing_or_non_finite_head_tensors_are_refused(tmp_path):
    head = head_with_safe(13, [True] * 5)
    tensors = head_tensors(head)
    spec = NetworkSpec((13,), 5)
    for broken in ({k: v for k, v in tensors.items() if not k.endswith('mean')},
                   dict(tensors, **{'safety.scale': torch.full((13,), float('nan'))})):
        path = tmp_path / 'broken.safetensors'
        save_checkpoint(path, QNetwork(spec), {META_KEY: dict(head.shape, threshold=0.5)},
                        broken)
        with pytest.raises(CheckpointError, match='safety'):
            Policy.load(path)


def test_fit_learns_a_rule_of_the_observation():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(20_000, 6)).astype(np.float32) * 5.0 + 2.0
    M = np.stack([X[:, 0] > 2.0, X[:, 1] + X[:, 2] < 4.0, np.ones(len(X), bool)], axis=1)
    head, history = fit(X, M, hidden=32, layers=2, epochs=4, batch_size=256, lr=1e-2)
    last = history[-1]
    assert last['unsafe_called_safe'] < 0.05 and last['safe_called_unsafe'] < 0.1
    assert history[0]['loss'] > last['loss']
    p = head.safe_probability(np.array([[9, 0, 0, 0, 0, 0], [-9, 9, 9, 0, 0, 0]], np.float32))
    assert (p > 0.5).tolist() == [[True, True, True], [False, False, True]]


GRID = (2, 3, 9)


def test_a_grid_head_reads_the_grid_with_convolutions_and_round_trips(tmp_path):
    """A rule of where a car is on the grid, learnt by the convolutional head; its checkpoint
    gives back the same head, and one for another grid is refused naming the shape."""
    rng = np.random.default_rng(1)
    grids = np.zeros((12_000, *GRID), np.float32)
    lane, cell = rng.integers(0, 3, len(grids)), rng.integers(0, 9, len(grids))
    grids[np.arange(len(grids)), 0, lane, cell] = 1.0
    grids[:, 1] = rng.normal(size=(len(grids), 3, 9)) * 0.1
    M = np.stack([cell < 4, lane != 1, np.ones(len(grids), bool)], axis=1)
    head, history = fit(grids.reshape(len(grids), -1), M, hidden=32, layers=1, epochs=4,
                        batch_size=256, lr=1e-2, grid_shape=GRID)
    assert head.shape['grid_shape'] == list(GRID) and head.shape['channels'] == [8, 16]
    assert history[-1]['unsafe_called_safe'] < 0.02 and history[-1]['safe_called_unsafe'] < 0.02
    # The normalisation is per layer of the grid: a cell empty in training reads as the rest.
    assert len(set(head.scale[:27].tolist())) == 1
    spec = NetworkSpec(GRID, 3)
    rebuilt, threshold = head_from_checkpoint(head_tensors(head), dict(head.shape, threshold=0.6),
                                              spec, 'here')
    x = grids[:50].reshape(50, -1)
    assert threshold == 0.6
    assert np.array_equal(rebuilt.safe_probability(x), head.safe_probability(x))
    with pytest.raises(ValueError, match='shape'):
        head_from_checkpoint(head_tensors(head), dict(head.shape, threshold=0.6),
                             NetworkSpec((3, 3, 6), 3), 'here')
    with pytest.raises(ValueError, match='grid_shape'):
        head_from_checkpoint(head_tensors(head), dict(head.shape, threshold=0.6,
                                                      grid_shape=[2, 3, 8]), spec, 'here')


def test_the_head_kind_follows_the_policy_unless_asked():
    grid, flat = NetworkSpec(GRID, 3), NetworkSpec((13,), 3)
    assert head_grid_shape('auto', grid) == GRID and head_grid_shape('cnn', grid) == GRID
    assert head_grid_shape('mlp', grid) is None and head_grid_shape('auto', flat) is None
    for head, spec, field in (('cnn', flat, 'grid policy'), ('rnn', grid, 'head must be')):
        with pytest.raises(ValueError, match=field):
            head_grid_shape(head, spec)


def test_collect_records_the_shields_masks_of_the_distillation_seeds():
    policy, _, _ = load_policy('mixed-limited')
    X, M = collect(policy, 'mixed', 'limited', 40, seed=2, num_envs=8, explore=0.5)
    assert X.shape == (40, 55) and M.shape == (40, policy.spec.n_actions)
    env = HighwayVecEnv(8, 'mixed', 'limited', shield_params=ShieldParams(),
                        observation_params=_obs_params(policy))
    obs, _ = env.reset(seed=[DISTIL_SEED_BASE + 2 * 10_000 + i for i in range(8)])
    assert np.array_equal(X[:8], obs.reshape(8, -1))
    assert np.array_equal(M[:8], env.action_mask())
    assert M.all(axis=1).sum() < len(M)                   # some actions were unsafe


def _obs_params(policy):
    from decision_node.evaluation import observation_params_of
    return observation_params_of(policy, 'limited')


def test_the_cli_writes_a_policy_with_a_head_and_refuses_bad_arguments(tmp_path, capsys):
    out = tmp_path / 'distilled.safetensors'
    main(['policy', 'mixed-limited', '--out', str(out), '--steps', '3000', '--epochs', '1',
          '--num-envs', '32', '--no-progress'])
    summary = json.loads(capsys.readouterr().out)
    assert summary['steps'] == 3000 and 0.0 < summary['unsafe_share'] < 1.0
    policy = Policy.load(out)
    assert policy.safety is not None and policy.safety[1] == 0.5
    base = load_policy('mixed-limited')[0]
    for a, b in zip(policy.network.parameters(), base.network.parameters()):
        assert torch.equal(a, b)                              # the Q-network is unchanged
    for bad, field in ((['--threshold', '1.5'], 'threshold'), (['--steps', '0'], 'steps')):
        with pytest.raises(SystemExit):
            main(['policy', 'mixed-limited', '--out', str(out)] + bad)
        assert field in capsys.readouterr().err
    # The threshold calibrated on masks of its own, written with the same head.
    calibrated = tmp_path / 'calibrated.safetensors'
    main(['calibrate', str(out), '--out', str(calibrated), '--steps', '2000',
          '--max-unsafe-called-safe', '0.02'])
    record = json.loads(capsys.readouterr().out)
    assert record['seed'] == 1000 and record['steps'] == 2000
    assert record['unsafe_called_safe'] <= 0.02 or record['threshold'] == 0.99
    again = Policy.load(calibrated)
    assert again.safety[1] == record['threshold'] >= 0.5
    assert read_checkpoint(calibrated)[1][META_KEY]['calibration'] == {
        k: v for k, v in record.items() if k not in ('out', 'threshold')}
    for k, v in again.safety[0].state_dict().items():
        assert torch.equal(v, policy.safety[0].state_dict()[k])
    assert record['driver'] == 'shield'
    main(['calibrate', str(out), '--out', str(calibrated), '--steps', '512', '--driver', 'head',
          '--max-unsafe-called-safe', '0.02'])
    assert json.loads(capsys.readouterr().out)['driver'] == 'head'
    with pytest.raises(SystemExit, match='no safety head'):
        main(['calibrate', 'mixed-limited', '--out', str(calibrated),
              '--max-unsafe-called-safe', '0.02'])


def test_refine_trains_the_head_on_the_states_it_drives_into(tmp_path, capsys):
    base = tmp_path / 'distilled.safetensors'
    distil('mixed-limited', base, steps=2000, epochs=1, num_envs=32, progress=False)
    first = Policy.load(base)
    with pytest.raises(ValueError, match='driver'):
        collect(load_policy('mixed-limited')[0], 'mixed', 'limited', 40, driver='head')
    X, M = collect(first, 'mixed', 'limited', 64, seed=5, num_envs=32, driver='head')
    assert X.shape == (64, 55) and M.shape == (64, first.spec.n_actions)
    out = tmp_path / 'refined.safetensors'
    info = refine(base, out, steps=1000, epochs=1, num_envs=32)
    record = info['refined'][-1]
    assert record['steps'] == 1000 and record['seeds'] == [2000, 3000]
    assert len(record['history']) == 1
    refined = Policy.load(out)
    before, after = first.safety[0].state_dict(), refined.safety[0].state_dict()
    assert torch.equal(before['mean'], after['mean'])          # the normalisation is kept
    assert not torch.equal(before['net.0.weight'], after['net.0.weight'])
    for a, b in zip(refined.network.parameters(), first.network.parameters()):
        assert torch.equal(a, b)                              # the Q-network is unchanged
    with pytest.raises(ValueError, match='no safety head'):
        refine('mixed-limited', out, steps=100)
    main(['refine', str(out), '--out', str(tmp_path / 'again.safetensors'), '--steps', '500',
          '--epochs', '1'])
    assert json.loads(capsys.readouterr().out)['steps'] == 500
    assert len(Policy.load(tmp_path / 'again.safetensors').metadata[META_KEY]['refined']) == 2
    for bad, field in ((['--lr', '0'], 'lr'), (['--own-share', '0'], 'own_share')):
        with pytest.raises(SystemExit, match='own_share' if field == 'own_share' else None):
            main(['refine', str(out), '--out', str(out)] + bad)
        assert field == 'own_share' or field in capsys.readouterr().err


class _FixedHead:
    """A stand-in with fixed probabilities, for the threshold search alone."""

    def __init__(self, p):
        self.p = np.asarray(p, np.float32)

    def safe_probability(self, obs):
        return self.p


def test_the_calibrated_threshold_is_the_smallest_that_meets_the_share():
    # 100 unsafe pairs with p = 0.00, 0.01, ..., 0.99 and 100 safe ones with p = 1.
    p = np.concatenate([np.arange(100) / 100, np.ones(100)]).reshape(-1, 1)
    M = np.concatenate([np.zeros(100, bool), np.ones(100, bool)]).reshape(-1, 1)
    X = np.zeros((200, 1), np.float32)
    # p > t for the unsafe pairs above t: a share of (99 - 100 t) / 100.
    t, called_safe, called_unsafe = calibrated_threshold(_FixedHead(p), X, M, 0.05)
    assert t == 0.94 and called_safe == 0.05 and called_unsafe == 0.0
    assert calibrated_threshold(_FixedHead(p), X, M, 0.5)[0] == 0.5      # the floor
    assert calibrated_threshold(_FixedHead(p), X, M, 0.5, floor=0.6)[0] == 0.6
    assert calibrated_threshold(_FixedHead(np.ones((200, 1))), X, M, 0.0)[0] == 0.99
    with pytest.raises(ValueError, match='max_unsafe_called_safe'):
        calibrated_threshold(_FixedHead(p), X, M, 1.5)


def test_generalists_distils_tests_and_ships_the_best_seed_and_resumes(tmp_path, capsys):
    runs, target = tmp_path / 'runs', tmp_path / 'policies'
    target.mkdir()
    argv = ['generalists', '--runs', str(runs), '--observations', 'limited', '--seeds', '0',
            '1', '--steps', '2000', '--epochs', '1', '--episodes', '40', '--paper-episodes',
            '10', '--no-progress', '--ship', '--policy-dir', str(target)]
    assert main(argv) == 0
    tests = {s: json.loads((runs / f'distil-limited-s{s}' / 'test.json').read_text())
             for s in (0, 1)}
    sidecar = json.loads((target / 'mixed-limited-distilled.json').read_text())
    best = max(tests.values(), key=lambda r: selection_key(r['test']))
    assert sidecar['test']['completion_pct'] == best['test']['completion_pct']
    assert sidecar['shield'] is False and sidecar['safety_head']['threshold'] == 0.5
    assert sidecar['test']['episodes'] == 40 and sidecar['paper_scenarios']['oncoming']
    shipped = Policy.load(target / 'mixed-limited-distilled.safetensors')
    assert shipped.safety is not None
    # A second call finds every run and test done and changes no file.
    stamp = {p: p.stat().st_mtime_ns for p in runs.rglob('*.*')}
    capsys.readouterr()
    assert main(argv) == 0
    assert 'testing' not in capsys.readouterr().out
    assert stamp == {p: p.stat().st_mtime_ns for p in runs.rglob('*.*')}


def test_the_driven_threshold_is_the_lowest_candidate_under_the_collision_cap(tmp_path, capsys):
    out = tmp_path / 'selected.safetensors'
    # A cap of 0 %: each candidate is measured in turn until one has no collision.
    assert main(['threshold', 'mixed-limited-distilled', '--out', str(out), '--candidates',
                 '0.9', '0.3', '0.6', '--max-collision-pct', '0', '--episodes', '30',
                 '--first-episode', '7']) == 0
    printed = json.loads(capsys.readouterr().out)
    policy = Policy.load(out)
    record = policy.metadata[META_KEY]['driven_threshold']
    measured = record['measured']
    assert [m['threshold'] for m in measured] == [0.3, 0.6, 0.9][:len(measured)]
    under = [m['threshold'] for m in measured if m['collision_pct'] <= 0.0]
    assert under in ([], [measured[-1]['threshold']])     # stopped at the first under the cap
    chosen = under[0] if under else 0.9
    assert policy.safety[1] == printed['threshold'] == chosen
    assert record['first_episode'] == 7 and record['episodes'] == 30
    # The written checkpoint drives as recorded on the same evaluation episodes.
    again = evaluate_policy(policy, 'mixed', 'limited', 30, EVAL_SEED_BASE + 7)[0]
    if under:
        assert again.collision_pct == measured[-1]['collision_pct']
        assert again.completion_pct == measured[-1]['completion_pct']
    # A cap of 100 % takes the lowest candidate after one measurement.
    shipped = load_policy('mixed-limited-distilled')[0]
    threshold, record = driven_threshold(shipped, 'mixed', 'limited', [0.6, 0.4], 100.0, 10)
    assert threshold == 0.4 and len(record['measured']) == 1
    assert shipped.safety[1] == 0.5                          # the policy's own is restored
    for kwargs, match in (({'candidates': [1.0]}, 'candidates'),
                          ({'max_collision_pct': -1.0}, 'max_collision_pct'),
                          ({'first_episode': 499_999_999}, 'evaluation episodes')):
        args = dict(candidates=[0.5], max_collision_pct=1.0, episodes=10) | kwargs
        with pytest.raises(ValueError, match=match):
            driven_threshold(shipped, 'mixed', 'limited', **args)
    with pytest.raises(SystemExit, match='no safety head'):
        main(['threshold', 'mixed-limited', '--out', str(out)])


def test_generalists_takes_another_base_and_a_driven_threshold(tmp_path):
    runs, target = tmp_path / 'runs', tmp_path / 'policies'
    target.mkdir()
    base = tmp_path / 'base.safetensors'
    base.write_bytes(pathlib.Path(resolve_policy('mixed-limited')).read_bytes())
    assert main(['generalists', '--runs', str(runs), '--observations', 'limited', '--seeds',
                 '0', '--base', f'limited={base}', '--steps', '2000', '--epochs', '1',
                 '--episodes', '20', '--paper-episodes', '5', '--no-progress',
                 '--threshold-candidates', '0.6', '0.4', '--threshold-max-collision-pct',
                 '100', '--threshold-episodes', '10', '--ship', '--policy-dir',
                 str(target)]) == 0
    folder = runs / 'distil-limited-s0'
    assert json.loads((folder / 'test.json').read_text())['weights'] == 'selected.safetensors'
    sidecar = json.loads((target / 'mixed-limited-distilled.json').read_text())
    assert sidecar['weights'] == 'selected.safetensors'
    assert sidecar['safety_head']['base'] == str(base)
    assert sidecar['safety_head']['threshold'] == 0.4
    assert sidecar['safety_head']['driven_threshold']['episodes'] == 10
    assert Policy.load(target / 'mixed-limited-distilled.safetensors').safety[1] == 0.4
    # Other candidates choose again and test again; the same ones change nothing.
    argv = ['generalists', '--runs', str(runs), '--observations', 'limited', '--seeds', '0',
            '--base', f'limited={base}', '--episodes', '20', '--paper-episodes', '5',
            '--no-progress', '--threshold-candidates', '0.3', '0.6',
            '--threshold-max-collision-pct', '100', '--threshold-episodes', '10']
    assert main(argv) == 0
    assert Policy.load(folder / 'selected.safetensors').safety[1] == 0.3
    tested = json.loads((folder / 'test.json').read_text())
    again = evaluate_policy(Policy.load(folder / 'selected.safetensors'), 'mixed', 'limited',
                            20, TEST_SEED_BASE)[0]
    assert tested['test']['completion_pct'] == again.completion_pct
    stamp = {p: p.stat().st_mtime_ns for p in runs.rglob('*.*')}
    assert main(argv) == 0
    assert stamp == {p: p.stat().st_mtime_ns for p in runs.rglob('*.*')}
    with pytest.raises(SystemExit):
        main(['generalists', '--base', 'lidar=x.safetensors'])
