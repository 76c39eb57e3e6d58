"""Ray Tune as the engine of highway-reproduce, and highway-sweep (Ray and Optuna optional)."""

import json
import os
import pathlib
import signal
import subprocess
import sys

import pytest
from safetensors.torch import load_file
import torch
import yaml

from decision_node import reproduce
from decision_node.config import config_from_args
from decision_node.sweep import load_sweep
from decision_node.sweep_report import best_values
from decision_node.sweep_run import _Reports
from decision_node.train import train

try:
    from ray import tune
except ImportError:                     # Ray is optional: the cluster test skips
    tune = None

SMALL = ['--eval-every', '1024', '--eval-episodes', '2', '--checkpoint-every', '1024',
         '--learning-starts', '512', '--buffer-size', '5000', '--learner', 'torch',
         '--num-envs', '16', '--batch-size', '32', '--train-every', '16']
"""A run of a few seconds: evaluations and checkpoints every 1,024 env steps. The torch
learner on 16 environments: on the compiled one a run this short can end before Tune has
handled its first checkpoint, and there would be nothing left to kill."""
STEPS = 4096


def _jobs(root, seeds):
    return [(f'overtake-limited-s{s}',
             reproduce.train_argv(root, 'overtake', 'limited', s, STEPS) + SMALL) for s in seeds]


def _tensors(path):
    return load_file(str(path))


def _assert_same_tensors(a, b):
    ta, tb = _tensors(a), _tensors(b)
    assert ta.keys() == tb.keys()
    for key in ta:
        assert torch.equal(ta[key], tb[key]), f'{a} and {b} differ in {key}'


def _python(code, cwd):
    return subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def test_trainer_and_demo_do_not_import_ray(tmp_path):
    code = ('import sys; import decision_node.train, decision_node.demo, decision_node.config, '
            'decision_node.reproduce, decision_node.sweep, decision_node.ray_runs; '
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('ray', 'optuna')))")
    result = _python(code, tmp_path)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == '[]'


def test_missing_ray_is_one_line_naming_the_install(tmp_path):
    space = tmp_path / 'space.yaml'
    space.write_text(yaml.safe_dump({'space': {'learning_rate': {'loguniform': [1e-4, 1e-3]}}}))
    for call in (f"reproduce.main(['run', '--root', {str(tmp_path)!r}, '--seeds', '0'])",
                 f"sweep.main([{str(space)!r}, '--out', {str(tmp_path / 'out')!r}])"):
        result = _python("import sys; sys.modules['ray'] = None; "
                         f'from decision_node import reproduce, sweep; sys.exit({call})',
                         tmp_path)
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 2 and len(lines) == 1, result.stderr
        assert "pip install 'ray[tune]==2.60.0'" in lines[0], lines[0]


def test_sweep_space_errors_name_the_field(tmp_path):
    cases = {'no_such_field': {'loguniform': [1e-4, 1e-3]},
             'learning_rate': {'gaussian': [0, 1]},
             'batch_size': {'loguniform': [64, 32]},
             'gamma': {'int': [0, 1]},
             'seed': {'choice': [0, 1]},
             'n_step': {'choice': [1, 0]}}
    for name, spec in cases.items():
        path = tmp_path / f'{name}.yaml'
        path.write_text(yaml.safe_dump({'space': {name: spec}}))
        with pytest.raises(ValueError, match=rf'^space\.{name}: '):
            load_sweep(path)
    path.write_text(yaml.safe_dump({'space': {'n_step': {'choice': [1]}}, 'objectiv': 'x'}))
    with pytest.raises(ValueError, match="unknown sweep setting 'objectiv'"):
        load_sweep(path)


