"""Large batches step and are masked on every core, with the results of the serial kernels."""

import numpy as np
import pytest

from highway_gym import envs, shield
from highway_gym.envs import HighwayVecEnv
from highway_gym.shield import ShieldParams


def _run(monkeypatch, parallel, kind):
    big = 1 if parallel else 10 ** 9
    monkeypatch.setattr(envs, 'PARALLEL_MIN_ENVS', big)
    monkeypatch.setattr(shield, 'PARALLEL_MIN_ENVS', big)
    env = HighwayVecEnv(96, 'mixed', kind, shield_params=ShieldParams())
    obs, _ = env.reset(seed=11)
    rng = np.random.default_rng(5)
    out = [obs]
    for _ in range(40):
        mask = env.action_mask()
        out.append(mask)
        actions = (rng.random(mask.shape) * (0.5 + mask)).argmax(axis=1)
        obs, reward, terminated, truncated, _ = env.step(actions)
        out += [obs, reward, terminated, truncated]
    return out, env.core.get_state()


@pytest.mark.parametrize('kind', ['full', 'limited', 'grid'])
def test_parallel_kernels_give_the_serial_results_bit_for_bit(monkeypatch, kind):
    serial, serial_state = _run(monkeypatch, parallel=False, kind=kind)
    parallel, parallel_state = _run(monkeypatch, parallel=True, kind=kind)
    for a, b in zip(serial, parallel):
        np.testing.assert_array_equal(a, b)
    for name, array in serial_state.items():
        np.testing.assert_array_equal(array, parallel_state[name], err_msg=name)
