"""Compiled kernels of the per-car encoder, and the choice between the learner's encoders.

The encoder is :class:`~decision_node.encoders.CarEncoder`. Its descriptor is an int64
array ``(K, F, d1, d2, E)``: K slots of F features lead each observation, E features follow
them. Its parameters lead ``theta`` as the grid's do (:mod:`~decision_node.conv_kernels`):
the first layer's weight as an (F, d1) matrix (torch's transposed), its bias, the second's as
(d1, d2), its bias. The forward pass runs every slot of the batch through the two layers as
two matrix products, then takes each feature's maximum over the slots of each observation
(after the product with the slot's presence flag); the backward pass sends a feature's
gradient to the slot that gave the maximum.

The learner's kernels take one encoder descriptor, ``enc``: empty for none, seven entries for
the grid's CNN, five for the car encoder; :func:`encoder_size`, :func:`encoder_forward` and
:func:`encoder_backward` pick by its length. Both encoders' caches are five float32 matrices.
"""

import numpy as np

from highway_common.jit import kernel

from .conv_kernels import conv_size, encode, encode_backward

CAR_DESCRIPTOR = 5
"""Entries of the car encoder's descriptor (K, F, d1, d2, E)."""


def car_dims(car_encoder, obs_width):
    """The descriptor of a ``NetworkSpec.car_encoder`` (K, F, d1, d2) on ``obs_width`` inputs."""
    slots, features, units1, units2 = (int(d) for d in car_encoder)
    return np.array([slots, features, units1, units2, obs_width - slots * features],
                    dtype=np.int64)


@kernel
def car_size(enc):
    """Parameters of the car encoder ``enc``."""
    f, d1, d2 = enc[1], enc[2], enc[3]
    return f * d1 + d1 + d1 * d2 + d2


@kernel
def _car_params(theta, enc):
    """Views of the two layers' weights (transposed) and biases in ``theta``."""
    f, d1, d2 = enc[1], enc[2], enc[3]
    n1, n2 = f * d1, d1 * d2
    w1 = theta[:n1].reshape((f, d1))
    b1 = theta[n1:n1 + d1]
    w2 = theta[n1 + d1:n1 + d1 + n2].reshape((d1, d2))
    b2 = theta[n1 + d1 + n2:n1 + d1 + n2 + d2]
    return w1, b1, w2, b2


@kernel
def car_encode(theta, enc, x):
    """Encoder outputs of a (B, K * F + E) float32 batch: ``(features, slots, a1, a2, arg)``.

    ``slots`` (B * K, F) are the slots' inputs, ``a1`` and ``a2`` the layers' post-ReLU
    outputs, ``arg`` (B, d2) the slot of each pooled maximum (-1 where it is 0).
    """
    k, f, d2, e = enc[0], enc[1], enc[3], enc[4]
    batch = x.shape[0]
    w1, b1, w2, b2 = _car_params(theta, enc)
    slots = np.empty((batch * k, f), np.float32)
    for b in range(batch):
        for s in range(k):
            for i in range(f):
                slots[b * k + s, i] = x[b, s * f + i]
    a1 = np.maximum(np.dot(slots, w1) + b1, np.float32(0.0))
    a2 = np.maximum(np.dot(a1, w2) + b2, np.float32(0.0))
    features = np.empty((batch, d2 + e), np.float32)
    arg = np.full((batch, d2), -1.0, np.float32)
    for b in range(batch):
        for o in range(d2):
            best = np.float32(0.0)
            for s in range(k):
                value = a2[b * k + s, o] * slots[b * k + s, 0]
                if value > best:
                    best = value
                    arg[b, o] = s
            features[b, o] = best
        for i in range(e):
            features[b, d2 + i] = x[b, k * f + i]
    return features, slots, a1, a2, arg


@kernel
def car_encode_backward(theta, enc, cache, d_features, grad):
    """Write the car encoder's gradient into ``grad[:car_size(enc)]``."""
    _, slots, a1, a2, arg = cache
    k, d2 = enc[0], enc[3]
    batch = d_features.shape[0]
    _, _, w2, _ = _car_params(theta, enc)
    g1, gb1, g2, gb2 = _car_params(grad, enc)
    da2 = np.zeros_like(a2)
    for b in range(batch):
        for o in range(d2):
            s = int(arg[b, o])
            if s >= 0 and a2[b * k + s, o] > 0.0:
                da2[b * k + s, o] = d_features[b, o] * slots[b * k + s, 0]
    g2[:, :] = np.dot(a1.T, da2)
    gb2[:] = da2.sum(axis=0)
    da1 = np.dot(da2, w2.T)
    for i in range(da1.shape[0]):
        for j in range(da1.shape[1]):
            if a1[i, j] <= 0.0:
                da1[i, j] = 0.0
    g1[:, :] = np.dot(slots.T, da1)
    gb1[:] = da1.sum(axis=0)


@kernel
def encoder_size(enc):
    """Parameters of the encoder ``enc`` (0 for none): where the MLP starts in ``theta``."""
    if len(enc) == CAR_DESCRIPTOR:
        return car_size(enc)
    return conv_size(enc)


@kernel
def encoder_forward(theta, enc, x):
    """The encoder's features of the batch ``x`` and its cache (the input itself for none)."""
    if len(enc) == CAR_DESCRIPTOR:
        return car_encode(theta, enc, x)
    if len(enc) == 0:
        empty = np.zeros((0, 0), np.float32)
        return x, empty, empty, empty, empty
    return encode(theta, enc, x)


@kernel
def encoder_backward(theta, enc, cache, d_features, grad):
    """Write the encoder's gradient into the start of ``grad`` (nothing for none)."""
    if len(enc) == CAR_DESCRIPTOR:
        car_encode_backward(theta, enc, cache, d_features, grad)
    elif len(enc) > 0:
        encode_backward(theta, enc, cache, d_features, grad)
