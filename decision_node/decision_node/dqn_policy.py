"""``dqn_policy``: the DQN decision maker as a node.

Per tick (matched by stamp): ``ego/odometry``, ``traffic/objects`` and ``sim/episode`` in,
``decision/target`` out. The node rebuilds the world of one environment from the messages and
encodes it with the training code (``observations.observe``), so the policy sees exactly what
it saw in training. The keep action republishes the current target: the end of the path being
followed, i.e. the last pose of the ``planning/trajectory`` of the previous tick (at step 0 of
an episode, the end of the initial straight path). In lockstep mode the node waits for that
path before it decides, so the graph reproduces the in-process episode. Interfaces:
``docs/interfaces.md``.
"""

import json
from dataclasses import replace

import torch
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry, Path
from planner_node.quintic import QuinticPath
from planner_node.ros_common import (QOS, MessageError, TickSync, declare_dataclass,
                                     declare_value, ego_of_odometry, main_of, ns_of_stamp,
                                     path_of_msg, target_msg)
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from sim_node.ros_messages import episode_of_msg, vehicles_of_cloud, world_of
from sim_node.scenario import ScenarioParams, get_scenario
from sim_node.simulator import EpisodeStatus

from .actions import ActionCodec
from .agent import CheckpointError
from .evaluate import best_shipped, load_policy
from .observations import ObservationParams, observe

DT_NS = 200_000_000


