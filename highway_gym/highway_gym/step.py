"""One decision step of a batch, compiled: target, plan, control, simulate, reward.

The fused kernel of :class:`~highway_gym.envs.HighwayCore` (see ``highway_gym.envs`` for the
sequence it implements).
"""

import numpy as np

from controller_node.longitudinal import eq10_accel, front_vehicle
from highway_common.jit import kernel, parallel_kernel, prange
from highway_common.path import eval_quintic
from highway_common.world import (EGO_LENGTH, EGO_VX, EGO_X, EGO_Y, VEH_LENGTH, VEH_VX, VEH_X,
                                  VEH_Y, EpisodeStatus)
from planner_node.quintic import solve_quintic
from sim_node.simulator import step_env

from .reward import reward_env


@kernel
def _decision_env(b, coeffs, actions, keep_action, d_max, lane_w, v_max, ego, veh, present, px0,
                  plen, py0, pc, step_count, n_lanes, goal_x, traffic_lanes, order, target_x,
                  target_y, planner_args, ctrl_args, idm_args, mobil_args, scen_args, reward_args,
                  out_status, out_terminated, out_truncated, out_infeasible, out_accel, out_reward,
                  out_terms, ep_return, ep_speed_sum):
    """The decision step of environment ``b`` (``coeffs``: scratch of 6)."""
    half_corridor = 0.5 * lane_w + ctrl_args[5]
    # 1. Decode the action (eqs. 6, 7) and plan a path to its target point.
    a = actions[b]
    out_infeasible[b] = False
    if a != keep_action:
        lane = a // d_max
        d = a % d_max + 1
        x0, y0, v = ego[b, EGO_X], ego[b, EGO_Y], ego[b, EGO_VX]
        y_target = (lane + 0.5) * lane_w
        _, dy, ddy = eval_quintic(x0, px0[b], plen[b], py0[b], pc[b])
        length, ok = 0.0, False
        if lane < n_lanes[b]:
            length, ok = solve_quintic(x0, y0, dy, ddy, x0 + v * d, y_target, v,
                                       planner_args, coeffs)
        if ok:
            px0[b] = x0
            plen[b] = length
            py0[b] = y0
            pc[b, :] = coeffs
            target_x[b] = x0 + length
            target_y[b] = y0 + coeffs.sum()
        else:
            out_infeasible[b] = True      # rejected: the current path is kept
    # 2. Longitudinal control (eq. 10) towards the car ahead in the current/target lane.
    gap, v_front = front_vehicle(ego[b, EGO_X], ego[b, EGO_Y], target_y[b],
                                 ego[b, EGO_LENGTH], half_corridor, veh[b, :, VEH_X],
                                 veh[b, :, VEH_Y], veh[b, :, VEH_VX], veh[b, :, VEH_LENGTH],
                                 present[b])
    acc = eq10_accel(ego[b, EGO_VX], v_max, gap, v_front, ctrl_args)
    out_accel[b] = acc
    # 3. Simulate 0.2 s, then the reward (eqs. 11-13) of the new state.
    status = step_env(b, acc, ego, veh, present, px0, plen, py0, pc, step_count, n_lanes,
                      goal_x, traffic_lanes, order, idm_args, mobil_args, scen_args)
    out_status[b] = status
    crashed = status == EpisodeStatus.COLLISION or status == EpisodeStatus.OFF_ROAD
    completed = status == EpisodeStatus.COMPLETED
    out_terminated[b] = completed or crashed
    out_truncated[b] = status == EpisodeStatus.TIMEOUT
    out_reward[b] = reward_env(b, ego, veh, present, v_max, lane_w, completed, crashed,
                               reward_args, out_terms)
    ep_return[b] += out_reward[b]
    ep_speed_sum[b] += ego[b, EGO_VX]


@kernel
def decision_step(actions, keep_action, d_max, lane_w, v_max, ego, veh, present, px0, plen, py0,
                  pc, step_count, n_lanes, goal_x, traffic_lanes, order, target_x, target_y,
                  planner_args, ctrl_args, idm_args, mobil_args, scen_args, reward_args,
                  out_status, out_terminated, out_truncated, out_infeasible, out_accel, out_reward,
                  out_terms, ep_return, ep_speed_sum):
    """One decision step of every environment: target, plan, control, simulate, reward.

    A target in a lane the episode's road lacks is infeasible (the current path is kept).
    Returns the number of actions out of range (then nothing was stepped).
    """
    for b in range(ego.shape[0]):
        if actions[b] < 0 or actions[b] > keep_action:
            return 1
    coeffs = np.empty(6)
    for b in range(ego.shape[0]):
        _decision_env(b, coeffs, actions, keep_action, d_max, lane_w, v_max, ego, veh, present,
                      px0, plen, py0, pc, step_count, n_lanes, goal_x, traffic_lanes, order,
                      target_x, target_y, planner_args, ctrl_args, idm_args, mobil_args, scen_args,
                      reward_args, out_status, out_terminated, out_truncated, out_infeasible,
                      out_accel, out_reward, out_terms, ep_return, ep_speed_sum)
    return 0


@parallel_kernel
def decision_step_parallel(actions, keep_action, d_max, lane_w, v_max, ego, veh, present, px0,
                           plen, py0, pc, step_count, n_lanes, goal_x, traffic_lanes, order,
                           target_x, target_y, planner_args, ctrl_args, idm_args, mobil_args,
                           scen_args, reward_args, out_status, out_terminated, out_truncated,
                           out_infeasible, out_accel, out_reward, out_terms, ep_return,
                           ep_speed_sum):
    """:func:`decision_step` with the environments spread over the cores (large batches).

    Every environment is computed exactly as in the serial kernel (they share nothing), so
    the results are the same bit for bit.
    """
    for b in range(ego.shape[0]):
        if actions[b] < 0 or actions[b] > keep_action:
            return 1
    for b in prange(ego.shape[0]):
        coeffs = np.empty(6)
        _decision_env(b, coeffs, actions, keep_action, d_max, lane_w, v_max, ego, veh, present,
                      px0, plen, py0, pc, step_count, n_lanes, goal_x, traffic_lanes, order,
                      target_x, target_y, planner_args, ctrl_args, idm_args, mobil_args, scen_args,
                      reward_args, out_status, out_terminated, out_truncated, out_infeasible,
                      out_accel, out_reward, out_terms, ep_return, ep_speed_sum)
    return 0


def _as_actions(actions, num_envs):
    """Actions as an int64 array of shape (num_envs,); integral floats are accepted."""
    acts = np.asarray(actions)
    if acts.size != num_envs:
        raise ValueError(f'expected {num_envs} actions, got shape {acts.shape}')
    acts = acts.reshape(num_envs)
    if not np.issubdtype(acts.dtype, np.integer):
        if not np.issubdtype(acts.dtype, np.number) or np.any(acts != np.round(acts)):
            raise ValueError(f'actions must be integers, got {actions!r}')
    return acts.astype(np.int64)


