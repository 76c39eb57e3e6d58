"""The numba learner (``--learner numba``): the torch learner's TD update, compiled.

A torch update of batch 32 on the 3 x 50 network costs about 1.9 ms here, almost all of it
operator dispatch; :class:`NumbaLearner` runs the same update (double-DQN target, shield
masks, n-step horizons, Huber loss, gradient-norm clip, Adam) as one compiled call per
batch of updates (:mod:`~decision_node.learner_kernels`), and the acting policy reads its
weights directly, so no copy follows each update. It has the interface of
:class:`~decision_node.td.Learner` that the trainer uses (``learn``, ``sync_target``,
``policy``, ``network``, ``save``, ``load``); the torch learner stays the reference, and a
test checks that both give the same targets, loss and gradients on a fixed batch.

The weights start as a torch :class:`~decision_node.agent.QNetwork` of the run's seed (the
same start as the torch learner) and go back to one for every checkpoint, so
``best.safetensors`` and ``final.safetensors`` are the files every consumer loads. The
grid's CNN encoder is compiled too (:mod:`~decision_node.conv_kernels`).
"""

import numpy as np
import torch

from . import learner_kernels as K
from .agent import Policy, QNetwork
from .encoders import car_features
from .car_kernels import car_dims
from .conv_kernels import TAPS1, TAPS2, conv_dims, conv_features, no_conv

STATE_FILE = 'learner.npz'
"""The numba learner's file in a run's checkpoint folder."""

GRID_PARTS = 2
"""Parts of each grid minibatch computed side by side (one per core of a 2-core machine).
The MLP's updates are too short to pay for the threads and stay one serial call."""

PARTS_MIN_BATCH = 32
"""Smallest batch of grids whose Q-values (acting, evaluations) are computed in parts."""


def limit_blas_threads(count):
    """Cap the BLAS libraries of this process at ``count`` threads.

    Both numpy's and scipy's: the compiled learner's matrix products call scipy's.
    OpenBLAS starts a thread per core by default, and its threads wait for work by spinning:
    the products here are small, so they gain nothing, and where trainings share the cores
    the spinning takes them. Measured on a 2-core machine: three shield-trained full-view runs
    at once made 668-720 env steps/s each with the default threads, 4,628-4,634 with one
    (``docs/benchmarks.md``, which also has numba's threads).
    """
    import scipy.linalg.cython_blas  # noqa: F401 (numba's np.dot calls it: load it, then cap it)
    from threadpoolctl import threadpool_limits
    threadpool_limits(limits=max(1, int(count)), user_api='blas')


def head_width(spec):
    """Outputs of the network's last layer: V and A (dueling), or Q."""
    return spec.n_actions + 1 if spec.dueling else spec.n_actions


def encoder_dims(spec):
    """The ``conv`` array of the kernels: the grid's encoder, the car encoder, or none."""
    if spec.car_encoder:
        return car_dims(spec.car_encoder, spec.obs_shape[0])
    return conv_dims(spec.obs_shape, spec.conv_channels) if spec.is_grid else no_conv()


def layer_dims(spec):
    """Widths of the MLP layers' inputs and of the head's output, as the kernels take them."""
    if spec.car_encoder:
        width = car_features(spec.car_encoder, spec.obs_shape[0])
    else:
        width = conv_features(encoder_dims(spec)) if spec.is_grid else spec.obs_shape[0]
    return np.array([width] + [spec.hidden_units] * spec.hidden_layers
                    + [head_width(spec)], dtype=np.int64)


def _encoder_blocks(w, *layers):
    """The encoder's two layers as (inputs, out) matrices and their biases, as in ``theta``."""
    blocks = []
    for name in layers:
        weight = w[f'encoder.{name}.weight']
        blocks += [weight.reshape(weight.shape[0], -1).T.ravel(), w[f'encoder.{name}.bias']]
    return blocks


def theta_from_state_dict(spec, state_dict):
    """The flat parameter vector of :mod:`~decision_node.learner_kernels` from torch weights."""
    w = {k: v.detach().cpu().numpy().astype(np.float32) for k, v in state_dict.items()}
    encoder = _encoder_blocks(w, *(name for name, _ in _encoder_layers(spec))) if (
        spec.is_grid or spec.car_encoder) else []
    layers = [(w[f'body.{2 * i}.weight'], w[f'body.{2 * i}.bias'])
              for i in range(spec.hidden_layers)]
    if spec.dueling:
        layers.append((np.concatenate([w['value.weight'], w['advantage.weight']]),
                       np.concatenate([w['value.bias'], w['advantage.bias']])))
    else:
        layers.append((w['q.weight'], w['q.bias']))
    return np.concatenate(encoder + [np.concatenate([weight.T.ravel(), bias])
                                     for weight, bias in layers])


def _encoder_layers(spec):
    """The encoder's layers as (state dict prefix, torch weight shape) pairs."""
    if spec.car_encoder:
        _, f, d1, d2 = spec.car_encoder
        return (('car.0', (d1, f)), ('car.2', (d2, d1)))
    c, h = spec.obs_shape[:2]
    c1, c2 = spec.conv_channels
    return (('net.0', (c1, c, 1, TAPS1)), ('net.2', (c2, c1, h, TAPS2)))


def _encoder_state(spec, theta):
    """The encoder's entries of a :class:`QNetwork` state dict from ``theta``."""
    state, at = {}, 0
    for name, shape in _encoder_layers(spec):
        n = int(np.prod(shape))
        taps = n // shape[0]
        weight = theta[at:at + n].reshape(taps, shape[0]).T.reshape(shape)
        state[f'encoder.{name}.weight'] = torch.from_numpy(weight.copy())
        state[f'encoder.{name}.bias'] = torch.from_numpy(theta[at + n:at + n + shape[0]].copy())
        at += n + shape[0]
    return state, at


