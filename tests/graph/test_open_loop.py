"""Open-loop regression, as docs/bags.md describes it: a recorded run's inputs replayed into a
dqn_policy, its decisions recorded and compared with the recorded ones."""

import json
import signal
import subprocess
import sys

from highway_bringup import LOCKSTEP_WAITS


def test_replayed_inputs_give_the_recorded_decisions(tmp_path, nodes, peer, domain_id,
                                                     bag_domain_id):
    env = nodes.env
    out = tmp_path / 'run'
    run = subprocess.run([sys.executable, '-m', 'highway_bringup.run', '--out', str(out),
                          '--domain-id', str(bag_domain_id), '--episodes', '1', '--seed',
                          '2000000001', '--policy', 'oncoming-full', '--no-filmstrip'],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    recorded = [json.loads(line) for line in (out / 'decisions.jsonl').read_text().splitlines()]
    # The same policy, alone, on sim time, fed by the player; a recorder for its decisions.
    # As in the recorded lockstep run, it waits for the previous tick's path (1 s); and it
    # answers a tick however late (a loaded machine), since no graph waits on it here.
    policy = nodes.start('decision_node.dqn_policy_node', '-p', 'use_sim_time:=true', '-p',
                         'policy:=oncoming-full', '-p',
                         f"path_wait_s:={LOCKSTEP_WAITS['dqn_policy']['path_wait_s']}", '-p',
                         'stale_after_ticks:=1000000')
    new_bag = tmp_path / 'new'
    ready = tmp_path / 'recorder.ready'
    recorder = subprocess.Popen([sys.executable, '-m', 'highway_bringup.record', '-o',
                                 str(new_bag), '--topics', 'decision/target', '--ready-file',
                                 str(ready)], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    # The recorder is matched with the policy's publisher; the player waits for the policy.
    peer.wait_for(ready.exists, timeout_s=120, what='the recorder matched with the policy',
                  procs=[policy])
    replay = subprocess.run([sys.executable, '-m', 'highway_bringup.replay', str(out / 'bag'),
                             '--topics', '/clock', 'ego/odometry', 'traffic/objects',
                             'sim/episode', 'planning/trajectory', '--wait-for-subscribers',
                             # The lockstep run was recorded at ~25x real time; a policy that
                             # falls 2 ticks of sim time behind (a loaded machine) rightly
                             # publishes nothing for a stale observation, so replay slower.
                             '--rate', '0.25'],
                            env=env, capture_output=True, text=True, timeout=300)
    assert replay.returncode == 0, replay.stdout + replay.stderr
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=60) == 0
    compare = subprocess.run([sys.executable, '-m', 'highway_bringup.bag_tools', 'compare',
                              str(out / 'bag'), str(new_bag), '--topic', 'decision/target',
                              '--json'], capture_output=True, text=True, timeout=120)
    assert compare.returncode in (0, 1), compare.stderr
    figures = json.loads(compare.stdout)
    # Every decision the replay reproduced equals the recorded one (the same policy on the
    # same inputs). Nearly all are in both bags: a DDS writer can match a new reader a little
    # after the reader matched it, so under load the first messages may miss a recorder.
    assert figures['differing'] == 0, figures
    assert figures['common_stamps'] >= 0.9 * len(recorded), figures
