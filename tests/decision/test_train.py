"""The trainer: schedule, buffer, the double-DQN target, learning, resume, CLI."""

import numpy as np
import pytest
import torch

from decision_node.agent import load_checkpoint
from decision_node.buffers import NStepAccumulator, ReplayBuffer, store
from decision_node.config import TrainConfig, config_from_args
from decision_node.td import td_target
from decision_node.train import _penalise_unsafe, epsilon_at, learning_rate_at, make_envs, train


class Fixed(torch.nn.Module):
    """A 'network' that returns given Q-values whatever the input."""

    def __init__(self, q):
        super().__init__()
        self.q = torch.tensor(q, dtype=torch.float32)

    def forward(self, obs):
        return self.q


def test_double_dqn_target_by_hand():
    online = Fixed([[1.0, 5.0, 2.0], [3.0, 0.0, 4.0]])      # picks a* = 1 and 2
    target = Fixed([[10.0, 20.0, 30.0], [40.0, 50.0, 60.0]])
    rewards = torch.tensor([1.0, 2.0])
    dones = torch.tensor([0.0, 1.0])
    y = td_target(online, target, rewards, torch.zeros(2, 1), dones, gamma=0.9, double=True)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * 20.0, 2.0]))
    # The plain DQN target takes the target network's own maximum.
    y = td_target(online, target, rewards, torch.zeros(2, 1), dones, gamma=0.9, double=False)
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.9 * 30.0, 2.0]))


def test_n_step_target_discounts_by_the_horizon():
    online = Fixed([[1.0, 5.0], [3.0, 0.0]])
    target = Fixed([[10.0, 20.0], [40.0, 50.0]])
    y = td_target(online, target, torch.tensor([1.0, 2.0]), torch.zeros(2, 1),
                  torch.tensor([0.0, 0.0]), gamma=0.5, horizons=torch.tensor([3.0, 1.0]))
    torch.testing.assert_close(y, torch.tensor([1.0 + 0.125 * 20.0, 2.0 + 0.5 * 40.0]))


def test_n_step_transitions_by_hand():
    # Two environments, n = 3, gamma = 0.5. Env 0 runs 4 steps and terminates; env 1 is
    # truncated after 2 steps and starts a new episode. obs = 10 * env + step.
    acc = NStepAccumulator(3, 0.5, 2, (1,))
    ends = {1: [False, True], 3: [True, False]}
    out = []
    for t in range(4):
        obs = np.array([[10 * e + t] for e in range(2)], dtype=np.float32)
        rewards = np.array([1.0 + t, 100.0 + t])
        ended = np.array(ends.get(t, [False, False]))
        terminated = ended & np.array([True, False])
        got = acc.push(obs, np.array([t, t]), rewards, obs + 1, terminated, ended)
        if got is not None:
            out += [tuple(float(a[i]) for a in (got[0][:, 0], got[2], got[3][:, 0], got[4],
                                                 got[6])) for i in range(len(got[1]))]
    # (obs, n-step reward, next obs, done, horizon)
    expected = {
        (0, 1 + 0.5 * 2 + 0.25 * 3, 3, 0, 3),      # a full window at t = 2
        (1, 2 + 0.5 * 3 + 0.25 * 4, 4, 1, 3),      # ... and at t = 3, which terminates
        (2, 3 + 0.5 * 4, 4, 1, 2), (3, 4, 4, 1, 1),
        (10, 100 + 0.5 * 101, 12, 0, 2),           # env 1 truncated at t = 1: bootstraps
        (11, 101, 12, 0, 1),
    }
    assert set(out) == expected


def test_a_terminal_time_limit_ends_the_bootstrap_only_where_asked():
    # One environment truncated at its second step: by default its transitions bootstrap
    # (done 0), with timeout_terminal they do not (done 1); a step that goes on is never done.
    for timeout_terminal, expected_done in ((False, 0.0), (True, 1.0)):
        buffer = ReplayBuffer(16, (1,))
        nstep = NStepAccumulator(3, 0.5, 1, (1,))
        for t, truncated in enumerate((False, True)):
            obs = np.array([[float(t)]], dtype=np.float32)
            store(buffer, nstep, obs, np.array([0]), np.array([1.0]), obs + 1,
                  np.array([False]), np.array([truncated]), timeout_terminal=timeout_terminal)
        assert buffer.size == 2
        assert buffer.dones[:2].tolist() == [expected_done, expected_done]
    with pytest.raises(ValueError, match='TrainConfig.timeout_terminal needs time_features'):
        TrainConfig(timeout_terminal=True)
    assert TrainConfig(observation='full', time_features=True, timeout_terminal=True)


