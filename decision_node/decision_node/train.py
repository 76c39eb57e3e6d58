"""``highway-train``: double + dueling DQN on the highway environments, in process.

Read it top to bottom like CleanRL's ``dqn.py``: a typed :class:`TrainConfig` (defaults:
the paper's Table II), a preallocated replay buffer, the TD update as one function
(:func:`td_update`), and one visible loop in :func:`train`. The environments are a compiled
batch (:class:`~highway_gym.envs.HighwayVecEnv`), so acting and learning dominate the cost.

Every ``checkpoint_every`` env steps the whole run is saved (networks, optimiser, replay
buffer, environment state, random generators) and ``--resume`` continues it: after Ctrl-C
(which saves first) or a kill, at most one checkpoint interval is lost, and a resumed run
takes the same steps as one that never stopped. Every ``eval_every`` steps the greedy policy
runs on fixed evaluation seeds and the best one so far (completion, then collisions, speed,
reward: the paper's selection) is written to ``best.safetensors``.

The agent also trains on any Gymnasium environment with a Box observation and a Discrete
action space (``--env-id CartPole-v1``).
"""

import argparse
import csv
import dataclasses
from dataclasses import dataclass, field
import json
import pathlib
import signal
import sys
import time
from typing import NamedTuple

import gymnasium as gym
import numpy as np
import torch
import torch.nn.functional as F
import yaml

from highway_gym import ENV_IDS
from highway_gym.observations import ObservationParams
from highway_gym.reward import RewardParams
from highway_gym.shield import ShieldParams

from .agent import NetworkSpec, Policy, QNetwork, epsilon_greedy, save_checkpoint
from .evaluation import EVAL_SEED_BASE, evaluate_policy, selection_key, train_seeds


def _f(default, help_text):
    return field(default=default, metadata={'help': help_text})


