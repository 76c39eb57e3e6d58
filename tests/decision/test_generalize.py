"""highway-generalize: run names, held-out configurations, the report and shipping."""

import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from decision_node import generalize, generalize_report
from decision_node.evaluation import TEST_SEED_BASE, train_config_seeds
from decision_node.registry import resolve_policy
from highway_common.scenarios import SCENARIOS
from sim_node.sampling import config_seed_of, distribution_table, draw_config


def test_run_names_round_trip():
    for args in (('full', 1, 0, 'plain'), ('grid', 100, 2, 'plain'), ('limited', 0, 1, 'shield'),
                 ('grid', 0, 2, 'taught')):
        assert generalize.parse_run_name(generalize.run_name(*args)) == args
    assert generalize.parse_run_name('overtake-limited-s0') is None


def _configuration(seed, episode, config_seeds=()):
    p = SCENARIOS['mixed']
    table, weights = distribution_table(p)
    cfg = np.zeros(table.shape[1])
    seeds = np.asarray(config_seeds, dtype=np.int64)
    variant = draw_config(np.uint64(config_seed_of(seed, episode, seeds)), table, weights, cfg)
    return (variant, *cfg)


def test_test_episodes_draw_configurations_no_run_trained_on():
    train = {_configuration(s, k, train_config_seeds(10)) for s in range(4) for k in range(40)}
    test = {_configuration(TEST_SEED_BASE + k, 0) for k in range(200)}
    assert len(train) == 10 and len(test) == 200
    assert not train & test                   # continuous ranges: no configuration repeats
    variants = range(len(SCENARIOS['mixed'].variants))
    assert {c[0] for c in test} == set(variants)   # every variant of the mixture is tested


def test_the_report_tests_runs_and_writes_the_page(tmp_path, capsys):
    runs = tmp_path / 'runs'
    for name in ('limited-n1-s0', 'limited-n0-s0', 'shield-limited-s0', 'taught-limited-s0'):
        (runs / name).mkdir(parents=True)
        shutil.copyfile(resolve_policy('oncoming-limited'), runs / name / 'best.safetensors')
    out, figure = tmp_path / 'generalization.md', tmp_path / 'generalization.png'
    argv = ['report', '--runs', str(runs), '--episodes', '12', '--shield-episodes', '6',
            '--train-episodes', '6', '--paper-episodes', '6', '--variant-episodes', '3',
            '--out', str(out), '--figure', str(figure)]
    assert generalize.main(argv) == 0
    cache = json.loads((runs / 'results.json').read_text())
    assert cache['limited-n1-s0']['test']['episodes'] == 12
    assert cache['limited-n1-s0']['train']['episodes'] == 6
    assert 'train' not in cache['limited-n0-s0']           # unlimited: no training set
    assert cache['shield-limited-s0']['test']['episodes'] == 6
    assert cache['shield-limited-s0']['test']['collision_pct'] == 0.0
    text = out.read_text()
    assert '| limited | 1 | 1 |' in text and '| limited | ∞ | 1 |' in text
    # Per variant: the best unlimited seed of each observation, with and without the shield.
    assert set(cache['limited-n0-s0']['variants']) == {'episodes'} | {
        v.name for v in SCENARIOS['mixed'].variants}
    assert 'variants' in cache['shield-limited-s0'] and 'variants' not in cache['limited-n1-s0']
    assert '## Per variant' in text
    assert '## Without the shield, taught by it' in text
    assert cache['taught-limited-s0']['test']['episodes'] == 12     # tested without the shield
    assert figure.stat().st_size > 10_000
    rows = {k: dict(v, run=k, parsed=generalize.parse_run_name(k)) for k, v in cache.items()}
    args = generalize.parser().parse_args(argv)
    target = tmp_path / 'policies'
    target.mkdir()
    generalize_report.ship(rows, args, target)
    assert sorted(p.name for p in target.iterdir()) == [
        'mixed-limited-shielded.json', 'mixed-limited-shielded.safetensors',
        'mixed-limited.json', 'mixed-limited.safetensors']
    sidecar = json.loads((target / 'mixed-limited.json').read_text())
    assert sidecar['scenario'] == 'mixed' and not sidecar['shield']
    assert np.isclose(sidecar['test']['completion_pct'],
                      cache['limited-n0-s0']['test']['completion_pct'])
    # A second report tests nothing again; new weights in a run's folder are tested anew.
    capsys.readouterr()
    assert generalize.main(argv) == 0
    assert 'testing' not in capsys.readouterr().out
    shutil.copyfile(resolve_policy('oncoming-full'), runs / 'limited-n1-s0' / 'best.safetensors')
    assert generalize.main(argv) == 0
    assert capsys.readouterr().out.count('testing') == 1
    again = json.loads((runs / 'results.json').read_text())
    assert again['limited-n1-s0']['checkpoint'] != cache['limited-n1-s0']['checkpoint']
    assert again['limited-n0-s0'] == cache['limited-n0-s0']


