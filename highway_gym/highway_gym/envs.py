"""Gymnasium environments: simulator, planner, controller, observation and reward composed.

One decision step (0.2 s) of the in-process mode does what one tick of the node graph does:

1. decode the actions to target points (eqs. 5-7); the keep action keeps the current path;
2. plan a quintic from the ego's lateral state to each new target (the QP of
   ``planner_node.quintic``, solved in closed form for the whole batch); an infeasible target
   is rejected and the current path kept (``info['infeasible']``);
3. the longitudinal controller (eq. 10) commands the ego's acceleration;
4. the simulator advances, then reward and observations are computed.

:class:`HighwayVecEnv` steps ``num_envs`` environments as one numpy batch and resets finished
ones in the same step (Gymnasium's ``SAME_STEP`` autoreset: the last observation of a finished
episode is in ``info['final_obs']``, masked by ``info['_final_obs']``). :class:`HighwayEnv` is a
batch of one with the single-environment API.

``action_mask()`` returns the safety shield's mask of the current state
(:mod:`highway_gym.shield`, not in the paper): which actions have a trajectory that stays
clear of the predicted cars; ``action_masks()`` is the same mask under the name that
sb3-contrib's ``MaskablePPO`` calls. With ``shield_params`` given, :class:`HighwayVecEnv` also
puts the mask of each finished episode's last state in ``info['final_action_mask']``.

The environment truncates at the scenario's ``max_steps`` (status ``TIMEOUT``); the specs carry
it as ``max_episode_steps``, so ``gymnasium.make``'s ``TimeLimit`` fires on that same step.
``render_mode='human'`` shows the frames in a window (:mod:`highway_gym.viewer`, pygame).
"""

from dataclasses import replace

import gymnasium as gym
from gymnasium.vector import AutoresetMode
import numpy as np

from controller_node.longitudinal import ControllerParams
from highway_common.scenarios import get_scenario
from highway_common.world import EGO_VX
from planner_node.quintic import PlannerParams
from sim_node.idm import IDMParams
from sim_node.mobil import MobilParams
from sim_node.render import render_frame
from sim_node.simulator import HighwaySim

from .actions import ActionCodec
from .observations import ObservationParams, observe
from .reward import REWARD_TERMS, RewardParams
from .shield import Shield, ShieldParams
from .step import _as_actions, decision_step, decision_step_parallel
from .viewer import Viewer

PARALLEL_MIN_ENVS = 512
"""Batches of at least this many environments step on every core (the same results)."""


