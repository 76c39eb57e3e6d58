"""``highway-train``: double + dueling DQN on the highway environments, in process.

Read :func:`train` top to bottom like CleanRL's ``dqn.py``: one visible loop that acts
epsilon-greedily, steps the environments, stores the transitions, learns (one TD update per
``train_every`` env steps, a target sync every ``target_update_steps``), evaluates,
checkpoints and logs. Its parts are modules of their own: the typed configuration and this
CLI (``config.py``; defaults: the paper's Table II), the preallocated replay buffer
(``buffers.py``), the TD update as one function (``td.py``; ``--learner numba``: the same
update compiled, ``fast_learner.py``), the resumable run
(``run_state.py``) and the log (``logger.py``). The environments are a compiled batch
(:class:`~highway_gym.envs.HighwayVecEnv`), so acting and learning dominate the cost.

Every ``checkpoint_every`` env steps the whole run is saved (networks, optimiser, replay
buffer, environment state, random generators) and the same command with ``--resume``
continues it (:func:`~decision_node.run_state.prepare_run_dir`: only with the same
configuration; a folder holding a checkpoint is refused without ``--resume``, and
``--overwrite`` starts again): after Ctrl-C (which saves first) or a kill, at most one
checkpoint interval is lost, and a resumed run takes the same steps as one that never
stopped. Every ``eval_every`` steps the greedy policy runs on fixed evaluation seeds and
the best one so far (completion, then collisions, speed, reward: the paper's selection) is
written to ``best.safetensors``.

The agent also trains on any Gymnasium environment with a Box observation and a Discrete
action space (``--env-id CartPole-v1``).
"""

from dataclasses import replace
import json
import pathlib
import sys

import gymnasium as gym
import numpy as np
import torch
import yaml

from highway_common.jit import set_threads
from highway_gym import ENV_IDS
from highway_gym.observations import VEHICLE_FEATURES
from highway_gym.shield import ShieldParams

from .agent import NetworkSpec, epsilon_greedy, save_checkpoint
from .buffers import NStepAccumulator, ReplayBuffer, store
from .config import PRESETS, TrainConfig, config_from_args, train_args
from .evaluation import (EVAL_SEED_BASE, env_options, evaluate_env, evaluate_policy,
                         observation_params_for, train_config_seeds, train_seeds)
from .logger import TrainLogger
from .run_state import (RunDirError, RunProgress, RunStopped, StopRequest, load_run,
                        prepare_run_dir, save_run)
from .fast_learner import NumbaLearner, limit_blas_threads
from .td import STATE_FILE as TORCH_STATE_FILE
from .td import DeviceError, make_learner, td_target, td_update

# PRESETS, TrainConfig and td_target are not used here: they were defined here before
# config.py, buffers.py and td.py, and other modules still import them from here.
__all__ = ['PRESETS', 'NStepAccumulator', 'ReplayBuffer', 'TrainConfig', 'config_from_args',
           'epsilon_at', 'evaluate_generic', 'learning_rate_at', 'main', 'make_envs',
           'td_target', 'td_update', 'train']


