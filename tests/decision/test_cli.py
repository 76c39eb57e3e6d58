"""The command-line tools as a user runs them: help, errors, outputs."""

import json
import os
import pathlib
import subprocess
import sys

import pytest
import torch

from decision_node.agent import NetworkSpec, QNetwork, save_checkpoint

BIN = os.path.dirname(sys.executable)


def run(tool, *args, timeout=300):
    return subprocess.run([os.path.join(BIN, tool), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout)


@pytest.mark.parametrize('tool', ['highway-demo', 'highway-train', 'highway-evaluate',
                                  'highway-reproduce', 'highway-ensemble'])
def test_help(tool):
    result = run(tool, '--help')
    assert result.returncode == 0 and 'usage' in result.stdout


def test_switches_show_a_default_that_means_what_it_says():
    # highway-demo: '--no-shield ... (default: True)' read as 'the shield is off by default'.
    text = ' '.join(run('highway-demo', '--help').stdout.split())
    assert '--shield, --no-shield' in text and '(default: True)' in text
    assert 'without the safety shield' not in text and '(default: None)' not in text
    text = ' '.join(run('highway-run', '--help').stdout.split())
    assert "--no-shield turn the safety shield of the decision node off (the paper's agent " \
           'alone) --no-record' in text
    assert '(default: None)' not in text and '(default: False)' not in text


def test_evaluate_a_checkpoint_and_write_json(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / 'p.safetensors'
    save_checkpoint(path, QNetwork(NetworkSpec((13,), 11)),
                    {'config': {'scenario': 'overtake', 'observation': 'limited'}})
    result = run('highway-evaluate', path, path, '--episodes', 5, '--json-file',
                 tmp_path / 'r.json')
    assert result.returncode == 0, result.stderr
    assert 'mean across policies' in result.stdout and 'off (default)' in result.stdout
    rows = json.loads((tmp_path / 'r.json').read_text())
    assert len(rows) == 2 and rows[0] == rows[1] and rows[0]['episodes'] == 5
    assert (rows[0]['shield'], rows[0]['shield_source']) == (False, 'default')
    # --json: the same figures as JSON on stdout, nothing else there.
    result = run('highway-evaluate', path, path, '--episodes', 5, '--json')
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout) == rows


def test_evaluate_from_a_later_test_episode(tmp_path):
    # --first-episode K: test episodes K, K+1, ...: two halves make up the whole, and a
    # later slice is other episodes than the first.
    torch.manual_seed(1)
    path = tmp_path / 'p.safetensors'
    save_checkpoint(path, QNetwork(NetworkSpec((13,), 11)),
                    {'config': {'scenario': 'overtake', 'observation': 'limited'}})
    rows = {}
    for first, n in ((0, 6), (0, 3), (3, 3)):
        result = run('highway-evaluate', path, '--episodes', n, '--first-episode', first,
                     '--json')
        assert result.returncode == 0, result.stderr
        rows[first, n] = json.loads(result.stdout)[0]
        assert rows[first, n]['first_episode'] == first
    whole = rows[0, 6]['mean_return'] * 6
    assert whole == pytest.approx((rows[0, 3]['mean_return'] + rows[3, 3]['mean_return']) * 3)
    assert rows[0, 3]['mean_return'] != rows[3, 3]['mean_return']
    for bad in (-1, 999_999_990):      # the test seeds end where the training configs begin
        result = run('highway-evaluate', path, '--first-episode', bad, '--episodes', 20)
        assert result.returncode == 2 and '--first-episode must be >= 0' in result.stderr


def test_evaluate_rejects_bad_files_in_one_line(tmp_path):
    bad = tmp_path / 'bad.safetensors'
    bad.write_bytes(b'\x00' * 100)
    result = run('highway-evaluate', bad)
    assert result.returncode == 2
    assert result.stderr.count('\n') == 1 and 'bad.safetensors' in result.stderr
    assert 'Traceback' not in result.stderr
    result = run('highway-evaluate', 'no-such-policy')
    assert result.returncode == 2 and 'neither a checkpoint' in result.stderr


def test_evaluate_scenario_overrides(tmp_path):
    path = tmp_path / 'p.safetensors'
    save_checkpoint(path, QNetwork(NetworkSpec((13,), 11)),
                    {'config': {'scenario': 'overtake', 'observation': 'full'}})
    (tmp_path / 'variant.yaml').write_text('max_duration_s: 4.0\n')
    result = run('highway-evaluate', path, '--episodes', 3, '--scenario-config',
                 tmp_path / 'variant.yaml', '--json-file', tmp_path / 'r.json')
    assert result.returncode == 0, result.stderr
    assert json.loads((tmp_path / 'r.json').read_text())[0]['mean_length_steps'] <= 20
    (tmp_path / 'wrong.yaml').write_text('lanes: 3\n')
    result = run('highway-evaluate', path, '--scenario-config', tmp_path / 'wrong.yaml')
    assert result.returncode == 2 and "unknown ScenarioParams field 'lanes'" in result.stderr


def test_evaluate_scenario_overrides_with_a_params_file_reach_every_policy(tmp_path):
    # --scenario-config changes the params file's scenario for each policy, not the first only.
    params = pathlib.Path(__file__).resolve().parents[2] / 'bringup' / 'config' / 'highway.yaml'
    (tmp_path / 'variant.yaml').write_text('max_duration_s: 4.0\n')
    result = run('highway-evaluate', 'oncoming-full', 'oncoming-limited', '--episodes', 2,
                 '--params-file', params, '--scenario-config', tmp_path / 'variant.yaml',
                 '--json-file', tmp_path / 'r.json')
    assert result.returncode == 0, result.stderr
    rows = json.loads((tmp_path / 'r.json').read_text())
    assert [r['policy'] for r in rows] == ['oncoming-full', 'oncoming-limited']
    assert all(r['shield'] and r['shield_source'] == 'params file' for r in rows), rows
    assert 'on (params file)' in result.stdout
    assert all(r['mean_length_steps'] <= 20 for r in rows), rows


def test_demo_writes_a_filmstrip(tmp_path):
    result = run('highway-demo', '--episodes', 2, '--scenario', 'overtake', '--out', tmp_path)
    assert result.returncode == 0, result.stderr
    assert 'summary: completed' in result.stdout
    # Episodes are numbered from 0, as in sim/episode, highway-run and the bags.
    assert '  episode 0 (seed 0)' in result.stdout and '  episode 1 (seed 1)' in result.stdout
    assert 'filmstrip of episode 0' in result.stdout
    png = tmp_path / 'overtake_episode.png'
    assert png.exists() and png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
