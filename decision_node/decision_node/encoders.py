"""The encoders in front of the Q-network's MLP: the grid's CNN, and the lists' car encoder.

:class:`GridEncoder` reads the grid (two convolutions along the road). The per-car encoder
reads the list observations: one small MLP for every slot, then a max.

A list observation is ``K`` slots of ``F`` features (present, dx, dy, dv; see
:mod:`highway_gym.observations`) followed by the ego, road and time blocks. The plain network
reads slot ``k``'s features with weights of their own, so what it learns of a car depends on
which slot the car lands in, and a car far away that fills a slot moves every weight's
input. The car encoder (``NetworkSpec.car_encoder = (K, F, d1, d2)``) instead maps every
slot through the same two-layer MLP ``F -> d1 -> d2`` (ReLU), multiplies each slot's output
by its presence flag, and takes the maximum over the slots and 0 per feature (the pooling
of a DeepSets / PointNet encoder: the same value whatever the slots' order; an absent slot
reads zero). The MLP of :class:`~decision_node.agent.QNetwork` gets the ``d2`` pooled features
followed by the blocks after the slots, unchanged.

Three implementations compute it: :class:`CarEncoder` (torch, the reference),
:func:`numpy_forward` (the policy's fast inference) and :mod:`~decision_node.car_kernels`
(the compiled learner); tests check that they agree.
"""

import numpy as np
import torch
from torch import nn


class GridEncoder(nn.Module):
    """Two convolutions over the (layers, lanes, cells) grid, then a flat feature vector.

    The kernels run along the road (1 x 5, then lanes x 3 across all lanes), with stride 2,
    so that the features see a car's position and speed relative to the ego's column.
    """

    def __init__(self, obs_shape, channels):
        super().__init__()
        c, h, w = obs_shape
        c1, c2 = channels
        self.net = nn.Sequential(
            nn.Conv2d(c, c1, kernel_size=(1, 5), stride=(1, 2), padding=(0, 2)), nn.ReLU(),
            nn.Conv2d(c1, c2, kernel_size=(h, 3), stride=(1, 2), padding=(0, 1)), nn.ReLU(),
            nn.Flatten())
        with torch.no_grad():
            self.out_features = int(self.net(torch.zeros(1, c, h, w)).shape[1])

    def forward(self, x):
        """Encode a batch (B, C, H, W) to (B, out_features)."""
        return self.net(x)


def check_car_encoder(car_encoder, obs_shape):
    """Raise ValueError unless ``car_encoder`` is () or (K, F, d1, d2) that fits ``obs_shape``."""
    if not car_encoder:
        return
    if len(car_encoder) != 4 or min(car_encoder) < 1:
        raise ValueError(f'NetworkSpec.car_encoder must be () or (slots, features, units, '
                         f'units) of positive integers, got {car_encoder}')
    slots, features = car_encoder[:2]
    if len(obs_shape) != 1 or slots * features > obs_shape[0]:
        raise ValueError(f'NetworkSpec.car_encoder {car_encoder}: {slots} slots of {features} '
                         f'features do not fit the observation shape {obs_shape}')


def car_features(car_encoder, obs_width):
    """Width of the encoder's output: the pooled features and the blocks after the slots."""
    slots, features, _, units = car_encoder
    return units + obs_width - slots * features


class CarEncoder(nn.Module):
    """The torch reference: (B, W) list observations to (B, d2 + W - K * F) features."""

    def __init__(self, car_encoder, obs_width):
        super().__init__()
        self.slots, self.features, units1, units2 = car_encoder
        self.car = nn.Sequential(nn.Linear(self.features, units1), nn.ReLU(),
                                 nn.Linear(units1, units2), nn.ReLU())
        self.out_features = car_features(car_encoder, obs_width)

    def forward(self, x):
        """Encode a batch of flat list observations."""
        width = self.slots * self.features
        cars = x[:, :width].reshape(x.shape[0], self.slots, self.features)
        per_car = self.car(cars) * cars[:, :, :1]
        return torch.cat([per_car.max(dim=1).values.clamp_min(0.0), x[:, width:]], dim=1)


def numpy_weights(state):
    """The encoder's (weight transposed, bias) pairs from a state dict of numpy arrays."""
    return [(state[f'encoder.car.{i}.weight'].T.copy(), state[f'encoder.car.{i}.bias'])
            for i in (0, 2)]


def numpy_forward(x, car_encoder, weights):
    """:class:`CarEncoder`'s forward pass in numpy on a float32 (B, W) batch."""
    slots, features = car_encoder[:2]
    width = slots * features
    cars = x[:, :width].reshape(x.shape[0] * slots, features)
    h = cars
    for w, b in weights:
        h = np.maximum(h @ w + b, 0.0)
    h = (h * cars[:, :1]).reshape(x.shape[0], slots, -1)
    return np.concatenate([np.maximum(h.max(axis=1), 0.0), x[:, width:]], axis=1)
