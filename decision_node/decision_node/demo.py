"""``highway-demo``: drive a few in-process episodes and show what happened.

Runs the composed environment (simulator, planner, controller) with a shipped DQN policy (by
default the scenario's one with the best test figures), a checkpoint, or the rule-based driver of
``baselines.py``; prints one line per episode and a summary, and writes a filmstrip of the
first episode (one frame every ``--frame-every`` seconds, stacked top to bottom) as a PNG.
"""

import argparse
import pathlib
import sys

import numpy as np

from highway_common.world import EpisodeStatus
from highway_gym.envs import HighwayEnv
from highway_gym.shield import ShieldParams
from sim_node.render import filmstrip, label, save_png

from .baselines import RuleBasedPolicy
from .evaluation import env_options, observation_params_of, policy_config
from .registry import best_shipped, load_policy


class _Driver:
    """A common ``act(env, obs)`` for the rule (reads the world) and a DQN (reads obs)."""

    def __init__(self, name, scenario):
        self.rule = None
        if name == 'rule':
            self.label, self.observation = 'rule-based driver', 'full'
            self.obs_params = None
            self.env_options = {}
            return
        self.policy, trained_on, self.observation = load_policy(name)
        self.label = f'DQN policy {name} (trained on {trained_on}, {self.observation} view)'
        self.obs_params = observation_params_of(self.policy, self.observation)
        # The planner, traffic and reward the policy was trained with.
        self.env_options = env_options(policy_config(self.policy))

    def bind(self, env):
        if self.label.startswith('rule'):
            self.rule = RuleBasedPolicy(env.core.scenario, env.core.codec)

    def act(self, env, obs, shield=False):
        if self.rule is not None:
            return int(self.rule.act(env.core.sim.world())[0])
        valid = env.action_mask()[None] if shield else None
        return int(self.policy.act(obs, valid=valid)[0])


def run_episode(env, driver, seed, frame_every_steps=0, shield=False):
    """Run one episode; return (summary dict, list of frames)."""
    obs, _ = env.reset(seed=seed)
    frames = []
    lane_changes = 0
    lane = np.floor(env.core.sim.world().ego_y_m[0] / env.core.scenario.lane_width_m)
    infeasible = 0
    while True:
        step = int(env.core.sim.world().step[0])
        if frame_every_steps and step % frame_every_steps == 0:
            frames.append(label(env.render(), f't = {step * env.core.scenario.dt_s:.1f} s'))
        obs, _, terminated, truncated, info = env.step(driver.act(env, obs, shield))
        infeasible += info['infeasible']
        new_lane = np.floor(env.core.sim.world().ego_y_m[0] / env.core.scenario.lane_width_m)
        lane_changes += int(new_lane != lane)
        lane = new_lane
        if terminated or truncated:
            break
    if frame_every_steps:
        step = int(env.core.sim.world().step[0])
        frames.append(label(env.render(), f't = {step * env.core.scenario.dt_s:.1f} s (end)'))
    ep = info['episode']
    return {'seed': seed, 'status': EpisodeStatus(info['status']).name.lower(),
            'steps': ep['l'], 'return': ep['r'], 'speed_mps': ep['v'],
            'lane_changes': lane_changes, 'infeasible': infeasible}, frames


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Defaults in the help, but where the help names its default already."""

    def _get_help_string(self, action):
        if 'default' in (action.help or ''):
            return action.help
        return super()._get_help_string(action)


def main(argv=None):
    """Entry point of ``highway-demo``."""
    parser = argparse.ArgumentParser(
        prog='highway-demo', description=__doc__,
        formatter_class=_HelpFormatter)
    parser.add_argument('--scenario', choices=['overtake', 'oncoming', 'highway', 'mixed'],
                        default='oncoming')
    parser.add_argument('--episodes', type=int, default=5, help='episodes to drive')
    parser.add_argument('--seed', type=int, default=0, help='seed of the first episode')
    parser.add_argument('--out', type=pathlib.Path, default=pathlib.Path('out/demo'),
                        help='folder for the PNG')
    parser.add_argument('--frame-every', type=float, default=4.0,
                        help='seconds between the filmstrip frames')
    parser.add_argument('--shield', action=argparse.BooleanOptionalAction, default=True,
                        help="drive the DQN policy with the safety shield (--no-shield: the "
                             "paper's agent alone)")
    parser.add_argument('--policy', default=None,
                        help="shipped policy name, checkpoint path, or 'rule' (default: the "
                             "scenario's shipped policy with the best test figures)")
    args = parser.parse_args(argv)
    if args.episodes < 1:
        parser.error('--episodes must be >= 1')
    name = args.policy
    if name is None:
        name = best_shipped(args.scenario, shield=args.shield) or 'rule'
    try:
        driver = _Driver(name, args.scenario)
    except ValueError as exc:
        parser.error(str(exc))
    shield = args.shield and driver.rule is None and not driver.label.startswith('rule')
    env = HighwayEnv(args.scenario, driver.observation, render_mode='rgb_array',
                     shield_params=ShieldParams() if shield else None,
                     observation_params=driver.obs_params, fewer_lanes_ok=True,
                     **driver.env_options)
    driver.bind(env)
    every = max(1, int(round(args.frame_every / env.core.scenario.dt_s)))
    print(f'highway-demo: {args.episodes} episodes of {args.scenario!r}, {driver.label}, '
          f"safety shield {'on' if shield else 'off'}, "
          f'{env.core.scenario.max_duration_s:.0f} s limit')
    results = []
    for k in range(args.episodes):
        res, frames = run_episode(env, driver, args.seed + k, every if k == 0 else 0, shield)
        results.append(res)
        print(f"  episode {k} (seed {res['seed']}): {res['status']:9s} after "
              f"{res['steps'] * env.core.scenario.dt_s:5.1f} s, return {res['return']:8.1f}, "
              f"mean speed {res['speed_mps']:5.2f} m/s, {res['lane_changes']} lane changes")
        if k == 0:
            args.out.mkdir(parents=True, exist_ok=True)
            strip_path = args.out / f'{args.scenario}_episode.png'
            save_png(filmstrip(frames), strip_path)
    status = [r['status'] for r in results]
    print(f'summary: completed {100.0 * status.count("completed") / len(status):.0f} %, '
          f'collisions {100.0 * status.count("collision") / len(status):.0f} %, '
          f'mean speed {np.mean([r["speed_mps"] for r in results]):.2f} m/s')
    print(f'filmstrip of episode 0 (red: ego, blue: slower cars, orange: oncoming, yellow: '
          f'planned path): {strip_path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
