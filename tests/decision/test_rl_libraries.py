"""The environments in the RL ecosystem: specs, action_masks, MaskablePPO, the window, the docs.

The docs' test runs every ```python block of ``docs/rl_libraries.md`` in order, with
``HIGHWAY_DOCS_STEPS`` set so that each training snippet runs a few hundred steps.
"""

import os
import pathlib
import re
import shutil
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest

from highway_common.scenarios import get_scenario
from highway_common.world import EpisodeStatus
from highway_gym import ENV_IDS
from highway_gym.envs import HighwayVecEnv
from sim_node.render import EGO_RGB, LINE_RGB, ROAD_RGB

ROOT = pathlib.Path(__file__).resolve().parents[2]
DOCS = ROOT / 'docs' / 'rl_libraries.md'


@pytest.fixture(autouse=True)
def _own_temp_dir(tmp_path, monkeypatch):
    """SB3 makes a log folder in the system's temp dir for every model: keep it in tmp_path."""
    import tempfile
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))


@pytest.mark.parametrize('scenario', sorted(ENV_IDS))
def test_specs_carry_the_scenarios_episode_limit(scenario):
    spec = gym.spec(ENV_IDS[scenario])
    assert spec.max_episode_steps == get_scenario(scenario).max_steps == 350


def test_the_env_truncates_on_the_step_the_time_limit_does():
    # Keeping the lane behind the slow car never completes: the episode runs to the limit.
    env = gym.make(ENV_IDS['overtake'], observation='limited')
    env.reset(seed=0)
    keep = env.unwrapped.core.codec.keep_action
    steps, done = 0, False
    while not done:
        _, _, terminated, truncated, info = env.step(keep)
        steps += 1
        done = terminated or truncated
        # The environment's own status says TIMEOUT exactly when the episode is truncated.
        assert truncated == (info['status'] == EpisodeStatus.TIMEOUT)
    assert steps == 350 and truncated and not terminated
    assert info['episode']['l'] == 350           # the env's own episode record: it ended it
    assert env.unwrapped.max_episode_steps == 350


def test_make_vec_takes_the_specs_limit_and_rejects_a_shorter_one():
    envs = gym.make_vec(ENV_IDS['overtake'], num_envs=2, vectorization_mode='vector_entry_point')
    assert isinstance(envs, HighwayVecEnv)
    with pytest.raises(ValueError, match='max_episode_steps=350'):
        gym.make_vec(ENV_IDS['overtake'], num_envs=2, vectorization_mode='vector_entry_point',
                     scenario_overrides={'max_duration_s': 100.0})
    envs = gym.make_vec(ENV_IDS['overtake'], num_envs=2, vectorization_mode='vector_entry_point',
                        scenario_overrides={'max_duration_s': 100.0}, max_episode_steps=None)
    assert envs.core.scenario.max_steps == 500


def test_action_masks_is_the_shields_mask():
    env = gym.make(ENV_IDS['oncoming'], observation='limited')
    env.reset(seed=4)
    masks = env.unwrapped.action_masks()
    assert masks.dtype == np.bool_ and masks.shape == (11,) and masks.any()
    np.testing.assert_array_equal(masks, env.unwrapped.action_mask())
    envs = HighwayVecEnv(3, 'oncoming', 'limited')
    envs.reset(seed=4)
    assert envs.action_masks().shape == (3, 11)
    np.testing.assert_array_equal(envs.action_masks()[0], masks)


def _mean_return(model, seeds):
    """Mean return of ``model``'s deterministic masked policy over episodes of ``seeds``."""
    env = gym.make(ENV_IDS['overtake'], observation='limited')
    returns = []
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True,
                                      action_masks=env.unwrapped.action_masks())
            obs, reward, terminated, truncated, _ = env.step(action)
            total += reward
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


