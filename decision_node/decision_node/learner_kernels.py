"""Compiled kernels of the numba learner: the Q-network's forward, backward, clip and Adam.

The network is :class:`~decision_node.agent.QNetwork`, held as one flat float32 parameter
vector ``theta``: the encoder first where there is one (``conv``: the grid's CNN, see
:mod:`~decision_node.conv_kernels`, or the list's car encoder, see
:mod:`~decision_node.car_kernels`; an empty ``conv`` for none), then the
MLP + head, for each layer ``l`` its
weight transposed, ``(dims[l], dims[l + 1])`` row-major, then its bias ``(dims[l + 1],)``.
The last layer is the head: ``1 + A`` outputs for the dueling head (column 0 is V, the
others A) or ``A`` for a plain one. The layers' products are BLAS calls (``np.dot`` on
contiguous views of ``theta``: ~3 us for 32 x 50 x 50 here, six times a hand loop), and no
sum is reordered (no fastmath), so on one machine the kernels are deterministic: a resumed
run repeats an uninterrupted one bit for bit.

The arithmetic is :func:`~decision_node.td.td_update`'s, in float32: the double-DQN target
(optionally restricted to the shield's allowed actions, with n-step horizons), the Huber
loss averaged over the batch, the gradient, the gradient-norm clip of
``torch.nn.utils.clip_grad_norm_`` and the update of ``torch.optim.Adam`` (betas 0.9 and
0.999, eps 1e-8). This module imports nothing of the project but the kernel decorator and
the encoder's kernels, so that its cache depends on those alone.
"""

import numpy as np

from highway_common.jit import kernel, parallel_kernel, prange

from .car_kernels import encoder_backward, encoder_forward, encoder_size

ADAM_BETA1 = 0.9
"""Adam's first-moment decay (torch's default)."""

ADAM_BETA2 = 0.999
"""Adam's second-moment decay (torch's default)."""

ADAM_EPS = 1e-8
"""Adam's denominator term (torch's default)."""

CLIP_EPS = 1e-6
"""Added to the gradient norm before the clip ratio (as ``clip_grad_norm_`` does)."""


@kernel
def layer_offsets(dims):
    """Start of each layer's block in ``theta``; the last entry is the parameter count."""
    n = len(dims) - 1
    offsets = np.empty(n + 1, np.int64)
    at = 0
    for layer in range(n):
        offsets[layer] = at
        at += dims[layer] * dims[layer + 1] + dims[layer + 1]
    offsets[n] = at
    return offsets


@kernel
def _layer(theta, dims, layer):
    """Views of layer ``layer``'s weight (transposed: d_in x d_out) and bias in ``theta``."""
    at, d_in, d_out = layer_offsets(dims)[layer], dims[layer], dims[layer + 1]
    weight = theta[at:at + d_in * d_out].reshape((d_in, d_out))
    return weight, theta[at + d_in * d_out:at + d_in * d_out + d_out]


@kernel
def _forward(theta, dims, x):
    """The input ``x`` (B, dims[0]) and every layer's output (ReLU but the head), as a list."""
    acts = [x]
    h = x
    for layer in range(len(dims) - 1):
        weight, bias = _layer(theta, dims, layer)
        h = np.dot(h, weight) + bias
        if layer < len(dims) - 2:
            h = np.maximum(h, np.float32(0.0))
        acts.append(h)
    return acts


@kernel
def _q_from_head(out, dueling, n_actions):
    """Q-values (B, A) from the head's outputs: V + A - mean(A), or the outputs themselves."""
    if not dueling:
        return out.copy()
    q = np.empty((out.shape[0], n_actions), np.float32)
    for b in range(out.shape[0]):
        mean = np.float32(0.0)
        for a in range(n_actions):
            mean += out[b, 1 + a]
        mean /= np.float32(n_actions)
        for a in range(n_actions):
            q[b, a] = out[b, 0] + out[b, 1 + a] - mean
    return q


@kernel
def _network_forward(theta, conv, dims, x):
    """Every layer's output (:func:`_forward`) after the encoder ``conv``, and its cache.

    ``x`` is (B, dims[0]) without an encoder, else (B, C * H * W): flattened grids.
    """
    cache = encoder_forward(theta, conv, x)
    return _forward(theta[encoder_size(conv):], dims, cache[0]), cache


@kernel
def q_values(theta, conv, dims, dueling, x, n_actions):
    """Q-values (B, n_actions) of a C-contiguous float32 batch ``x`` (see _network_forward)."""
    return _q_from_head(_network_forward(theta, conv, dims, x)[0][-1], dueling, n_actions)


@parallel_kernel
def q_values_parts(theta, conv, dims, dueling, x, n_actions, parts):
    """:func:`q_values` with the batch in ``parts`` consecutive parts side by side."""
    n = x.shape[0]
    q = np.empty((n, n_actions), np.float32)
    for p in prange(parts):
        lo, hi = p * n // parts, (p + 1) * n // parts
        q[lo:hi] = q_values(theta, conv, dims, dueling, x[lo:hi], n_actions)
    return q


