"""bench/sb3_dqn.py gives Stable-Baselines3's DQN the settings of highway-train's preset.

SB3 counts its target sync in calls of ``env.step`` and its epsilon schedule in the fraction
of the run; these tests check, with SB3's own code, that the arguments the benchmark passes
mean the env steps ours uses.
"""

import dataclasses

import gymnasium as gym
import pytest

from decision_node.train import epsilon_at


@pytest.fixture(scope='module')
def bench(load_bench):
    return load_bench('sb3_dqn')


@pytest.fixture(autouse=True)
def _own_temp_dir(tmp_path, monkeypatch):
    """SB3 makes a log folder in the system's temp dir for every model: keep it in tmp_path."""
    import tempfile
    monkeypatch.setattr(tempfile, 'tempdir', str(tmp_path))


def test_sb3_gets_the_fast_presets_numbers(bench):
    config = bench.train_config(bench.parse_args([]))
    assert (config.num_envs, config.batch_size, config.train_every) == (64, 128, 64)
    settings = bench.sb3_settings(config)
    assert settings['batch_size'] == 128
    assert settings['policy_kwargs'] == {'net_arch': [50, 50, 50]}
    assert (settings['train_freq'], settings['gradient_steps']) == (1, 1)
    assert settings['buffer_size'] == 100_000 and settings['learning_starts'] == 5_000
    assert settings['_sync_env_steps'] == 1_984           # 31 calls of 64 environments
    # SB3's own schedule gives ours' epsilon on every step (150,000 steps over a shorter run).
    from stable_baselines3.common.utils import LinearSchedule
    schedule = LinearSchedule(settings['exploration_initial_eps'],
                              settings['exploration_final_eps'],
                              settings['exploration_fraction'])
    for step in (0, 5_000, 50_000, 100_000):
        assert schedule(1 - step / config.total_steps) == pytest.approx(epsilon_at(step, config))


def test_sb3_syncs_its_target_every_the_env_steps_the_bench_reports(bench, monkeypatch):
    from stable_baselines3 import DQN
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.dqn import dqn

    config = bench.train_config(bench.parse_args([]))
    settings = bench.sb3_settings(config)
    every = settings.pop('_sync_env_steps')
    settings.update(learning_starts=10**9, buffer_size=10_000)     # collect only: no updates
    model = DQN('MlpPolicy', make_vec_env('CartPole-v1', n_envs=config.num_envs), **settings)
    synced_at = set()
    inner = dqn.polyak_update
    monkeypatch.setattr(dqn, 'polyak_update', lambda *a: (synced_at.add(model.num_timesteps),
                                                          inner(*a)))
    model.learn(total_timesteps=100 * config.num_envs)
    steps = sorted(synced_at)
    assert steps[:3] == [every, 2 * every, 3 * every]
    assert len(steps) == model.num_timesteps // every


def test_the_sixteen_environment_preset_syncs_exactly_and_other_settings_are_refused(bench):
    config = bench.train_config(bench.parse_args(['--preset', 'overtake']))
    assert (config.num_envs, config.batch_size, config.learner) == (16, 32, 'torch')
    assert bench.sb3_settings(config)['_sync_env_steps'] == 2_000
    with pytest.raises(ValueError, match='TrainConfig.n_step'):
        bench.sb3_settings(dataclasses.replace(config, n_step=3))
    with pytest.raises(ValueError, match='TrainConfig.train_every'):
        bench.sb3_settings(dataclasses.replace(config, train_every=32))


def test_sb3_trains_on_the_reward_ours_trains_on(bench):
    config = dataclasses.replace(bench.train_config(bench.parse_args([])),
                                 collision_penalty=1234.0)
    env = gym.make('highway_dqn/Overtake-v0', **bench.train_env_kwargs(config))
    assert env.unwrapped.core.reward_params.collision_penalty == 1234.0
    assert env.observation_space.shape == (13,)


def test_a_missing_sb3_venv_names_the_command_that_makes_it(bench, tmp_path, capsys):
    assert bench.main(['--sb3-python', str(tmp_path / 'none' / 'python')]) == 2
    err = capsys.readouterr().err
    assert 'make sb3-venv' in err and len(err.strip().splitlines()) == 1


def test_an_interpreter_without_sb3_is_refused_in_one_line(bench, tmp_path, capsys):
    python = tmp_path / 'python'
    python.write_text('#!/bin/sh\necho "ModuleNotFoundError: No module named x" >&2\nexit 1\n')
    python.chmod(0o755)
    assert bench.main(['--sb3-python', str(python)]) == 2
    err = capsys.readouterr().err
    assert 'No module named x' in err and 'make sb3-venv' in err
    assert len(err.strip().splitlines()) == 1
