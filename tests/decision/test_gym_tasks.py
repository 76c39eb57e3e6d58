"""The generic path: task presets, a run's config and folder, its logs, evaluation, learning."""

import csv
import json

import gymnasium as gym
import numpy as np
import pytest
import torch
import yaml

from decision_node.agent import NetworkSpec, Policy, QNetwork
from decision_node.config import PRESETS, TrainConfig, config_from_args
from decision_node.evaluate import main as evaluate_main
from decision_node.evaluation import TEST_SEED_BASE, evaluate_env
from decision_node.task_presets import TASK_PRESETS
from decision_node.train import train


def test_an_env_id_picks_its_preset_and_a_given_preset_wins():
    config = config_from_args(['--env-id', 'CartPole-v1'])
    for name, value in TASK_PRESETS['CartPole-v1'].items():
        assert getattr(config, name) == value, name
    # The flags given still win over the preset; --preset paper gives Table II back.
    assert config_from_args(['--env-id', 'CartPole-v1', '--batch-size', '7']).batch_size == 7
    paper = config_from_args(['--env-id', 'CartPole-v1', '--preset', 'paper'])
    assert paper.target_update_steps == 20_000 and paper.hidden_units == 50
    # A task preset alone names its env; an env without a preset trains on Table II.
    assert config_from_args(['--preset', 'Acrobot-v1']).env_id == 'Acrobot-v1'
    assert config_from_args(['--env-id', 'Pendulum-v1']).epsilon_steps == 150_000
    assert config_from_args([]).env_id == ''          # the highway default is untouched


def test_every_task_preset_is_a_valid_config_in_the_help(capsys):
    for name, overrides in TASK_PRESETS.items():
        assert PRESETS[name] == overrides
        assert TrainConfig(**overrides).env_id == name
        gym.spec(name)                                  # a registered env id
    with pytest.raises(SystemExit):
        config_from_args(['--help'])
    text = ' '.join(capsys.readouterr().out.split())
    assert all(f'{name}: --env-id {name} ' in text for name in TASK_PRESETS)


def test_a_generic_run_names_its_env_in_folder_config_and_logs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = config_from_args(['--env-id', 'CartPole-v1', '--total-steps', '1600',
                               '--eval-every', '800', '--eval-episodes', '3', '--no-progress'])
    assert config.out_dir == 'runs/CartPole-v1-s0'
    train(config)
    saved = yaml.safe_load((tmp_path / config.out_dir / 'config.yaml').read_text())
    assert saved['env_id'] == 'CartPole-v1'
    assert not {'scenario', 'observation', 'shield', 'collision_penalty'} & set(saved)
    with open(tmp_path / config.out_dir / 'progress.csv') as f:
        rows = list(csv.DictReader(f))
    assert [int(r['step']) for r in rows] == [800, 1600]
    # Random play ends CartPole episodes within tens of steps: both rows saw some end.
    assert all(float(r['charts/episodic_return']) > 5 for r in rows)


def test_highway_evaluate_tests_a_generic_checkpoint_on_its_env(tmp_path, capsys):
    out = tmp_path / 'acro'
    train(config_from_args(['--env-id', 'Acrobot-v1', '--total-steps', '400', '--eval-every',
                            '400', '--eval-episodes', '2', '--no-progress',
                            '--out-dir', str(out)]))
    capsys.readouterr()
    assert evaluate_main([str(out / 'best.safetensors'), '--episodes', '3', '--json']) == 0
    row, = json.loads(capsys.readouterr().out)
    assert row['env_id'] == 'Acrobot-v1' and row['episodes'] == 3
    expected = evaluate_env(Policy.load(out / 'best.safetensors'), 'Acrobot-v1', 3,
                            TEST_SEED_BASE)
    assert row['mean_return'] == expected['mean_return']
    assert -500.0 <= row['mean_return'] <= 0.0
    assert evaluate_main([str(out / 'best.safetensors'), '--episodes', '2']) == 0
    assert 'Acrobot-v1' in capsys.readouterr().out


def test_vectorised_evaluation_equals_one_episode_at_a_time():
    torch.manual_seed(3)
    policy = Policy(QNetwork(NetworkSpec((4,), 2, hidden_units=16, hidden_layers=1)))
    env = gym.make('CartPole-v1')
    returns = []
    for k in range(7):
        obs, _ = env.reset(seed=100 + k)
        done, total = False, 0.0
        while not done:
            obs, r, term, trunc, _ = env.step(int(policy.act(obs[None])[0]))
            total, done = total + r, term or trunc
        returns.append(total)
    # In batches of 3 (3 + 3 + 1 episodes side by side).
    result = evaluate_env(policy, 'CartPole-v1', 7, seed_base=100, max_batch=3)
    assert result['episodes'] == 7
    assert result['mean_return'] == pytest.approx(np.mean(returns))
    assert result['std_return'] == pytest.approx(np.std(returns))


def test_evaluate_refuses_a_generic_env_it_cannot_make(tmp_path, capsys):
    from decision_node.agent import save_checkpoint
    net = QNetwork(NetworkSpec((4,), 2))
    save_checkpoint(tmp_path / 'x.safetensors', net,
                    {'config': {'env_id': 'NoSuchEnv-v9'}, 'eval': {}})
    assert evaluate_main([str(tmp_path / 'x.safetensors')]) == 2
    err = capsys.readouterr().err
    assert 'highway-evaluate:' in err and 'NoSuchEnv' in err


@pytest.mark.slow
def test_the_cartpole_preset_learns_to_balance(tmp_path):
    # A quarter of the preset's budget (docs/benchmarks.md has the full runs): the best
    # checkpoint must balance for hundreds of steps, where the untrained network falls in ~10.
    out = tmp_path / 'cp'
    best = train(config_from_args(['--env-id', 'CartPole-v1', '--total-steps', '25000',
                                   '--eval-every', '2500', '--no-progress',
                                   '--out-dir', str(out)]))
    assert best['mean_return'] >= 150.0, best
    policy = Policy.load(out / 'best.safetensors')
    test = evaluate_env(policy, 'CartPole-v1', 10, TEST_SEED_BASE)['mean_return']
    torch.manual_seed(0)
    untrained = Policy(QNetwork(NetworkSpec((4,), 2, hidden_units=256, hidden_layers=2)))
    before = evaluate_env(untrained, 'CartPole-v1', 10, TEST_SEED_BASE)['mean_return']
    assert before < 50.0 and test >= 100.0, (before, test)


@pytest.mark.parametrize('env_id', ['MountainCar-v0', 'LunarLander-v3'])
def test_the_other_task_presets_train_and_evaluate(tmp_path, env_id):
    if env_id == 'LunarLander-v3':
        pytest.importorskip('Box2D', reason="Gymnasium's box2d extra (requirements.txt)")
    out = tmp_path / 'run'
    best = train(config_from_args(['--env-id', env_id, '--total-steps', '800',
                                   '--learning-starts', '400', '--eval-every', '800',
                                   '--eval-episodes', '2', '--no-progress',
                                   '--out-dir', str(out)]))
    assert best['episodes'] == 2 and np.isfinite(best['mean_return'])
    assert Policy.load(out / 'final.safetensors').metadata['config']['env_id'] == env_id
