"""Hunt for the safety shield's gaps: random and adversarial drivers that only take safe actions.

The shield (``highway_gym.shield``) claims that an agent which only ever takes the actions it
allows does not collide. No trained policy is needed to test that: each driver below picks
among the allowed actions by its own rule, on the test episodes (seed 2,000,000,000 + k, as
``highway-evaluate``), and every collision or departure from the road it meets is a gap in
the shield's model of the traffic (docs/traffic.md, "What the shield assumes").

Drivers (each random draw comes from its own generator per (draw seed, episode), so an
episode's drive does not depend on the batch: ``--first-episode K --episodes 1`` replays it):

- ``uniform``: any allowed action, uniformly at random;
- ``changer``: as uniform, with the keep action's weight times 0.2, so the ego keeps
  changing its target and reverses lane changes half-way;
- ``aggressive``: the leftmost allowed lane at the shortest distance factor;
- ``oscillate``: the leftmost and the rightmost allowed target, in turn, every step.

Prints one row per driver and draw seed (episodes, done %, collisions, the colliding
episodes) and exits with status 1 when ``--strict`` is given and any drive collided;
``--no-shield`` drives the same rules with every action allowed, the control that shows
what the shield removes.
``--trace N`` with ``--episodes 1`` prints the last N steps of that episode: the ego, the
action, how many actions were allowed, the first predicted conflict of each, and the cars
within 80 m. About 2-3 minutes per 10,000 `mixed` episodes and driver on one core.
"""

import argparse
from collections import deque
import json
import pathlib
import sys
import time

import numpy as np

from decision_node.evaluation import TEST_SEED_BASE
from decision_node.scenario_flags import read_scenario_config
from highway_common.scenarios import SCENARIOS
from highway_common.world import (EGO_VX, EGO_VY, EGO_X, EGO_Y, VEH_TARGET_Y, VEH_VX, VEH_X,
                                  VEH_Y, EpisodeStatus)
from highway_gym.envs import HighwayVecEnv
from highway_gym.shield import ShieldParams

DRIVERS = ('uniform', 'changer', 'aggressive', 'oscillate')
BAD = (EpisodeStatus.COLLISION, EpisodeStatus.OFF_ROAD)


class Driver:
    """Picks an allowed action per environment by the rule ``name``, from per-episode draws."""

    def __init__(self, name, draw_seed, episodes, codec):
        self.name = name
        self.rngs = [np.random.default_rng([draw_seed, int(k)]) for k in episodes]
        lane, d, keep = codec.decode(np.arange(codec.n_actions))
        self.lane, self.d, self.keep = lane, d, keep
        self.step = 0

    def __call__(self, mask):
        """Actions (B,) among the allowed ones of ``mask`` (B, n_actions)."""
        self.step += 1
        u = np.stack([r.random(mask.shape[1]) for r in self.rngs])
        if self.name == 'uniform':
            w = u
        elif self.name == 'changer':
            w = u * np.where(self.keep, 0.2, 1.0)
        elif self.name == 'aggressive':
            w = 10.0 * (self.lane + 2) - self.d + 0.5 * u
        else:
            side = 1.0 if self.step % 2 else -1.0
            w = np.where(self.keep, -1e9, side * 10.0 * (self.lane + 2)) + u
        return np.where(mask, w, -np.inf).argmax(axis=1)


def make_env(n, scenario, overrides, shield=True):
    """A batch of ``n`` environments of ``scenario``, with the shield (or every action allowed)."""
    return HighwayVecEnv(n, scenario, 'full', scenario_overrides=overrides,
                         shield_params=ShieldParams(enabled=shield), fewer_lanes_ok=True)


def drive_episodes(scenario, episodes, driver_name, draw_seed, overrides=None, shield=True):
    """(status, length) arrays of test episodes ``episodes`` driven side by side."""
    ks = np.asarray(episodes)
    env = make_env(len(ks), scenario, overrides, shield)
    env.reset(seed=[TEST_SEED_BASE + int(k) for k in ks])
    drive = Driver(driver_name, draw_seed, ks, env.core.codec)
    status, length = np.full(len(ks), -1), np.zeros(len(ks), dtype=np.int64)
    while (status < 0).any():
        _, _, term, trunc, info = env.step(drive(env.action_mask()))
        end = (term | trunc) & (status < 0)
        status[end], length[end] = info['status'][end], drive.step
    return status, length


def hunt(args, driver_name, draw_seed, overrides):
    """Completions and the colliding episodes of one driver and draw seed."""
    done_count, bad = 0, []
    stop = args.first_episode + args.episodes
    for first in range(args.first_episode, stop, args.batch):
        ks = np.arange(first, min(first + args.batch, stop))
        status, _ = drive_episodes(args.scenario, ks, driver_name, draw_seed, overrides,
                                   args.shield)
        done_count += int(np.sum(status == EpisodeStatus.COMPLETED))
        bad += [int(k) for k in ks[np.isin(status, BAD)]]
    return done_count, bad