@dataclass
class TrainConfig:
    """One training run. Defaults follow the paper's Table II where it gives a value."""

    scenario: str = _f('overtake', "scenario: 'overtake' or 'oncoming'")
    observation: str = _f('limited', "observation: 'full', 'limited' or 'grid'")
    oncoming_last: bool = _f(False, 'list observations: the oncoming cars after the '
                                    'same-direction ones (ObservationParams.oncoming_last)')
    env_id: str = _f('', 'any Gymnasium env id (Box obs, Discrete actions) instead of the '
                         'highway scenario')
    seed: int = _f(0, 'run seed: networks, exploration and training episodes')
    total_steps: int = _f(1_000_000, 'environment steps to train for (summed over envs)')
    num_envs: int = _f(16, 'environments stepped together')
    learning_rate: float = _f(1e-3, 'Adam learning rate (Table II)')
    learning_rate_end: float = _f(0.0, 'learning rate reached linearly at total_steps '
                                       '(0: constant learning_rate, as in Table II)')
    gamma: float = _f(0.99, 'discount factor (Table II)')
    n_step: int = _f(1, 'steps summed in the TD target before bootstrapping (1: the '
                        "paper's one-step target)")
    epsilon_start: float = _f(1.0, 'initial exploration rate (Table II: 1)')
    epsilon_end: float = _f(0.1, 'final exploration rate (Table II: 0.1)')
    epsilon_steps: int = _f(150_000, 'env steps of the linear epsilon decay (Table II)')
    target_update_steps: int = _f(20_000, 'env steps between target network syncs (Table II)')
    batch_size: int = _f(32, 'minibatch size (Table II)')
    buffer_size: int = _f(100_000, 'replay buffer capacity in transitions (Table II)')
    learning_starts: int = _f(5_000, 'env steps collected before the first update')
    train_every: int = _f(16, 'env steps per gradient step (16 envs: one update per step)')
    hidden_units: int = _f(50, 'units per hidden layer (Table II)')
    hidden_layers: int = _f(3, 'hidden layers (Table II)')
    dueling: bool = _f(True, 'dueling head V + A - mean(A)')
    double: bool = _f(True, 'double DQN target (online net picks, target net evaluates)')
    reward_scale: float = _f(0.01, 'rewards are multiplied by this before learning')
    collision_penalty: float = _f(5000.0, 'reward subtracted in training on a collision or '
                                          'leaving the road (RewardParams; evaluations '
                                          'report the default reward)')
    max_grad_norm: float = _f(10.0, 'gradient norm clip')
    eval_every: int = _f(25_000, 'env steps between greedy evaluations')
    eval_episodes: int = _f(100, 'episodes per evaluation (fixed seeds, as in the paper)')
    checkpoint_every: int = _f(100_000, 'env steps between resumable checkpoints')
    out_dir: str = _f('', 'run folder (default runs/<scenario>-<observation>-s<seed>)')
    torch_threads: int = _f(1, 'torch CPU threads (small networks run best on one)')
    progress: bool = _f(True, 'show a progress bar')
    shield: bool = _f(False, 'safety shield (not in the paper): mask unsafe actions in the '
                             'epsilon-greedy choice, the double-DQN target and the evaluations')

    def __post_init__(self):
        if not self.env_id and self.scenario not in ENV_IDS:
            raise ValueError(f'TrainConfig.scenario must be one of {sorted(ENV_IDS)}, '
                             f'got {self.scenario!r}')
        if self.observation not in ('full', 'limited', 'grid'):
            raise ValueError(f"TrainConfig.observation must be 'full', 'limited' or 'grid', "
                             f'got {self.observation!r}')
        for name in ('total_steps', 'num_envs', 'n_step', 'epsilon_steps',
                     'target_update_steps', 'batch_size', 'buffer_size', 'train_every',
                     'eval_every', 'eval_episodes', 'checkpoint_every', 'torch_threads'):
            if getattr(self, name) < 1:
                raise ValueError(f'TrainConfig.{name} must be >= 1, got {getattr(self, name)}')
        for name in ('epsilon_start', 'epsilon_end'):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f'TrainConfig.{name} must be in [0, 1]')
        if not 0.0 < self.gamma <= 1.0:
            raise ValueError(f'TrainConfig.gamma must be in (0, 1], got {self.gamma}')
        if self.learning_rate_end < 0:
            raise ValueError('TrainConfig.learning_rate_end must be >= 0, got '
                             f'{self.learning_rate_end}')
        if self.learning_rate <= 0 or self.reward_scale <= 0 or self.max_grad_norm <= 0:
            raise ValueError('TrainConfig.learning_rate, reward_scale and max_grad_norm '
                             'must be > 0')
        if not 0.0 <= self.collision_penalty < float('inf'):
            raise ValueError('TrainConfig.collision_penalty must be finite and >= 0, got '
                             f'{self.collision_penalty}')
        if self.shield and self.env_id:
            raise ValueError('TrainConfig.shield needs a highway scenario, not env_id')
        if not self.out_dir:
            name = self.env_id.replace('/', '_') if self.env_id else self.scenario
            self.out_dir = f'runs/{name}-{self.observation}-s{self.seed}'

    def as_dict(self):
        """The configuration as a plain dict (what checkpoints carry)."""
        return dataclasses.asdict(self)


_FAST = {'target_update_steps': 2_000, 'eval_every': 10_000}

PRESETS = {
    'paper': {},
    'fast': _FAST,
    'oncoming': {**_FAST, 'n_step': 10, 'learning_rate_end': 1e-5, 'collision_penalty': 20_000.0,
                 'reward_scale': 0.0005, 'oncoming_last': True, 'eval_episodes': 200},
}
"""Named sets of TrainConfig overrides. ``paper`` is Table II. ``fast`` syncs the target network
every 2,000 instead of 20,000 env steps: with 16 environments and one update per 16 env steps,
Table II's interval leaves too few syncs for the completion bonus, ~150 steps away, to reach
the decision to overtake within a few minutes of training. ``oncoming`` (the oncoming runs of
``make reproduce``) adds 10-step returns (the crash that follows a late pull-out reaches that
decision in one update), a learning rate decaying linearly to 1e-5 (the evaluations stop
swinging between never overtaking and crashing), a training collision penalty of 20,000 (with
5,000, saving 10 s behind a car at 20 m/s, about 1,300 of reward, is worth a pull-out with a
20 % risk of crashing), rewards scaled by 0.0005 (the penalty is -10 in the loss), list
observations with the oncoming cars after the same-direction ones, and 200 evaluation episodes
(100 cannot tell 1 % collisions from none). docs/paper_conformance.md has the measurements."""


