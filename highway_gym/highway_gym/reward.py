"""The reward of the paper (eqs. 11-13), with its sign slips resolved, vectorised.

Per decision step::

    r1 = -0.12 * a_y**2 - 2 * (v_max - v_ego) - a_x**2          (eq. 11, penalties)
    r2 = 1.375 * d_lat**2 - 6.25 * d_lat + 5                     (eq. 12, lane centring)
    r3 = -0.1 * mean((v_desired_i - v_i)**2)                     (eq. 13, do not slow others)
    r  = r1 + r2 + r3 (+ 1000 on completion, - 5000 on a collision or leaving the road)

Eq. 11 prints ``+ 0.12 * a_y**2`` while the text calls the term a penalty on lateral
acceleration; eq. 13 prints ``-0.1 * mean(v_non**2)`` while the text says a high speed of the
other cars is rewarded. A reward for the others' raw speed hardly depends on the ego, so r3
penalises the speed the ego takes away from them: the squared shortfall from their desired
speed, over the same-direction cars (docs/paper_conformance.md): a substitution, not a sign
fix. ``RewardParams.r3_form`` switches to the printed formula: 'speed' is
``r3 = +0.1 * mean(v_i**2)`` over every other car (oncoming ones included, as the printed
v_non), the printed magnitude with the sign the text describes (a high speed of the others
is rewarded); 'speed_negative' is the print taken literally, ``-0.1 * mean(v_i**2)``.
``d_lat`` is the distance of
the ego to the nearest lane centre [m]: r2 is +5 on a centre and negative half-way (-1.73 at
1.75 m).
"""

from dataclasses import dataclass, fields

import numpy as np

from highway_common.jit import kernel
from highway_common.world import EGO_AX, EGO_AY, EGO_VX, EGO_Y, VEH_VDES, VEH_VX


R3_FORMS = ('shortfall', 'speed', 'speed_negative')
"""Values of ``RewardParams.r3_form``."""


@dataclass(frozen=True)
class RewardParams:
    """Weights of the reward terms (defaults: the paper's)."""

    lat_accel_weight: float = 0.12
    """Weight of the squared lateral acceleration in r1 [1/(m/s^2)^2]."""

    speed_weight: float = 2.0
    """Weight of the speed shortfall v_max - v_ego in r1 [1/(m/s)]."""

    long_accel_weight: float = 1.0
    """Weight of the squared longitudinal acceleration in r1 [1/(m/s^2)^2]."""

    lane_quadratic: float = 1.375
    """Quadratic coefficient of r2 [1/m^2]."""

    lane_linear: float = 6.25
    """Linear coefficient of r2 (subtracted) [1/m]."""

    lane_constant: float = 5.0
    """Constant of r2 (the reward on a lane centre)."""

    others_weight: float = 0.1
    """Weight of the mean squared speed shortfall of the other cars in r3 [1/(m/s)^2]."""

    completion_bonus: float = 1000.0
    """Added on the step the scenario is completed."""

    collision_penalty: float = 5000.0
    """Subtracted on a collision or when the ego leaves the road. It must be worse than the
    discounted value of any continuation (stuck at 60 km/h: about -2,800 at gamma 0.99), or a
    crash is the better way to end an episode that is going badly."""

    r3_form: str = 'shortfall'
    """Form of r3: 'shortfall' (-w mean((v_des_i - v_i)^2) over the same-direction cars,
    the default), 'speed' (+w mean(v_i^2) over all other cars: eq. 13 with the sign the
    text gives, the others' speed rewarded) or 'speed_negative' (-w mean(v_i^2), eq. 13's
    sign as printed); w is others_weight."""

    def __post_init__(self):
        if self.r3_form not in R3_FORMS:
            raise ValueError(f'RewardParams.r3_form must be one of {R3_FORMS}, '
                             f'got {self.r3_form!r}')
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name != 'r3_form' and not np.isfinite(value):
                raise ValueError(f'RewardParams.{f.name} must be finite, got {value!r}')

    def kernel_args(self):
        """The weights as a float tuple, then the index of ``r3_form`` in :data:`R3_FORMS`."""
        weights = tuple(float(getattr(self, f.name)) for f in fields(self)
                        if f.name != 'r3_form')
        return weights + (R3_FORMS.index(self.r3_form),)


