"""``dqn_policy``: the DQN decision maker as a node.

Per tick (matched by stamp): ``ego/odometry``, ``traffic/objects`` and ``sim/episode`` in,
``decision/target`` out. The node rebuilds the world of one environment from the messages and
encodes it with the training code (``observations.observe``), so the policy sees exactly what
it saw in training. The current target (in the observation's ego block, and what the keep
action republishes) is the end of the path the ego follows, which the simulator reports in
``sim/episode`` (``path_end_x_m``, ``path_end_y_m``), so the decision never waits for the
planner. With the safety shield on (``shield.enabled``, the default) the greedy choice is
restricted to the actions whose trajectory stays clear of the predicted traffic
(``highway_gym.shield``); the shield needs the path being followed, which the node takes from
``planning/trajectory`` (the path of the previous tick, waiting at most ``path_wait_s`` for
it). Interfaces: ``docs/interfaces.md``.
"""

import json
import math

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
import torch

from highway_common.path import QuinticPath
from highway_common.world import NO_GOAL, VEH_COLUMNS, EpisodeStatus
from highway_gym.actions import ActionCodec
from highway_gym.observations import POLICY_FIELDS, ObservationParams, observe
from highway_gym.shield import Shield, ShieldParams
from highway_ros.conversions import MessageBounds, MessageError, ego_of_odometry, target_msg
from highway_ros.health import Health
from highway_ros.parameters import declare_dataclass, declare_scenario, declare_value
from highway_ros.qos import QOS
from highway_ros.runtime import main_of
from highway_ros.ticks import TickInputs, answered_before
from highway_ros.timers import cancel_timer, steady_timer
from highway_ros.traffic import episode_of_msg, vehicles_of_cloud, world_of

from .agent import CheckpointError
from .evaluation import env_options, observation_params_of, policy_config
from .registry import best_shipped, load_policy

MAX_OBSERVATION = 1e6
"""Observations are normalised (O(1)); beyond this the world messages are not plausible."""