def learning_rate_at(step, config):
    """Learning rate at env step ``step``: constant, or linear to learning_rate_end."""
    if config.learning_rate_end <= 0:
        return config.learning_rate
    frac = min(step / config.total_steps, 1.0)
    return config.learning_rate + frac * (config.learning_rate_end - config.learning_rate)


def epsilon_at(step, config):
    """Linear exploration schedule: epsilon_start to epsilon_end over epsilon_steps."""
    frac = min(step / config.epsilon_steps, 1.0)
    return config.epsilon_start + frac * (config.epsilon_end - config.epsilon_start)


class Batch(NamedTuple):
    """A minibatch of transitions as torch tensors."""

    obs: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    """The reward, or with n-step returns the discounted sum of up to n rewards."""
    next_obs: torch.Tensor
    """The state the target bootstraps from (n steps later, or where the episode ended)."""
    dones: torch.Tensor
    """1.0 where the episode terminated (no bootstrap), 0.0 otherwise (truncation included)."""
    next_masks: torch.Tensor | None = None
    """The shield's mask of the next state (bool, B x A), in shielded training."""
    horizons: torch.Tensor | None = None
    """Steps between obs and next_obs (n-step returns); None means 1."""


class ReplayBuffer:
    """A preallocated ring buffer of transitions (numpy), sampled uniformly.

    With ``n_actions`` it also keeps the shield's mask of each next state (bool), which the
    masked double-DQN target needs. With ``multi_step`` it keeps each transition's horizon
    (the steps its reward sums, see :class:`NStepAccumulator`).
    """

    def __init__(self, capacity, obs_shape, n_actions=None, multi_step=False):
        self.capacity = int(capacity)
        self.next_masks = (None if n_actions is None
                           else np.ones((self.capacity, int(n_actions)), dtype=np.bool_))
        self.horizons = np.ones(self.capacity, dtype=np.int16) if multi_step else None
        self.obs = np.zeros((self.capacity, *obs_shape), dtype=np.float32)
        self.next_obs = np.zeros((self.capacity, *obs_shape), dtype=np.float32)
        self.actions = np.zeros(self.capacity, dtype=np.int64)
        self.rewards = np.zeros(self.capacity, dtype=np.float32)
        self.dones = np.zeros(self.capacity, dtype=np.float32)
        self.pos = 0
        self.size = 0

    def add(self, obs, actions, rewards, next_obs, dones, next_masks=None, horizons=None):
        """Append a batch of transitions, overwriting the oldest when full."""
        n = len(actions)
        if n == 0:
            return
        idx = (self.pos + np.arange(n)) % self.capacity
        if self.next_masks is not None:
            self.next_masks[idx] = True if next_masks is None else next_masks
        if self.horizons is not None:
            self.horizons[idx] = 1 if horizons is None else horizons
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.dones[idx] = dones
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size, rng):
        """A uniform minibatch (:class:`Batch`)."""
        idx = rng.integers(0, self.size, batch_size)
        return Batch(torch.from_numpy(self.obs[idx]), torch.from_numpy(self.actions[idx]),
                     torch.from_numpy(self.rewards[idx]), torch.from_numpy(self.next_obs[idx]),
                     torch.from_numpy(self.dones[idx]),
                     None if self.next_masks is None else torch.from_numpy(self.next_masks[idx]),
                     None if self.horizons is None
                     else torch.from_numpy(self.horizons[idx].astype(np.float32)))

    def state(self):
        """Arrays to save (only the filled part)."""
        n = self.size
        state = {'obs': self.obs[:n], 'next_obs': self.next_obs[:n],
                 'actions': self.actions[:n], 'rewards': self.rewards[:n],
                 'dones': self.dones[:n], 'pos': np.array(self.pos)}
        if self.next_masks is not None:
            state['next_masks'] = self.next_masks[:n]
        if self.horizons is not None:
            state['horizons'] = self.horizons[:n]
        return state

    def load_state(self, state):
        """Restore from :meth:`state` output."""
        n = len(state['actions'])
        for key in ('obs', 'next_obs', 'actions', 'rewards', 'dones'):
            getattr(self, key)[:n] = state[key]
        if self.next_masks is not None:
            # A buffer saved without masks (a run without the shield) allows every action.
            self.next_masks[:n] = state['next_masks'] if 'next_masks' in state else True
        if self.horizons is not None:
            self.horizons[:n] = state['horizons'] if 'horizons' in state else 1
        self.size = n
        self.pos = int(state['pos'])


