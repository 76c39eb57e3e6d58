"""What each paper-as-printed switch changes for the shipped policies (docs/paper_conformance.md).

Every shipped policy trained without the shield drives the 100 test episodes (seeds
2000000000 + 0..99) as trained, then with one switch changed at a time: the planner's
zero-curvature path end (``PlannerParams.end_condition``) and the other cars on eq. 10
(``IDMParams.model``). The printed r3 (``RewardParams.r3_form = 'speed'``) does not change
what a fixed policy does; its line re-scores the same episodes. Prints one table row per
policy and switch (completion %, collision %, timeout %, mean reward, mean speed).

    python bench/paper_switches.py [--episodes 100]
"""

import argparse
import json
import sys

from decision_node.evaluation import TEST_SEED_BASE, evaluate_policy
from decision_node.registry import POLICY_DIR, load_policy, shipped_policies
from highway_gym.reward import RewardParams
from planner_node.quintic import PlannerParams
from sim_node.idm import IDMParams

SWITCHES = {
    'as trained': {},
    'end_condition=zero_curvature': {'planner_params':
                                     PlannerParams(end_condition='zero_curvature')},
    'traffic_model=eq10': {'idm_params': IDMParams(model='eq10')},
    'r3_form=speed (re-scored)': {'reward_params': RewardParams(r3_form='speed')},
}


def main(argv=None):
    """Print the table."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--episodes', type=int, default=100)
    args = parser.parse_args(argv)
    print(f'| policy | switch | completion % | collision % | timeout % | avg. reward | '
          f'avg. velocity m/s |  ({args.episodes} test episodes, seeds {TEST_SEED_BASE} + k)')
    print('|---|---|---:|---:|---:|---:|---:|')
    for name in shipped_policies():
        if json.loads((POLICY_DIR / f'{name}.json').read_text()).get('shield'):
            continue
        policy, scenario, observation = load_policy(name)
        for label, kwargs in SWITCHES.items():
            result, _ = evaluate_policy(policy, scenario, observation, args.episodes,
                                        TEST_SEED_BASE, **kwargs)
            print(f'| {name} | {label} | {result.completion_pct:.0f} | '
                  f'{result.collision_pct:.0f} | {result.timeout_pct:.0f} | '
                  f'{result.mean_return:.0f} | {result.mean_speed_mps:.2f} |', flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