@kernel
def lane_distance_m(y_m, lane_width_m):
    """Distance [m] of the lateral position ``y_m`` to the nearest lane centre."""
    return abs(y_m - lane_width_m * np.floor(y_m / lane_width_m) - 0.5 * lane_width_m)


@kernel
def others_speed_term(b, veh, present, weight):
    """Eq. 13 as printed, ``weight * mean(v_i^2)`` over the present other cars of env ``b``."""
    total = 0.0
    count = 0
    for j in range(veh.shape[1]):
        if present[b, j]:
            total += veh[b, j, VEH_VX] ** 2
            count += 1
    return weight * total / max(count, 1)


@kernel
def reward_env(b, ego, veh, present, v_max_mps, lane_width_m, completed, crashed, weights,
               out):
    """Write r1, r2, r3 and the bonus of environment ``b`` into ``out[b, 0:4]``; return total.

    ``weights`` is ``RewardParams.kernel_args()``; ``completed`` and ``crashed`` refer to the
    step just taken.
    """
    w_lat, w_speed, w_long, lane_q, lane_l, lane_c, w_others, bonus_c, penalty_c, r3_form = (
        weights)
    r1 = (-w_lat * ego[b, EGO_AY] ** 2 - w_speed * (v_max_mps - ego[b, EGO_VX])
          - w_long * ego[b, EGO_AX] ** 2)
    d_lat = lane_distance_m(ego[b, EGO_Y], lane_width_m)
    r2 = lane_q * d_lat * d_lat - lane_l * d_lat + lane_c
    if r3_form == 0:
        shortfall = 0.0
        count = 0
        for j in range(veh.shape[1]):
            if present[b, j] and veh[b, j, VEH_VX] >= 0.0:
                shortfall += (veh[b, j, VEH_VDES] - veh[b, j, VEH_VX]) ** 2
                count += 1
        r3 = -w_others * shortfall / max(count, 1)
    else:
        r3 = others_speed_term(b, veh, present, w_others if r3_form == 1 else -w_others)
    bonus = (bonus_c if completed else 0.0) - (penalty_c if crashed else 0.0)
    out[b, 0] = r1
    out[b, 1] = r2
    out[b, 2] = r3
    out[b, 3] = bonus
    return r1 + r2 + r3 + bonus


@kernel
def _reward_batch(ego, veh, present, v_max_mps, lane_width_m, completed, crashed, weights,
                  terms, total):
    for b in range(ego.shape[0]):
        total[b] = reward_env(b, ego, veh, present, v_max_mps, lane_width_m, completed[b],
                              crashed[b], weights, terms)


REWARD_TERMS = ('r1', 'r2', 'r3', 'bonus')
"""Names of the columns of the reward-terms array."""


def reward_terms(world, v_max_mps, lane_width_m, completed, crashed, params):
    """Return the reward terms of each environment as a dict of (B,) arrays.

    Keys: ``r1``, ``r2``, ``r3``, ``bonus`` (completion bonus minus collision penalty) and
    ``total``. ``completed`` and ``crashed`` are (B,) booleans of the step just taken.
    """
    b = world.batch_size
    terms = np.empty((b, len(REWARD_TERMS)))
    total = np.empty(b)
    _reward_batch(world.ego, world.vehicles, world.present, float(v_max_mps),
                  float(lane_width_m), np.asarray(completed, dtype=bool),
                  np.asarray(crashed, dtype=bool), params.kernel_args(), terms, total)
    out = {name: terms[:, k] for k, name in enumerate(REWARD_TERMS)}
    out['total'] = total
    return out