def test_epsilon_schedule_is_table_ii():
    config = TrainConfig()
    assert epsilon_at(0, config) == 1.0
    assert epsilon_at(75_000, config) == pytest.approx(0.55)
    assert epsilon_at(150_000, config) == pytest.approx(0.1)
    assert epsilon_at(1_000_000, config) == pytest.approx(0.1)
    assert (config.batch_size, config.buffer_size, config.target_update_steps,
            config.learning_rate, config.gamma, config.hidden_units,
            config.hidden_layers) == (32, 100_000, 20_000, 1e-3, 0.99, 50, 3)


def test_replay_buffer_wraps_around():
    buf = ReplayBuffer(5, (2,))
    for start in (0, 3):
        n = 3 if start == 0 else 4
        k = np.arange(start, start + n)
        buf.add(np.stack([k, k], 1), k, k.astype(float), np.stack([k, k], 1) + 1, k % 2)
    assert buf.size == 5 and buf.pos == 2
    # Transitions 0 and 1 were overwritten by 5 and 6.
    np.testing.assert_array_equal(buf.actions, [5, 6, 2, 3, 4])
    np.testing.assert_array_equal(buf.next_obs[:, 0], [6, 7, 3, 4, 5])
    obs, actions, rewards, next_obs, dones, *_ = buf.sample(64, np.random.default_rng(0))
    assert set(actions.tolist()) <= {2, 3, 4, 5, 6}
    torch.testing.assert_close(rewards, actions.float())


def test_learning_rate_schedule():
    assert learning_rate_at(500_000, TrainConfig()) == 1e-3          # Table II: constant
    config = TrainConfig(total_steps=1_000, learning_rate_end=1e-4)
    assert learning_rate_at(0, config) == 1e-3
    assert learning_rate_at(500, config) == pytest.approx(5.5e-4)
    assert learning_rate_at(5_000, config) == pytest.approx(1e-4)


def test_training_collision_penalty_reaches_the_environments():
    config = TrainConfig(scenario='oncoming', observation='full', num_envs=2,
                         collision_penalty=50_000.0)
    assert make_envs(config).unwrapped.core.reward_params.collision_penalty == 50_000.0
    with pytest.raises(ValueError, match='TrainConfig.collision_penalty'):
        TrainConfig(collision_penalty=float('nan'))


def test_the_unsafe_penalty_is_taken_exactly_where_the_shield_says_unsafe():
    config = TrainConfig(scenario='mixed', observation='full', num_envs=32, unsafe_penalty=700.0)
    envs = make_envs(config)
    envs.reset(seed=list(range(32)))
    rng = np.random.default_rng(0)
    plain = make_envs(TrainConfig(scenario='mixed', observation='full', num_envs=32))
    plain.reset(seed=list(range(32)))
    unsafe_seen = 0
    safe = envs.unwrapped.action_mask()
    for _ in range(30):
        actions = rng.integers(0, envs.single_action_space.n, 32)
        unsafe = ~safe[np.arange(32), actions] & safe.any(axis=1)
        _, rewards, *_ = envs.step(actions)
        _, want, *_ = plain.step(actions)         # the same episodes, unshaped
        shaped, safe = _penalise_unsafe(envs, rewards, actions, safe, config)
        np.testing.assert_array_equal(shaped, want - 700.0 * unsafe)
        np.testing.assert_array_equal(safe, envs.unwrapped.action_mask())
        unsafe_seen += unsafe.sum()
    assert unsafe_seen > 0                        # the random actions were unsafe at times
    with pytest.raises(ValueError, match='TrainConfig.unsafe_penalty must be finite'):
        TrainConfig(unsafe_penalty=-1.0)
    with pytest.raises(ValueError, match='TrainConfig.unsafe_penalty is for training without'):
        TrainConfig(unsafe_penalty=1.0, shield=True)


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match='TrainConfig.batch_size'):
        TrainConfig(batch_size=0)
    with pytest.raises(ValueError, match='TrainConfig.observation'):
        TrainConfig(observation='lidar')
    with pytest.raises(SystemExit):
        config_from_args(['--gamma', '1.5'])
    config = config_from_args(['--preset', 'fast', '--seed', '3', '--no-dueling'])
    assert config.target_update_steps == 2_000 and config.seed == 3 and not config.dueling
    config = config_from_args(['--preset', 'oncoming', '--scenario', 'oncoming', '--n-step', '3'])
    assert (config.target_update_steps, config.n_step, config.oncoming_last,
            config.collision_penalty, config.eval_episodes) == (2_000, 3, True, 20_000.0, 200)