def trace(args, driver_name, draw_seed, overrides, last):
    """Print the last ``last`` steps of episode ``args.first_episode`` under the driver."""
    env = make_env(1, args.scenario, overrides, args.shield)
    k = args.first_episode
    env.reset(seed=[TEST_SEED_BASE + k])
    core = env.core
    drive = Driver(driver_name, draw_seed, [k], core.codec)
    lines = deque(maxlen=last)
    for t in range(core.scenario.max_steps + 1):
        world = core.sim.world()
        mask, conflict = core.shield.check(world, core.sim.path)
        action = drive(mask)
        lane, d, keep = core.codec.decode(action)
        e = world.ego[0]
        text = [f'step {t}: ego x {e[EGO_X]:.1f} y {e[EGO_Y]:.2f} vx {e[EGO_VX]:.2f} '
                f'vy {e[EGO_VY]:.2f}; action {int(action[0])} ('
                + ('keep' if keep[0] else f'lane {int(lane[0])}, d {int(d[0])}')
                + f'), {int(mask[0].sum())} allowed, first conflicts [s] '
                + ' '.join(f'{c:.1f}' for c in conflict[0])]
        for i in np.flatnonzero(world.present[0]):
            v = world.vehicles[0, i]
            if abs(v[VEH_X] - e[EGO_X]) < 80.0:
                text.append(f'    car {i}: dx {v[VEH_X] - e[EGO_X]:.1f} y {v[VEH_Y]:.2f} '
                            f'vx {v[VEH_VX]:.2f} heading for y {v[VEH_TARGET_Y]:.2f}')
        lines.append('\n'.join(text))
        _, _, term, trunc, info = env.step(action)
        if term[0] or trunc[0]:
            print('\n'.join(lines))
            print(f'episode {k} ends at step {t}: {EpisodeStatus(info["status"][0]).name}')
            return


def main(argv=None):
    """Run the hunts and print the table."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--scenario', default='mixed', choices=sorted(SCENARIOS),
                        help='scenario (default: mixed)')
    parser.add_argument('--scenario-config', type=pathlib.Path,
                        help='YAML mapping of ScenarioParams fields to override (ranges too)')
    parser.add_argument('--episodes', type=int, default=10_000, help='episodes per drive')
    parser.add_argument('--first-episode', type=int, default=0,
                        help='first test episode k (seed 2,000,000,000 + k)')
    parser.add_argument('--drivers', nargs='+', choices=DRIVERS, default=list(DRIVERS))
    parser.add_argument('--draw-seeds', nargs='+', type=int, default=[1],
                        help="seeds of the drivers' random draws")
    parser.add_argument('--batch', type=int, default=2_000, help='episodes side by side')
    parser.add_argument('--trace', type=int, metavar='N',
                        help='with --episodes 1: print the last N steps of the episode')
    parser.add_argument('--shield', action=argparse.BooleanOptionalAction, default=True,
                        help='--no-shield: every action allowed (the control)')
    parser.add_argument('--strict', action='store_true', help='exit 1 on any collision')
    parser.add_argument('--json', metavar='PATH', help='write the rows as JSON')
    args = parser.parse_args(argv)
    for name in ('episodes', 'batch'):
        if getattr(args, name) < 1:
            parser.error(f'--{name} must be >= 1')
    overrides = read_scenario_config(parser, args.scenario_config)
    try:
        make_env(1, args.scenario, overrides)
    except ValueError as exc:
        parser.error(f'{args.scenario_config}: {exc}')
    if args.trace is not None:
        if args.episodes != 1:
            parser.error('--trace needs --episodes 1')
        for name in args.drivers:
            for seed in args.draw_seeds:
                trace(args, name, seed, overrides, args.trace)
        return 0
    rows = []
    print(f'{"driver":<11} {"draw seed":>9} {"episodes":>9} {"done %":>7} {"collisions":>10}  '
          'colliding episodes', flush=True)
    for name in args.drivers:
        for seed in args.draw_seeds:
            start = time.perf_counter()
            done, bad = hunt(args, name, seed, overrides)
            rows.append({'driver': name, 'draw_seed': seed, 'scenario': args.scenario,
                         'shield': args.shield,
                         'first_episode': args.first_episode, 'episodes': args.episodes,
                         'completion_pct': 100.0 * done / args.episodes,
                         'collisions': len(bad), 'colliding_episodes': bad,
                         'seconds': time.perf_counter() - start})
            print(f'{name:<11} {seed:>9} {args.episodes:>9} {rows[-1]["completion_pct"]:>7.2f} '
                  f'{len(bad):>10}  {bad[:20]}', flush=True)
    total = sum(r['collisions'] for r in rows)
    print(f'collisions {"with" if args.shield else "without"} the shield: {total} in '
          f'{len(rows) * args.episodes} drives')
    if args.json:
        with open(args.json, 'w') as f:
            json.dump(rows, f, indent=2)
    return 1 if args.strict and total else 0


if __name__ == '__main__':
    sys.exit(main())
