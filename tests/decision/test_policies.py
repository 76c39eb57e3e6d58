"""The shipped policies: present, loadable, and as good on fresh seeds as documented."""

import json
import math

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
    n = 200
    result, _ = evaluate_policy(policy, scenario, observation, n, FRESH_SEED_BASE)
    documented = sidecar['test']
    # Both figures are samples (the documented one of 100 episodes, this one of 200): allow
    # three standard deviations of their difference, and at least 3 points.
    def tolerance(pct):
        p = min(max(pct / 100.0, 0.02), 0.98)
        sd = math.sqrt(p * (1.0 - p) * (1.0 / documented['episodes'] + 1.0 / n))
        return max(3.0, 300.0 * sd)

    assert result.completion_pct >= (documented['completion_pct']
                                     - tolerance(documented['completion_pct'])), result
    assert result.collision_pct <= (documented['collision_pct']
                                    + tolerance(documented['collision_pct'])), result


@pytest.mark.parametrize('name', ['overtake-full', 'overtake-limited'])
def test_the_list_agents_solve_the_overtake(name):
    # The paper's level on the overtake scenario (its best agents: 100 %).
    policy, scenario, observation = load_policy(name)
    result, _ = evaluate_policy(policy, scenario, observation, 200, FRESH_SEED_BASE)
    assert result.completion_pct >= 97.0 and result.collision_pct <= 2.0, (name, result)