class DqnPolicyNode(TickInputs, Node):
    """The decision maker as a node; see the module docstring."""

    def __init__(self):
        super().__init__('dqn_policy')
        # 1. Parameters.
        self.scenario = declare_scenario(self)
        policy_name = declare_value(self, 'policy', '',
                                    'Shipped policy name (e.g. oncoming-full) or checkpoint '
                                    'path; empty: the best shipped policy of the scenario '
                                    '(trained with the shield when the shield is on).')
        log_path = declare_value(self, 'decision_log', '',
                                 'Append one JSON line per decision (stamp, episode, step, '
                                 'action, target) to this file; empty: off.')
        self.log = open(log_path, 'a') if log_path else None    # noqa: SIM115 (node-long)
        d_max = declare_value(self, 'd_max', 5, 'D_max of eq. 5: distance factors 1..d_max.')
        self.shield_params = declare_dataclass(self, ShieldParams, 'shield')
        self.path_wait_s = declare_value(self, 'path_wait_s', 0.02,
                                         'With the shield: wait this long [s, wall] for the '
                                         "previous tick's path, then use the latest one.")
        self.stale_ticks = declare_value(self, 'stale_after_ticks', 2,
                                         'An observation older than this many ticks of sim '
                                         'time is stale: no new target from it.')
        # 2. The core: the policy and its observation, the action codec, the shield.
        self.setup_policy(policy_name or best_shipped(self.scenario.name,
                                                      shield=self.shield_params.enabled), d_max)
        self.warm_up()
        head = ('' if self.policy.safety is None or self.shield
                else f', safety head of the policy on (threshold {self.policy.safety[1]})')
        self.get_logger().info('safety shield ' + ('on' if self.shield else 'off') + head)
        # 3. State (the last answer, for a repeated tick).
        self.last_stamp = -1
        self.last_msg = None
        self.use_sim_time = self.get_parameter('use_sim_time').value
        self.paths = {}                # stamp -> (path, end point) of planning/trajectory
        self.pending = None            # (stamp, tick) waiting for the previous tick's path
        self.wait_timer = None
        self.masked = 0
        self.health = Health(self)
        # 4. Topics: each message is checked and decoded when it arrives (highway_ros.ticks).
        bounds = MessageBounds.for_scenario(self.scenario)
        n = self.scenario.n_vehicles
        self.pub_target = self.create_publisher(PointStamped, 'decision/target', QOS)
        self.subscribe_ticks({
            'odometry': (Odometry, 'ego/odometry', lambda m: ego_of_odometry(m, bounds)),
            'objects': (PointCloud2, 'traffic/objects',
                        lambda m: vehicles_of_cloud(m, n, bounds, self.scenario.lane_width_m)),
            'episode': (DiagnosticStatus, 'sim/episode', decode_episode),
        })
        if self.shield is not None:
            self.create_subscription(Path, 'planning/trajectory', self.on_path, QOS)

    def setup_policy(self, policy_name, d_max):
        """Load the policy; declare its observation's parameters; build the codec and shield.

        Raises ValueError when the policy cannot be loaded or does not fit the scenario.
        """
        torch.set_num_threads(1)          # one small forward pass per tick
        try:
            self.policy, _, kind = load_policy(policy_name)
        except CheckpointError as exc:
            raise ValueError(f'policy: {exc}') from None
        # The kind and the list order are the policy's (what its network learned).
        base_obs = observation_params_of(self.policy, kind or 'full')
        self.obs_params = declare_dataclass(self, ObservationParams, 'observation', base_obs,
                                            skip=POLICY_FIELDS)
        s = self.scenario
        self.obs_params = self.obs_params.resolved(s.n_vehicles, s.max_lanes)
        self.codec = ActionCodec(self.obs_params.lane_capacity, d_max)
        # The shield's rollout plans and predicts with what the policy was trained with.
        trained = env_options(policy_config(self.policy))
        self.shield = (Shield(self.scenario, trained['planner_params'],
                              shield_params=self.shield_params, d_max=d_max,
                              idm_params=trained['idm_params'],
                              lane_capacity=self.codec.n_lanes)
                       if self.shield_params.enabled else None)
        if self.policy.spec.n_actions != self.codec.n_actions:
            raise ValueError(f'policy {policy_name!r} has {self.policy.spec.n_actions} actions, '
                             f'the codec {self.codec.n_actions}')
        expected = self.obs_params.shape(s.n_vehicles, s.max_lanes)
        if tuple(self.policy.spec.obs_shape) != tuple(expected):
            raise ValueError(f'policy {policy_name!r} takes observations of shape '
                             f'{tuple(self.policy.spec.obs_shape)}, the scenario gives '
                             f'{tuple(expected)}')
        order = ', oncoming cars listed last' if self.obs_params.oncoming_last else ''
        if self.obs_params.kind != 'grid' and self.obs_params.list_layout == 'lanes':
            order += ', slots per lane'
        self.get_logger().info(f'policy {policy_name} ({self.obs_params.kind} observation'
                               f'{order})')

    def warm_up(self):
        """Run the policy and the shield once, so that no tick waits for numba or torch."""
        s = self.scenario
        world = world_of((0.0, 1.75, 30.0, 0.0), np.zeros((s.n_vehicles, VEH_COLUMNS)),
                         np.zeros(s.n_vehicles, bool), (1.0, 1.75), s.vehicle_length_m,
                         s.vehicle_width_m, n_lanes=s.max_lanes)
        self.policy.act(observe(world, self.obs_params, s.max_lanes, s.lane_width_m,
                                s.ego_lane, time_limit=(s.max_steps, s.dt_s)))
        if self.shield is not None:
            self.shield.mask(world, QuinticPath.straight(0.0, 1.75))

    # -- inputs -------------------------------------------------------------------------

    def on_path(self, msg):
        """Keep the recent paths (the shield rolls the actions out from the current one)."""
        stamp = self.receive_path(msg)
        if (stamp is not None and self.pending is not None
                and self.pending[0] - self.window.dt_ns == stamp):
            self.resume()

    def resume(self):
        """Decide the tick that waited for its path (the path came, or the wait is over)."""
        self.wait_timer = cancel_timer(self, self.wait_timer)
        if self.pending is not None:
            stamp, tick = self.pending
            self.pending = None
            self.on_tick(stamp, tick, waited=True)

    # -- the tick -----------------------------------------------------------------------

    def on_tick(self, stamp, tick, waited=False):
        """1. validate, 2. shield, 3. observe and act, 4. publish."""
        if answered_before(self, stamp, self.pub_target):
            return
        if self.pending is not None and self.pending[0] < stamp:
            self.resume()                                 # a newer tick: stop waiting
        # 1. Take the inputs and validate them; a stale tick gets no target. The current
        #    target is the end of the path the ego follows.
        if self.is_stale(stamp):
            return
        inputs = self.read_tick(tick)
        if inputs is None:
            return
        episode, ego, current, world = inputs
        # 2. The shield's mask on the path being followed (wait for that path if need be).
        valid = None
        if self.shield is not None:
            path = self.shield_path(stamp, episode['step'], ego, current, waited)
            if path is None:
                self.wait_for_path(stamp, tick)           # decided when the path comes
                return
            valid = self.shield.mask(world, path)
        # 3. Observe and act (the greedy action within the mask).
        decided = self.act(world, valid)
        if decided is None:
            return
        greedy, action = decided
        # 4. Report and publish.
        self.masked += action != greedy
        self.health.values['shield_overrides'] = self.masked
        if not waited:
            self.health.set(0, 'ok')
        self.health.ticks += 1
        self.health.values['last_action'] = action
        self.publish_target(stamp, episode, ego, current, action, greedy)

    def is_stale(self, stamp):
        """Whether the tick is older than ``stale_after_ticks`` of sim time (then reported).

        Sim time (use_sim_time) is the latest /clock; without it there is no common clock and
        no tick is stale.
        """
        now = self.get_clock().now().nanoseconds if self.use_sim_time else 0
        if now and now - stamp > self.stale_ticks * self.window.dt_ns:
            self.health.set(1, f'observation stale (> {self.stale_ticks} ticks): no target')
            self.health.values['stale_ticks'] = self.health.values.get('stale_ticks', 0) + 1
            return True
        return False

    def read_tick(self, tick):
        """A tick's inputs (validated when they arrived): (episode, ego, current target, world).

        None when the episode is not running.
        """
        s = self.scenario
        episode, ego = tick['episode'], tick['odometry']
        if episode['status'] != EpisodeStatus.RUNNING:
            return None
        vehicles, present = tick['objects']
        current = (episode['path_end_x_m'], episode['path_end_y_m'])
        lanes = episode.get('n_lanes', s.max_lanes)
        goal = episode.get('goal_x_m', NO_GOAL)
        if (not isinstance(lanes, int) or not 1 <= lanes <= s.max_lanes
                or not isinstance(goal, (int, float)) or np.isnan(goal)):
            self.health.reject(f'sim/episode: n_lanes {lanes!r} or goal_x_m {goal!r} is not a '
                               f'road of this scenario (1..{s.max_lanes} lanes); no target')
            return None
        world = world_of(ego, vehicles, present, current, s.vehicle_length_m,
                         s.vehicle_width_m, episode['step'], n_lanes=lanes, goal_x_m=goal)
        return episode, ego, current, world

    def shield_path(self, stamp, step, ego, current, waited):
        """The path the ego follows at this tick, for the shield; None: wait for it first.

        That is the path of the previous tick when it ends at the current target. After the
        wait (``waited``) the latest received path that ends there stands in (or a straight
        path at the ego), and the node reports it.
        """
        if step == 0:
            return QuinticPath.straight(ego[0], ego[1])   # as the simulator's reset
        previous = self.paths.get(stamp - self.window.dt_ns)
        if previous is not None and previous[1] == current:
            return previous[0]
        if not waited:
            return None
        ends = [v for k, v in sorted(self.paths.items()) if v[1] == current]
        self.health.set(1, 'the path of the previous tick is missing; shield on the latest '
                           'matching one')
        return ends[-1][0] if ends else QuinticPath.straight(ego[0], ego[1])

    def wait_for_path(self, stamp, tick):
        """Keep the tick until the previous tick's path comes, at most ``path_wait_s``."""
        self.pending = (stamp, tick)
        self.wait_timer = steady_timer(self, self.path_wait_s, self.resume)

    def act(self, world, valid):
        """(greedy action, action taken within ``valid``) for a world; None: inputs absurd."""
        s = self.scenario
        obs = observe(world, self.obs_params, s.max_lanes, s.lane_width_m, s.ego_lane,
                      time_limit=(s.max_steps, s.dt_s))
        if not np.all(np.abs(obs) < MAX_OBSERVATION):
            # Finite but absurd inputs (positions of 1e300 m) would make the Q-values NaN.
            self.health.reject(f'observation out of range (|value| >= {MAX_OBSERVATION:g}); '
                               'no target')
            return None
        greedy = int(self.policy.act(obs)[0])
        action = greedy if valid is None else int(self.policy.act(obs, valid=valid)[0])
        return greedy, action

    def publish_target(self, stamp, episode, ego, current, action, greedy):
        """Publish the target point of ``action`` (keep: the current one); log the decision."""
        if action == self.codec.keep_action:
            target = current
        else:
            x_t, y_t, _ = self.codec.target(action, ego[0], ego[2], self.scenario.lane_width_m)
            target = (float(x_t), float(y_t))
        self.last_stamp = stamp
        self.last_msg = target_msg(stamp, *target)
        self.pub_target.publish(self.last_msg)
        if self.log is not None:
            self.log.write(json.dumps({'stamp_ns': stamp, 'episode': episode['episode'],
                                       'step': episode['step'], 'action': action,
                                       'greedy': greedy, 'target': target}) + '\n')
            self.log.flush()

    def destroy_node(self):
        """Close the decision log, then destroy the node."""
        if self.log is not None:
            self.log.close()
        super().destroy_node()


def decode_episode(msg):
    """The values of a ``sim/episode`` message, with a finite current target, or raise."""
    episode = episode_of_msg(msg)
    try:
        current = (float(episode['path_end_x_m']), float(episode['path_end_y_m']))
    except KeyError as exc:
        raise MessageError(f'sim/episode: value {exc.args[0]!r} is missing') from None
    except (TypeError, ValueError):
        raise MessageError('sim/episode: path_end_x_m/path_end_y_m are not numbers') from None
    if not all(math.isfinite(v) for v in current):
        raise MessageError('sim/episode: path_end_x_m/path_end_y_m are not finite')
    episode['path_end_x_m'], episode['path_end_y_m'] = current
    return episode


def main(args=None):
    """Entry point of ``dqn_policy``."""
    raise SystemExit(main_of(DqnPolicyNode, args))


if __name__ == '__main__':
    main()
