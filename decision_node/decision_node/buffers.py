"""Replay: the preallocated ring buffer of transitions and the n-step accumulator.

The trainer stores every vector step here (:func:`store`) and samples uniform minibatches
(:class:`Batch`) for the TD update. Both buffers can save and restore their arrays, so that a
resumed run samples exactly what an uninterrupted one would.
"""

from typing import NamedTuple

import numpy as np
import torch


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

    def to(self, device):
        """The batch on a torch ``device`` (itself where it is there already)."""
        if device.type == 'cpu':
            return self
        return Batch(*(None if t is None else t.to(device) for t in self))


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


def store(buffer, nstep, obs, actions, rewards, next_obs, terminated, truncated,
          next_masks=None, timeout_terminal=False):
    """Add one vector step to ``buffer``: directly, or through ``nstep`` (n-step returns).

    ``next_obs`` are the real next states (the last state of an episode that ended), and
    ``next_masks`` the shield's masks there (or None). Only ``terminated`` ends the bootstrap:
    truncation (the time limit) is not a terminal state of the task, so its target bootstraps;
    with ``timeout_terminal`` (an observation that shows the time left, for which the time
    limit is part of the state) truncation ends it too.
    """
    if timeout_terminal:
        terminated = terminated | truncated
    if nstep is None:
        buffer.add(obs, actions, rewards, next_obs, terminated, next_masks)
        return
    done = nstep.push(obs, actions, rewards, next_obs, terminated, terminated | truncated,
                      next_masks)
    if done is not None:
        buffer.add(*done)