def test_select_keeps_the_better_of_best_and_final_on_fresh_evaluation_seeds(tmp_path, capsys):
    from decision_node.evaluation import EVAL_SEED_BASE, selection_key
    runs = tmp_path / 'runs'
    for name in ('shield-limited-s0', 'limited-n0-s0', 'limited-n1-s0'):
        (runs / name).mkdir(parents=True)
        shutil.copyfile(resolve_policy('oncoming-limited'), runs / name / 'best.safetensors')
        shutil.copyfile(resolve_policy('overtake-limited'), runs / name / 'final.safetensors')
    argv = ['select', '--runs', str(runs), '--modes', 'plain', '--episodes', '8']
    assert generalize.main(argv) == 0
    record = json.loads((runs / 'limited-n0-s0' / 'selection.json').read_text())
    assert record['episodes'] == 8 and record['first_seed'] > EVAL_SEED_BASE
    better = max(('best', 'final'), key=lambda w: selection_key(record[w]))
    assert record['chosen'] == better
    assert (runs / 'limited-n0-s0' / generalize.SELECTED).read_bytes() == (
        runs / 'limited-n0-s0' / f'{better}.safetensors').read_bytes()
    assert generalize.tested_weights(runs / 'limited-n0-s0').name == generalize.SELECTED
    # Only unlimited runs of the modes asked for; the others keep their best weights.
    for name in ('shield-limited-s0', 'limited-n1-s0'):
        assert not (runs / name / 'selection.json').exists()
        assert generalize.tested_weights(runs / name).name == 'best.safetensors'
    capsys.readouterr()
    assert generalize.main(argv) == 0                     # done already: nothing evaluated
    assert capsys.readouterr().out == ''


def test_run_flags_set_the_width_buffer_and_budget_of_the_runs(tmp_path):
    args = generalize.parser().parse_args(
        ['run', '--runs', str(tmp_path), '--configs', '--shield', '--hidden-units', '128',
         '--buffer-size', '1000000', '--total-steps', '4000000', '--grid-steps', '2000000'])
    listed = generalize.run_config(args, 'limited', 0, 1, 'shield')
    assert (listed.hidden_units, listed.buffer_size, listed.total_steps) == (128, 10**6, 4 * 10**6)
    assert listed.shield and listed.seed == 1 and listed.scenario == 'mixed'
    assert generalize.run_config(args, 'grid', 0, 1, 'shield').total_steps == 2 * 10**6
    default = generalize.run_config(generalize.parser().parse_args(['run']), 'full', 10, 0,
                                    'plain')
    preset = generalize.PRESETS['mixed']
    assert default.hidden_units == preset.get('hidden_units', 50) and default.train_configs == 10
    assert default.buffer_size == preset.get('buffer_size', 100_000)
    assert default.list_layout == 'nearest' and default.vehicle_capacity == -1
    assert default.car_encoder == 0 and not default.time_features
    lanes = generalize.parser().parse_args(['run', '--list-layout', 'lanes',
                                            '--vehicle-capacity', '16', '--car-encoder', '32',
                                            '--time-features'])
    full = generalize.run_config(lanes, 'full', 0, 0, 'shield')
    assert (full.list_layout, full.vehicle_capacity, full.car_encoder) == ('lanes', 16, 32)
    assert full.time_features
    grid = generalize.run_config(lanes, 'grid', 0, 0, 'shield')
    assert (grid.list_layout, grid.vehicle_capacity, grid.car_encoder) == ('nearest', -1, 0)
    assert not grid.time_features


def test_training_on_a_distribution_names_its_capacities(tmp_path):
    from decision_node.agent import Policy
    from decision_node.config import TrainConfig
    from decision_node.evaluation import evaluate_policy, observation_params_of
    from decision_node.train import train
    config = TrainConfig(scenario='mixed', observation='full', road_features=True,
                         far_log=True, train_configs=3, total_steps=1_200, num_envs=4,
                         learning_starts=400, eval_every=600, eval_episodes=3,
                         checkpoint_every=600, scenario_overrides={'max_duration_s': 10.0},
                         out_dir=str(tmp_path / 'run'), progress=False)
    train(config)
    policy = Policy.load(tmp_path / 'run' / 'best.safetensors')
    saved = policy.metadata['config']
    assert (saved['vehicle_capacity'], saved['lane_capacity']) == (12, 4)
    assert saved['train_configs'] == 3 and saved['scenario_overrides'] == {'max_duration_s': 10.0}
    assert policy.spec.obs_shape == (12 * 4 + 5 + 2,) and policy.spec.n_actions == 21
    own = observation_params_of(policy, 'full')
    assert own.road_features and own.far_log and own.vehicle_capacity == 12
    # It drives the paper's scenario with its own observation (12 slots, 4 lanes).
    result, _ = evaluate_policy(policy, 'overtake', 'full', 3)
    assert result.episodes == 3