@kernel
def td_targets(theta, target, conv, dims, dueling, double, gamma, rewards, next_x, dones,
               next_masks, horizons):
    """The TD targets r + gamma^h (1 - done) Q_T(s', a*), a* picked by the online network.

    ``next_masks`` (B, A) bool restricts a* to allowed actions (an empty (0, A) array: all
    allowed); ``horizons`` (B,) are n-step horizons (empty: one step).
    """
    n_actions = next_masks.shape[1]
    next_q = q_values(target, conv, dims, dueling, next_x, n_actions)
    pick = q_values(theta, conv, dims, dueling, next_x, n_actions) if double else next_q
    y = np.empty(len(rewards), np.float32)
    for b in range(len(rewards)):
        best, best_q = -1, np.float32(0.0)
        for a in range(n_actions):
            if next_masks.shape[0] > 0 and not next_masks[b, a]:
                continue
            if best < 0 or pick[b, a] > best_q:
                best, best_q = a, pick[b, a]
        best = max(best, 0)          # every action masked: torch's argmax of -inf gives 0
        h = np.float32(1.0) if len(horizons) == 0 else np.float32(horizons[b])
        discount = np.float32(gamma) ** h
        y[b] = rewards[b] + discount * (np.float32(1.0) - dones[b]) * next_q[b, best]
    return y


@kernel
def _head_delta(q, dueling, actions, y):
    """The loss's gradient at the head's outputs: ``(delta, loss, mean Q)``.

    ``delta`` is (B, head width); the loss is the Huber loss averaged over the batch and the
    mean Q that of the taken actions.
    """
    batch, n_actions = q.shape
    delta = np.zeros((batch, n_actions + 1 if dueling else n_actions), np.float32)
    loss, q_sum = 0.0, 0.0
    for b in range(batch):
        diff = q[b, actions[b]] - y[b]
        q_sum += q[b, actions[b]]
        if abs(diff) < 1.0:
            loss += 0.5 * diff * diff
            g = diff / np.float32(batch)
        else:
            loss += abs(diff) - 0.5
            g = (np.float32(1.0) if diff > 0 else np.float32(-1.0)) / np.float32(batch)
        if dueling:
            # dQ_a / dV = 1; dQ_a / dA_k = [a == k] - 1 / A
            delta[b, 0] = g
            for k in range(n_actions):
                delta[b, 1 + k] = -g / np.float32(n_actions)
            delta[b, 1 + actions[b]] += g
        else:
            delta[b, actions[b]] = g
    return delta, loss / batch, q_sum / batch


@kernel
def _backward(theta, dims, acts, delta, grad, input_delta):
    """Write the gradient of every layer into ``grad`` given the head's ``delta``.

    With ``input_delta`` returns the gradient at the input (zero where the input was not
    positive: an encoder's features are ReLU outputs or maxima of them; the car encoder's
    pass-through blocks are inputs, whose gradient is not used), else an empty array.
    """
    for layer in range(len(dims) - 2, -1, -1):
        h = acts[layer]
        weight, _ = _layer(theta, dims, layer)
        grad_w, grad_b = _layer(grad, dims, layer)
        grad_w[:, :] = np.dot(h.T, delta)
        grad_b[:] = delta.sum(axis=0)
        if layer > 0 or input_delta:
            # Through the ReLU: zero where the layer's input was not positive.
            delta = np.dot(delta, weight.T)
            for b in range(delta.shape[0]):
                for k in range(delta.shape[1]):
                    if h[b, k] <= 0.0:
                        delta[b, k] = 0.0
    if not input_delta:
        delta = np.zeros((0, 0), np.float32)
    return delta


@kernel
def loss_and_gradient(theta, target, conv, dims, dueling, double, gamma, x, actions, rewards,
                      next_x, dones, next_masks, horizons, grad):
    """TD targets, Huber loss and its gradient (into ``grad``, overwritten) on one batch.

    Returns (targets (B,), loss, mean Q of the taken actions).
    """
    y = td_targets(theta, target, conv, dims, dueling, double, gamma, rewards, next_x, dones,
                   next_masks, horizons)
    acts, cache = _network_forward(theta, conv, dims, x)
    q = _q_from_head(acts[-1], dueling, next_masks.shape[1])
    delta, loss, q_mean = _head_delta(q, dueling, actions, y)
    n = encoder_size(conv)
    d_features = _backward(theta[n:], dims, acts, delta, grad[n:], n > 0)
    if n > 0:
        encoder_backward(theta, conv, cache, d_features, grad)
    return y, loss, q_mean


