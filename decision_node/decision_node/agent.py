"""The Q-network and the greedy policy: what the trainer learns and the node runs.

Inference lives here, learning in ``train.py`` (its TD update in ``td.py``). A
:class:`QNetwork` is built from a :class:`NetworkSpec` (observation shape, number of actions,
layer sizes): an MLP of ``hidden_layers`` x ``hidden_units`` (Table II: 3 x 50) for vector
observations, a small CNN in front of it for the grid. The head is dueling (sec. II.B, Wang
et al.): ``Q(s, a) = V(s) + A(s, a) - mean_a A(s, a)``, which separates how good a state is
from how much the action matters.

Checkpoints are safetensors files: the weights, and in the metadata the network spec and the
training configuration as JSON, so a checkpoint rebuilds its own network and loading runs no
pickle. A corrupt, truncated or foreign file raises :class:`CheckpointError` naming the file
and the problem.
"""

from dataclasses import asdict, dataclass
import json
import pathlib

import numpy as np
from safetensors import SafetensorError
from safetensors.torch import load as load_bytes
from safetensors.torch import save as save_bytes
import torch
from torch import nn

from . import encoders
from .encoders import CarEncoder, GridEncoder, check_car_encoder  # noqa: F401 (re-exported)

CHECKPOINT_FORMAT = 'highway-dqn/1'
"""Value of the ``format`` metadata key of every checkpoint this project writes."""


class CheckpointError(ValueError):
    """A checkpoint file that cannot be loaded (missing, corrupt, foreign or mismatched)."""


@dataclass(frozen=True)
class NetworkSpec:
    """Everything needed to rebuild a Q-network."""

    obs_shape: tuple
    """Shape of one observation: (F,) for vectors, (C, H, W) for the grid."""

    n_actions: int
    """Number of discrete actions."""

    hidden_units: int = 50
    """Units per hidden layer (Table II: 50)."""

    hidden_layers: int = 3
    """Hidden layers of the MLP (Table II: 3)."""

    dueling: bool = True
    """Dueling head V + A - mean(A); False gives a plain linear Q head."""

    conv_channels: tuple = (16, 32)
    """Channels of the two convolutions of the grid encoder."""

    car_encoder: tuple = ()
    """List observations: (K, F, d1, d2), the per-car encoder over the K leading slots of F
    features (:mod:`~decision_node.encoders`); () reads the list with a plain MLP."""

    def __post_init__(self):
        for name in ('obs_shape', 'conv_channels', 'car_encoder'):
            object.__setattr__(self, name, tuple(int(d) for d in getattr(self, name)))
        if len(self.obs_shape) not in (1, 3) or min(self.obs_shape) < 1:
            raise ValueError(f'NetworkSpec.obs_shape must be (F,) or (C, H, W), '
                             f'got {self.obs_shape}')
        check_car_encoder(self.car_encoder, self.obs_shape)
        for name in ('n_actions', 'hidden_units', 'hidden_layers'):
            if int(getattr(self, name)) != getattr(self, name) or getattr(self, name) < 1:
                raise ValueError(f'NetworkSpec.{name} must be a positive integer, '
                                 f'got {getattr(self, name)!r}')

    @property
    def is_grid(self):
        """Whether the observation is an image-like (C, H, W) grid."""
        return len(self.obs_shape) == 3

    def to_json(self):
        """The spec as a JSON string (``car_encoder`` left out where empty, as before it)."""
        fields = {k: v for k, v in asdict(self).items() if k != 'car_encoder' or v}
        return json.dumps(fields, sort_keys=True)

    @classmethod
    def from_json(cls, text):
        """Rebuild a spec from :meth:`to_json` output."""
        return cls(**json.loads(text))


