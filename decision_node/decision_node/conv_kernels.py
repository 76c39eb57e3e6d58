"""Compiled kernels of the grid's CNN encoder: forward and backward as matrix products.

The encoder is :class:`~decision_node.encoders.GridEncoder`: a 1 x 5 convolution along the road
(stride 2, padding 2) from the grid's C layers to c1 channels, a ReLU, an H x 3 convolution
across all H lanes (stride 2, padding 1) to c2 channels, a ReLU, and the flattening of torch
(channel-major: feature ``o * W2 + j`` is channel ``o`` at column ``j``). Each convolution is
an unfolding of its input into patches (one row per output position) times the kernel as a
matrix, a BLAS call, so a batch of 128 grids is a handful of products instead of thousands of
small loops.

``conv`` describes the encoder as an int64 array ``(C, H, W, c1, c2, W1, W2)`` (W1 and W2 the
widths after each convolution); an empty array means no encoder (vector observations). Its
parameters lead the flat parameter vector ``theta`` of :mod:`~decision_node.learner_kernels`:
the first kernel as a (C * 5, c1) matrix (row ``c * 5 + k``: input layer ``c``, tap ``k``),
its bias, the second as a (c1 * H * 3, c2) matrix (row ``(c * H + r) * 3 + k``), its bias;
the MLP's layers follow. Sums are never reordered (no fastmath), so the kernels are
deterministic on one machine.
"""

import numpy as np

from highway_common.jit import kernel

TAPS1, STRIDE1, PAD1 = 5, 2, 2
"""The first convolution's width, stride and padding along the road."""

TAPS2, STRIDE2, PAD2 = 3, 2, 1
"""The second convolution's width, stride and padding along the road."""


def conv_dims(obs_shape, channels):
    """The ``conv`` array of a (C, H, W) grid and the encoder's (c1, c2) channels."""
    c, h, w = (int(d) for d in obs_shape)
    c1, c2 = (int(k) for k in channels)
    w1 = (w + 2 * PAD1 - TAPS1) // STRIDE1 + 1
    w2 = (w1 + 2 * PAD2 - TAPS2) // STRIDE2 + 1
    return np.array([c, h, w, c1, c2, w1, w2], dtype=np.int64)


def no_conv():
    """The ``conv`` array of vector observations: no encoder."""
    return np.zeros(0, dtype=np.int64)


@kernel
def conv_size(conv):
    """Parameters of the encoder ``conv`` (0 for none): where the MLP starts in ``theta``."""
    if len(conv) == 0:
        return 0
    c, h, c1, c2 = conv[0], conv[1], conv[3], conv[4]
    return c * TAPS1 * c1 + c1 + c1 * h * TAPS2 * c2 + c2


@kernel
def conv_features(conv):
    """Width of the encoder's output (the MLP's input)."""
    return conv[4] * conv[6]


@kernel
def _params(theta, conv):
    """Views of the two kernels (as matrices) and biases in ``theta``."""
    c, h, c1, c2 = conv[0], conv[1], conv[3], conv[4]
    n1 = c * TAPS1 * c1
    n2 = c1 * h * TAPS2 * c2
    w1 = theta[:n1].reshape((c * TAPS1, c1))
    b1 = theta[n1:n1 + c1]
    w2 = theta[n1 + c1:n1 + c1 + n2].reshape((c1 * h * TAPS2, c2))
    b2 = theta[n1 + c1 + n2:n1 + c1 + n2 + c2]
    return w1, b1, w2, b2


@kernel
def _relu(a):
    """ReLU in place."""
    for i in range(a.shape[0]):
        for k in range(a.shape[1]):
            if a[i, k] < 0.0:
                a[i, k] = 0.0


@kernel
def encode(theta, conv, x):
    """Encoder outputs of a C-contiguous (B, C * H * W) float32 batch of flattened grids.

    Returns ``(features (B, c2 * W2), p1, a1, p2, a2)``: the patches and post-ReLU outputs
    of both convolutions (rows ``(b * H + r) * W1 + j`` for the first, ``b * W2 + j`` for
    the second), which :func:`encode_backward` needs.
    """
    c, h, w, c1, c2, w1, w2 = conv[0], conv[1], conv[2], conv[3], conv[4], conv[5], conv[6]
    batch = x.shape[0]
    k1, b1, k2, b2 = _params(theta, conv)
    p1 = np.zeros((batch * h * w1, c * TAPS1), np.float32)
    for b in range(batch):
        for r in range(h):
            for j in range(w1):
                row = (b * h + r) * w1 + j
                for ci in range(c):
                    base = (ci * h + r) * w
                    for k in range(TAPS1):
                        col = STRIDE1 * j + k - PAD1
                        if 0 <= col < w:
                            p1[row, ci * TAPS1 + k] = x[b, base + col]
    a1 = np.dot(p1, k1) + b1
    _relu(a1)
    p2 = np.zeros((batch * w2, c1 * h * TAPS2), np.float32)
    for b in range(batch):
        for j in range(w2):
            for r in range(h):
                for k in range(TAPS2):
                    col = STRIDE2 * j + k - PAD2
                    if 0 <= col < w1:
                        src = (b * h + r) * w1 + col
                        for ci in range(c1):
                            p2[b * w2 + j, (ci * h + r) * TAPS2 + k] = a1[src, ci]
    a2 = np.dot(p2, k2) + b2
    _relu(a2)
    features = np.empty((batch, c2 * w2), np.float32)
    for b in range(batch):
        for o in range(c2):
            for j in range(w2):
                features[b, o * w2 + j] = a2[b * w2 + j, o]
    return features, p1, a1, p2, a2


@kernel
def encode_backward(theta, conv, cache, d_features, grad):
    """Write the encoder's gradient into ``grad[:conv_size(conv)]``.

    ``cache`` is :func:`encode`'s output, ``d_features`` (B, c2 * W2) the loss's gradient
    at the encoder's output.
    """
    _, p1, a1, p2, a2 = cache
    h, c1, c2, w1, w2 = conv[1], conv[3], conv[4], conv[5], conv[6]
    batch = d_features.shape[0]
    k1, _, k2, _ = _params(theta, conv)
    g1, gb1, g2, gb2 = _params(grad, conv)
    d2 = np.zeros((batch * w2, c2), np.float32)
    for b in range(batch):
        for o in range(c2):
            for j in range(w2):
                if a2[b * w2 + j, o] > 0.0:
                    d2[b * w2 + j, o] = d_features[b, o * w2 + j]
    g2[:, :] = np.dot(p2.T, d2)
    gb2[:] = d2.sum(axis=0)
    dp2 = np.dot(d2, k2.T)
    d1 = np.zeros_like(a1)
    for b in range(batch):
        for j in range(w2):
            for r in range(h):
                for k in range(TAPS2):
                    col = STRIDE2 * j + k - PAD2
                    if 0 <= col < w1:
                        dst = (b * h + r) * w1 + col
                        for ci in range(c1):
                            d1[dst, ci] += dp2[b * w2 + j, (ci * h + r) * TAPS2 + k]
    for i in range(d1.shape[0]):
        for ci in range(c1):
            if a1[i, ci] <= 0.0:
                d1[i, ci] = 0.0
    g1[:, :] = np.dot(p1.T, d1)
    gb1[:] = d1.sum(axis=0)