class HighwayCore:
    """The composed batch of environments without any Gymnasium API around it."""

    def __init__(self, num_envs=1, scenario='overtake', observation='full',
                 scenario_params=None, planner_params=PlannerParams(),
                 controller_params=ControllerParams(), observation_params=None,
                 reward_params=RewardParams(), d_max=5, shield_params=None,
                 idm_params=IDMParams(), mobil_params=MobilParams(), config_seeds=(),
                 fewer_lanes_ok=False):
        self.scenario = scenario_params if scenario_params is not None else get_scenario(scenario)
        s = self.scenario
        # ``observation`` names the kind; ``observation_params`` may tune the other fields.
        self.obs_params = replace(observation_params or ObservationParams(),
                                  kind=observation).resolved(s.n_vehicles, s.max_lanes)
        if self.obs_params.lane_capacity < s.max_lanes and not fewer_lanes_ok:
            raise ValueError(f'ObservationParams.lane_capacity={self.obs_params.lane_capacity} '
                             f"is below the scenario's {s.max_lanes} lanes (a policy could "
                             'neither see nor reach the others)')
        self.planner_params = planner_params
        self.controller_params = controller_params
        self.reward_params = reward_params
        self.codec = ActionCodec(self.obs_params.lane_capacity, d_max)
        self.sim = HighwaySim(s, num_envs, idm_params, mobil_params, config_seeds)
        self.num_envs = num_envs
        self.obs_shape = self.obs_params.shape(s.n_vehicles, s.max_lanes)
        self.ep_return = np.zeros(num_envs)
        self.ep_speed_sum = np.zeros(num_envs)
        self._obs_order = np.tile(np.arange(s.n_vehicles, dtype=np.int64), (num_envs, 1))
        self._args = (planner_params.kernel_args(), controller_params.kernel_args(),
                      self.sim._idm_args, self.sim._mobil_args, self.sim._scen_args,
                      reward_params.kernel_args())
        # The shield is built on first use; ``shield_params`` marks it as part of the run.
        self.shield_params = shield_params
        self._shield = None

    @property
    def shield(self):
        """The safety :class:`~highway_gym.shield.Shield` of this batch.

        Its parameters are ``shield_params``, or the defaults when none were given.
        """
        if self._shield is None:
            self._shield = Shield(self.scenario, self.planner_params, self.controller_params,
                                  self.shield_params or ShieldParams(), self.codec.d_max,
                                  self.sim.idm_params, self.codec.n_lanes)
        return self._shield

    def action_mask(self, indices=None):
        """Safe actions of the current state, bool (B, n_actions) or (len(indices), ...)."""
        world, path = self.sim.world(), self.sim.path
        if indices is not None:
            world, path = world.take(indices), path.take(indices)
        return self.shield.mask(world, path)

    def observe(self, indices=None):
        """Observations of the current state, float32 (B, *obs_shape) or (len(indices), ...)."""
        s = self.scenario
        world = self.sim.world()
        order = self._obs_order                  # the last step's list order: cheap to sort
        if indices is not None:
            world, order = world.take(indices), None
        return observe(world, self.obs_params, s.max_lanes, s.lane_width_m, s.ego_lane,
                       time_limit=(s.max_steps, s.dt_s),
                       parallel=world.batch_size >= PARALLEL_MIN_ENVS, order=order)

    def reset(self, indices=None, seeds=None):
        """Start new episodes in ``indices`` (default all), optionally re-seeded."""
        indices = np.arange(self.num_envs) if indices is None else np.asarray(indices)
        self.sim.reset(indices, seeds)
        self.ep_return[indices] = 0.0
        self.ep_speed_sum[indices] = 0.0

    def step(self, actions):
        """One decision step of every environment.

        Returns ``(reward, terminated, truncated, info)`` with (B,) arrays; info holds
        ``status``, ``infeasible`` (the target was rejected and the current path kept),
        ``accel_mps2``, the reward terms and ``speed_mps``. Nothing is reset and nothing
        observed here: the caller observes after resetting finished environments.
        """
        acts = np.asarray(actions)
        if acts.dtype != np.int64 or acts.shape != (self.num_envs,):
            acts = _as_actions(actions, self.num_envs)
        sim, s, b = self.sim, self.scenario, self.num_envs
        status = np.empty(b, dtype=np.int8)
        terminated = np.empty(b, dtype=np.bool_)
        truncated = np.empty(b, dtype=np.bool_)
        infeasible = np.empty(b, dtype=np.bool_)
        accel = np.empty(b)
        reward = np.empty(b)
        terms = np.empty((b, len(REWARD_TERMS)))
        st = sim.state
        kernel = decision_step_parallel if b >= PARALLEL_MIN_ENVS else decision_step
        bad = kernel(acts, self.codec.keep_action, self.codec.d_max, s.lane_width_m,
                             s.v_max_mps, *sim.kernel_args(), st.target_x_m, st.target_y_m,
                             *self._args, status, terminated, truncated, infeasible, accel,
                             reward, terms, self.ep_return, self.ep_speed_sum)
        if bad:
            raise ValueError(f'actions must be in [0, {self.codec.n_actions}), got {actions!r}')
        sim.status = status.copy()     # info keeps its own array across resets
        info = {'status': status, 'infeasible': infeasible, 'accel_mps2': accel,
                'speed_mps': st.ego[:, EGO_VX].copy()}
        for k, name in enumerate(REWARD_TERMS):
            info[name] = terms[:, k]
        return reward, terminated, truncated, info

    def get_state(self):
        """Every array of the batch's state, to save and restore a run exactly.

        The arrays are the live ones: save or copy them before stepping again.
        """
        sim, st, path = self.sim, self.sim.state, self.sim.path
        return {'ego': st.ego, 'vehicles': st.vehicles, 'present': st.present,
                'target_x_m': st.target_x_m, 'target_y_m': st.target_y_m, 'step': st.step,
                'path_x0_m': path.x0_m, 'path_length_m': path.length_m, 'path_y0_m': path.y0_m,
                'path_coeffs': path.coeffs, 'seeds': sim.seeds, 'episodes': sim.episodes,
                'status': sim.status, 'ep_return': self.ep_return,
                'ep_speed_sum': self.ep_speed_sum, 'n_lanes': st.n_lanes,
                'goal_x_m': st.goal_x_m, 'traffic_lanes': sim.traffic_lanes}

    def set_state(self, state):
        """Restore :meth:`get_state` output in place (names and shapes must match).

        A state saved before episodes had their own roads lacks ``n_lanes``, ``goal_x_m`` and
        ``traffic_lanes``; those keep this batch's (a fixed scenario's) values.
        """
        for name, array in self.get_state().items():
            if name not in state and name in ('n_lanes', 'goal_x_m', 'traffic_lanes'):
                continue
            value = np.asarray(state[name])
            if value.shape != array.shape:
                raise ValueError(f'state {name!r} has shape {value.shape}, expected '
                                 f'{array.shape}')
            array[...] = value

    def episode_stats(self, indices):
        """Return (return, length, mean speed m/s) of the episodes in ``indices`` so far."""
        length = self.sim.state.step[indices]
        return (self.ep_return[indices].copy(), length.copy(),
                self.ep_speed_sum[indices] / np.maximum(length, 1))

    def render(self, index=0, **kwargs):
        """RGB frame (H, W, 3) uint8 of environment ``index``."""
        return render_frame(self.sim.world(), self.scenario, self.sim.path, index, **kwargs)