class DqnPolicyNode(Node):
    """The decision maker as a node; see the module docstring."""

    def __init__(self):
        super().__init__('dqn_policy')
        # 1. Parameters.
        name = declare_value(self, 'scenario.name', 'oncoming',
                             'Base scenario, overtake or oncoming; the other scenario.* '
                             'parameters override its fields.')
        self.scenario = declare_dataclass(self, ScenarioParams, 'scenario', get_scenario(name),
                                          skip=('name',))
        policy_name = declare_value(self, 'policy', '',
                                    'Shipped policy name (e.g. oncoming-full) or checkpoint '
                                    'path; empty: the best shipped policy of the scenario.')
        self.lockstep = declare_value(self, 'lockstep', True,
                                      "Wait for the previous tick's path before deciding "
                                      '(exact reproduction); false: use the latest path.')
        log_path = declare_value(self, 'decision_log', '',
                                 'Append one JSON line per decision (stamp, episode, step, '
                                 'action, target) to this file; empty: off.')
        self.log = open(log_path, 'a') if log_path else None    # noqa: SIM115 (node-long)
        d_max = declare_value(self, 'd_max', 5, 'D_max of eq. 5: distance factors 1..d_max.')
        policy_name = policy_name or best_shipped(self.scenario.name)
        torch.set_num_threads(1)          # one small forward pass per tick
        try:
            self.policy, _, kind = load_policy(policy_name)
        except CheckpointError as exc:
            raise ValueError(f'policy: {exc}') from None
        base_obs = replace(ObservationParams(), kind=kind or 'full')
        self.obs_params = declare_dataclass(self, ObservationParams, 'observation', base_obs,
                                            skip=('kind',))
        self.codec = ActionCodec(self.scenario.n_lanes, d_max)
        if self.policy.spec.n_actions != self.codec.n_actions:
            raise ValueError(f'policy {policy_name!r} has {self.policy.spec.n_actions} actions, '
                             f'the codec {self.codec.n_actions}')
        expected = self.obs_params.shape(self.scenario.n_vehicles, self.scenario.n_lanes)
        if tuple(self.policy.spec.obs_shape) != tuple(expected):
            raise ValueError(f'policy {policy_name!r} takes observations of shape '
                             f'{tuple(self.policy.spec.obs_shape)}, the scenario gives '
                             f'{tuple(expected)}')
        self.get_logger().info(f'policy {policy_name} ({self.obs_params.kind} observation)')
        # 2. State: the current target (end of the path being followed).
        self.current_target = None
        self.path_ends = {}             # stamp -> end point of the planner's path of that tick
        self.pending = None
        self.last_stamp = -1
        self.last_msg = None
        self.last_action = None
        # 3. Topics.
        self.sync = TickSync(('odometry', 'objects', 'episode'))
        self.pub_target = self.create_publisher(PointStamped, 'decision/target', QOS)
        self.create_subscription(Odometry, 'ego/odometry',
                                 lambda m: self.on_msg('odometry', m, m.header.stamp), QOS)
        self.create_subscription(PointCloud2, 'traffic/objects',
                                 lambda m: self.on_msg('objects', m, m.header.stamp), QOS)
        self.create_subscription(DiagnosticStatus, 'sim/episode', self.on_episode, QOS)
        self.create_subscription(Path, 'planning/trajectory', self.on_path, QOS)

    # -- inputs -------------------------------------------------------------------------

    def on_episode(self, msg):
        """sim/episode has no header: its stamp is a value."""
        stamp = next((kv.value for kv in msg.values if kv.key == 'stamp_ns'), None)
        try:
            self.on_msg('episode', msg, int(stamp))
        except (TypeError, ValueError):
            self.get_logger().warn('rejected sim/episode: no integer stamp_ns value',
                                   throttle_duration_sec=1.0)

    def on_msg(self, topic, msg, stamp):
        """Collect a tick's messages; decide when the tick is complete."""
        stamp = stamp if isinstance(stamp, int) else ns_of_stamp(stamp)
        tick = self.sync.add(topic, stamp, msg)
        if tick is not None:
            self.on_tick(stamp, tick)

    def on_path(self, msg):
        """Remember where the planner's path of each tick ends; resume a deferred tick."""
        try:
            _, end_x, end_y = path_of_msg(msg)
        except MessageError as exc:
            self.get_logger().warn(f'rejected: {exc}', throttle_duration_sec=1.0)
            return
        stamp = ns_of_stamp(msg.header.stamp)
        self.path_ends[stamp] = (end_x, end_y)
        for old in [s for s in self.path_ends if s < stamp - 4 * DT_NS]:
            del self.path_ends[old]
        if self.pending is not None and self.pending[0] - DT_NS == stamp:
            stamp_k, tick = self.pending
            self.pending = None
            self.on_tick(stamp_k, tick)

    # -- the tick -----------------------------------------------------------------------

    def on_tick(self, stamp, tick):
        """1. validate, 2. current target, 3. observe and act, 4. publish the target."""
        if stamp == self.last_stamp and self.last_msg is not None:
            self.pub_target.publish(self.last_msg)        # the tick was sent again
            return
        if stamp < self.last_stamp:
            self.get_logger().warn('time went backwards; tick ignored', throttle_duration_sec=1.0)
            return
        s = self.scenario
        try:
            episode = episode_of_msg(tick['episode'])
            if episode['status'] != EpisodeStatus.RUNNING:
                return
            ego = ego_of_odometry(tick['odometry'])
            vehicles, present = vehicles_of_cloud(tick['objects'], s.n_vehicles)
        except MessageError as exc:
            self.get_logger().warn(f'rejected tick: {exc}', throttle_duration_sec=1.0)
            return
        if episode['step'] == 0:
            start = QuinticPath.straight(ego[0], ego[1])
            self.current_target = (start.end_x_m[0], start.end_y_m[0])
        elif self.lockstep:
            previous = self.path_ends.get(stamp - DT_NS)
            if previous is None:
                self.pending = (stamp, tick)              # decided when that path arrives
                return
            self.current_target = previous
        elif self.path_ends:
            self.current_target = self.path_ends[max(self.path_ends)]
        if self.current_target is None:
            return                                        # joined mid-episode, no path yet
        world = world_of(ego, vehicles, present, self.current_target, s.vehicle_length_m,
                         s.vehicle_width_m, episode['step'])
        obs = observe(world, self.obs_params, s.n_lanes, s.lane_width_m, s.ego_lane)
        action = int(self.policy.act(obs)[0])
        if action == self.codec.keep_action:
            target = self.current_target
        else:
            x_t, y_t, _ = self.codec.target(action, ego[0], ego[2], s.lane_width_m)
            target = (float(x_t), float(y_t))
        self.last_stamp, self.last_action = stamp, action
        self.last_msg = target_msg(stamp, *target)
        self.pub_target.publish(self.last_msg)
        if self.log is not None:
            self.log.write(json.dumps({'stamp_ns': stamp, 'episode': episode['episode'],
                                       'step': episode['step'], 'action': action,
                                       'target': target}) + '\n')
            self.log.flush()

    def destroy_node(self):
        """Close the decision log, then destroy the node."""
        if self.log is not None:
            self.log.close()
        super().destroy_node()


def main(args=None):
    """Entry point of ``dqn_policy``."""
    raise SystemExit(main_of(DqnPolicyNode, args))


if __name__ == '__main__':
    main()
