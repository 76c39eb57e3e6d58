"""``highway-ensemble --test / --ship``: test a Q-ensemble as the generalists are, ship it.

The test is the generalists' (``highway-generalize report``, ``highway-distil generalists``):
the ensemble drives ``--episodes`` held-out episodes of its members' training scenario
(seeds :data:`~decision_node.evaluation.TEST_SEED_BASE` + k, configurations drawn from each
seed) and ``--paper-episodes`` of each of the paper's two scenarios, with the shield when
its members were trained with it. The figures go to ``<OUT>.test.json`` beside the
checkpoint, keyed by a digest of the checkpoint's content (its tensors and metadata, not its
bytes, which safetensors does not order): a test of the same ensemble is not run again.
``--ship NAME`` copies the checkpoint to the shipped policies with a sidecar of those
figures; a shielded ensemble is shipped only if it reaches the paper's best completion on
both scenarios (the rule ``highway-generalize report --ship`` applies to single runs).
"""

import argparse
import hashlib
import json
import pathlib
import re
import shutil

from .evaluation import TEST_SEED_BASE, evaluate_policy
from .evaluate import add_threads_argument
from .registry import POLICY_DIR, load_policy
from .reproduce import PAPER_TABLE_III, below_paper_best

PAPER_SCENARIOS = ('overtake', 'oncoming')


def result_file(out):
    """Where the test figures of the checkpoint ``out`` are kept."""
    out = pathlib.Path(out)
    return out.with_name(out.name.removesuffix('.safetensors') + '.test.json')


def content_digest(path):
    """SHA-256 of a checkpoint's metadata and tensors, whatever order the file holds them in."""
    from safetensors import safe_open
    digest = hashlib.sha256()
    with safe_open(str(path), 'np') as f:
        digest.update(json.dumps(f.metadata(), sort_keys=True).encode())
        for key in sorted(f.keys()):
            tensor = f.get_tensor(key)
            digest.update(f'{key} {tensor.dtype} {tensor.shape}'.encode())
            digest.update(tensor.tobytes())
    return digest.hexdigest()


def evaluate_ensemble(out, episodes, paper_episodes):
    """Test the checkpoint ``out``; returns {'content', 'test', 'overtake', 'oncoming', ..}."""
    from highway_gym.shield import ShieldParams
    digest = content_digest(out)
    path = result_file(out)
    known = _known(path)
    if known and known.get('content') == digest and known['test']['episodes'] == episodes and all(
            known[s]['episodes'] == paper_episodes for s in PAPER_SCENARIOS):
        return known
    policy, scenario, observation = load_policy(out)
    if policy.metadata['config'].get('env_id') or observation not in PAPER_TABLE_III:
        raise ValueError(f'{out}: --test covers policies of the highway scenarios; evaluate '
                         'a Gymnasium-task policy with highway-evaluate')
    shield = ShieldParams() if policy.metadata['config'].get('shield') else None
    result = {'content': digest, 'scenario': scenario, 'shield': shield is not None}
    runs = [('test', scenario, episodes)] + [(s, s, paper_episodes) for s in PAPER_SCENARIOS]
    for key, name, n in runs:
        print(f'highway-ensemble: testing on {n} {name} episodes', flush=True)
        result[key] = evaluate_policy(policy, name, observation, n, TEST_SEED_BASE,
                                      shield_params=shield)[0].as_dict()
    path.write_text(json.dumps(result, indent=2, sort_keys=True) + '\n')
    return result


def _known(path):
    """The figures kept in ``path``, or None when there are none or they are unreadable."""
    try:
        known = json.loads(path.read_text())
        return known if all(isinstance(known.get(k), dict) and 'episodes' in known[k]
                            for k in ('test',) + PAPER_SCENARIOS) else None
    except (OSError, ValueError, AttributeError):
        return None


def ship_ensemble(out, name, result, members, target=None):
    """Copy the ensemble ``out`` to ``<target>/<name>.safetensors`` with its sidecar.

    Raises ``ValueError`` naming the scenario when a shielded ensemble misses the paper's
    best completion there.
    """
    target = pathlib.Path(target or POLICY_DIR)
    policy, scenario, observation = load_policy(out)
    missed = below_paper_best(result, observation)
    if result['shield'] and missed:
        raise ValueError(f'{out}: completes {result[missed[0]]["completion_pct"]:.1f} % on '
                         f"{missed[0]}, below the paper's best; not shipped")
    shutil.copyfile(out, target / f'{name}.safetensors')
    entry = dict(policy.metadata.get('ensemble') or {})
    entry.pop('networks', None)
    entry['member_files'] = [str(pathlib.Path(m).resolve()) for m in members]
    seeds = f'{TEST_SEED_BASE} + 0..{result["test"]["episodes"] - 1}'
    sidecar = {'name': name, 'scenario': scenario, 'observation': observation,
               'trained_in': str(pathlib.Path(members[0]).resolve().parent),
               'weights': pathlib.Path(out).name, 'config': policy.metadata.get('config'),
               'shield': result['shield'], 'ensemble': entry,
               'test': dict(result['test'], seeds=seeds,
                            configurations='held out: drawn from each test seed'),
               'paper_scenarios': {s: result[s] for s in PAPER_SCENARIOS}}
    (target / f'{name}.json').write_text(json.dumps(sidecar, indent=2) + '\n')
    print(f'highway-ensemble: shipped {name} from {out}')


def policy_name(text):
    """A shipped policy's name: letters, digits, '-', '_' and '.', not starting with '.'."""
    if not re.fullmatch(r'[A-Za-z0-9_-][A-Za-z0-9_.-]*', text):
        raise argparse.ArgumentTypeError(
            f'{text!r}: a policy name is letters, digits, "-", "_" and "." (no path)')
    return text.removesuffix('.safetensors')


def add_arguments(parser):
    """The test and ship options of ``highway-ensemble``."""
    parser.add_argument('--test', action='store_true',
                        help='test the ensemble on held-out episodes of its scenario and on '
                             "the paper's two (figures in <OUT>.test.json)")
    parser.add_argument('--episodes', type=int, default=10_000,
                        help='held-out test episodes (with --test)')
    parser.add_argument('--paper-episodes', type=int, default=1_000,
                        help="episodes of each of the paper's scenarios (with --test)")
    parser.add_argument('--ship', metavar='NAME', type=policy_name,
                        help='ship the tested ensemble as the policy NAME (implies --test)')
    parser.add_argument('--policy-dir', type=pathlib.Path, default=POLICY_DIR,
                        help='where --ship writes (the shipped policies)')
    add_threads_argument(parser)


def run(args):
    """Test and ship as the options ask; returns the exit status."""
    if not (args.test or args.ship):
        return 0
    result = evaluate_ensemble(args.out, args.episodes, args.paper_episodes)
    line = ', '.join(f'{k} {result[k]["completion_pct"]:.2f} % done '
                     f'{result[k]["collision_pct"]:.2f} % collisions'
                     for k in ('test',) + PAPER_SCENARIOS)
    print(f'highway-ensemble: {line}')
    if args.ship:
        ship_ensemble(args.out, args.ship, result, args.members, args.policy_dir)
    return 0
