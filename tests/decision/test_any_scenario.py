"""Every shipped policy drives every named scenario and ranges given in a scenario file."""

import json

import numpy as np
import pytest

from decision_node import evaluate
from decision_node.evaluation import evaluate_policy, observation_params_of
from decision_node.registry import load_policy, shipped_policies
from highway_common.scenarios import SCENARIOS
from highway_common.world import EpisodeStatus
from highway_gym.shield import ShieldParams

RANGES = {'n_lanes': [2, 4], 'n_slow': [0, 5], 'slow_lanes': [1, 3], 'n_oncoming': [0, 3],
          'oncoming_lane': -1, 'oncoming_min_spacing_m': [300, 400], 'lane_changes': True,
          'max_duration_s': 12.0}


@pytest.mark.parametrize('name', shipped_policies())
def test_each_shipped_policy_runs_on_each_scenario(name):
    policy, _, kind = load_policy(name)
    own = observation_params_of(policy, kind)
    for scenario in sorted(SCENARIOS):
        result, episodes = evaluate_policy(policy, scenario, kind, 3,
                                           scenario_overrides={'max_duration_s': 12.0})
        assert result.episodes == 3 and set(episodes['status']) <= {
            EpisodeStatus.COMPLETED, EpisodeStatus.COLLISION, EpisodeStatus.OFF_ROAD,
            EpisodeStatus.TIMEOUT}
    result, _ = evaluate_policy(policy, 'overtake', kind, 4, scenario_overrides=RANGES,
                                shield_params=ShieldParams())
    assert result.episodes == 4 and result.collision_pct == 0.0
    # The observation stays the policy's own whatever the scenario holds.
    assert observation_params_of(policy, kind) == own
    assert own.lane_capacity >= 1 and (kind == 'grid' or own.vehicle_capacity >= 1)


def test_the_evaluator_takes_ranges_from_a_scenario_file(tmp_path, capsys):
    config = tmp_path / 'ranges.yaml'
    config.write_text(json.dumps(RANGES))           # JSON is YAML
    rc = evaluate.main(['overtake-limited', 'oncoming-grid', '--scenario', 'overtake',
                        '--scenario-config', str(config), '--episodes', '6', '--json'])
    assert rc == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r['policy'] for r in rows] == ['overtake-limited', 'oncoming-grid']
    assert all(r['episodes'] == 6 for r in rows)
    config.write_text(json.dumps({**RANGES, 'n_slow': [4, 1]}))
    assert evaluate.main(['overtake-limited', '--scenario-config', str(config)]) == 2
    assert 'ScenarioParams.n_slow: range low 4 > high 1' in capsys.readouterr().err


def test_a_list_policy_sees_its_own_slots_on_a_scenario_with_more_cars():
    policy, _, kind = load_policy('overtake-full')
    assert policy.spec.obs_shape == (2 * 4 + 5,)
    result, episodes = evaluate_policy(policy, 'overtake', kind, 8,
                                       scenario_overrides={'n_slow': 3, 'max_duration_s': 20.0})
    assert result.episodes == 8 and np.all(episodes['length'] > 0)
