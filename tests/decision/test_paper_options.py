"""The paper-as-printed options in the training config, its checkpoints and their consumers."""

import pytest
import torch

from decision_node.agent import NetworkSpec, Policy, QNetwork, save_checkpoint
from decision_node.config import PRESETS, TrainConfig, config_from_args
from decision_node.evaluation import evaluate_policy
from decision_node.registry import shipped_policies
from decision_node.reproduce import TARGETS
from decision_node.train import make_envs
from decision_node.trained_with import trained_node_parameters, training_config
from highway_common.scenarios import SCENARIOS
from highway_gym.options import env_options

PAPER = {'end_condition': 'zero_curvature', 'traffic_model': 'eq10', 'r3_form': 'speed'}


def test_paper_strict_is_table_ii_with_every_option_at_the_papers_text():
    assert PRESETS['paper_strict'] == PAPER          # nothing else: Table II is the default
    config = config_from_args(['--preset', 'paper_strict'])
    assert {k: getattr(config, k) for k in PAPER} == PAPER
    default = TrainConfig()
    assert (default.end_condition, default.traffic_model, default.r3_form) == (
        'free_curvature', 'idm', 'shortfall')
    assert TARGETS['paper']['root'] == 'runs/reproduce-paper'
    assert set(TARGETS['paper']['presets'].values()) == {'paper_strict'}


def test_the_options_reach_the_training_environments():
    envs = make_envs(TrainConfig(scenario='oncoming', observation='full', num_envs=2,
                                 collision_penalty=7000.0, **PAPER))
    core = envs.unwrapped.core
    assert core.planner_params.end_condition == 'zero_curvature'
    assert core.sim.idm_params.model == 'eq10'
    assert core.shield._args[2] == core.sim.idm_params.kernel_args()   # shield predicts it
    assert core.shield._args[0][-1] == 1                               # and plans it
    assert (core.reward_params.r3_form, core.reward_params.collision_penalty) == ('speed',
                                                                                  7000.0)
    plain = make_envs(TrainConfig(num_envs=1)).unwrapped.core
    assert plain.planner_params.end_condition == 'free_curvature'
    assert plain.sim.idm_params.model == 'idm' and plain.reward_params.r3_form == 'shortfall'


def _lane_keeper(tmp_path, name, config):
    """A checkpoint whose zero network always picks action 0 (lane 0, d = 1: keep the lane)."""
    net = QNetwork(NetworkSpec((13,), 11))
    with torch.no_grad():
        for p in net.parameters():
            p.zero_()
    path = tmp_path / f'{name}.safetensors'
    save_checkpoint(path, net, {'config': config})
    return path


def test_a_checkpoint_carries_the_options_and_one_without_them_drives_as_today(tmp_path):
    paper = TrainConfig(scenario='overtake', observation='full', **PAPER).as_dict()
    old = {k: v for k, v in TrainConfig(scenario='overtake', observation='full').as_dict()
           .items() if k not in PAPER}
    paper_path, old_path = _lane_keeper(tmp_path, 'paper', paper), _lane_keeper(tmp_path,
                                                                                'old', old)
    assert env_options(Policy.load(old_path).metadata['config']) == env_options(None)
    with_paper, _ = evaluate_policy(Policy.load(paper_path), 'overtake', 'full', 3)
    as_today, _ = evaluate_policy(Policy.load(old_path), 'overtake', 'full', 3)
    # Same lane keeping: the printed r3 (+0.1 mean v^2 of the others, about 30 a step) is the
    # difference the evaluation sees.
    assert as_today.completion_pct == with_paper.completion_pct == 0.0
    assert with_paper.mean_return - as_today.mean_return > 5000.0
    # highway-run starts the planner and the simulator as the policy was trained (read from
    # the file's header, without torch); a config without the fields leaves their defaults.
    assert trained_node_parameters(str(paper_path)) == {
        'trajectory_planner': {'planner.end_condition': 'zero_curvature'},
        'highway_sim': {'idm.model': 'eq10'}}
    none = {'trajectory_planner': {}, 'highway_sim': {}}
    assert trained_node_parameters(str(old_path)) == none
    assert trained_node_parameters('') == none
    assert trained_node_parameters(str(tmp_path / 'missing.safetensors')) == none
    (tmp_path / 'junk.safetensors').write_bytes(b'\xff' * 20)
    assert training_config(tmp_path / 'junk.safetensors') == {}


