"""The lateral path every package reads: a batch of quintic polynomials y(x).

The planner writes paths of this form, the simulator drives the ego along them, the
controller and the shield look ahead on them, and the graph sends them as nav_msgs/Path.
In the normalised coordinate s = (x - x0) / L, L = x_T - x0, a path is

    y(x) = y0 + q(s),    q(s) = sum_{k=0..5} c_k s^k.

How a path is chosen (the curvature-minimising QP) is the planner's business
(``planner_node.quintic``); this module only represents and evaluates paths.
"""

import numpy as np

from .jit import kernel

N_COEFFS = 6
"""Number of quintic coefficients c_0..c_5."""


class QuinticPath:
    """A batch of B quintic lateral paths y(x), map frame, as float64 arrays.

    Attributes
    ----------
    x0_m : (B,) start x of each path [m].
    length_m : (B,) planning distance L = x_T - x0 [m], > 0.
    y0_m : (B,) start y [m].
    coeffs : (B, 6) coefficients c_0..c_5 of q(s), s = (x - x0) / L, y = y0 + q(s) [m].

    Before x0 the path is evaluated at s = 0; beyond x_T it is straight at y0 + q(1).
    A single path is a batch of one.

    """

    def __init__(self, x0_m, length_m, y0_m, coeffs):
        """Store the batch; 1-D arrays of one length B and coeffs of shape (B, 6)."""
        self.x0_m = np.array(x0_m, dtype=np.float64, ndmin=1)
        self.length_m = np.array(length_m, dtype=np.float64, ndmin=1)
        self.y0_m = np.array(y0_m, dtype=np.float64, ndmin=1)
        self.coeffs = np.array(coeffs, dtype=np.float64, ndmin=2)
        batch = self.x0_m.shape
        for name in ('x0_m', 'length_m', 'y0_m'):
            if getattr(self, name).shape != batch or len(batch) != 1:
                raise ValueError(
                    f'QuinticPath.{name} must have shape {batch} like x0_m, '
                    f'got {getattr(self, name).shape}')
        if self.coeffs.shape != (batch[0], N_COEFFS):
            raise ValueError(
                f'QuinticPath.coeffs must have shape ({batch[0]}, {N_COEFFS}), '
                f'got {self.coeffs.shape}')
        if np.any(self.length_m <= 0.0):
            raise ValueError('QuinticPath.length_m must be > 0')

    @classmethod
    def straight(cls, x_m, y_m):
        """Lane-keeping paths: straight at y_m from x_m on (coeffs zero, length 1 m)."""
        x_m, y_m = np.broadcast_arrays(np.array(x_m, dtype=np.float64, ndmin=1),
                                       np.array(y_m, dtype=np.float64, ndmin=1))
        batch = x_m.shape[0]
        return cls(x_m, np.ones(batch), y_m, np.zeros((batch, N_COEFFS)))

    def __len__(self):
        """Return the batch size B."""
        return self.x0_m.shape[0]

    def __repr__(self):
        """Return a short description (batch size)."""
        return f'QuinticPath(batch={len(self)})'

    @property
    def end_x_m(self):
        """(B,) x of the path end x_T = x0 + L [m]."""
        return self.x0_m + self.length_m

    @property
    def end_y_m(self):
        """(B,) y of the path end, y0 + q(1) [m]; equal to the target y_T when planned."""
        return self.y0_m + self.coeffs.sum(axis=1)

    def evaluate(self, x_m):
        """Evaluate y, dy/dx and d2y/dx2 at x_m.

        x_m is a scalar, shape (B,) (one x per path) or (B, n) (n points per path) [m].
        Returns (y [m], dy/dx [-], d2y/dx2 [1/m]), each of the shape of x_m broadcast to (B,)
        or (B, n). Before x0 the values at s = 0 are returned; beyond x_T the path is
        straight at its end y (slope and curvature zero).
        """
        x_m = np.asarray(x_m, dtype=np.float64)
        if x_m.ndim == 0:
            x_m = np.broadcast_to(x_m, self.x0_m.shape)
        if x_m.ndim not in (1, 2) or x_m.shape[0] != len(self):
            raise ValueError(f'x_m must have shape ({len(self)},) or ({len(self)}, n), '
                             f'got {x_m.shape}')
        extra = (slice(None),) + (None,) * (x_m.ndim - 1)
        x0 = self.x0_m[extra]
        length = self.length_m[extra]
        c = [self.coeffs[:, k][extra] for k in range(N_COEFFS)]
        s_raw = (x_m - x0) / length
        s = np.clip(s_raw, 0.0, 1.0)
        # Horner's scheme for q, q', q''.
        q = c[0] + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5]))))
        dq = c[1] + s * (2.0 * c[2] + s * (3.0 * c[3] + s * (4.0 * c[4] + s * 5.0 * c[5])))
        d2q = 2.0 * c[2] + s * (6.0 * c[3] + s * (12.0 * c[4] + s * 20.0 * c[5]))
        beyond = s_raw > 1.0
        y = self.y0_m[extra] + q
        dy_dx = np.where(beyond, 0.0, dq / length)
        d2y_dx2 = np.where(beyond, 0.0, d2q / length**2)
        return y, dy_dx, d2y_dx2

    def lateral_accel_mps2(self, x_m, vx_mps, ax_mps2):
        """Second time derivative of y along the path, y'' vx^2 + y' ax [m/s^2].

        x_m [m], vx_mps (longitudinal speed) [m/s] and ax_mps2 (longitudinal acceleration)
        [m/s^2] broadcast against each other with shape (B,).
        """
        _, dy_dx, d2y_dx2 = self.evaluate(x_m)
        vx_mps = np.asarray(vx_mps, dtype=np.float64)
        ax_mps2 = np.asarray(ax_mps2, dtype=np.float64)
        return d2y_dx2 * vx_mps**2 + dy_dx * ax_mps2

    def sample(self, n):
        """Return (x [m], y [m]) arrays of shape (B, n), n >= 2 points from x0 to x_T."""
        if n < 2:
            raise ValueError(f'n must be >= 2, got {n}')
        s = np.linspace(0.0, 1.0, n)
        x_m = self.x0_m[:, None] + self.length_m[:, None] * s[None, :]
        # Evaluate the polynomial directly at s so that the last sample is exactly q(1).
        y_m = self.y0_m[:, None] + np.polynomial.polynomial.polyval(s, self.coeffs.T)
        return x_m, y_m

    def take(self, idx):
        """Return a new QuinticPath (copied arrays) of the rows idx (int, indices or mask)."""
        idx = _batch_index(idx)
        return QuinticPath(self.x0_m[idx], self.length_m[idx], self.y0_m[idx],
                           self.coeffs[idx])

    def __getitem__(self, idx):
        """Return ``take(idx)``; an integer index gives a batch of one."""
        return self.take(idx)

    def assign(self, mask_or_idx, other):
        """Overwrite the selected rows in place with the rows of ``other``.

        ``other`` has one row per selected row (in selection order) or a single row that is
        copied to all of them. To merge a full-batch replan only where ``mask`` is set, use
        ``path.assign(mask, new_path[mask])``.
        """
        idx = _batch_index(mask_or_idx)
        self.x0_m[idx] = other.x0_m
        self.length_m[idx] = other.length_m
        self.y0_m[idx] = other.y0_m
        self.coeffs[idx] = other.coeffs
        return self