def _spaces(core):
    obs_space = gym.spaces.Box(-np.inf, np.inf, shape=core.obs_shape, dtype=np.float32)
    return obs_space, gym.spaces.Discrete(core.codec.n_actions)


class HighwayEnv(gym.Env):
    """One highway environment (``highway_dqn/Overtake-v0``, ``highway_dqn/Oncoming-v0``).

    ``scenario``: 'overtake' or 'oncoming'; ``observation``: 'full', 'limited' or 'grid';
    ``scenario_overrides``: ScenarioParams fields to change. Other keyword arguments go to
    :class:`HighwayCore`.
    """

    metadata = {'render_modes': ['human', 'rgb_array'], 'render_fps': 5}

    def __init__(self, scenario='overtake', observation='full', render_mode=None,
                 scenario_overrides=None, **kwargs):
        if render_mode not in (None, 'human', 'rgb_array'):
            raise ValueError("render_mode must be None, 'human' or 'rgb_array', got "
                             f'{render_mode!r}')
        if scenario_overrides:
            kwargs['scenario_params'] = get_scenario(scenario, **scenario_overrides)
        self.core = HighwayCore(1, scenario, observation, **kwargs)
        self.observation_space, self.action_space = _spaces(self.core)
        self.render_mode = render_mode
        self._viewer = (Viewer(f'highway_dqn: {self.core.scenario.name}',
                               self.metadata['render_fps']) if render_mode == 'human' else None)

    @property
    def max_episode_steps(self):
        """Decision steps after which the environment truncates an episode."""
        return self.core.scenario.max_steps

    def reset(self, *, seed=None, options=None):
        """Start an episode; ``seed`` re-seeds this environment's generator."""
        super().reset(seed=seed)
        self.core.reset([0], [seed])
        if self.render_mode == 'human':
            self.render()
        return self.core.observe()[0], {}

    def step(self, action):
        """One decision step (0.2 s)."""
        reward, terminated, truncated, info = self.core.step(np.array([int(action)]))
        obs = self.core.observe()
        info = {k: v[0].item() for k, v in info.items()}
        if terminated[0] or truncated[0]:
            ret, length, speed = self.core.episode_stats([0])
            info['episode'] = {'r': ret[0], 'l': int(length[0]), 'v': speed[0]}
        if self.render_mode == 'human':
            self.render()
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), info

    def action_mask(self):
        """Safe actions of the current state, bool (n_actions,) (see :mod:`.shield`)."""
        return self.core.action_mask()[0]

    def action_masks(self):
        """:meth:`action_mask` under sb3-contrib's name (``MaskablePPO`` calls it each step)."""
        return self.action_mask()

    def render(self):
        """RGB frame of the road, the cars and the planned path.

        In ``render_mode='human'`` the frame goes to the window instead and None is returned.
        """
        frame = self.core.render(0)
        if self._viewer is None:
            return frame
        self._viewer.show(frame)
        return None

    def close(self):
        """Close the window of ``render_mode='human'``, if one is open."""
        if self._viewer is not None:
            self._viewer.close()


