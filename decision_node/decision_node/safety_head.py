"""The safety head: a network that predicts the safety shield's mask from the observation.

:class:`SafetyHead` gives P(action safe | observation) per action: an MLP on the normalised,
flattened observation, or for grid observations two convolutions along the road first. A
policy with a head drives without the shield, greedy among the actions :func:`safe_mask`
lets through. The head's tensors sit in a checkpoint as ``safety.<name>`` and its shape and
threshold in the metadata (``safety_head``); :func:`head_from_checkpoint` rebuilds and checks
it. :mod:`decision_node.distil` fits one.
"""

import math

import numpy as np
import torch
from torch import nn

PREFIX = 'safety.'
"""Name prefix of the head's tensors in a checkpoint."""

META_KEY = 'safety_head'
"""Metadata key of the head's shape, threshold and how it was made."""


class SafetyHead(nn.Module):
    """P(action safe | observation): normalisation, an MLP, one logit per action.

    With ``grid_shape`` (C, H, W) the normalised observation is read as a grid and goes
    through two convolutions shaped as the Q-network's :class:`~decision_node.encoders.GridEncoder`
    (``channels``; half the Q-network's, which fit 3x faster on a CPU) before the MLP;
    without it the MLP reads the flattened observation.
    """

    def __init__(self, obs_dim, n_actions, hidden=256, layers=3, grid_shape=None,
                 channels=(8, 16)):
        """A head for observations of ``obs_dim`` values and ``n_actions`` actions."""
        super().__init__()
        for name, value in (('obs_dim', obs_dim), ('n_actions', n_actions), ('hidden', hidden),
                            ('layers', layers)):
            _require_positive_int(name, value)
        self.shape = {'obs_dim': int(obs_dim), 'n_actions': int(n_actions),
                      'hidden': int(hidden), 'layers': int(layers)}
        self.register_buffer('mean', torch.zeros(obs_dim))
        self.register_buffer('scale', torch.ones(obs_dim))
        self.grid_shape = None
        self.encoder, width = nn.Identity(), int(obs_dim)
        if grid_shape is not None:
            self.grid_shape = _grid_shape(grid_shape, channels, obs_dim)
            self.shape.update(grid_shape=list(self.grid_shape),
                              channels=[int(c) for c in channels])
            from .encoders import GridEncoder
            self.encoder = GridEncoder(self.grid_shape, self.shape['channels'])
            width = self.encoder.out_features
        blocks = []
        for _ in range(int(layers)):
            blocks += [nn.Linear(width, int(hidden)), nn.ReLU()]
            width = int(hidden)
        self.net = nn.Sequential(*blocks, nn.Linear(width, int(n_actions)))

    def forward(self, x):
        """Logits (B, n_actions) of float32 observations (B, ...)."""
        z = (x.flatten(1) - self.mean) / self.scale
        if self.grid_shape is not None:
            z = self.encoder(z.view(-1, *self.grid_shape))
        return self.net(z)

    def normalise_from(self, x):
        """Set the normalisation from training observations ``x`` (N, obs_dim).

        Per value for the MLP; per layer of the grid for the convolutions (a cell that no
        car filled in training must not read a first car as a huge value).
        """
        if self.grid_shape is None:
            mean, std = x.mean(0), x.std(0)
        else:
            per_layer = x.view(len(x), self.grid_shape[0], -1).transpose(0, 1).flatten(1)
            cells = math.prod(self.grid_shape[1:])
            mean = per_layer.mean(1).repeat_interleave(cells)
            std = per_layer.std(1).repeat_interleave(cells)
        self.mean.copy_(mean)
        self.scale.copy_(std + 1e-6)

    def safe_probability(self, obs):
        """Probabilities (B, n_actions) that each action is safe, numpy in and out."""
        x = torch.from_numpy(np.ascontiguousarray(obs, dtype=np.float32))
        with torch.no_grad():
            return torch.sigmoid(self(x)).numpy()


def _require_positive_int(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer, float)) \
            or int(value) != value or value < 1:
        raise ValueError(f'SafetyHead {name} must be a positive integer, got {value!r}')