@kernel
def clip_and_adam(theta, grad, m, v, step, learning_rate, max_grad_norm):
    """Clip ``grad`` to ``max_grad_norm`` in L2 norm, then one Adam step (``step`` >= 1)."""
    sq = 0.0
    for i in range(len(grad)):
        sq += np.float64(grad[i]) * np.float64(grad[i])
    coef = min(max_grad_norm / (np.sqrt(sq) + CLIP_EPS), 1.0)
    scale = np.float32(coef)
    step_size = learning_rate / (1.0 - ADAM_BETA1 ** step)
    bias2_sqrt = np.sqrt(1.0 - ADAM_BETA2 ** step)
    b1, b2 = np.float32(ADAM_BETA1), np.float32(ADAM_BETA2)
    for i in range(len(theta)):
        g = grad[i] * scale if coef < 1.0 else grad[i]
        m[i] = b1 * m[i] + (np.float32(1.0) - b1) * g
        v[i] = b2 * v[i] + (np.float32(1.0) - b2) * g * g
        denom = np.sqrt(v[i]) / np.float32(bias2_sqrt) + np.float32(ADAM_EPS)
        theta[i] -= np.float32(step_size) * m[i] / denom


@parallel_kernel
def _parts_gradients(theta, target, conv, dims, dueling, double, gamma, obs, actions, rewards,
                     next_obs, dones, next_masks, horizons, rows, grads, stats):
    """The minibatch ``rows`` as ``len(grads)`` consecutive parts, side by side on the cores.

    Part ``p`` writes its gradient (of its own mean loss) into ``grads[p]`` and its loss and
    mean Q into ``stats[p]``. The parts are fixed by the batch, not by the cores, so the
    result is the same on any machine.
    """
    n, parts = len(rows), grads.shape[0]
    for p in prange(parts):
        part = rows[p * n // parts:(p + 1) * n // parts]
        masks = next_masks[part] if next_masks.shape[0] > 0 else next_masks
        steps = horizons[part] if len(horizons) > 0 else horizons
        _, loss, q_mean = loss_and_gradient(
            theta, target, conv, dims, dueling, double, gamma, obs[part], actions[part],
            rewards[part], next_obs[part], dones[part], masks, steps, grads[p])
        stats[p, 0], stats[p, 1] = loss, q_mean


@kernel
def _batch_gradient(theta, target, conv, dims, dueling, double, gamma, obs, actions, rewards,
                    next_obs, dones, next_masks, horizons, rows, grad, grads, stats):
    """Loss and mean Q of the minibatch ``rows``, its gradient into ``grad``.

    With one part (``grads`` of one row) the batch is one call of :func:`loss_and_gradient`;
    with more, each part's gradient is weighted by its share of the batch and summed in part
    order (the batch mean of the loss, as with one part, up to the order of the sums).
    """
    if grads.shape[0] == 1:
        masks = next_masks[rows] if next_masks.shape[0] > 0 else next_masks
        steps = horizons[rows] if len(horizons) > 0 else horizons
        _, loss, q_mean = loss_and_gradient(
            theta, target, conv, dims, dueling, double, gamma, obs[rows], actions[rows],
            rewards[rows], next_obs[rows], dones[rows], masks, steps, grad)
        return loss, q_mean
    _parts_gradients(theta, target, conv, dims, dueling, double, gamma, obs, actions, rewards,
                     next_obs, dones, next_masks, horizons, rows, grads, stats)
    n, parts = len(rows), grads.shape[0]
    grad[:] = 0.0
    loss, q_mean = 0.0, 0.0
    for p in range(parts):
        share = ((p + 1) * n // parts - p * n // parts) / n
        grad += np.float32(share) * grads[p]
        loss += share * stats[p, 0]
        q_mean += share * stats[p, 1]
    return loss, q_mean


@kernel
def train_steps(theta, target, m, v, first_step, conv, dims, dueling, double, gamma,
                learning_rate, max_grad_norm, obs, actions, rewards, next_obs, dones,
                next_masks, horizons, idx, parts, losses, q_means):
    """``len(idx)`` TD updates, update ``u`` on the replay rows ``idx[u]`` (U, B).

    The replay arrays are the buffer's own (``next_masks`` (0, A) and ``horizons`` (0,)
    when it keeps none). Adam's step count of update ``u`` is ``first_step + u``. Each
    minibatch is split into ``parts`` computed in parallel (1: one serial call). Fills
    ``losses`` and ``q_means`` (U,).
    """
    grad = np.empty_like(theta)
    grads = np.empty((max(parts, 1), len(theta)), np.float32)
    stats = np.empty((max(parts, 1), 2))
    for u in range(idx.shape[0]):
        loss, q_mean = _batch_gradient(
            theta, target, conv, dims, dueling, double, gamma, obs, actions, rewards, next_obs,
            dones, next_masks, horizons, idx[u], grad, grads, stats)
        clip_and_adam(theta, grad, m, v, first_step + u, learning_rate, max_grad_norm)
        losses[u], q_means[u] = loss, q_mean