def _batch_index(idx):
    """Turn an int into a length-one index so that indexing keeps the batch axis."""
    if isinstance(idx, slice):
        return idx
    idx = np.asarray(idx)
    if idx.ndim == 0:
        idx = idx[None]
    return idx


@kernel
def eval_quintic(x_m, x0_m, length_m, y0_m, c):
    """Evaluate one path at ``x_m``: (y [m], dy/dx [-], d2y/dx2 [1/m]).

    Before x0 the values at s = 0 are returned; beyond x_T the path is straight at its end.
    """
    s_raw = (x_m - x0_m) / length_m
    s = min(max(s_raw, 0.0), 1.0)
    y = y0_m + s * (c[1] + s * (c[2] + s * (c[3] + s * (c[4] + s * c[5])))) + c[0]
    if s_raw > 1.0:
        return y, 0.0, 0.0
    dq = c[1] + s * (2.0 * c[2] + s * (3.0 * c[3] + s * (4.0 * c[4] + s * 5.0 * c[5])))
    d2q = 2.0 * c[2] + s * (6.0 * c[3] + s * (12.0 * c[4] + s * 20.0 * c[5]))
    return y, dq / length_m, d2q / (length_m * length_m)


RANGE_SAMPLES = 16
"""Samples of :func:`path_y_range` over the rest of a path (each interior extremum refined)."""


@kernel
def _refine(x_lo, x_hi, x, x0_m, length_m, y0_m, c):
    """The y [m] at the extremum within [x_lo, x_hi], by Newton steps on dy/dx = 0 from x."""
    for _ in range(4):
        _, dy, d2y = eval_quintic(x, x0_m, length_m, y0_m, c)
        if d2y == 0.0:
            break
        x = min(max(x - dy / d2y, x_lo), x_hi)
    return eval_quintic(x, x0_m, length_m, y0_m, c)[0]


@kernel
def path_y_range(x_from_m, x0_m, length_m, y0_m, c):
    """(least, greatest) y [m] of one path from ``x_from_m`` to its end, ends included.

    The path is sampled at :data:`RANGE_SAMPLES` points; each sample that is a local
    extremum is refined to the extremum of the quintic next to it, so a path that overshoots
    its end (a lane change reversed half-way) reports the y it reaches. Before x0 the path is
    at its start, beyond its end at its end (as :func:`eval_quintic`).
    """
    x_end = x0_m + length_m
    x_start = min(max(x_from_m, x0_m), x_end)
    n = RANGE_SAMPLES
    h = (x_end - x_start) / n
    lo = hi = eval_quintic(x_start, x0_m, length_m, y0_m, c)[0]
    prev, cur = lo, lo
    for k in range(1, n + 1):
        nxt = eval_quintic(x_start + k * h if k < n else x_end, x0_m, length_m, y0_m, c)[0]
        lo, hi = min(lo, nxt), max(hi, nxt)
        if k >= 2 and ((cur > prev and cur >= nxt) or (cur < prev and cur <= nxt)):
            y = _refine(x_start + (k - 2) * h, x_start + k * h, x_start + (k - 1) * h,
                        x0_m, length_m, y0_m, c)
            lo, hi = min(lo, y), max(hi, y)
        prev, cur = cur, nxt
    return lo, hi