def test_a_per_lane_timed_policy_drives_other_scenarios_with_its_own_slots(tmp_path):
    from decision_node.agent import Policy
    from decision_node.config import TrainConfig
    from decision_node.evaluation import evaluate_policy, observation_params_of
    from decision_node.train import train
    from highway_gym.shield import ShieldParams
    config = TrainConfig(scenario='mixed', observation='full', road_features=True,
                         list_layout='lanes', vehicle_capacity=8, time_features=True,
                         shield=True,
                         total_steps=800, num_envs=4, learning_starts=400, eval_every=400,
                         eval_episodes=2, checkpoint_every=400,
                         scenario_overrides={'max_duration_s': 10.0},
                         out_dir=str(tmp_path / 'run'), progress=False)
    train(config)
    policy = Policy.load(tmp_path / 'run' / 'best.safetensors')
    assert policy.spec.obs_shape == (8 * 4 + 5 + 2 + 3,) and policy.spec.n_actions == 21
    own = observation_params_of(policy, 'full')
    assert (own.list_layout, own.vehicle_capacity, own.lane_capacity) == ('lanes', 8, 4)
    assert own.time_features
    for scenario in ('overtake', 'highway'):           # 2 lanes and 3-4, 4 and 6-12 cars
        result, _ = evaluate_policy(policy, scenario, 'full', 2, shield_params=ShieldParams())
        assert result.episodes == 2 and result.collision_pct == 0.0
    with pytest.raises(ValueError, match='vehicle_capacity=6 must be a multiple'):
        train(TrainConfig(**{**config.as_dict(), 'vehicle_capacity': 6,
                             'out_dir': str(tmp_path / 'bad')}))


def test_ctrl_c_stops_the_whole_run_list_after_saving_the_current_run(tmp_path):
    # Two runs to go; SIGINT during the first: it saves and resumes later, the second
    # is never started, and the command says so with exit status 130.
    cmd = [sys.executable, '-m', 'decision_node.generalize', 'run', '--runs', str(tmp_path),
           '--observations', 'limited', '--configs', '1', '--seeds', '0', '1',
           '--total-steps', '50000000', '--eval-every', '10000000', '--no-progress']
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    first = tmp_path / 'limited-n1-s0'
    deadline = time.monotonic() + 240
    while not (first / 'progress.csv').exists() and time.monotonic() < deadline:
        time.sleep(0.5)                 # the first log line comes after the first episodes
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=240)
    assert proc.returncode == 130, out
    assert 'continue it with --resume' in out and 'were not started' in out
    assert (first / 'checkpoint' / 'state.json').exists()
    assert not (tmp_path / 'limited-n1-s1').exists()


def test_the_shielded_generalist_shipped_reaches_the_papers_best_where_a_seed_does(tmp_path):
    runs = tmp_path / 'runs'
    for seed, policy in ((0, 'oncoming-limited'), (1, 'overtake-limited')):
        (runs / f'shield-limited-s{seed}').mkdir(parents=True)
        shutil.copyfile(resolve_policy(policy),
                        runs / f'shield-limited-s{seed}' / 'best.safetensors')

    def row(seed, done, oncoming):
        figures = {'episodes': 100, 'completion_pct': done, 'collision_pct': 0.0,
                   'timeout_pct': 100.0 - done, 'mean_speed_mps': 30.0, 'mean_return': 0.0}
        name = f'shield-limited-s{seed}'
        return name, {'run': name, 'parsed': generalize.parse_run_name(name), 'test': figures,
                      'overtake': dict(figures, completion_pct=100.0),
                      'oncoming': dict(figures, completion_pct=oncoming)}

    args = generalize.parser().parse_args(['report', '--runs', str(runs)])
    target = tmp_path / 'policies'
    target.mkdir()
    # Seed 0 completes more held out, but less than the paper's 100 % on its oncoming.
    generalize_report.ship(dict([row(0, 98.0, 99.0), row(1, 97.0, 100.0)]), args, target)
    sidecar = json.loads((target / 'mixed-limited-shielded.json').read_text())
    assert sidecar['trained_in'].endswith('shield-limited-s1')
    # Where no seed reaches it, the best held out is shipped.
    generalize_report.ship(dict([row(0, 98.0, 99.0), row(1, 97.0, 99.5)]), args, target)
    sidecar = json.loads((target / 'mixed-limited-shielded.json').read_text())
    assert sidecar['trained_in'].endswith('shield-limited-s0')