class HighwayVecEnv(gym.vector.VectorEnv):
    """``num_envs`` highway environments stepped as one numpy batch (same-step autoreset)."""

    metadata = {'render_modes': ['rgb_array'], 'render_fps': 5,
                'autoreset_mode': AutoresetMode.SAME_STEP}

    def __init__(self, num_envs=1, scenario='overtake', observation='full', render_mode=None,
                 scenario_overrides=None, max_episode_steps=None, **kwargs):
        if scenario_overrides:
            kwargs['scenario_params'] = get_scenario(scenario, **scenario_overrides)
        self.core = HighwayCore(num_envs, scenario, observation, **kwargs)
        # make_vec passes the spec's max_episode_steps; no TimeLimit wraps a vector entry point,
        # so the batch's own limit (the scenario's) is the one that truncates.
        own = self.core.scenario.max_steps
        if max_episode_steps is not None and max_episode_steps < own:
            raise ValueError(f'max_episode_steps={max_episode_steps} is shorter than the '
                             f"scenario's limit of {own} steps (max_duration_s / dt_s), which "
                             f'is what ends the episodes: pass max_episode_steps={own} (or None) '
                             'with this scenario, or shorten its max_duration_s')
        self.num_envs = num_envs
        self.single_observation_space, self.single_action_space = _spaces(self.core)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space,
                                                              num_envs)
        self.action_space = gym.spaces.MultiDiscrete(
            np.full(num_envs, self.core.codec.n_actions))
        self.render_mode = render_mode

    def reset(self, *, seed=None, options=None):
        """Reset every environment; an int ``seed`` seeds env i with ``seed + i``."""
        if seed is None:
            seeds = None
        elif np.isscalar(seed):
            seeds = [int(seed) + i for i in range(self.num_envs)]
        else:
            seeds = list(seed)
        self.core.reset(None, seeds)
        return self.core.observe(), {}

    def step(self, actions):
        """Step all environments; finished ones restart in the same call."""
        reward, terminated, truncated, info = self.core.step(np.asarray(actions))
        done = terminated | truncated
        if done.any():
            idx = np.flatnonzero(done)
            ret, length, speed = self.core.episode_stats(idx)
            final_obs = np.zeros((self.num_envs, *self.core.obs_shape), dtype=np.float32)
            final_obs[idx] = self.core.observe(idx)
            info['final_obs'] = final_obs
            info['_final_obs'] = done
            ep = {k: np.zeros(self.num_envs) for k in ('r', 'l', 'v')}
            ep['r'][idx], ep['l'][idx], ep['v'][idx] = ret, length, speed
            info['episode'] = ep
            info['_episode'] = done
            if self.core.shield_params is not None:
                # The mask of the last state, for a target that bootstraps from final_obs.
                mask = np.ones((self.num_envs, self.core.codec.n_actions), dtype=np.bool_)
                mask[idx] = self.core.action_mask(idx)
                info['final_action_mask'] = mask
            self.core.reset(idx)
        return self.core.observe(), reward, terminated, truncated, info

    def action_mask(self):
        """Safe actions of the current state of every environment, bool (B, n_actions)."""
        return self.core.action_mask()

    def action_masks(self):
        """:meth:`action_mask` under sb3-contrib's name, bool (B, n_actions)."""
        return self.action_mask()

    def render(self):
        """RGB frame of the first environment."""
        return self.core.render(0)