@pytest.mark.slow
def test_maskable_ppo_learns_on_overtake():
    import torch
    from sb3_contrib import MaskablePPO
    from sb3_contrib.common.maskable.utils import is_masking_supported
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    vec = make_vec_env(ENV_IDS['overtake'], n_envs=1, seed=0,
                       env_kwargs={'observation': 'limited'})
    assert is_masking_supported(vec)
    model = MaskablePPO('MlpPolicy', vec, seed=0, n_steps=512, batch_size=128, n_epochs=5,
                        learning_rate=3e-4, device='cpu')
    seeds = range(1000, 1005)
    before = _mean_return(model, seeds)
    start = time.perf_counter()
    model.learn(4096)
    wall = time.perf_counter() - start
    after = _mean_return(model, seeds)
    print(f'MaskablePPO overtake/limited, seed 0, 4096 steps ({wall:.1f} s): mean return '
          f'{before:.0f} -> {after:.0f} on seeds 1000-1004')
    # Untrained it wanders between the lanes behind the slow cars (about -7,700); trained it
    # drives in the free lane at full speed (positive: +5 per step on a lane centre).
    assert after > before + 1000.0 and after > 0.0


def _free_display():
    for n in range(90, 140):
        if not pathlib.Path(f'/tmp/.X{n}-lock').exists():
            return n
    pytest.skip('no free X display number')


VIEWER_SCRIPT = """
import sys
import gymnasium as gym
import numpy as np
from PIL import ImageGrab
import highway_gym

env = gym.make('highway_dqn/Overtake-v0', observation='limited', render_mode='human')
env.reset(seed=3)
assert env.render() is None
for _ in range(3):
    env.step(env.unwrapped.core.codec.keep_action)
np.save(sys.argv[2], env.unwrapped.core.render(0))
np.save(sys.argv[3], np.asarray(ImageGrab.grab(xdisplay=sys.argv[1]).convert('RGB')))
env.close()
"""


def test_human_render_opens_a_window_showing_the_frame(tmp_path):
    if shutil.which('Xvfb') is None:
        pytest.skip('Xvfb is not installed (make test installs it on Debian)')
    pytest.importorskip('pygame')
    n = _free_display()
    xvfb = subprocess.Popen(['Xvfb', f':{n}', '-screen', '0', '1280x720x24', '-nolisten', 'tcp'],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 10.0
        while not pathlib.Path(f'/tmp/.X11-unix/X{n}').exists():
            if xvfb.poll() is not None or time.monotonic() > deadline:
                pytest.skip(f'Xvfb :{n} did not start')
            time.sleep(0.05)
        env = {**os.environ, 'DISPLAY': f':{n}', 'SDL_VIDEODRIVER': 'x11'}
        frame_file, shot_file = tmp_path / 'frame.npy', tmp_path / 'shot.npy'
        result = subprocess.run([sys.executable, '-c', VIEWER_SCRIPT, f':{n}', frame_file,
                                 shot_file], env=env, capture_output=True, text=True,
                                timeout=120)
        assert result.returncode == 0, result.stderr
    finally:
        xvfb.terminate()
        xvfb.wait(10)
    frame, shot = np.load(frame_file), np.load(shot_file)
    assert shot.shape == (720, 1280, 3)

    def where(img, rgb):
        return np.all(img == rgb, axis=2)

    # The ego's red is on the X screen, as many pixels as in the frame.
    ego_shot, ego_frame = where(shot, EGO_RGB), where(frame, EGO_RGB)
    assert ego_frame.sum() > 50 and ego_shot.sum() == ego_frame.sum()
    # Where the window shows the frame: the ego's offset; there the screen is the frame.
    dy, dx = np.argwhere(ego_shot).min(axis=0) - np.argwhere(ego_frame).min(axis=0)
    h, w = frame.shape[:2]
    window = shot[dy:dy + h, dx:dx + w]
    assert window.shape == frame.shape
    assert np.all(window == frame)
    # The road's grey fills the lanes, the lane lines are drawn, nothing outside the window.
    assert where(window, ROAD_RGB).mean() > 0.3
    assert where(window, LINE_RGB).sum() > 1000
    outside = shot.copy()
    outside[dy:dy + h, dx:dx + w] = 0
    assert not where(outside, EGO_RGB).any() and not where(outside, ROAD_RGB).any()


def _snippets():
    return re.findall(r'^```python\n(.*?)^```', DOCS.read_text(), flags=re.S | re.M)


def test_the_docs_snippets_run(monkeypatch):
    snippets = _snippets()
    assert len(snippets) >= 5
    monkeypatch.setenv('HIGHWAY_DOCS_STEPS', '256')
    monkeypatch.chdir(ROOT)               # the snippets read docs/sb3_hyperparams.yml
    namespace = {'__name__': '__docs__'}
    for k, code in enumerate(snippets):
        exec(compile(code, f'{DOCS.name}[python block {k}]', 'exec'), namespace)
