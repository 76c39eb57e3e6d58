"""The numba learner against the torch reference: targets, loss, gradients, steps, files."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from decision_node import learner_kernels
from decision_node.agent import NetworkSpec, Policy, QNetwork, load_checkpoint, save_checkpoint
from decision_node.buffers import ReplayBuffer
from decision_node.config import TrainConfig, config_from_args
from decision_node.fast_learner import NumbaLearner, theta_from_state_dict
from decision_node.td import Learner, make_learner, td_target, td_update
from decision_node.train import _make_learner, main, make_envs, train

RTOL = 1e-5
THETA_TOL = 1e-5
"""How far float32 weights may differ after a few learning steps done in another order: the
sums over a batch in parts round differently, by up to 1.4e-6 on the processors seen, while
the four steps of the test move the weights by up to 4e-3."""


def small(tmp_path, name, **kw):
    """A short overtake run: 2,400 env steps, a checkpoint and an evaluation at 1,200."""
    values = dict(scenario='overtake', observation='limited', num_envs=4, total_steps=2_400,
                  learning_starts=400, train_every=4, eval_every=1_200, eval_episodes=4,
                  checkpoint_every=1_200, target_update_steps=400, epsilon_steps=1_000,
                  buffer_size=2_000, progress=False, out_dir=str(tmp_path / name))
    values.update(kw)
    return TrainConfig(**values)


def assert_close(got, want, name):
    """Relative agreement: max |got - want| <= RTOL * max |want|."""
    got, want = np.asarray(got, dtype=np.float64), np.asarray(want, dtype=np.float64)
    scale = max(float(np.abs(want).max()), 1e-12)
    assert float(np.abs(got - want).max()) <= RTOL * scale, name


def fixed_batch(rng, batch=32, n_obs=13, n_actions=11):
    """A batch with terminal transitions, shield masks and n-step horizons.

    ``n_obs`` is a feature count or an observation shape (a grid's (C, H, W)).
    """
    shape = (n_obs,) if np.isscalar(n_obs) else tuple(n_obs)
    masks = rng.random((batch, n_actions)) < 0.6
    masks[:, 0] = True                                    # the shield always keeps one
    return dict(obs=rng.normal(size=(batch, *shape)).astype(np.float32),
                actions=rng.integers(0, n_actions, batch),
                rewards=(3.0 * rng.normal(size=batch)).astype(np.float32),
                next_obs=rng.normal(size=(batch, *shape)).astype(np.float32),
                dones=(rng.random(batch) < 0.2).astype(np.float32),
                next_masks=masks, horizons=rng.integers(1, 6, batch).astype(np.int16))


def torch_pair(spec, seed):
    torch.manual_seed(seed)
    online, target = QNetwork(spec), QNetwork(spec)
    return online, target


GRIDS = [(2, 2, 61), (2, 3, 20), (3, 4, 9)]
"""Grid shapes (layers, lanes, cells): the paper's, more lanes, an odd small one."""


CARS = [((38,), (7, 4, 16, 24)), ((20,), (5, 4, 8, 8))]
"""List shapes with a car encoder (K, F, d1, d2): K slots of F features, then other blocks
(ten features, none)."""


def car_batch(rng, car_encoder, **kw):
    """:func:`fixed_batch` whose slots' presence flags are 0 or 1, as the observations'."""
    b = fixed_batch(rng, **kw)
    slots, features = car_encoder[:2]
    for key in ('obs', 'next_obs'):
        b[key][:, :slots * features:features] = rng.random((len(b[key]), slots)) < 0.7
    return b


@pytest.mark.parametrize('shape, cars', [((13,), ())] + [(g, ()) for g in GRIDS] + CARS)
@pytest.mark.parametrize('dueling', [True, False])
@pytest.mark.parametrize('double', [True, False])
def test_same_targets_loss_and_gradients_as_torch(shape, cars, dueling, double):
    spec = NetworkSpec(shape, 11, 50, 3, dueling, car_encoder=cars)
    online, target = torch_pair(spec, 3)
    rng = np.random.default_rng(4)
    b = car_batch(rng, cars, n_obs=shape) if cars else fixed_batch(rng, n_obs=shape)
    theta = theta_from_state_dict(spec, online.state_dict())
    theta_target = theta_from_state_dict(spec, target.state_dict())
    grad = np.empty_like(theta)
    fast = NumbaLearner(spec, 1e-3)
    y, loss, q_mean = learner_kernels.loss_and_gradient(
        theta, theta_target, fast.conv, fast.dims, dueling, double, 0.99,
        b['obs'].reshape(32, -1), b['actions'], b['rewards'], b['next_obs'].reshape(32, -1),
        b['dones'], b['next_masks'], b['horizons'], grad)
    t = {k: torch.from_numpy(v) for k, v in b.items()}
    y_torch = td_target(online, target, t['rewards'], t['next_obs'], t['dones'], 0.99, double,
                        t['next_masks'], t['horizons'].float())
    q = online(t['obs']).gather(1, t['actions'][:, None]).squeeze(1)
    loss_torch = F.smooth_l1_loss(q, y_torch)
    loss_torch.backward()
    assert_close(y, y_torch.numpy(), 'targets')
    assert_close(loss, loss_torch.item(), 'loss')
    assert_close(q_mean, q.mean().item(), 'mean Q')
    grad_torch = theta_from_state_dict(spec, {k: p.grad for k, p in online.named_parameters()})
    assert_close(grad, grad_torch, 'gradient')
    assert np.abs(grad).max() > 0
    if spec.is_grid or cars:             # the encoder's weights get their own gradient
        encoder = grad[:learner_kernels.encoder_size(fast.conv)]
        assert encoder.size and np.abs(encoder).max() > 0


@pytest.mark.parametrize('shape', GRIDS)
def test_grid_weights_round_trip_and_answer_like_torch(shape):
    spec = NetworkSpec(shape, 9)
    network = torch_pair(spec, 11)[0]
    fast = NumbaLearner(spec, 1e-3, network)
    for key, value in fast.network().state_dict().items():
        torch.testing.assert_close(value, network.state_dict()[key], rtol=0, atol=0, msg=key)
    obs = np.random.default_rng(12).normal(size=(40, *shape)).astype(np.float32)
    with torch.no_grad():
        want = network(torch.from_numpy(obs)).numpy()
    assert_close(fast.q_values(obs), want, 'Q values')             # in parts (40 >= 32)
    fast.parts = 1
    assert_close(fast.q_values(obs), want, 'Q values in one part')


@pytest.mark.parametrize('shape, cars', CARS)
def test_car_encoder_weights_round_trip_and_answer_like_torch(shape, cars):
    spec = NetworkSpec(shape, 9, car_encoder=cars)
    network = torch_pair(spec, 11)[0]
    fast = NumbaLearner(spec, 1e-3, network)
    for key, value in fast.network().state_dict().items():
        torch.testing.assert_close(value, network.state_dict()[key], rtol=0, atol=0, msg=key)
    obs = car_batch(np.random.default_rng(12), cars, batch=40, n_obs=shape, n_actions=9)['obs']
    obs[0, :cars[0] * cars[1]] = 0.0                          # no car at all
    obs[1, 1:cars[0] * cars[1]:cars[1]] = 5.0                 # every car far ahead
    with torch.no_grad():
        want = network(torch.from_numpy(obs)).numpy()
    assert_close(fast.q_values(obs), want, 'Q values (compiled)')
    assert_close(Policy(network).q_values(obs), want, 'Q values (numpy)')
    # The pooling forgets the slots' order: the cars permuted, the same Q-values.
    slots = obs[:, :cars[0] * cars[1]].reshape(40, cars[0], cars[1])
    permuted = obs.copy()
    permuted[:, :cars[0] * cars[1]] = slots[:, ::-1].reshape(40, -1)
    assert_close(Policy(network).q_values(permuted), want, 'Q values, slots reversed')


def test_car_encoder_checkpoints_load_and_bad_specs_are_refused(tmp_path):
    spec = NetworkSpec((38,), 9, car_encoder=CARS[0][1])
    save_checkpoint(tmp_path / 'cars.safetensors', QNetwork(spec))
    network, _ = load_checkpoint(tmp_path / 'cars.safetensors')
    assert network.spec == spec
    assert 'car_encoder' not in NetworkSpec((38,), 9).to_json()     # older files unchanged
    with pytest.raises(ValueError, match='car_encoder'):
        NetworkSpec((20,), 9, car_encoder=(6, 4, 8, 8))              # 24 features > 20
    with pytest.raises(ValueError, match='car_encoder'):
        NetworkSpec((2, 2, 61), 9, car_encoder=(6, 4, 8, 8))         # not a list
    with pytest.raises(ValueError, match='car_encoder'):
        TrainConfig(observation='grid', car_encoder=32)


def test_a_grid_batch_in_parts_is_the_batch_in_one():
    spec = NetworkSpec(GRIDS[0], 11)
    buffer = ReplayBuffer(1_000, spec.obs_shape, 11, multi_step=True)
    b = fixed_batch(np.random.default_rng(13), 300, spec.obs_shape)
    buffer.add(b['obs'], b['actions'], b['rewards'], b['next_obs'], b['dones'],
               b['next_masks'], b['horizons'])
    learners = []
    for parts in (1, 2, 3):
        fast = NumbaLearner(spec, 1e-3, torch_pair(spec, 14)[0])
        fast.parts = parts
        losses = fast.learn(buffer, 4, np.random.default_rng(15), TrainConfig(batch_size=37),
                            1e-3)
        learners.append((fast, losses))
    (one, losses_one), others = learners[0], learners[1:]
    for fast, losses in others:
        assert_close([loss for loss, _ in losses], [loss for loss, _ in losses_one], 'loss')
        assert np.abs(fast.theta - one.theta).max() < THETA_TOL
    assert np.abs(one.theta - theta_from_state_dict(
        spec, torch_pair(spec, 14)[0].state_dict())).max() > 1e-4     # it did learn


def filled_buffer(rng, n=500):
    buffer = ReplayBuffer(1_000, (13,), 11, multi_step=True)
    b = fixed_batch(rng, n)
    buffer.add(b['obs'], b['actions'], b['rewards'], b['next_obs'], b['dones'],
               b['next_masks'], b['horizons'])
    return buffer


@pytest.mark.parametrize('max_grad_norm', [10.0, 0.05])        # the clip off, and on
def test_updates_follow_torch_adam_and_the_clip(max_grad_norm):
    spec = NetworkSpec((13,), 11)
    torch.manual_seed(5)
    reference = make_learner(spec, 1e-3)
    fast = NumbaLearner(spec, 1e-3, reference.online)
    fast.target[:] = theta_from_state_dict(spec, reference.target.state_dict())
    buffer = filled_buffer(np.random.default_rng(6))
    config = TrainConfig(batch_size=32, max_grad_norm=max_grad_norm)
    losses = fast.learn(buffer, 3, np.random.default_rng(7), config, 1e-3)
    rng = np.random.default_rng(7)                         # the same minibatches
    for loss, _ in losses:
        loss_torch, _ = td_update(reference.online, reference.target, reference.optimizer,
                                  buffer.sample(32, rng), 0.99, True, max_grad_norm)
        assert_close(loss, loss_torch, 'loss')
    theta = theta_from_state_dict(spec, reference.online.state_dict())
    start = theta_from_state_dict(spec, fast.network().state_dict())
    assert_close(fast.theta - start, 0 * start, 'round trip')
    # Three Adam steps move each weight by up to ~3e-3; they agree to a small part of that.
    assert np.abs(fast.theta - theta).max() < THETA_TOL
    assert fast.adam_step == 3


@pytest.mark.parametrize('shape', [(13,), GRIDS[0]])
def test_a_numba_checkpoint_loads_into_the_torch_policy(tmp_path, shape):
    spec = NetworkSpec(shape, 11)
    fast = NumbaLearner(spec, 1e-3)
    buffer = ReplayBuffer(1_000, shape, 11, multi_step=True)
    b = fixed_batch(np.random.default_rng(8), 500, shape)
    buffer.add(b['obs'], b['actions'], b['rewards'], b['next_obs'], b['dones'],
               b['next_masks'], b['horizons'])
    fast.learn(buffer, 5, np.random.default_rng(9), TrainConfig(), 1e-3)
    save_checkpoint(tmp_path / 'p.safetensors', fast.network(), {'config': {}})
    policy = Policy.load(tmp_path / 'p.safetensors')
    obs = np.random.default_rng(10).normal(size=(64, *shape)).astype(np.float32)
    assert_close(policy.q_values(obs), fast.q_values(obs), 'Q values')
    assert_close(fast.policy().q_values(obs), fast.q_values(obs), 'acting Q values')
    np.testing.assert_array_equal(policy.act(obs), fast.policy().act(obs))


@pytest.mark.parametrize('observation, cars', [('limited', 0), ('grid', 0), ('full', 16)])
def test_a_numba_run_resumes_bit_identically_and_writes_policies(tmp_path, observation, cars):
    kw = dict(learner='numba', n_step=3, observation=observation, car_encoder=cars)
    train(small(tmp_path, 'whole', **kw))
    train(small(tmp_path, 'split', total_steps=1_200, **kw))
    assert (tmp_path / 'split' / 'checkpoint' / 'learner.npz').exists()
    train(small(tmp_path, 'split', **kw))
    whole, meta = load_checkpoint(tmp_path / 'whole' / 'final.safetensors')
    split, _ = load_checkpoint(tmp_path / 'split' / 'final.safetensors')
    for (name, a), (_, b) in zip(whole.state_dict().items(), split.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    assert meta['config']['learner'] == 'numba'
    if cars:             # the overtake's two slots, each car's four features, 16 units
        assert whole.spec.car_encoder == (2, 4, 16, 16)
    with np.load(tmp_path / 'whole' / 'checkpoint' / 'learner.npz') as data:
        assert int(data['adam_step']) == (2_400 - 400) // 4 + 1


def test_learner_and_device_errors_name_the_field(tmp_path, capsys):
    with pytest.raises(ValueError, match='TrainConfig.learner'):
        TrainConfig(learner='jax')
    with pytest.raises(ValueError, match='TrainConfig.device'):
        TrainConfig(device='tpu')
    with pytest.raises(ValueError, match="learner 'numba'"):
        TrainConfig(learner='numba', device='cuda')
    if torch.cuda.is_available():
        pytest.skip('this machine has CUDA: the missing-device error cannot show')
    assert main(['--device', 'cuda', '--out-dir', str(tmp_path), '--no-progress']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and 'TrainConfig.device cuda' in err[0]


def test_auto_picks_numba_on_the_cpu_for_vectors_and_the_grid(tmp_path):
    for observation in ('limited', 'grid'):
        config = TrainConfig(observation=observation, learner='auto', num_envs=2)
        assert isinstance(_make_learner(config, make_envs(config)), NumbaLearner), observation
    # A run that the torch learner checkpointed (auto on the grid, before) resumes on torch.
    torch_run = make_learner(NetworkSpec((2, 2, 61), 11), 1e-3)
    torch_run.save(tmp_path)
    assert isinstance(_make_learner(config, make_envs(config), tmp_path), Learner)
    assert isinstance(_make_learner(config, make_envs(config), tmp_path / 'none'), NumbaLearner)
    config = TrainConfig(observation='grid', num_envs=2)
    assert isinstance(_make_learner(config, make_envs(config)), Learner)     # the default
    assert config_from_args(['--preset', 'fast']).learner == 'auto'
    assert config_from_args([]).learner == 'torch'                  # paper: Table II, torch