def test_trial_reports_the_seed_mean_of_each_seed_best_evaluation():
    reports = _Reports(2, 'completion_minus_collisions')

    def figures(completion, collision):
        return {'completion_pct': completion, 'collision_pct': collision,
                'mean_speed_mps': 30.0, 'mean_return': 0.0}
    assert reports.add(0, 1000, figures(50, 10)) == []          # seed 1 has not evaluated yet
    assert reports.add(0, 2000, figures(20, 0)) == []
    (first,) = reports.add(1, 1000, figures(10, 0))
    assert first['step'] == 1000 and first['objective'] == pytest.approx((40 + 10) / 2)
    (second,) = reports.add(1, 2000, figures(80, 0))
    # Seed 0 keeps its step-1000 evaluation (40 > 20), seed 1 its step-2000 one (80).
    assert second['objective'] == pytest.approx((20 + 80) / 2)
    assert second['objective_best'] == pytest.approx((40 + 80) / 2)
    assert second['completion_pct'] == pytest.approx((50 + 80) / 2)


def test_best_yaml_is_a_highway_train_config(tmp_path):
    path = tmp_path / 'space.yaml'
    path.write_text(yaml.safe_dump({
        'preset': 'fast', 'base': {'total_steps': 60000, 'observation': 'limited'},
        'space': {'learning_rate': {'loguniform': [1e-4, 3e-3]}, 'n_step': {'choice': [1, 3]}}}))
    sweep = load_sweep(path)
    (tmp_path / 'best.yaml').write_text(yaml.safe_dump(
        best_values(sweep, {'learning_rate': 5e-4, 'n_step': 3})))
    config = config_from_args(['--config', str(tmp_path / 'best.yaml')])
    assert (config.learning_rate, config.n_step, config.total_steps,
            config.target_update_steps) == (5e-4, 3, 60000, 2000)


_KILL = {}
"""What :class:`_KillWorkerNode` saw and did (module state: Tune pickles its callbacks, and a
class at module level is pickled by name, without the cluster it reaches)."""


class _KillWorkerNode(tune.Callback if tune else object):
    """Removes ``_KILL['node']`` from the cluster once a trial there reported a checkpoint.

    ``_KILL['seen']`` gets (trial, node, step) of every result, ``_KILL['killed']`` the
    (trial, step) of the kill. The trial's process (Tune's ``pid`` of the result) is killed
    with the node.
    """

    def on_trial_result(self, iteration, trials, trial, result, **info):
        name = trial.config['job']['name']
        _KILL['seen'].append((name, result.get('node_id'), result.get('step')))
        if (_KILL['killed'] is None and result.get('node_id') == _KILL['node'].node_id
                and 'checkpoint_step' in result):
            _KILL['killed'] = (name, result['step'])
            _KILL['cluster'].remove_node(_KILL['node'], allow_graceful=False)
            # The trial's worker process outlives its raylet until it notices (about a
            # second): long enough, on a fast machine, to be sent its next step and finish
            # the run there. Kill it too, as a lost machine would.
            try:
                os.kill(result['pid'], signal.SIGKILL)
            except ProcessLookupError:
                pass


@pytest.mark.flaky(reruns=2, reruns_delay=5)  # races on 2 busy cores: 3 fails in a row = a bug
@pytest.mark.slow
def test_reproduce_on_two_nodes_survives_a_killed_node(tmp_path):
    """Two 1-CPU nodes run the two trials; the second node is killed after its trial's first
    checkpoint; that trial resumes on the first node from the checkpoint. Both runs end with
    the tensors of an uninterrupted serial run of the same seed."""
    ray = pytest.importorskip('ray')
    from ray.cluster_utils import Cluster

    from decision_node.ray_runs import run_trials, trial_outcomes

    root = tmp_path / 'runs'
    cluster = Cluster(initialize_head=True, head_node_args={'num_cpus': 1})
    worker = cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    head_id, worker_id = cluster.head_node.node_id, worker.node_id
    ray.init(address=cluster.address, log_to_driver=False)
    try:
        _KILL.update(cluster=cluster, node=worker, seen=[], killed=None)
        grid = run_trials(_jobs(root, (0, 1)), tmp_path / 'tune', callbacks=[_KillWorkerNode()])
        outcomes = trial_outcomes(grid)
    finally:
        ray.shutdown()
        cluster.shutdown()
    assert [status for _, status, _ in outcomes] == ['trained', 'trained'], outcomes
    assert {node for _, node, _ in _KILL['seen'] if node} == {head_id, worker_id}
    assert _KILL['killed'] is not None, _KILL['seen']
    name, killed_at = _KILL['killed']
    after = [(node, step) for trial, node, step in _KILL['seen']
             if trial == name and node != worker_id and step is not None]
    assert after and after[0][0] == head_id, (_KILL['killed'], _KILL['seen'])
    assert after[0][1] > killed_at, ('the resumed trial started over', killed_at, after)
    assert after[-1][1] == STEPS
    for seed in (0, 1):
        serial = tmp_path / f'serial-s{seed}'
        argv = reproduce.train_argv(root, 'overtake', 'limited', seed, STEPS) + SMALL
        train(config_from_args(argv + ['--out-dir', str(serial)]))
        ray_run = reproduce.run_dir(root, 'overtake', 'limited', seed)
        for policy in ('best.safetensors', 'final.safetensors'):
            _assert_same_tensors(serial / policy, ray_run / policy)
        assert json.loads((ray_run / 'done').read_text())['total_steps'] == STEPS
        saved = yaml.safe_load((ray_run / 'config.yaml').read_text())
        assert pathlib.Path(saved['out_dir']) == ray_run