class NStepAccumulator:
    """Turns the one-step transitions of a vector of environments into n-step ones.

    The transition from s_t is emitted once s_(t+n) is known, with the reward
    r_t + gamma r_(t+1) + ... + gamma^(n-1) r_(t+n-1) and horizon n; when an episode ends
    (terminated or truncated) earlier, every pending transition of that environment is
    emitted with the rewards up to the end, the last state as next state and its own,
    shorter horizon. The target then bootstraps with gamma^horizon (not at all where the
    episode terminated). All environments step together, so the pending steps live in one
    ring of ``n`` time slots; ``start`` is the time step each environment's episode began.
    """

    def __init__(self, n, gamma, num_envs, obs_shape):
        self.n, self.gamma = int(n), float(gamma)
        self.obs = np.zeros((self.n, num_envs, *obs_shape), dtype=np.float32)
        self.actions = np.zeros((self.n, num_envs), dtype=np.int64)
        self.rewards = np.zeros((self.n, num_envs), dtype=np.float64)
        self.start = np.zeros(num_envs, dtype=np.int64)
        self.t = 0

    def push(self, obs, actions, rewards, next_obs, terminated, ended, next_masks=None):
        """Record one vector step; returns the completed transitions (or None).

        The result is a tuple (obs, actions, rewards, next_obs, dones, next_masks, horizons)
        for :meth:`ReplayBuffer.add`. ``ended`` is terminated or truncated; ``next_obs``
        holds the real last state of an episode that ended.
        """
        t, n = self.t, self.n
        slot = t % n
        self.obs[slot], self.actions[slot], self.rewards[slot] = obs, actions, rewards
        out = []
        for j in range(n):                  # the transition that started j steps ago
            u = t - j
            if u < 0:
                break
            emit = (self.start <= u) & (ended if j < n - 1 else True)
            if not np.any(emit):
                continue
            ret = np.zeros(len(actions))
            for i in range(j, -1, -1):      # r_u + gamma r_(u+1) + ... + gamma^j r_t
                ret = self.rewards[(u + i) % n] + self.gamma * ret
            out.append((self.obs[u % n][emit], self.actions[u % n][emit], ret[emit],
                        next_obs[emit], terminated[emit],
                        None if next_masks is None else next_masks[emit],
                        np.full(int(emit.sum()), j + 1, dtype=np.int16)))
        self.start[ended] = t + 1
        self.t = t + 1
        if not out:
            return None
        masks = None if next_masks is None else np.concatenate([o[5] for o in out])
        return tuple(np.concatenate([o[k] for o in out]) for k in range(5)) + (
            masks, np.concatenate([o[6] for o in out]))

    def state(self):
        """Arrays to save with a checkpoint (resume continues the pending transitions)."""
        return {'nstep_obs': self.obs, 'nstep_actions': self.actions,
                'nstep_rewards': self.rewards, 'nstep_start': self.start,
                'nstep_t': np.array(self.t)}

    def load_state(self, state):
        """Restore from :meth:`state` output."""
        self.obs[:], self.actions[:] = state['nstep_obs'], state['nstep_actions']
        self.rewards[:], self.start[:] = state['nstep_rewards'], state['nstep_start']
        self.t = int(state['nstep_t'])


