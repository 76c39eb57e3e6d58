"""The simulator node without ROS: its parameters, the answers it accepts, its records.

The node (``highway_sim_node``) converts messages and keeps the clock; what it decides about a
path from the planner, what it records at the end of an episode and the summary it writes at
the end of the run are these functions of plain values.
"""

import numpy as np

from highway_common.world import EGO_X, EGO_Y

TEST_SEED_BASE = 2_000_000_000
"""Default seed: the first test seed of ``highway-evaluate``, so runs compare with it."""

PARAMETERS = (
    ('episodes', 1, 'Episodes to run, then exit (0: run until stopped).'),
    ('seed', TEST_SEED_BASE, 'Episode i of the run is episode 0 of seed seed + i (the protocol '
     'of highway-evaluate).'),
    ('clock_mode', 'lockstep', 'lockstep: wait for the command of each tick; realtime: advance '
     'on a wall timer.'),
    ('realtime_factor', 1.0, 'Speed of the realtime mode relative to wall time.'),
    ('tick_timeout_s', 2.0, 'Lockstep: repeat a tick not answered in this time [s].'),
    ('start_timeout_s', 60.0, 'Wait at most this long for the graph to connect before the first '
     'tick [s].'),
    ('min_subscribers', 3, 'Start once ego/odometry and sim/episode have this many matched '
     'subscribers (decision, planner, controller), traffic/objects one fewer (no planner).'),
    ('path_grace_s', 0.05, 'Lockstep: after the command of a tick, wait this long [s, wall] for '
     'its path, then keep the current path (the planner is down).'),
    ('publish_markers', True, 'Publish viz/markers every tick.'),
    ('start_file', '', 'Also wait for this file before the first tick (a recorder creates it '
     'once it is matched); empty: no.'),
    ('start_ack_file', '', 'Hold the first tick (published again every tick_timeout_s / 4) '
     'until this file exists (a recorder creates it once it has a message of every topic), at '
     'most start_timeout_s; empty: no.'),
    ('summary_path', '', 'Write the run summary (JSON) here at the end.'),
    ('filmstrip_path', '', 'Write a filmstrip PNG of the first episode here.'),
)
"""The node's own parameters, (name, default, description); each is kept as an attribute."""

MAX_PATH_OFFSET_M = 0.5
"""A path must pass this close to the ego's lateral position at its x [m]."""

DT_NS = 200_000_000
"""Length of one tick in nanoseconds (0.2 s, the decision period)."""

MAX_ACCEL_MPS2 = 30.0
"""Commands beyond this magnitude are not physical and are rejected [m/s^2]."""


def path_leaves_road(path, params):
    """Whether a path (batch of one) is not finite or leaves the road somewhere.

    The ego follows its path exactly, so a path must stay within half a lane of the road's
    edges (``params`` is the ``ScenarioParams``) at 32 samples along it.
    """
    _, y = path.sample(32)
    low, high = -0.5 * params.lane_width_m, (params.max_lanes + 0.5) * params.lane_width_m
    return not np.all(np.isfinite(path.coeffs)) or np.any(y < low) or np.any(y > high)


def path_offset_m(path, ego):
    """Lateral distance [m] of a path (batch of one) from the ego (a row of ``WorldState.ego``)."""
    y_ego, _, _ = path.evaluate(np.array([ego[EGO_X]]))
    return abs(float(np.ravel(y_ego)[0]) - ego[EGO_Y])


class TickAnswers:
    """The answers (path, command) the simulator holds for the tick it published.

    Only the tick just published is answered. An answer to the tick before it is a node's
    late repeat of what it sent already (the tick was published again): ignored, not
    counted. Anything else (the future, the past, off the tick grid) is rejected on
    ``health``. Of two answers of one topic and stamp the first is kept and a different
    second one counted as a duplicate.
    """

    def __init__(self, health, dt_ns):
        self.health = health
        self.dt_ns = dt_ns
        self.paths = {}                  # stamp -> (QuinticPath, end point)
        self.commands = {}               # stamp -> acceleration [m/s^2]
        self.commands_first = set()      # stamps whose command came before their path

    def is_current(self, topic, stamp_ns, current_ns):
        """Whether ``stamp_ns`` answers the tick ``current_ns`` (None: before the first)."""
        if current_ns is not None and stamp_ns == current_ns:
            return True
        if current_ns is None or stamp_ns != current_ns - self.dt_ns:
            self.health.reject(f'{topic}: stamp {stamp_ns} ns is not the current tick '
                               f'({current_ns} ns)')
        return False

    def take(self, topic, held, stamp_ns, value, same=lambda a, b: a == b):
        """Hold ``value`` as the answer of ``held`` (paths or commands); False if one was."""
        if stamp_ns in held:
            if not same(held[stamp_ns], value):
                self.health.count('duplicates', f'{topic}: a second, different message '
                                  f'stamped {stamp_ns} ns was ignored (the first one is kept)')
            return False
        held[stamp_ns] = value
        return True

    def forget_command(self, stamp_ns):
        """Forget the command of a tick (it is asked for again)."""
        self.commands.pop(stamp_ns, None)
        self.commands_first.discard(stamp_ns)

    def clear(self):
        """Forget the answers of the tick that ends."""
        self.paths.clear()
        self.commands.clear()
        self.commands_first.clear()


def same_path(a, b):
    """Whether two received paths, (QuinticPath, end point) each, are the same message's."""
    return a[1] == b[1] and bool(np.array_equal(a[0].coeffs, b[0].coeffs))


def episode_result(episode, seed, status_name, state, speed_sum, missed_steps):
    """The record of a finished episode of environment 0 of ``state`` (a ``WorldState``).

    ``speed_sum`` is the sum of the ego's speed over the steps [m/s]; ``missed_steps`` the
    steps that had no path from the planner.
    """
    steps = int(state.step[0])
    return {'episode': episode, 'seed': seed, 'status': status_name, 'steps': steps,
            'mean_speed_mps': speed_sum / max(steps, 1), 'x_m': float(state.ego[0, EGO_X]),
            'missed_path_steps': missed_steps, 'final_ego': state.ego[0].tolist(),
            'final_vehicles': state.vehicles[0].tolist()}


def summarize(results, wall_s, sim_s, latencies_s):
    """Run summary: counts and percentages of the episodes, speed, real-time factor."""
    n = len(results)

    def pct(status):
        return 100.0 * sum(r['status'] == status for r in results) / max(n, 1)

    lat = np.asarray(latencies_s) * 1e3
    return {'episodes': n, 'completion_pct': pct('completed'),
            'collision_pct': pct('collision') + pct('off_road'), 'timeout_pct': pct('timeout'),
            'mean_speed_mps': float(np.mean([r['mean_speed_mps'] for r in results])) if n
            else 0.0,
            'wall_s': wall_s, 'sim_s': sim_s,
            'realtime_factor': sim_s / wall_s if wall_s > 0 else float('inf'),
            'tick_latency_ms': {'p50': float(np.percentile(lat, 50)) if lat.size else None,
                                'p99': float(np.percentile(lat, 99)) if lat.size else None},
            'results': results}