def test_sweep_help_and_reproduce_engine_flags(tmp_path):
    result = subprocess.run([sys.executable, '-m', 'decision_node.sweep', '--help'],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and '--num-samples' in result.stdout
    assert '--objective' in result.stdout and 'completion_minus_collisions' in result.stdout
    # Finished runs are skipped by either engine (the ray one starts no Ray for none).
    for seed in (0, 1):
        out = reproduce.run_dir(tmp_path, 'overtake', 'limited', seed)
        out.mkdir(parents=True)
        (out / 'done').write_text(json.dumps({'wall_s': 1.0, 'total_steps': 1000}))
    for engine, says in (('ray', '2 finished, 0 as Ray Tune trials'),
                         ('processes', 'skipped (finished)')):
        code = ('import sys; from decision_node import reproduce; sys.exit(reproduce.main(['
                f"'run', '--engine', {engine!r}, '--root', {str(tmp_path)!r}, '--scenarios', "
                "'overtake', '--observations', 'limited', '--seeds', '0', '1', "
                "'--total-steps', '1000']))")
        result = _python(code, tmp_path)
        assert result.returncode == 0 and says in result.stdout, result.stdout + result.stderr


@pytest.mark.slow
def test_a_small_sweep_writes_its_table_plots_and_best_config(tmp_path):
    """Two trials of two seeds each on a local Ray: the table, one plot per field, best.yaml."""
    pytest.importorskip('optuna')
    from decision_node.sweep import main

    space = tmp_path / 'space.yaml'
    space.write_text(yaml.safe_dump({
        'preset': 'fast', 'base': {'scenario': 'overtake', 'observation': 'limited',
                                   'total_steps': 2048, 'eval_every': 1024, 'eval_episodes': 2,
                                   'learning_starts': 512, 'buffer_size': 4096},
        'space': {'learning_rate': {'loguniform': [1e-4, 3e-3]}, 'n_step': {'choice': [1, 3]}},
        'seeds': [0, 1], 'num_samples': 2, 'grace_steps': 1024, 'startup_trials': 1}))
    out = tmp_path / 'out'
    assert main([str(space), '--out', str(out), '--no-baseline', '--num-cpus', '2']) == 0
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['trials'] == 2 and summary['failed'] == 0
    table = (out / 'results.md').read_text().splitlines()
    assert len(table) == 2 + 2 and 'learning_rate' in table[0]
    assert (out / 'objective.png').read_bytes()[:4] == b'\x89PNG'
    config = config_from_args(['--config', str(out / 'best.yaml')])
    assert config.learning_rate == pytest.approx(summary['best']['learning_rate'])
    assert (config.n_step, config.total_steps) == (summary['best']['n_step'], 2048)
    runs = sorted(p.name for p in (out / 'trials').glob('*/s*'))
    assert runs == ['s0', 's0', 's1', 's1']