def td_target(online, target, rewards, next_obs, dones, gamma, double=True, next_masks=None,
              horizons=None):
    """The bootstrapped TD target r + gamma^h (1 - done) Q_T(s', a*).

    Double DQN (van Hasselt et al.): the online network picks a* = argmax_a Q_M(s', a), the
    target network evaluates it, which removes the max operator's overestimation. Without
    ``double``, a* = argmax_a Q_T(s', a) (the original DQN target). ``next_masks`` (B, A)
    bool restricts a* to the actions the safety shield allows in s' (what the shielded
    greedy policy would do there). ``horizons`` (B,) are the steps of n-step transitions
    (h = 1 where None).
    """
    with torch.no_grad():
        next_q = target(next_obs)
        pick = online(next_obs) if double else next_q
        if next_masks is not None:
            pick = pick.masked_fill(~next_masks, -torch.inf)
        best = pick.argmax(dim=1, keepdim=True)
        discount = gamma if horizons is None else torch.pow(gamma, horizons)
        return rewards + discount * (1.0 - dones) * next_q.gather(1, best).squeeze(1)


def td_update(online, target, optimizer, batch, gamma, double, max_grad_norm):
    """One gradient step on a minibatch (:class:`Batch`); returns (TD loss, mean Q)."""
    y = td_target(online, target, batch.rewards, batch.next_obs, batch.dones, gamma, double,
                  batch.next_masks, batch.horizons)
    q = online(batch.obs).gather(1, batch.actions[:, None]).squeeze(1)
    # Huber loss: less sensitive to the large completion bonus and collision penalty.
    loss = F.smooth_l1_loss(q, y)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(online.parameters(), max_grad_norm)
    optimizer.step()
    return float(loss.detach()), float(q.detach().mean())


def make_envs(config):
    """The training environments: the compiled batch, or any Gymnasium env id."""
    if config.env_id:
        envs = gym.make_vec(config.env_id, num_envs=config.num_envs, vectorization_mode='sync',
                            vector_kwargs={'autoreset_mode': gym.vector.AutoresetMode.SAME_STEP})
    else:
        envs = gym.make_vec(ENV_IDS[config.scenario], num_envs=config.num_envs,
                            vectorization_mode='vector_entry_point',
                            observation=config.observation,
                            shield_params=ShieldParams() if config.shield else None,
                            reward_params=RewardParams(
                                collision_penalty=config.collision_penalty),
                            observation_params=ObservationParams(
                                oncoming_last=config.oncoming_last))
    if not isinstance(envs.single_observation_space, gym.spaces.Box):
        raise ValueError(f'{config.env_id}: the observation space must be a Box, got '
                         f'{envs.single_observation_space}')
    if not isinstance(envs.single_action_space, gym.spaces.Discrete):
        raise ValueError(f'{config.env_id}: the action space must be Discrete, got '
                         f'{envs.single_action_space}')
    return envs


def evaluate_generic(policy, env_id, n_episodes, seed_base=EVAL_SEED_BASE):
    """Mean greedy return of ``policy`` over ``n_episodes`` of any Gymnasium env."""
    env = gym.make(env_id)
    returns = []
    for k in range(n_episodes):
        obs, _ = env.reset(seed=seed_base + k)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(int(policy.act(obs[None])[0]))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return {'episodes': n_episodes, 'mean_return': float(np.mean(returns))}


class _StopRequest:
    """Turns SIGINT/SIGTERM into a flag the loop checks, so that it can save first."""

    def __init__(self):
        self.requested = False
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.requested:                       # a second Ctrl-C stops at once
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc):
        for sig, handler in self._old.items():
            signal.signal(sig, handler)


def _save_run(path, step, online, target, optimizer, buffer, envs, obs, rng, extra,
              nstep=None):
    """Write a resumable checkpoint folder (atomically: a temp folder renamed at the end)."""
    tmp = path.with_name(path.name + '.tmp')
    tmp.mkdir(parents=True, exist_ok=True)
    torch.save({'online': online.state_dict(), 'target': target.state_dict(),
                'optimizer': optimizer.state_dict(), 'torch_rng': torch.get_rng_state()},
               tmp / 'learner.pt')
    np.savez(tmp / 'buffer.npz', **buffer.state(), **(nstep.state() if nstep else {}))
    arrays = {'obs': obs}
    core = getattr(envs.unwrapped, 'core', None)
    if core is not None:
        arrays.update({f'env_{k}': v for k, v in core.get_state().items()})
    np.savez(tmp / 'envs.npz', **arrays)
    state = {'step': step, 'rng': rng.bit_generator.state, **extra}
    (tmp / 'state.json').write_text(json.dumps(state, default=float))
    if path.exists():
        old = path.with_name(path.name + '.old')
        path.replace(old)
        tmp.replace(path)
        for f in old.iterdir():
            f.unlink()
        old.rmdir()
    else:
        tmp.replace(path)


