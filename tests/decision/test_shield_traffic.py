"""The shield's model of lane-changing traffic holds in the simulator; it keeps the ego safe."""

import numpy as np

from highway_common.world import EGO_LENGTH, EGO_WIDTH, EGO_X, EGO_Y, VEH_LENGTH, VEH_TARGET_Y, \
    VEH_VX, VEH_WIDTH, VEH_X, VEH_Y, EpisodeStatus
from highway_gym.envs import HighwayVecEnv
from highway_gym.shield import ShieldParams


def test_simulated_cars_stay_inside_the_shields_lateral_model():
    """Between decisions a car stays in the band from its y to its target lane centre; a new
    lane change never starts next to the ego (MOBIL's gap), so the shield sees it in time."""
    env = HighwayVecEnv(24, 'highway', 'limited')
    env.reset(seed=50)
    core = env.core
    mobil = core.sim.mobil_params
    idm_margin = core.sim.idm_params.lateral_margin_m
    rng = np.random.default_rng(1)
    started = 0
    for _ in range(300):
        st = core.sim.state
        y0 = st.vehicles[:, :, VEH_Y].copy()
        target0 = st.vehicles[:, :, VEH_TARGET_Y].copy()
        before = st.vehicles.copy()
        ego = st.ego.copy()
        present = st.present.copy()
        step0 = st.step.copy()
        env.step(rng.integers(0, core.codec.n_actions, 24))
        st = core.sim.state
        fresh = step0 < st.step                       # not reset within this step
        target1 = st.vehicles[:, :, VEH_TARGET_Y]
        y1 = st.vehicles[:, :, VEH_Y]
        same = present & fresh[:, None] & (target1 == target0)
        lo, hi = np.minimum(y0, target0), np.maximum(y0, target0)
        assert np.all(((y1 >= lo - 1e-9) & (y1 <= hi + 1e-9))[same])
        new = present & fresh[:, None] & (target1 != target0)
        for b, i in zip(*np.nonzero(new)):
            started += 1
            car = before[b, i]
            assert car[VEH_VX] >= 0.0
            beside = abs(ego[b, EGO_Y] - target1[b, i]) < (0.5 * (ego[b, EGO_WIDTH]
                                                                  + car[VEH_WIDTH]) + idm_margin)
            gap = abs(car[VEH_X] - ego[b, EGO_X]) - 0.5 * (car[VEH_LENGTH] + ego[b, EGO_LENGTH])
            assert not beside or gap >= mobil.min_gap_m - 1e-9
    assert started > 30


def test_random_safe_actions_never_collide_in_lane_changing_traffic():
    env = HighwayVecEnv(32, 'highway', 'full', shield_params=ShieldParams())
    env.reset(seed=7)
    rng = np.random.default_rng(3)
    ended = []
    for _ in range(400):
        mask = env.action_mask()
        actions = (rng.random(mask.shape) * mask).argmax(axis=1)
        _, _, terminated, truncated, info = env.step(actions)
        ended += list(info['status'][terminated | truncated])
    ended = np.array(ended)
    assert len(ended) >= 32
    assert not np.any((ended == EpisodeStatus.COLLISION) | (ended == EpisodeStatus.OFF_ROAD))