class QNetwork(nn.Module):
    """Q(s, .) for a batch of observations: (B, *obs_shape) -> (B, n_actions)."""

    def __init__(self, spec):
        super().__init__()
        self.spec = spec
        if spec.is_grid or spec.car_encoder:
            self.encoder = (CarEncoder(spec.car_encoder, spec.obs_shape[0]) if spec.car_encoder
                            else GridEncoder(spec.obs_shape, spec.conv_channels))
            width = self.encoder.out_features
        else:
            self.encoder = nn.Identity()
            width = spec.obs_shape[0]
        layers = []
        for _ in range(spec.hidden_layers):
            layers += [nn.Linear(width, spec.hidden_units), nn.ReLU()]
            width = spec.hidden_units
        self.body = nn.Sequential(*layers)
        if spec.dueling:
            self.value = nn.Linear(width, 1)
            self.advantage = nn.Linear(width, spec.n_actions)
        else:
            self.q = nn.Linear(width, spec.n_actions)

    def forward(self, obs):
        """Return the Q-values (B, n_actions) of a batch of observations."""
        h = self.body(self.encoder(obs))
        if self.spec.dueling:
            adv = self.advantage(h)
            # Subtracting the mean makes V and A identifiable (Wang et al., eq. 9).
            return self.value(h) + adv - adv.mean(dim=1, keepdim=True)
        return self.q(h)


def epsilon_greedy(q_values, epsilon, rng, valid=None):
    """Pick actions from (B, A) Q-values: random with probability ``epsilon``, else greedy.

    ``valid`` (B, A) bool, optional, masks actions out of both the greedy and the random
    choice (every row must keep at least one action).
    """
    q = np.asarray(q_values, dtype=np.float64)
    if valid is not None:
        q = np.where(valid, q, -np.inf)
    actions = q.argmax(axis=1)
    explore = rng.random(q.shape[0]) < epsilon
    if explore.any():
        n = int(explore.sum())
        if valid is None:
            actions[explore] = rng.integers(0, q.shape[1], n)
        else:
            # A uniform choice among each row's valid actions.
            scores = np.where(valid[explore], rng.random((n, q.shape[1])), -1.0)
            actions[explore] = scores.argmax(axis=1)
    return actions


class NumpyQ:
    """The forward pass of a :class:`QNetwork` in numpy, for fast small-batch inference.

    A torch call costs several microseconds of dispatch per operator, which dominates a
    50-unit network; the same arithmetic in numpy answers one observation in a few tens of
    microseconds. ``sync`` copies the current weights from the torch network.
    """

    def __init__(self, network):
        self.spec = network.spec
        self.sync(network)

    def sync(self, network):
        """Copy the weights of ``network`` (float32)."""
        w = {k: v.detach().cpu().numpy().astype(np.float32)
             for k, v in network.state_dict().items()}
        self.conv = ([(w['encoder.net.0.weight'], w['encoder.net.0.bias']),
                      (w['encoder.net.2.weight'], w['encoder.net.2.bias'])]
                     if self.spec.is_grid else [])
        self.cars = encoders.numpy_weights(w) if self.spec.car_encoder else None
        self.layers = [(w[f'body.{2 * i}.weight'].T.copy(), w[f'body.{2 * i}.bias'])
                       for i in range(self.spec.hidden_layers)]
        if self.spec.dueling:
            self.head = (np.concatenate([w['value.weight'], w['advantage.weight']]).T.copy(),
                         np.concatenate([w['value.bias'], w['advantage.bias']]))
        else:
            self.head = (w['q.weight'].T.copy(), w['q.bias'])

    @staticmethod
    def _conv_along_road(x, weight, bias, pad):
        """A convolution with stride (1, 2) whose kernel spans ``weight``'s rows in full."""
        o, c, kh, kw = weight.shape
        x = np.pad(x, ((0, 0), (0, 0), (0, 0), (pad, pad)))
        win = np.lib.stride_tricks.sliding_window_view(x, (kh, kw), axis=(2, 3))[:, :, :, ::2]
        b, _, h, w = win.shape[:4]
        cols = win.transpose(0, 2, 3, 1, 4, 5).reshape(b * h * w, c * kh * kw)   # im2col
        out = cols @ weight.reshape(o, -1).T + bias
        return np.maximum(out, 0.0).reshape(b, h, w, o).transpose(0, 3, 1, 2)

    def __call__(self, x):
        """Q-values (B, n_actions) of a float32 batch."""
        h = x
        if self.conv:
            (w1, b1), (w2, b2) = self.conv
            h = self._conv_along_road(h, w1, b1, 2)
            h = self._conv_along_road(h, w2, b2, 1).reshape(h.shape[0], -1)
        if self.cars:
            h = encoders.numpy_forward(h, self.spec.car_encoder, self.cars)
        for w, b in self.layers:
            h = np.maximum(h @ w + b, 0.0)
        out = h @ self.head[0] + self.head[1]
        if not self.spec.dueling:
            return out
        adv = out[:, 1:]
        return out[:, :1] + adv - adv.mean(axis=1, keepdims=True)