def state_dict_from_theta(spec, theta):
    """Torch weights (a state dict of :class:`QNetwork`) from a flat parameter vector."""
    dims = layer_dims(spec)
    encoded = spec.is_grid or bool(spec.car_encoder)
    state, start = _encoder_state(spec, theta) if encoded else ({}, 0)
    theta = theta[start:]
    offsets = K.layer_offsets(dims)
    out = {}
    for layer in range(len(dims) - 1):
        d_in, d_out, at = dims[layer], dims[layer + 1], offsets[layer]
        weight = theta[at:at + d_in * d_out].reshape(d_in, d_out).T
        bias = theta[at + d_in * d_out:offsets[layer + 1]]
        out[layer] = (torch.from_numpy(weight.copy()), torch.from_numpy(bias.copy()))
    for i in range(spec.hidden_layers):
        state[f'body.{2 * i}.weight'], state[f'body.{2 * i}.bias'] = out[i]
    weight, bias = out[spec.hidden_layers]
    if spec.dueling:
        state['value.weight'], state['advantage.weight'] = weight[:1], weight[1:]
        state['value.bias'], state['advantage.bias'] = bias[:1], bias[1:]
    else:
        state['q.weight'], state['q.bias'] = weight, bias
    return state


def _flat(obs):
    """A (B, ...) array as the kernels take it: (B, features), a view where it can be."""
    return obs.reshape(obs.shape[0], -1)


class NumbaLearner:
    """Online and target weights, Adam's moments and step count, as numpy arrays."""

    def __init__(self, spec, learning_rate, network=None):
        self.spec, self.learning_rate = spec, float(learning_rate)
        self.conv, self.dims = encoder_dims(spec), layer_dims(spec)
        self.parts = GRID_PARTS if spec.is_grid else 1
        network = QNetwork(spec) if network is None else network
        self.theta = theta_from_state_dict(spec, network.state_dict())
        self.target = self.theta.copy()
        self.m, self.v = np.zeros_like(self.theta), np.zeros_like(self.theta)
        self.adam_step = 0

    def learn(self, buffer, n_updates, rng, config, learning_rate):
        """``n_updates`` TD updates on uniform minibatches of ``buffer``: [(loss, mean Q)].

        The minibatch rows are drawn like :meth:`~decision_node.buffers.ReplayBuffer.sample`
        draws them (one ``rng.integers`` per update), so a seed gives both learners the same
        batches.
        """
        if n_updates <= 0:
            return []
        idx = np.stack([rng.integers(0, buffer.size, config.batch_size)
                        for _ in range(n_updates)])
        losses, q_means = np.empty(n_updates), np.empty(n_updates)
        masks = (buffer.next_masks if buffer.next_masks is not None
                 else np.zeros((0, self.spec.n_actions), dtype=bool))
        horizons = (buffer.horizons if buffer.horizons is not None
                    else np.zeros(0, dtype=np.int16))
        K.train_steps(self.theta, self.target, self.m, self.v, self.adam_step + 1, self.conv,
                      self.dims, self.spec.dueling, config.double, config.gamma,
                      float(learning_rate), config.max_grad_norm, _flat(buffer.obs),
                      buffer.actions, buffer.rewards, _flat(buffer.next_obs), buffer.dones,
                      masks, horizons, idx, self.parts, losses, q_means)
        self.adam_step += n_updates
        return list(zip(losses.tolist(), q_means.tolist()))

    def sync_target(self):
        """Copy the online weights to the target network."""
        self.target[:] = self.theta

    def q_values(self, obs):
        """Q-values (B, n_actions) of a float32 batch under the current online weights."""
        x = _flat(np.ascontiguousarray(obs, dtype=np.float32))
        if self.parts > 1 and len(x) >= PARTS_MIN_BATCH:
            return K.q_values_parts(self.theta, self.conv, self.dims, self.spec.dueling, x,
                                    self.spec.n_actions, self.parts)
        return K.q_values(self.theta, self.conv, self.dims, self.spec.dueling, x,
                          self.spec.n_actions)

    def network(self):
        """A torch :class:`QNetwork` holding the current online weights (for checkpoints)."""
        network = QNetwork(self.spec)
        network.load_state_dict(state_dict_from_theta(self.spec, self.theta))
        return network

    def policy(self):
        """The acting policy: compiled forward passes on the live online weights."""
        return Policy(self.network(), q_function=self.q_values)

    def save(self, folder):
        """Write the learner's state to ``folder`` (a run's checkpoint)."""
        np.savez(folder / STATE_FILE, theta=self.theta, target=self.target, m=self.m,
                 v=self.v, adam_step=np.array(self.adam_step))

    def load(self, folder):
        """Restore :meth:`save` output from ``folder``."""
        path = folder / STATE_FILE
        if not path.exists():
            raise ValueError(f'{folder}: no {STATE_FILE}; the run was not trained with '
                             '--learner numba')
        with np.load(path) as data:
            for name in ('theta', 'target', 'm', 'v'):
                if data[name].shape != self.theta.shape:
                    raise ValueError(f'{path}: {name} has shape {data[name].shape}, the '
                                     f'network needs {self.theta.shape}')
                getattr(self, name)[:] = data[name]
            self.adam_step = int(data['adam_step'])