def test_the_shipped_policies_were_trained_with_todays_defaults():
    # So the nodes' defaults are right for them (highway-run passes nothing for '').
    for name in shipped_policies():
        config = training_config(name)
        assert config['scenario'] in SCENARIOS, name
        assert env_options(config) == env_options(None), name


@pytest.mark.slow
def test_the_paper_report_adds_its_column_and_keeps_the_projects_figures(tmp_path):
    import argparse
    import csv
    import pathlib

    from decision_node.logger import COLUMNS
    from decision_node.report_paper import SECTION, project_figures, write_paper_report
    from decision_node.reproduce import PAPER_TABLE_III, PAPER_TABLE_IV, run_dir

    # The file as the project's report leaves it (without a paper section of its own).
    results = pathlib.Path('docs/results.md').read_text().partition(SECTION)[0].rstrip() + '\n'
    today = project_figures(results, 'Table III: overtake scenario')
    assert set(today) == {'Fully observable', 'Limited view', 'Grid'}
    assert all(len(cells) == 3 for cells in today.values())
    docs = tmp_path / 'docs'
    docs.mkdir()
    (docs / 'results.md').write_text(results)
    root = tmp_path / 'runs'
    folder = run_dir(root, 'overtake', 'full', 0)
    folder.mkdir(parents=True)
    config = TrainConfig(scenario='overtake', observation='full', **PAPER).as_dict()
    (folder / 'best.safetensors').write_bytes(
        _lane_keeper(tmp_path, 'keeper', config).read_bytes())
    with open(folder / 'progress.csv', 'w', newline='') as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        writer.writerow({c: 1.0 for c in COLUMNS})
    args = argparse.Namespace(root=root, scenarios=['overtake'], observations=['full'],
                              seeds=[0], episodes=2, docs=docs)
    for _ in range(2):                                   # a second report replaces its section
        assert write_paper_report(args, PAPER_TABLE_III, PAPER_TABLE_IV, run_dir) == 0
    text = (docs / 'results.md').read_text()
    assert text.count(SECTION) == 1
    assert text.partition(SECTION)[0].rstrip('\n') == results.rstrip('\n')   # nothing else
    row = next(line for line in text.partition(SECTION)[2].splitlines()
               if line.startswith('| Fully observable'))
    cells = [c.strip() for c in row.strip('|').split('|')]
    assert cells[1:4] == today['Fully observable']                  # the project's figures
    assert cells[4] == '0.0 (0.0)'                                  # the lane keeper's
    assert cells[7:] == list(PAPER_TABLE_III['full'])               # the paper's
    assert '1 (stopped)' in text                                    # no done file: stopped
    assert (docs / 'figures' / 'trajectories_end_conditions.png').stat().st_size > 10_000


def test_highway_evaluate_with_the_nodes_params_file_keeps_the_policys_options(tmp_path):
    import json
    import pathlib

    from decision_node.evaluate import _node_settings, main

    params = pathlib.Path(__file__).resolve().parents[2] / 'bringup' / 'config' / 'highway.yaml'
    paper = _lane_keeper(tmp_path, 'paper', TrainConfig(scenario='overtake', observation='full',
                                                        **PAPER).as_dict())
    _, kwargs = _node_settings(params, 'overtake', Policy.load(paper), 'full', None)
    assert kwargs['planner_params'].end_condition == 'zero_curvature'   # not the file's
    assert kwargs['idm_params'].model == 'eq10' and kwargs['reward_params'].r3_form == 'speed'
    old = _lane_keeper(tmp_path, 'old', TrainConfig(scenario='overtake',
                                                    observation='full').as_dict())
    assert main([str(paper), str(old), '--episodes', '2', '--scenario', 'overtake',
                 '--params-file', str(params),
                 '--no-shield', '--json-file', str(tmp_path / 'r.json')]) == 0
    rows = json.loads((tmp_path / 'r.json').read_text())
    assert rows[0]['mean_return'] - rows[1]['mean_return'] > 5000.0    # the printed r3