def small(tmp_path, name, **kw):
    values = dict(scenario='overtake', observation='limited', num_envs=4, total_steps=2_400,
                  learning_starts=400, train_every=4, eval_every=1_200, eval_episodes=4,
                  checkpoint_every=1_200, target_update_steps=400, epsilon_steps=1_000,
                  buffer_size=2_000, progress=False, out_dir=str(tmp_path / name))
    values.update(kw)
    return TrainConfig(**values)


def test_resume_continues_from_the_saved_step(tmp_path):
    # An uninterrupted run and one stopped at 1,200 steps and resumed end bit-identical.
    train(small(tmp_path, 'whole'))
    train(small(tmp_path, 'split', total_steps=1_200))
    state = (tmp_path / 'split' / 'checkpoint' / 'state.json').read_text()
    assert '"step": 1200' in state
    train(small(tmp_path, 'split'))
    whole, _ = load_checkpoint(tmp_path / 'whole' / 'final.safetensors')
    split, _ = load_checkpoint(tmp_path / 'split' / 'final.safetensors')
    for (name, a), (_, b) in zip(whole.state_dict().items(), split.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    log = (tmp_path / 'split' / 'progress.csv').read_text().splitlines()
    assert [row.split(',')[0] for row in log[1:]] == ['1200', '2400']
    assert {'charts/episodic_return', 'eval/completion_pct', 'losses/td_loss',
            'charts/epsilon', 'charts/sps'} <= set(log[0].split(','))
    events = list((tmp_path / 'whole' / 'tb').glob('events.out.tfevents.*'))
    assert events and events[0].stat().st_size > 0


def test_a_kill_between_the_checkpoint_renames_resumes_from_the_previous_one(tmp_path):
    train(small(tmp_path, 'split', total_steps=1_200))
    ckpt = tmp_path / 'split' / 'checkpoint'
    # What a kill between save_run's two renames leaves: the old folder aside, a new one
    # half written, no folder under the name.
    ckpt.replace(ckpt.with_name('checkpoint.old'))
    ckpt.with_name('checkpoint.tmp').mkdir()
    (ckpt.with_name('checkpoint.tmp') / 'learner.pt').write_bytes(b'half')
    train(small(tmp_path, 'split'))
    log = (tmp_path / 'split' / 'progress.csv').read_text().splitlines()
    assert [row.split(',')[0] for row in log[1:]] == ['1200', '2400']      # resumed at 1,200
    assert not ckpt.with_name('checkpoint.old').exists()


def test_n_step_run_resumes_bit_identically(tmp_path):
    train(small(tmp_path, 'whole', n_step=3))
    train(small(tmp_path, 'split', n_step=3, total_steps=1_200))
    train(small(tmp_path, 'split', n_step=3))
    whole, _ = load_checkpoint(tmp_path / 'whole' / 'final.safetensors')
    split, _ = load_checkpoint(tmp_path / 'split' / 'final.safetensors')
    for (name, a), (_, b) in zip(whole.state_dict().items(), split.state_dict().items()):
        torch.testing.assert_close(a, b, rtol=0, atol=0, msg=name)
    with np.load(tmp_path / 'whole' / 'checkpoint' / 'buffer.npz') as data:
        assert set(data['horizons'].tolist()) == {1, 2, 3}


SMALL_FLAGS = ['--num-envs', '4', '--learning-starts', '400', '--train-every', '4',
               '--eval-every', '1200', '--eval-episodes', '4', '--checkpoint-every', '1200',
               '--target-update-steps', '400', '--epsilon-steps', '1000', '--buffer-size',
               '2000', '--no-progress']


def test_cli_resume_is_explicit_and_checks_the_config(tmp_path, capsys):
    from decision_node.train import main
    out = tmp_path / 'run'
    flags = [*SMALL_FLAGS, '--out-dir', str(out)]

    def rows():
        return [r.split(',')[0] for r in (out / 'progress.csv').read_text().splitlines()[1:]]

    assert main([*flags, '--total-steps', '1200']) == 0
    saved = (out / 'config.yaml').read_text()
    capsys.readouterr()
    # A rerun without --resume is refused, naming the folder and the flags.
    assert main([*flags, '--total-steps', '2400']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and str(out) in err
    assert '--resume' in err and '--overwrite' in err
    # --resume with other hyperparameters is refused, naming them; config.yaml is kept.
    assert main([*flags, '--total-steps', '2400', '--resume', '--learning-rate', '0.0005',
                 '--gamma', '0.9']) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and '--learning-rate' in err and '--gamma' in err
    assert '--batch-size' not in err and '--total-steps' not in err
    assert (out / 'config.yaml').read_text() == saved and rows() == ['1200']
    # --resume with the same configuration trains on to the new --total-steps.
    assert main([*flags, '--total-steps', '2400', '--resume']) == 0
    assert 'resumed' in capsys.readouterr().out and rows() == ['1200', '2400']
    # --overwrite starts again from scratch with the new configuration.
    assert main([*flags, '--total-steps', '1200', '--resume', '--overwrite',
                 '--learning-rate', '0.0005']) == 0
    assert 'resumed' not in capsys.readouterr().out and rows() == ['1200']
    assert 'learning_rate: 0.0005' in (out / 'config.yaml').read_text()


def test_train_help_is_plain_text_and_names_only_real_flags():
    import os
    import re
    import subprocess
    import sys
    from decision_node.config import train_args
    result = subprocess.run([sys.executable, '-m', 'decision_node.train', '--help'],
                            capture_output=True, text=True, timeout=120,
                            env={**os.environ, 'COLUMNS': '300'})
    assert result.returncode == 0, result.stderr
    text = result.stdout
    for markup in ('``', ':class:', ':func:', ':meth:', ':data:', '~'):
        assert markup not in text, markup
    with pytest.raises(SystemExit):
        train_args(['--no-such-flag'])
    parser_flags = set(re.findall(r'\[(--[a-z-]+)', text.split('\n\n')[0]))
    parser_flags |= {'--no-' + f[2:] for f in parser_flags} | {'--help'}
    mentioned = set(re.findall(r'(?<![\w-])--[a-z][a-z-]*[a-z]', text))
    assert mentioned <= parser_flags, mentioned - parser_flags
    assert '--resume' in mentioned and '--overwrite' in mentioned


def test_same_seed_same_run(tmp_path):
    train(small(tmp_path, 'a', total_steps=1_200))
    train(small(tmp_path, 'b', total_steps=1_200))
    a, _ = load_checkpoint(tmp_path / 'a' / 'final.safetensors')
    b, _ = load_checkpoint(tmp_path / 'b' / 'final.safetensors')
    for x, y in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(x, y, rtol=0, atol=0)


def test_confirmed_best_is_chosen_on_the_larger_evaluation(tmp_path):
    # The confirming evaluation picks the kept policy and changes nothing of the training.
    train(small(tmp_path, 'plain', total_steps=1_200))
    train(small(tmp_path, 'confirmed', total_steps=1_200, eval_confirm_episodes=8))
    plain, _ = load_checkpoint(tmp_path / 'plain' / 'final.safetensors')
    confirmed, meta = load_checkpoint(tmp_path / 'confirmed' / 'best.safetensors')
    assert meta['eval']['episodes'] == 8 and meta['eval']['step'] == 1_200
    final, final_meta = load_checkpoint(tmp_path / 'confirmed' / 'final.safetensors')
    assert final_meta['eval']['episodes'] == 4        # the log's figures: eval_episodes
    for x, y in zip(plain.parameters(), final.parameters()):
        torch.testing.assert_close(x, y, rtol=0, atol=0)
    with pytest.raises(ValueError, match='TrainConfig.eval_confirm_episodes'):
        TrainConfig(eval_confirm_episodes=-1)


def test_foreign_env_spaces_are_rejected(tmp_path):
    with pytest.raises(ValueError, match='Discrete'):
        train(TrainConfig(env_id='MountainCarContinuous-v0', num_envs=2, total_steps=10,
                          progress=False, out_dir=str(tmp_path / 'x')))


def test_selection_prefers_safe_checkpoints():
    from decision_node.evaluation import selection_key

    def result(done, crash, v=30.0, r=0.0):
        return {'completion_pct': done, 'collision_pct': crash, 'mean_speed_mps': v,
                'mean_return': r}

    assert selection_key(result(68, 9)) > selection_key(result(72, 26))
    assert selection_key(result(100, 0, 31.0)) > selection_key(result(100, 0, 30.0))
    assert selection_key(result(90, 5)) > selection_key(result(95, 10))


def test_highway_plot_draws_a_runs_curves(tmp_path, capsys):
    import subprocess
    import sys

    import matplotlib.image
    from decision_node.plot import main as plot
    train(small(tmp_path, 'run'))
    assert plot([str(tmp_path / 'run'), '-o', str(tmp_path / 'curves.png')]) == 0
    png = tmp_path / 'curves.png'
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    image = matplotlib.image.imread(png)
    assert image.ndim == 3 and image.shape[0] > 400 and image.std() > 0.01   # not blank
    # A progress.csv path works too, and the PNG goes beside it by default.
    result = subprocess.run([sys.executable, '-m', 'decision_node.plot',
                             str(tmp_path / 'run' / 'progress.csv')], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / 'run' / 'progress.png').stat().st_size > 1000
    assert plot([str(tmp_path / 'nothing')]) == 2
    assert capsys.readouterr().err.count('\n') == 1
