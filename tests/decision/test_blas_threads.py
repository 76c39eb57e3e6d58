"""The trainer and the evaluator cap their thread pools (spinning threads take shared cores)."""

import json
import os
import subprocess
import sys

SCRIPT = """
import json
from threadpoolctl import threadpool_info
from decision_node.fast_learner import limit_blas_threads
limit_blas_threads({count})
print(json.dumps([(i['filepath'], i['num_threads']) for i in threadpool_info()
                  if i['user_api'] == 'blas']))
"""


def blas_threads(count, env_threads):
    """{library: threads} in a fresh process whose environment asks for ``env_threads``."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS=str(env_threads))
    out = subprocess.run([sys.executable, '-c', SCRIPT.format(count=count)], env=env,
                         capture_output=True, text=True, check=True, timeout=120).stdout
    return dict(json.loads(out.strip().splitlines()[-1]))


def test_numpy_and_scipy_blas_are_capped_whatever_the_environment_asks():
    threads = blas_threads(1, env_threads=2)
    assert len(threads) >= 2, threads                   # numpy's and scipy's OpenBLAS
    assert set(threads.values()) == {1}, threads
    if (os.cpu_count() or 1) >= 2:                      # OpenBLAS may cap at the cores
        assert set(blas_threads(2, env_threads=1).values()) == {2}


def test_a_training_sets_its_share_of_the_cores_and_refuses_a_negative_one(tmp_path):
    import numba
    import pytest

    from decision_node.config import TrainConfig
    from decision_node.train import train
    before = numba.get_num_threads()
    config = TrainConfig(scenario='overtake', observation='limited', num_envs=4,
                         total_steps=400, learning_starts=200, train_every=4, eval_every=400,
                         eval_episodes=2, checkpoint_every=400, buffer_size=1_000,
                         progress=False, threads=1, out_dir=str(tmp_path / 'run'))
    try:
        train(config)
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(before)
    with pytest.raises(ValueError, match='TrainConfig.threads must be >= 0, got -1'):
        TrainConfig(threads=-1)


EVALUATE = """
import json, numba
from threadpoolctl import threadpool_info
from decision_node.evaluate import main
assert main({argv!r}) == 0
print(json.dumps([numba.get_num_threads()] + [i['num_threads'] for i in threadpool_info()
                                              if i['user_api'] == 'blas']))
"""


def test_an_evaluation_takes_the_threads_it_is_given_and_refuses_a_negative_count():
    argv = ['overtake-limited', '--episodes', '2', '--shield', '--threads', '1', '--json']
    out = subprocess.run([sys.executable, '-c', EVALUATE.format(argv=argv)],
                         capture_output=True, text=True, check=True, timeout=300).stdout
    assert set(json.loads(out.strip().splitlines()[-1])) == {1}
    bad = subprocess.run([sys.executable, '-m', 'decision_node.evaluate', 'overtake-limited',
                          '--threads', '-1'], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2
    assert '--threads must be >= 0 (0: every core), got -1' in bad.stderr


SELECT = """
import json, pathlib, sys, numba
from decision_node.generalize import main
assert main(['select', '--runs', sys.argv[1], '--threads', '1']) == 0
print(json.dumps(numba.get_num_threads()))
"""


def test_the_other_evaluating_commands_take_threads_too(tmp_path):
    # select on a folder without runs selects nothing, on the threads it was given
    out = subprocess.run([sys.executable, '-c', SELECT, str(tmp_path)], capture_output=True,
                         text=True, check=True, timeout=300).stdout
    assert json.loads(out.strip().splitlines()[-1]) == 1
    for module, argv in (('generalize', ['select', '--threads', '-1']),
                         ('ensemble', [str(tmp_path / 'e.safetensors'), 'overtake-limited',
                                       'overtake-full', '--test', '--threads', '-1'])):
        call = f'from decision_node.{module} import main; raise SystemExit(main({argv!r}))'
        bad = subprocess.run([sys.executable, '-c', call], capture_output=True, text=True,
                             timeout=120)
        assert bad.returncode == 2, bad.stderr
        assert '--threads must be >= 0 (0: every core), got -1' in bad.stderr
    assert not (tmp_path / 'e.safetensors').exists()        # refused before it wrote