class Policy:
    """A Q-network in evaluation mode with a numpy in, numpy out ``act``."""

    def __init__(self, network, metadata=None, q_function=None, safety=None):
        """Wrap ``network``; ``q_function``, optional, computes the Q-values instead.

        ``q_function`` maps a float32 (B, *obs_shape) batch to (B, A) Q-values (the numba
        learner's compiled forward pass on its live weights); without it, vector
        observations go through a numpy copy of ``network``. ``safety``, optional, is a
        ``(SafetyHead, threshold)`` pair (:mod:`decision_node.distil`): without a shield
        mask, :meth:`act` picks among the actions it deems safe.
        """
        self.safety = safety
        self.network = network.eval()
        self.spec = network.spec
        self.metadata = dict(metadata or {})
        self._q_function = q_function
        self._numpy = (None if self.spec.is_grid or q_function is not None
                       else NumpyQ(network))

    def sync(self):
        """Refresh the numpy copy of the weights after the network was trained further."""
        if self._numpy is not None:
            self._numpy.sync(self.network)

    def q_values(self, obs):
        """Q-values (B, n_actions) for observations (B, *obs_shape) or one observation.

        Vector observations go through the numpy copy of the network (a few numpy calls);
        the grid goes through torch, whose convolutions beat an im2col in numpy.
        """
        x = np.asarray(obs, dtype=np.float32)
        if x.shape == self.spec.obs_shape:
            x = x[None]
        if x.shape[1:] != self.spec.obs_shape:
            raise ValueError(f'observation shape {x.shape[1:]} does not match the '
                             f'policy input {self.spec.obs_shape}')
        if self._q_function is not None:
            return self._q_function(x)
        if self.spec.is_grid:
            device = next(self.network.parameters()).device
            with torch.no_grad():
                return self.network(torch.from_numpy(x).to(device)).cpu().numpy()
        return self._numpy(x)

    def act(self, obs, epsilon=0.0, rng=None, valid=None):
        """Greedy (or epsilon-greedy) actions for a batch of observations, int64 (B,).

        ``valid`` (B, A) bool, optional, restricts the choice to those actions (the safety
        shield's mask). Without it, a policy with a safety head restricts the choice to the
        actions the head deems safe (:func:`decision_node.safety_head.safe_mask`).
        """
        q = self.q_values(obs)
        if valid is None and self.safety is not None:
            from .safety_head import safe_mask
            valid = safe_mask(self.safety[0], np.asarray(obs, np.float32).reshape(len(q), -1),
                              self.safety[1])
        if epsilon == 0.0:
            if valid is not None:
                q = np.where(valid, q, -np.inf)
            return q.argmax(axis=1)
        if epsilon > 0.0 and rng is None:
            raise ValueError('epsilon > 0 needs a numpy Generator rng')
        return epsilon_greedy(q, epsilon, rng, valid)

    @classmethod
    def load(cls, path):
        """Load a policy from a checkpoint file (see :func:`load_checkpoint`).

        A checkpoint with a safety head (``safety_head`` metadata) gives a policy with it;
        an ensemble (``ensemble`` metadata, :mod:`decision_node.ensemble`) one that acts on
        the mean of its members' Q-values.
        """
        tensors, metadata = read_checkpoint(path)
        network = network_from(tensors, metadata, path)
        q_function = None
        if 'ensemble' in metadata:
            from .ensemble import ensemble_q_function
            q_function = ensemble_q_function(network, metadata, tensors, path)
        safety = None
        if 'safety_head' in metadata:
            from .safety_head import head_from_checkpoint
            try:
                safety = head_from_checkpoint(tensors, metadata['safety_head'], network.spec,
                                              path)
            except ValueError as exc:
                raise CheckpointError(str(exc)) from None
        return cls(network, metadata, q_function=q_function, safety=safety)


