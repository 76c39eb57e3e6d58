"""The shipped policies: present, loadable, and as good on fresh seeds as documented."""

import json

import pytest
from decision_node.evaluate import POLICY_DIR, load_policy, shipped_policies
from decision_node.evaluation import TEST_SEED_BASE, evaluate_policy

EXPECTED = [f'{s}-{o}' for s in ('overtake', 'oncoming') for o in ('full', 'limited', 'grid')]
FRESH_SEED_BASE = TEST_SEED_BASE + 500_000     # not the report's test seeds either


def test_every_configuration_is_shipped():
    assert sorted(shipped_policies()) == sorted(EXPECTED)


@pytest.mark.parametrize('name', EXPECTED)
def test_shipped_policy_matches_its_documented_figures(name):
    sidecar = json.loads((POLICY_DIR / f'{name}.json').read_text())
    policy, scenario, observation = load_policy(name)
    assert (scenario, observation) == (sidecar['scenario'], sidecar['observation'])
    assert policy.metadata['config'] == sidecar['config']
    result, _ = evaluate_policy(policy, scenario, observation, 100, FRESH_SEED_BASE)
    documented = sidecar['test']
    # 100 fresh episodes: within 10 points of the documented completion, at most 5 points
    # more collisions.
    assert result.completion_pct >= documented['completion_pct'] - 10.0, result
    assert result.collision_pct <= documented['collision_pct'] + 5.0, result


def test_the_paper_level_policies():
    # The limited-view agents solve the overtake and the oncoming scenarios.
    for name in ('overtake-limited', 'oncoming-limited'):
        policy, scenario, observation = load_policy(name)
        result, _ = evaluate_policy(policy, scenario, observation, 100, FRESH_SEED_BASE)
        assert result.completion_pct >= 95.0 and result.collision_pct <= 3.0, (name, result)