def train(config, resume=True, overwrite=False, on_eval=None):
    """Run (or resume: ``prepare_run_dir``) one training run; returns the best figures."""
    out = pathlib.Path(config.out_dir)
    resuming = prepare_run_dir(out, config, resume, overwrite)
    _set_threads(config)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    envs = make_envs(config)
    resume_dir = out / 'checkpoint'
    learner = _make_learner(config, envs, resume_dir if resuming else None)
    buffer, nstep = _make_replay(config, envs)
    obs, _ = envs.reset(seed=train_seeds(config.seed, config.num_envs))
    run, obs = _resume(resume_dir, obs, learner, buffer, envs, rng, nstep, resuming)
    (out / 'config.yaml').write_text(yaml.safe_dump(config.as_dict(), sort_keys=False))
    policy = learner.policy()              # numpy (or compiled) forward passes, for acting
    valid = envs.unwrapped.action_mask() if config.shield else None
    safe = envs.unwrapped.action_mask() if config.unsafe_penalty else None
    next_eval = (run.step // config.eval_every + 1) * config.eval_every
    next_ckpt = (run.step // config.checkpoint_every + 1) * config.checkpoint_every
    with StopRequest() as stop, TrainLogger(out, config, run.step, on_eval) as logger:
        while run.step < config.total_steps and not stop.requested:
            # 1. Act epsilon-greedily on every environment.
            epsilon = epsilon_at(run.step, config)
            actions = epsilon_greedy(policy.q_values(obs), epsilon, rng, valid)
            # 2. Step, and store the transitions (to the real last state where one ended).
            next_obs, rewards, terminated, truncated, info = envs.step(actions)
            rewards, safe = _penalise_unsafe(envs, rewards, actions, safe, config)
            valid, next_masks = _next_masks(envs, info) if config.shield else (None, None)
            store(buffer, nstep, obs, actions, rewards * config.reward_scale,
                  _real_next_obs(next_obs, info), terminated, truncated, next_masks,
                  config.timeout_terminal)
            obs = next_obs
            run.step += config.num_envs
            logger.record_episodes(info)
            # 3. Learn: one TD update per train_every env steps, target sync periodically.
            if run.step >= config.learning_starts:
                due = (run.step - config.learning_starts) // config.train_every + 1 - run.updates
                for loss, q_mean in learner.learn(buffer, due, rng, config,
                                                  learning_rate_at(run.step, config)):
                    logger.record_update(loss, q_mean)
                run.updates += max(due, 0)
                if due > 0:
                    policy.sync()          # act (and evaluate) with the current weights
                if run.step // config.target_update_steps > run.syncs:
                    learner.sync_target()
                    run.syncs = run.step // config.target_update_steps
            # 4. Evaluate (keeping the best policy), checkpoint, log.
            if run.step >= next_eval or run.step >= config.total_steps:
                next_eval += config.eval_every
                logger.write(run.step, _evaluate_and_keep(policy, learner, run, config),
                             epsilon)
            if run.step >= next_ckpt:
                next_ckpt += config.checkpoint_every
                save_run(resume_dir, run, learner, buffer, envs, obs, rng, nstep)
            logger.advance(config.num_envs)
        save_run(resume_dir, run, learner, buffer, envs, obs, rng, nstep)
    _save_policy(out / 'final.safetensors', learner, config, dict(run.last_eval, step=run.step))
    if stop.requested:
        raise RunStopped(f'{out}: stopped at step {run.step:,}; continue it with --resume')
    return run.best


def _set_threads(config):
    """The run's threads: torch's and BLAS's (``torch_threads``), numba's (``threads``)."""
    torch.set_num_threads(config.torch_threads)
    limit_blas_threads(config.torch_threads)
    if config.threads:
        set_threads(config.threads)


def epsilon_at(step, config):
    """Linear exploration schedule: epsilon_start to epsilon_end over epsilon_steps."""
    frac = min(step / config.epsilon_steps, 1.0)
    return config.epsilon_start + frac * (config.epsilon_end - config.epsilon_start)


def learning_rate_at(step, config):
    """Learning rate at env step ``step``: constant, or linear to learning_rate_end."""
    if config.learning_rate_end <= 0:
        return config.learning_rate
    frac = min(step / config.total_steps, 1.0)
    return config.learning_rate + frac * (config.learning_rate_end - config.learning_rate)


def make_envs(config):
    """The training environments: the compiled batch, or any Gymnasium env id."""
    if config.env_id:
        envs = gym.make_vec(config.env_id, num_envs=config.num_envs, vectorization_mode='sync',
                            vector_kwargs={'autoreset_mode': gym.vector.AutoresetMode.SAME_STEP})
        # The training returns for charts/episodic_return (the compiled batch has its own).
        envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)
    else:
        envs = gym.make_vec(ENV_IDS[config.scenario], num_envs=config.num_envs,
                            vectorization_mode='vector_entry_point',
                            observation=config.observation,
                            scenario_overrides=config.scenario_overrides or None,
                            config_seeds=train_config_seeds(config.train_configs),
                            shield_params=ShieldParams() if config.shield else None,
                            **_env_options(config, train=True),
                            observation_params=observation_params_for(config.as_dict(),
                                                                      config.observation))
    if not isinstance(envs.single_observation_space, gym.spaces.Box):
        raise ValueError(f'{config.env_id}: the observation space must be a Box, got '
                         f'{envs.single_observation_space}')
    if not isinstance(envs.single_action_space, gym.spaces.Discrete):
        raise ValueError(f'{config.env_id}: the action space must be Discrete, got '
                         f'{envs.single_action_space}')
    return envs


def _env_options(config, train=False):
    """The run's planner, traffic and reward parameters (training: its collision penalty)."""
    options = env_options(config.as_dict())
    if train:
        options['reward_params'] = replace(options['reward_params'],
                                           collision_penalty=config.collision_penalty)
    return options


def _resume(path, obs, learner, buffer, envs, rng, nstep, resuming):
    """Restore the run saved in ``path`` if ``resuming``: ``(RunProgress, observations)``."""
    if not resuming:
        return RunProgress(), obs
    run, obs = load_run(path, learner, buffer, envs, rng, nstep)
    print(f'highway-train: resumed {path.parent} at step {run.step:,}')
    return run, obs


def _save_policy(path, learner, config, figures):
    """A policy file: the online network, the run's config and its evaluation figures.

    The config carries the observation's capacities as resolved for the training scenario
    (the scenario's most cars and lanes where the config says -1), so the file names them.
    """
    values, network = config.as_dict(), learner.network()
    if not config.env_id:
        own = observation_params_for(values, config.observation, network.spec)
        values.update(vehicle_capacity=own.vehicle_capacity, lane_capacity=own.lane_capacity)
    save_checkpoint(path, network, {'config': values, 'eval': figures})


def _car_encoder(config, envs):
    """``NetworkSpec.car_encoder`` of the run: (K, F, units, units), or () for none."""
    if not config.car_encoder:
        return ()
    slots = envs.unwrapped.core.obs_params.vehicle_capacity
    return (slots, VEHICLE_FEATURES, config.car_encoder, config.car_encoder)


def _make_learner(config, envs, resume_dir=None):
    """A fresh learner (``config.learner``) for the observations and actions of envs.

    ``auto`` resuming a checkpoint of the torch learner (a grid run from before the grid's
    CNN was compiled) keeps the torch learner.
    """
    spec = NetworkSpec(envs.single_observation_space.shape, int(envs.single_action_space.n),
                       config.hidden_units, config.hidden_layers, config.dueling,
                       car_encoder=_car_encoder(config, envs))
    torch_saved = resume_dir is not None and (resume_dir / TORCH_STATE_FILE).exists()
    if config.learner == 'numba' or (config.learner == 'auto' and config.device == 'cpu'
                                     and not torch_saved):
        return NumbaLearner(spec, config.learning_rate)
    return make_learner(spec, config.learning_rate, config.device)


def _make_replay(config, envs):
    """The replay buffer, and the n-step accumulator in front of it (None for n = 1)."""
    obs_shape = envs.single_observation_space.shape
    # Shielded training keeps each next state's action mask, for the masked target.
    buffer = ReplayBuffer(config.buffer_size, obs_shape,
                          int(envs.single_action_space.n) if config.shield else None,
                          multi_step=config.n_step > 1)
    nstep = (NStepAccumulator(config.n_step, config.gamma, config.num_envs, obs_shape)
             if config.n_step > 1 else None)
    return buffer, nstep


def _real_next_obs(next_obs, info):
    """The true next states: same-step autoreset puts an ended episode's last one in info."""
    if '_final_obs' not in info or not np.any(info['_final_obs']):
        return next_obs
    real_next = next_obs.copy()
    mask = info['_final_obs']
    real_next[mask] = np.stack(list(info['final_obs'][mask]))
    return real_next


def _penalise_unsafe(envs, rewards, actions, safe, config):
    """The step's rewards less ``unsafe_penalty`` where the action was unsafe; the next mask.

    ``safe`` is the shield's mask of the states the actions were taken in; an action is
    penalised when it is unsafe and a safe one was there to take. Returns the shaped
    rewards and the mask of the states the next actions are chosen in (both unchanged,
    None, without the penalty).
    """
    if not config.unsafe_penalty:
        return rewards, None
    unsafe = ~safe[np.arange(len(actions)), actions] & safe.any(axis=1)
    return rewards - config.unsafe_penalty * unsafe, envs.unwrapped.action_mask()


def _next_masks(envs, info):
    """The shield's masks after a step: ``(valid, next_masks)``.

    ``valid`` is the mask of the states the next action is chosen in; ``next_masks`` is the
    mask of each transition's next state, for the masked target: the same, but the last
    state's mask where an episode ended.
    """
    valid = envs.unwrapped.action_mask()
    next_masks = valid.copy()
    if 'final_action_mask' in info:
        done = info['_final_obs']
        next_masks[done] = info['final_action_mask'][done]
    return valid, next_masks


def _evaluate_and_keep(policy, learner, run, config):
    """Evaluate; write ``best.safetensors`` if it is the best so far; return the figures.

    With ``eval_confirm_episodes``, an evaluation that beats the best so far is repeated on
    that many episodes (the same first seeds and more), and the best is chosen on the
    repetition: a noisy lucky draw of ``eval_episodes`` does not become the kept policy.
    The figures returned (the log's) are always those of ``eval_episodes``.
    """
    result = _evaluate(policy, config)
    kept = result
    if config.eval_confirm_episodes and run.beats_best(result):
        kept = _evaluate(policy, config, config.eval_confirm_episodes)
    if run.record_eval(kept):
        _save_policy(pathlib.Path(config.out_dir) / 'best.safetensors', learner, config,
                     run.best)
    run.last_eval = result
    return result


def _evaluate(policy, config, episodes=None):
    """The greedy policy's figures on the first ``episodes`` evaluation seeds (a dict).

    ``episodes`` defaults to ``config.eval_episodes``.
    """
    episodes = episodes or config.eval_episodes
    if config.env_id:
        return evaluate_generic(policy, config.env_id, episodes)
    result, _ = evaluate_policy(policy, config.scenario, config.observation,
                                episodes,
                                scenario_overrides=config.scenario_overrides or None,
                                shield_params=ShieldParams() if config.shield else None,
                                observation_params=observation_params_for(
                                    config.as_dict(), config.observation, policy.spec),
                                **_env_options(config))
    return result.as_dict()


def evaluate_generic(policy, env_id, n_episodes, seed_base=EVAL_SEED_BASE):
    """Greedy figures of ``policy`` on any Gymnasium env (vectorised: ``evaluate_env``)."""
    return evaluate_env(policy, env_id, n_episodes, seed_base)


def main(argv=None):
    """Entry point of ``highway-train``."""
    config, options = train_args(argv)
    try:
        best = train(config, options.resume, options.overwrite)
    except (RunDirError, DeviceError) as exc:
        print(f'highway-train: {exc}', file=sys.stderr)
        return 2
    except RunStopped as exc:
        print(f'highway-train: {exc}')
        return 130
    print(f'highway-train: best evaluation {json.dumps(best)}')
    print(f'highway-train: policy in {pathlib.Path(config.out_dir) / "best.safetensors"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