def save_checkpoint(path, network, metadata=None, extra_tensors=None):
    """Write ``network`` (and optional extra tensors) to ``path`` as safetensors.

    ``metadata`` values are JSON-encoded strings next to the format tag and the network spec.
    The file is written to a temporary name and renamed, so an interrupted save never leaves a
    truncated checkpoint behind.
    """
    path = pathlib.Path(path)
    tensors = {f'q.{k}': v.detach().contiguous().cpu() for k, v in network.state_dict().items()}
    for k, v in (extra_tensors or {}).items():
        tensors[k] = v.detach().contiguous().cpu()
    meta = {'format': CHECKPOINT_FORMAT, 'network': network.spec.to_json()}
    for k, v in (metadata or {}).items():
        meta[k] = json.dumps(v, sort_keys=True)
    data = save_bytes(tensors, metadata=meta)
    tmp = path.with_name(path.name + '.tmp')
    tmp.write_bytes(data)
    tmp.replace(path)


def read_checkpoint(path, data=None):
    """Return ``(tensors, metadata)`` of a checkpoint, checked but not yet built.

    ``data``: the file's bytes where the caller has read them (then ``path`` only names it).
    Raises :class:`CheckpointError` for a missing, unreadable, corrupt or foreign file.
    """
    path = pathlib.Path(path)
    if data is None:
        if not path.is_file():
            raise CheckpointError(f'{path}: no such checkpoint file')
        data = path.read_bytes()
    if len(data) < 8:
        raise CheckpointError(f'{path}: not a safetensors file ({len(data)} bytes)')
    header_len = int.from_bytes(data[:8], 'little')
    if header_len <= 0 or 8 + header_len > len(data):
        raise CheckpointError(f'{path}: not a safetensors file or truncated')
    try:
        header = json.loads(data[8:8 + header_len])
        tensors = load_bytes(data)
    except (SafetensorError, ValueError, UnicodeDecodeError) as exc:
        raise CheckpointError(f'{path}: corrupt checkpoint ({exc})') from None
    meta = header.get('__metadata__') or {}
    if meta.get('format') != CHECKPOINT_FORMAT:
        raise CheckpointError(f'{path}: not a highway-dqn checkpoint (format '
                              f'{meta.get("format")!r}, expected {CHECKPOINT_FORMAT!r})')
    metadata = {}
    for key, value in meta.items():
        if key in ('format', 'network'):
            continue
        try:
            metadata[key] = json.loads(value)
        except ValueError:
            raise CheckpointError(f'{path}: metadata {key!r} is not JSON') from None
    try:
        metadata['network'] = NetworkSpec.from_json(meta['network'])
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f'{path}: bad network spec ({exc})') from None
    return tensors, metadata


def load_checkpoint(path):
    """Rebuild the Q-network stored in ``path``; return ``(network, metadata)``.

    The weights must match the spec exactly (names and shapes) and be finite.
    """
    tensors, metadata = read_checkpoint(path)
    return network_from(tensors, metadata, path), metadata


def network_from(tensors, metadata, path):
    """The Q-network of :func:`read_checkpoint`'s ``(tensors, metadata)`` of ``path``."""
    network = QNetwork(metadata['network'])
    weights = {k[2:]: v for k, v in tensors.items() if k.startswith('q.')}
    expected = network.state_dict()
    missing = sorted(set(expected) - set(weights))
    unexpected = sorted(set(weights) - set(expected))
    if missing or unexpected:
        raise CheckpointError(f'{path}: weights do not match the network spec (missing '
                              f'{missing[:3]}, unexpected {unexpected[:3]})')
    for name, tensor in weights.items():
        if tuple(tensor.shape) != tuple(expected[name].shape):
            raise CheckpointError(f'{path}: weight {name!r} has shape {tuple(tensor.shape)}, '
                                  f'the spec needs {tuple(expected[name].shape)}')
        if not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f'{path}: weight {name!r} is not finite')
    network.load_state_dict(weights)
    return network
