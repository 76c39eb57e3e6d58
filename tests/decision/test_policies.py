"""The shipped policies: present, loadable, and as good on fresh seeds as documented."""

import json
import math

import pytest

from decision_node.evaluation import TEST_SEED_BASE, evaluate_policy
from decision_node.registry import POLICY_DIR, best_shipped, load_policy, shipped_policies
from highway_gym.shield import ShieldParams

EXPECTED = [f'{s}-{o}' for s in ('overtake', 'oncoming', 'mixed')
            for o in ('full', 'limited', 'grid')]
FRESH_SEED_BASE = TEST_SEED_BASE + 500_000     # not the report's test seeds either
SHIELDED = [n for n in shipped_policies() if n.endswith('-shielded')]
"""Shield-trained policies (``"shield": true`` in the sidecar): tested with the shield."""
DISTILLED = [n for n in shipped_policies() if n.endswith('-distilled')]
"""Generalists with a safety head (``highway-distil``): tested without the shield."""
VARIANTS = ('-cars',)
"""Shipped alternatives of a configuration, ``<configuration><variant>-shielded`` (``-cars``:
the per-car encoder)."""


def _configuration(name, suffix):
    """The configuration of a shielded or distilled policy's name (its variant dropped)."""
    base = name.removesuffix(suffix)
    for variant in VARIANTS:
        base = base.removesuffix(variant)
    return base


def _sidecar(name):
    return json.loads((POLICY_DIR / f'{name}.json').read_text())


def test_every_configuration_is_shipped():
    assert sorted(n for n in shipped_policies() if n not in SHIELDED + DISTILLED) \
        == sorted(EXPECTED)
    for name in SHIELDED:
        assert _configuration(name, '-shielded') in EXPECTED, name
        assert _sidecar(name)['shield'] is True, name
    for name in DISTILLED:
        assert _configuration(name, '-distilled') in EXPECTED, name
        assert _sidecar(name)['shield'] is False and _sidecar(name)['safety_head'], name
        assert load_policy(name)[0].safety is not None, name


def test_the_default_policy_is_one_trained_without_the_shield():
    # The node graph takes best_shipped(scenario); the shielded figures do not compete.
    for scenario in ('overtake', 'oncoming'):
        name = best_shipped(scenario)
        assert name in EXPECTED and name.startswith(scenario), name
        assert not _sidecar(name).get('shield')


def test_a_scenario_without_policies_of_its_own_gets_the_generalist_of_its_kind():
    # highway has no policy of its own: with the shield on it drives the best shield-trained
    # generalist, not an unshielded one; a paper scenario keeps its own policies.
    for shield in (False, True):
        name = best_shipped('highway', shield=shield)
        assert name == best_shipped('mixed', shield=shield), name
        assert bool(_sidecar(name).get('shield')) == shield, name
    assert best_shipped('overtake', shield=True).startswith('overtake-')


@pytest.mark.parametrize('name', EXPECTED + SHIELDED + DISTILLED)
def test_shipped_policy_matches_its_documented_figures(name):
    sidecar = _sidecar(name)
    policy, scenario, observation = load_policy(name)
    assert (scenario, observation) == (sidecar['scenario'], sidecar['observation'])
    assert policy.metadata['config'] == sidecar['config']
    shielded = bool(sidecar.get('shield'))
    assert shielded == bool(sidecar['config'].get('shield')), name
    n = 200
    # A shield-trained policy's documented figures are with the shield: test it so. A
    # distilled one drives with its safety head (no shield mask given).
    result, _ = evaluate_policy(policy, scenario, observation, n, FRESH_SEED_BASE,
                                shield_params=ShieldParams() if shielded else None)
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
