"""The Q-network, the policy and checkpoints: shapes, dueling, round trips, bad files."""

import os
import pickle

import numpy as np
import pytest
from safetensors.torch import save_file
import torch

from decision_node.agent import (CheckpointError, NetworkSpec, NumpyQ, Policy, QNetwork,
                                 epsilon_greedy, load_checkpoint, save_checkpoint)
from highway_gym.envs import HighwayEnv


@pytest.mark.parametrize('observation', ['full', 'limited', 'grid'])
@pytest.mark.parametrize('scenario', ['overtake', 'oncoming'])
def test_output_shapes_for_each_observation(scenario, observation):
    env = HighwayEnv(scenario, observation)
    obs, _ = env.reset(seed=0)
    spec = NetworkSpec(env.observation_space.shape, env.action_space.n)
    net = QNetwork(spec)
    batch = torch.as_tensor(np.stack([obs] * 7))
    assert net(batch).shape == (7, 11)
    assert Policy(net).act(obs).shape == (1,)


def test_dueling_aggregation():
    torch.manual_seed(0)
    net = QNetwork(NetworkSpec((6,), 4))
    x = torch.randn(5, 6)
    h = net.body(net.encoder(x))
    v, a = net.value(h), net.advantage(h)
    expected = v + a - a.mean(dim=1, keepdim=True)
    torch.testing.assert_close(net(x), expected)
    # The mean advantage is zero, so V is the mean Q.
    torch.testing.assert_close(net(x).mean(dim=1, keepdim=True), v)


def test_plain_head_without_dueling():
    net = QNetwork(NetworkSpec((6,), 4, dueling=False))
    assert not hasattr(net, 'value') and net(torch.zeros(2, 6)).shape == (2, 4)


def test_epsilon_greedy_explores_at_the_given_rate_and_respects_masks():
    rng = np.random.default_rng(0)
    q = np.tile([0.0, 1.0, 0.0], (20_000, 1))
    actions = epsilon_greedy(q, 0.3, rng)
    assert abs(np.mean(actions != 1) - 0.3 * 2 / 3) < 0.01
    valid = np.tile([True, False, True], (20_000, 1))
    masked = epsilon_greedy(q, 0.3, rng, valid)
    assert not np.any(masked == 1)
    np.testing.assert_array_equal(epsilon_greedy(q, 0.0, rng), 1)


def test_checkpoint_round_trip_gives_identical_q_values(tmp_path):
    torch.manual_seed(1)
    net = QNetwork(NetworkSpec((2, 2, 61), 11))
    path = tmp_path / 'p.safetensors'
    save_checkpoint(path, net, {'config': {'scenario': 'oncoming'}, 'eval': {'x': 1.5}})
    loaded, meta = load_checkpoint(path)
    x = torch.randn(3, 2, 2, 61)
    torch.testing.assert_close(loaded(x), net(x), rtol=0, atol=0)
    assert meta['config'] == {'scenario': 'oncoming'} and meta['eval'] == {'x': 1.5}
    assert meta['network'] == net.spec
    assert not (tmp_path / 'p.safetensors.tmp').exists()


def test_missing_truncated_and_corrupt_checkpoints_give_clear_errors(tmp_path):
    net = QNetwork(NetworkSpec((13,), 11))
    good = tmp_path / 'good.safetensors'
    save_checkpoint(good, net)
    with pytest.raises(CheckpointError, match='no such checkpoint'):
        load_checkpoint(tmp_path / 'absent.safetensors')
    data = good.read_bytes()
    (tmp_path / 'short.safetensors').write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match='short.safetensors'):
        load_checkpoint(tmp_path / 'short.safetensors')
    (tmp_path / 'noise.safetensors').write_bytes(os.urandom(4096))
    with pytest.raises(CheckpointError, match='noise.safetensors'):
        load_checkpoint(tmp_path / 'noise.safetensors')
    corrupt = bytearray(data)
    corrupt[10:20] = b'#' * 10                       # inside the JSON header
    (tmp_path / 'corrupt.safetensors').write_bytes(bytes(corrupt))
    with pytest.raises(CheckpointError, match='corrupt'):
        load_checkpoint(tmp_path / 'corrupt.safetensors')


def test_foreign_checkpoints_are_rejected(tmp_path):
    # A safetensors file of someone else's model.
    save_file({'weight': torch.zeros(3)}, tmp_path / 'other.safetensors')
    with pytest.raises(CheckpointError, match='not a highway-dqn checkpoint'):
        load_checkpoint(tmp_path / 'other.safetensors')
    # Right format tag, wrong weights for the spec.
    net = QNetwork(NetworkSpec((13,), 11))
    save_checkpoint(tmp_path / 'ours.safetensors', net)
    tensors_path = tmp_path / 'ours.safetensors'
    from decision_node.agent import read_checkpoint
    tensors, meta = read_checkpoint(tensors_path)
    tensors['q.body.0.weight'] = torch.zeros(50, 12)
    from safetensors.torch import save_file as save
    save(tensors, tmp_path / 'bad_shape.safetensors',
         metadata={'format': 'highway-dqn/1', 'network': meta['network'].to_json()})
    with pytest.raises(CheckpointError, match='shape'):
        load_checkpoint(tmp_path / 'bad_shape.safetensors')
    tensors['q.body.0.weight'] = torch.full((50, 13), float('nan'))
    save(tensors, tmp_path / 'nan.safetensors',
         metadata={'format': 'highway-dqn/1', 'network': meta['network'].to_json()})
    with pytest.raises(CheckpointError, match='not finite'):
        load_checkpoint(tmp_path / 'nan.safetensors')


class _Exploit:
    """Unpickling this would create a file: the loader must never unpickle."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, 'w'))


def test_a_pickle_is_never_executed(tmp_path):
    marker = tmp_path / 'pwned'
    evil = tmp_path / 'evil.safetensors'
    evil.write_bytes(pickle.dumps(_Exploit(str(marker))))
    with pytest.raises(CheckpointError):
        load_checkpoint(evil)
    with pytest.raises(CheckpointError):
        Policy.load(evil)
    assert not marker.exists()


def test_policy_checks_the_observation_shape():
    policy = Policy(QNetwork(NetworkSpec((13,), 11)))
    with pytest.raises(ValueError, match='does not match'):
        policy.act(np.zeros((2, 25), dtype=np.float32))


@pytest.mark.parametrize('shape', [(13,), (25,), (2, 2, 61)])
@pytest.mark.parametrize('dueling', [True, False])
def test_numpy_inference_matches_torch(shape, dueling):
    torch.manual_seed(2)
    net = QNetwork(NetworkSpec(shape, 11, dueling=dueling))
    policy = Policy(net)
    np.testing.assert_allclose(
        NumpyQ(net)(np.ones((2, *shape), dtype=np.float32)),
        net(torch.ones(2, *shape)).detach().numpy(), rtol=1e-5, atol=1e-5)
    x = np.random.default_rng(0).standard_normal((9, *shape)).astype(np.float32)
    with torch.no_grad():
        expected = net(torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(policy.q_values(x), expected, rtol=1e-5, atol=1e-5)
    # After training steps the numpy copy follows the network once synced.
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.1)
        expected = net(torch.from_numpy(x)).numpy()
    policy.sync()
    np.testing.assert_allclose(policy.q_values(x), expected, rtol=1e-5, atol=1e-5)
