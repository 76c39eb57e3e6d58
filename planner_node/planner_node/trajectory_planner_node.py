"""``trajectory_planner``: the quintic QP planner as a node.

Per tick (matched by stamp): ``decision/target``, ``ego/odometry`` and ``sim/episode`` in,
``planning/trajectory`` out. A target equal to the end of the current path keeps the path
(the keep action); any other target is planned from the ego's lateral state on the current
path, with OSQP (default) or the closed-form solver of the same QP; an infeasible target is
rejected and the current path republished. Interfaces: ``docs/interfaces.md``.
"""

from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from nav_msgs.msg import Odometry, Path
import numpy as np
from rclpy.node import Node

from highway_common.path import QuinticPath, eval_quintic
from highway_common.world import EpisodeStatus
from highway_ros.conversions import MessageBounds, ego_of_odometry, path_msg, target_of_msg
from highway_ros.health import Health
from highway_ros.parameters import declare_dataclass, declare_scenario, declare_value
from highway_ros.qos import QOS
from highway_ros.runtime import main_of
from highway_ros.ticks import TickInputs, answered_before
from highway_ros.traffic import episode_of_msg

from .osqp_planner import OsqpQuinticPlanner
from .quintic import PlannerParams, solve_quintic


class TrajectoryPlannerNode(TickInputs, Node):
    """The planner as a node; see the module docstring."""

    def __init__(self):
        super().__init__('trajectory_planner')
        # 1. Parameters.
        self.params = declare_dataclass(self, PlannerParams, 'planner')
        self.scenario = declare_scenario(self)          # the road: plausible inputs, the tick
        self.solver = declare_value(self, 'solver', 'osqp',
                                    'osqp (the QP solved by OSQP) or closed_form (the same QP '
                                    'solved analytically, as in training).')
        self.n_samples = declare_value(self, 'path_samples', 11,
                                       'Poses per published path (>= 6).')
        if self.solver not in ('osqp', 'closed_form'):
            raise ValueError(f"solver must be 'osqp' or 'closed_form', got {self.solver!r}")
        if self.n_samples < 6:
            raise ValueError(f'path_samples must be >= 6, got {self.n_samples}')
        # 2. The core.
        self.osqp = OsqpQuinticPlanner(self.params) if self.solver == 'osqp' else None
        self.args = self.params.kernel_args()
        self.infeasible = 0
        self.warm_up()
        self.infeasible = 0
        self.path = None
        self.last_stamp = -1
        self.last_msg = None
        self.health = Health(self)
        # 3. Topics: each message is checked and decoded when it arrives (highway_ros.ticks).
        bounds = MessageBounds.for_scenario(self.scenario)
        self.pub_path = self.create_publisher(Path, 'planning/trajectory', QOS)
        self.subscribe_ticks({
            'target': (PointStamped, 'decision/target', lambda m: target_of_msg(m, bounds)),
            'odometry': (Odometry, 'ego/odometry', lambda m: ego_of_odometry(m, bounds)),
            'episode': (DiagnosticStatus, 'sim/episode', episode_of_msg),
        })

    def warm_up(self):
        """Run every compiled function once, so that no tick waits for numba to load it."""
        for target_x in (60.0, 1.0):                   # a feasible and a too-short target
            self.path = QuinticPath.straight(0.0, 1.75)
            self.plan(0.0, 1.75, 30.0, target_x, 5.25)
        path_msg(0, self.path, self.n_samples)

    def on_tick(self, stamp, tick):
        """1. take the inputs, 2. reset on a new episode, 3. keep or plan, 4. publish."""
        if answered_before(self, stamp, self.pub_path):
            return
        # 1. The inputs (validated when they arrived); nothing to plan on a last tick.
        if tick['episode']['status'] != EpisodeStatus.RUNNING:
            return
        x, y, vx, vy = tick['odometry']
        tx, ty = tick['target']
        step = tick['episode']['step']
        rejoined = False
        if step == 0 or self.path is None:
            self.path = QuinticPath.straight(x, y)
            # Started (or restarted) in the middle of an episode: the ego may be moving
            # sideways; plan from its odometry rather than from a straight path.
            rejoined = step > 0
        end_x, end_y = self.path.end_x_m[0], self.path.end_y_m[0]
        if tx != end_x or ty != end_y:
            slope = (vy / vx, 0.0) if rejoined and vx > 0 else None
            self.plan(x, y, vx, tx, ty, slope)
        self.last_stamp = stamp
        self.health.ticks += 1
        self.health.values['infeasible'] = self.infeasible
        self.last_msg = path_msg(stamp, self.path, self.n_samples, self.last_msg)
        self.pub_path.publish(self.last_msg)

    def plan(self, x, y, vx, tx, ty, slope=None):
        """Replace the path by a plan to (tx, ty) from the ego's state, if feasible.

        The lateral state (dy/dx, d2y/dx2) is the current path's at x, or ``slope``.
        """
        p = self.path
        if slope is None:
            _, dy, ddy = eval_quintic(x, p.x0_m[0], p.length_m[0], p.y0_m[0], p.coeffs[0])
        else:
            dy, ddy = slope
        if self.osqp is not None:
            result = self.osqp.plan(x, y, dy, ddy, tx, ty, vx)
            feasible, new_path = result.feasible, result.path
        else:
            coeffs = np.empty(6)
            length, feasible = solve_quintic(x, y, dy, ddy, tx, ty, vx, self.args, coeffs)
            new_path = QuinticPath([x], [length], [y], [coeffs]) if feasible else None
        if feasible and np.all(np.isfinite(new_path.coeffs)):
            self.path = new_path
        else:
            self.infeasible += 1
            self.get_logger().debug(f'target ({tx:.1f}, {ty:.2f}) infeasible; path kept')


def main(args=None):
    """Entry point of ``trajectory_planner``."""
    raise SystemExit(main_of(TrajectoryPlannerNode, args))


if __name__ == '__main__':
    main()