def train(config):
    """Run (or resume) one training run; returns the best evaluation figures."""
    out = pathlib.Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(config.torch_threads)
    torch.manual_seed(config.seed)
    rng = np.random.default_rng(config.seed)
    envs = make_envs(config)
    obs_shape = envs.single_observation_space.shape
    spec = NetworkSpec(obs_shape, int(envs.single_action_space.n), config.hidden_units,
                       config.hidden_layers, config.dueling)
    online, target = QNetwork(spec), QNetwork(spec)
    target.load_state_dict(online.state_dict())
    # The fused Adam kernel: one call per step instead of a dozen per parameter tensor.
    optimizer = torch.optim.Adam(online.parameters(), lr=config.learning_rate, fused=True)
    shielded = config.shield
    buffer = ReplayBuffer(config.buffer_size, obs_shape,
                          int(envs.single_action_space.n) if shielded else None,
                          multi_step=config.n_step > 1)
    nstep = (NStepAccumulator(config.n_step, config.gamma, config.num_envs, obs_shape)
             if config.n_step > 1 else None)
    seeds = train_seeds(config.seed, config.num_envs)
    obs, _ = envs.reset(seed=seeds)
    step, best_key, best, last_eval, updates, syncs = 0, None, None, {}, 0, 0
    resume_dir = out / 'checkpoint'
    if (resume_dir / 'state.json').exists():
        state, obs = _load_run(resume_dir, online, target, optimizer, buffer, envs, rng, nstep)
        step, updates, syncs = state['step'], state['updates'], state['syncs']
        best_key = tuple(state['best_key']) if state.get('best_key') is not None else None
        best, last_eval = state.get('best'), state.get('last_eval') or {}
        print(f'highway-train: resumed {out} at step {step:,}')
    (out / 'config.yaml').write_text(yaml.safe_dump(config.as_dict(), sort_keys=False))
    log_path = out / 'progress.csv'
    columns = ['step', 'wall_s', 'charts/episodic_return', 'charts/episodic_speed_mps',
               'eval/completion_pct', 'eval/collision_pct', 'eval/mean_speed_mps',
               'eval/mean_return', 'losses/td_loss', 'losses/q_values', 'charts/epsilon',
               'charts/sps']
    new_log = not log_path.exists() or step == 0
    log_file = open(log_path, 'w' if new_log else 'a', newline='')
    log = csv.DictWriter(log_file, fieldnames=columns)
    if new_log:
        log.writeheader()
    writer = _tensorboard(out)
    policy = Policy(online)                # numpy copy of the online network, for acting
    recent_returns, recent_speeds, losses, qs = [], [], [], []
    start, start_step = time.perf_counter(), step
    bar = _progress(config, step)
    next_eval = (step // config.eval_every + 1) * config.eval_every
    next_ckpt = (step // config.checkpoint_every + 1) * config.checkpoint_every
    n = config.num_envs
    valid = envs.unwrapped.action_mask() if shielded else None
    with _StopRequest() as stop:
        while step < config.total_steps and not stop.requested:
            # 1. Act epsilon-greedily on every environment.
            epsilon = epsilon_at(step, config)
            actions = epsilon_greedy(policy.q_values(obs), epsilon, rng, valid)
            # 2. Step; a finished episode's last observation comes in info (same-step reset).
            next_obs, rewards, terminated, truncated, info = envs.step(actions)
            real_next = next_obs
            if '_final_obs' in info and np.any(info['_final_obs']):
                real_next = next_obs.copy()
                mask = info['_final_obs']
                real_next[mask] = np.stack(list(info['final_obs'][mask]))
            next_masks = None
            if shielded:
                # The shield's mask of each next state, for the masked target: the state the
                # next action is chosen in, or the last state of an episode that ended.
                valid = envs.unwrapped.action_mask()
                next_masks = valid.copy()
                if 'final_action_mask' in info:
                    done = info['_final_obs']
                    next_masks[done] = info['final_action_mask'][done]
            # Truncation (the time limit) is not a terminal state: it bootstraps.
            if nstep is None:
                buffer.add(obs, actions, rewards * config.reward_scale, real_next, terminated,
                           next_masks)
            else:
                done = nstep.push(obs, actions, rewards * config.reward_scale, real_next,
                                  terminated, terminated | truncated, next_masks)
                if done is not None:
                    buffer.add(*done)
            obs = next_obs
            step += n
            if 'episode' in info:
                mask = info['_episode']
                recent_returns += list(np.asarray(info['episode']['r'])[mask])
                if 'v' in info['episode']:
                    recent_speeds += list(np.asarray(info['episode']['v'])[mask])
            # 3. Learn: one TD update per train_every env steps, target sync periodically.
            if step >= config.learning_starts:
                for group in optimizer.param_groups:
                    group['lr'] = learning_rate_at(step, config)
                while updates < (step - config.learning_starts) // config.train_every + 1:
                    batch = buffer.sample(config.batch_size, rng)
                    loss, q_mean = td_update(online, target, optimizer, batch, config.gamma,
                                             config.double, config.max_grad_norm)
                    losses.append(loss)
                    qs.append(q_mean)
                    updates += 1
                    policy.sync()          # act (and evaluate) with the current weights
                if step // config.target_update_steps > syncs:
                    target.load_state_dict(online.state_dict())
                    syncs = step // config.target_update_steps
            # 4. Evaluate, log, checkpoint.
            if step >= next_eval or step >= config.total_steps:
                next_eval += config.eval_every
                result = _evaluate(policy, config)
                last_eval = result
                key = selection_key(result)
                if best_key is None or key > best_key:
                    best_key, best = key, dict(result, step=step)
                    save_checkpoint(out / 'best.safetensors', online,
                                    {'config': config.as_dict(), 'eval': best})
                elapsed = time.perf_counter() - start
                row = {'step': step, 'wall_s': round(elapsed, 2),
                       'charts/episodic_return': _mean(recent_returns),
                       'charts/episodic_speed_mps': _mean(recent_speeds),
                       'eval/completion_pct': result.get('completion_pct'),
                       'eval/collision_pct': result.get('collision_pct'),
                       'eval/mean_speed_mps': result.get('mean_speed_mps'),
                       'eval/mean_return': result.get('mean_return'),
                       'losses/td_loss': _mean(losses), 'losses/q_values': _mean(qs),
                       'charts/epsilon': epsilon,
                       'charts/sps': round((step - start_step) / max(elapsed, 1e-9), 1)}
                log.writerow(row)
                log_file.flush()
                if writer is not None:
                    for key_name, value in row.items():
                        if key_name != 'step' and value is not None:
                            writer.add_scalar(key_name, value, step)
                recent_returns, recent_speeds, losses, qs = [], [], [], []
                if bar is not None:
                    bar.set_postfix(_postfix(result, row['charts/sps']))
            if step >= next_ckpt:
                next_ckpt += config.checkpoint_every
                _save_run(resume_dir, step, online, target, optimizer, buffer, envs, obs, rng,
                          {'best_key': best_key, 'best': best, 'last_eval': last_eval,
                           'updates': updates, 'syncs': syncs}, nstep)
            if bar is not None:
                bar.update(n)
        _save_run(resume_dir, step, online, target, optimizer, buffer, envs, obs, rng,
                  {'best_key': best_key, 'best': best, 'last_eval': last_eval,
                   'updates': updates, 'syncs': syncs}, nstep)
    save_checkpoint(out / 'final.safetensors', online,
                    {'config': config.as_dict(), 'eval': dict(last_eval, step=step)})
    if bar is not None:
        bar.close()
    log_file.close()
    if writer is not None:
        writer.close()
    if stop.requested:
        print(f'highway-train: stopped at step {step:,}; resume with the same command')
    return best


def _load_run(path, online, target, optimizer, buffer, envs, rng, nstep=None):
    learner = torch.load(path / 'learner.pt', weights_only=True)
    online.load_state_dict(learner['online'])
    target.load_state_dict(learner['target'])
    optimizer.load_state_dict(learner['optimizer'])
    torch.set_rng_state(learner['torch_rng'])
    with np.load(path / 'buffer.npz') as data:
        arrays = {k: data[k] for k in data.files}
    buffer.load_state(arrays)
    if nstep is not None:
        if 'nstep_t' not in arrays:
            raise ValueError(f'{path}: checkpoint of a one-step run; resume it with '
                             'the n_step it was trained with')
        nstep.load_state(arrays)
    with np.load(path / 'envs.npz') as data:
        obs = data['obs']
        core = getattr(envs.unwrapped, 'core', None)
        if core is not None:
            core.set_state({k[4:]: data[k] for k in data.files if k.startswith('env_')})
    state = json.loads((path / 'state.json').read_text())
    rng.bit_generator.state = state['rng']
    return state, obs


def _evaluate(policy, config):
    if config.env_id:
        return evaluate_generic(policy, config.env_id, config.eval_episodes)
    result, _ = evaluate_policy(policy, config.scenario, config.observation,
                                config.eval_episodes,
                                shield_params=ShieldParams() if config.shield else None,
                                observation_params=ObservationParams(
                                    oncoming_last=config.oncoming_last))
    return result.as_dict()


def _mean(values):
    return round(float(np.mean(values)), 4) if values else None


def _postfix(result, sps):
    if 'completion_pct' in result:
        return {'done%': f"{result['completion_pct']:.0f}",
                'crash%': f"{result['collision_pct']:.0f}",
                'v': f"{result['mean_speed_mps']:.1f}", 'sps': f'{sps:,.0f}'}
    return {'return': f"{result['mean_return']:.1f}", 'sps': f'{sps:,.0f}'}


def _progress(config, step):
    if not config.progress:
        return None
    from tqdm import tqdm

    return tqdm(total=config.total_steps, initial=step, unit='step', unit_scale=True,
                dynamic_ncols=True, desc=pathlib.Path(config.out_dir).name)


def _tensorboard(out):
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:                      # tensorboard not installed: CSV only
        return None
    return SummaryWriter(str(out / 'tb'))


def config_from_args(argv=None, prog='highway-train'):
    """Build a :class:`TrainConfig` from the command line (and an optional YAML file)."""
    parser = argparse.ArgumentParser(prog=prog, description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--config', type=pathlib.Path,
                        help='YAML file of TrainConfig fields (command-line flags win)')
    parser.add_argument('--preset', choices=sorted(PRESETS), default='paper',
                        help='named overrides applied before --config and the flags: '
                             + '; '.join(f'{k}: {v or "Table II"}' for k, v in PRESETS.items()))
    for f in dataclasses.fields(TrainConfig):
        flag = '--' + f.name.replace('_', '-')
        kind = type(f.default)
        if kind is bool:
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=None,
                                help=f"{f.metadata['help']} (default: {f.default})")
        else:
            parser.add_argument(flag, type=kind, default=None,
                                help=f"{f.metadata['help']} (default: {f.default!r})")
    args = parser.parse_args(argv)
    values = dict(PRESETS[args.preset])
    if args.config is not None:
        loaded = yaml.safe_load(args.config.read_text()) or {}
        known = {f.name for f in dataclasses.fields(TrainConfig)}
        unknown = sorted(set(loaded) - known)
        if unknown:
            parser.error(f'{args.config}: unknown TrainConfig fields {unknown}')
        values.update(loaded)
    values.update({k: v for k, v in vars(args).items()
                   if v is not None and k not in ('config', 'preset')})
    try:
        return TrainConfig(**values)
    except (TypeError, ValueError) as exc:
        parser.error(str(exc))


def main(argv=None):
    """Entry point of ``highway-train``."""
    config = config_from_args(argv)
    best = train(config)
    print(f'highway-train: best evaluation {json.dumps(best)}')
    print(f'highway-train: policy in {pathlib.Path(config.out_dir) / "best.safetensors"}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