def _grid_shape(grid_shape, channels, obs_dim):
    """``grid_shape`` as a (C, H, W) tuple that holds ``obs_dim`` values, or raise."""
    if not isinstance(grid_shape, (list, tuple)) or len(grid_shape) != 3:
        raise ValueError(f'SafetyHead grid_shape must be (layers, lanes, cells), got '
                         f'{grid_shape!r}')
    if not isinstance(channels, (list, tuple)) or len(channels) != 2:
        raise ValueError(f'SafetyHead channels must be two integers, got {channels!r}')
    for value in (*grid_shape, *channels):
        _require_positive_int('grid_shape and channels', value)
    if math.prod(grid_shape) != obs_dim:
        raise ValueError(f'SafetyHead grid_shape {list(grid_shape)} does not hold obs_dim '
                         f'{obs_dim} values')
    return tuple(int(v) for v in grid_shape)


def safe_mask(head, obs, threshold):
    """(B, A) bool: the actions ``head`` deems safe above ``threshold``, at least one a row."""
    p = head.safe_probability(obs)
    valid = p > threshold
    none = ~valid.any(axis=1)
    if none.any():
        valid[none] = p[none] == p[none].max(axis=1, keepdims=True)
    return valid


def head_tensors(head):
    """The head's tensors, named for a checkpoint."""
    return {PREFIX + k: v for k, v in head.state_dict().items()}


def head_from_checkpoint(tensors, info, spec, where):
    """Rebuild a :class:`SafetyHead` from a checkpoint's tensors and ``safety_head`` metadata.

    ``spec`` is the policy's :class:`~decision_node.agent.NetworkSpec`: the head must take
    its observation and give its actions. Raises ``ValueError`` naming ``where`` and the
    field when something does not fit.
    """
    if not isinstance(info, dict):
        raise ValueError(f'{where}: {META_KEY} must be a mapping, got {info!r}')
    threshold = info.get('threshold')
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) \
            or not 0.0 <= threshold < 1.0:
        raise ValueError(f'{where}: {META_KEY}.threshold must be in [0, 1), got {threshold!r}')
    try:
        head = SafetyHead(info.get('obs_dim'), info.get('n_actions'), info.get('hidden'),
                          info.get('layers'), info.get('grid_shape'),
                          info.get('channels', (8, 16)))
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{where}: {META_KEY}: {exc}') from None
    if head.shape['obs_dim'] != math.prod(spec.obs_shape) \
            or head.shape['n_actions'] != spec.n_actions \
            or head.grid_shape not in (None, tuple(spec.obs_shape)):
        raise ValueError(f'{where}: {META_KEY} is for inputs of shape '
                         f'{head.grid_shape or (head.shape["obs_dim"],)} and '
                         f'{head.shape["n_actions"]} actions, the network has '
                         f'{tuple(spec.obs_shape)} and {spec.n_actions}')
    weights = {k[len(PREFIX):]: v for k, v in tensors.items() if k.startswith(PREFIX)}
    expected = head.state_dict()
    if set(weights) != set(expected):
        raise ValueError(f'{where}: the {PREFIX}* tensors do not match {META_KEY} (missing '
                         f'{sorted(set(expected) - set(weights))[:3]}, unexpected '
                         f'{sorted(set(weights) - set(expected))[:3]})')
    for name, tensor in weights.items():
        if tuple(tensor.shape) != tuple(expected[name].shape) \
                or not bool(torch.isfinite(tensor).all()):
            raise ValueError(f'{where}: tensor {PREFIX}{name} has the wrong shape or is not '
                             f'finite')
    head.load_state_dict(weights)
    return head.eval(), float(threshold)


HEADS = ('auto', 'mlp', 'cnn')
"""The kinds of safety head ``distil`` fits."""


def head_grid_shape(head, spec):
    """The grid shape a ``head`` (one of ``HEADS``) reads for a network ``spec``; None: MLP."""
    if head not in HEADS:
        raise ValueError(f'head must be one of {", ".join(HEADS)}, got {head!r}')
    if head == 'cnn' and not spec.is_grid:
        raise ValueError(f'head cnn needs a grid policy, this one observes {spec.obs_shape}')
    return tuple(spec.obs_shape) if head != 'mlp' and spec.is_grid else None
