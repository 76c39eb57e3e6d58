"""``highway-distil generalists``: distil the shipped plain generalists, test them, ship the best.

For each observation, the shipped ``mixed-<obs>`` (trained without the shield; ``--base
OBS=CHECKPOINT`` names another network) gets a safety head (:mod:`decision_node.distil`) for
each seed, in ``<runs>/distil-<obs>-s<seed>/``; with ``--threshold-candidates`` its threshold
is then chosen from how it drives on evaluation episodes
(:func:`~decision_node.distil_tune.select_threshold`, into ``selected.safetensors``). Each
is tested without the shield, driving with its head, on the held-out ``mixed`` episodes and
on the paper's two scenarios (test seeds; results in ``test.json`` beside the checkpoint, a
run or a test already done is skipped). ``--ship`` copies the best seed (``selection_key``
of the held-out figures, as ``highway-generalize report --ship`` chooses) to
``mixed-<obs>-distilled`` with a sidecar of those figures.
"""

import argparse
import json
import pathlib
import shutil

from .distil import META_KEY, distil
from .distil_tune import select_threshold, threshold_candidates
from .evaluation import TEST_SEED_BASE, evaluate_policy, selection_key
from .registry import POLICY_DIR, load_policy

OBSERVATIONS = ('full', 'limited', 'grid')


def distil_and_test(folder, base, observation, seed, args):
    """Distil ``base`` into ``folder/distilled.safetensors`` and test it; the test's dict."""
    out = folder / 'distilled.safetensors'
    fresh = not out.exists()                # new weights here are tested again
    if fresh:
        folder.mkdir(parents=True, exist_ok=True)
        print(f'highway-distil: {base} seed {seed} -> {out}', flush=True)
        distil(base, out, args.steps, args.epochs, args.threshold, seed,
               progress=args.progress, head=args.head,
               max_unsafe_called_safe=args.max_unsafe_called_safe)
    if args.threshold_candidates:
        out = folder / 'selected.safetensors'
        if fresh or not _selected_as_asked(out, args):
            print(f'highway-distil: choosing the threshold of {folder.name}', flush=True)
            select_threshold(folder / 'distilled.safetensors', out, args.threshold_candidates,
                             args.threshold_max_collision_pct, args.threshold_episodes,
                             args.threshold_first_episode)
            fresh = True
    result_file = folder / 'test.json'
    if result_file.exists() and not fresh:
        result = json.loads(result_file.read_text())
        if (result['test']['episodes'] == args.episodes
                and result.get('weights', 'distilled.safetensors') == out.name):
            return result
    policy, _, _ = load_policy(out)
    print(f'highway-distil: testing {out}', flush=True)
    result = {'weights': out.name,
              'test': evaluate_policy(policy, 'mixed', observation, args.episodes,
                                      TEST_SEED_BASE)[0].as_dict()}
    for scenario in ('overtake', 'oncoming'):
        result[scenario] = evaluate_policy(policy, scenario, observation, args.paper_episodes,
                                           TEST_SEED_BASE)[0].as_dict()
    result_file.write_text(json.dumps(result, indent=2, sort_keys=True) + '\n')
    return result


def _selected_as_asked(path, args):
    """Whether ``path`` holds a threshold chosen with the options given now."""
    if not path.exists():
        return False
    record = load_policy(path)[0].metadata[META_KEY].get('driven_threshold', {})
    asked = (threshold_candidates(args.threshold_candidates),
             float(args.threshold_max_collision_pct), args.threshold_episodes,
             args.threshold_first_episode)
    return asked == (record.get('candidates'), record.get('max_collision_pct'),
                     record.get('episodes'), record.get('first_episode'))


def ship(observation, folder, result, target=None):
    """Copy ``folder``'s distilled policy to ``mixed-<obs>-distilled`` with its sidecar."""
    target = target or POLICY_DIR
    name = f'mixed-{observation}-distilled'
    weights = folder / result.get('weights', 'distilled.safetensors')
    policy, _, _ = load_policy(weights)
    info = dict(policy.metadata[META_KEY])
    info.pop('history', None)
    shutil.copyfile(weights, target / f'{name}.safetensors')
    sidecar = {'name': name, 'scenario': 'mixed', 'observation': observation,
               'trained_in': str(folder), 'weights': weights.name,
               'config': policy.metadata.get('config'), 'shield': False,
               'safety_head': info,
               'test': dict(result['test'],
                            seeds=f'{TEST_SEED_BASE} + 0..{result["test"]["episodes"] - 1}',
                            configurations='held out: drawn from each test seed'),
               'paper_scenarios': {s: result[s] for s in ('overtake', 'oncoming')}}
    (target / f'{name}.json').write_text(json.dumps(sidecar, indent=2) + '\n')
    print(f'highway-distil: shipped {name} from {folder}')


def cmd_generalists(args):
    """Distil, test and (with --ship) ship; prints one line per run."""
    bases = dict(args.base)
    for observation in args.observations:
        base = bases.get(observation, f'mixed-{observation}')
        rows = []
        for seed in args.seeds:
            folder = args.runs / f'distil-{observation}-s{seed}'
            result = distil_and_test(folder, base, observation, seed, args)
            t = result['test']
            print(f'{folder.name}: held-out {t["completion_pct"]:.2f} % done, '
                  f'{t["collision_pct"]:.2f} % collisions ({t["episodes"]} episodes); '
                  f'overtake {result["overtake"]["completion_pct"]:.1f} %, oncoming '
                  f'{result["oncoming"]["completion_pct"]:.1f} %', flush=True)
            rows.append((folder, result))
        if args.ship and rows:
            folder, result = max(rows, key=lambda r: selection_key(r[1]['test']))
            ship(observation, folder, result, args.policy_dir)
    return 0


def add_arguments(p):
    """The options of ``highway-distil generalists``."""
    p.add_argument('--runs', type=pathlib.Path, default=pathlib.Path('runs/distil'),
                   help='folder of the distilled runs')
    p.add_argument('--observations', nargs='+', default=list(OBSERVATIONS),
                   choices=OBSERVATIONS)
    p.add_argument('--base', type=_base_argument, action='append', default=[],
                   metavar='OBS=CHECKPOINT',
                   help='the network to distil for an observation (default: the shipped '
                        'mixed-<obs>); may be given once per observation')
    p.add_argument('--seeds', nargs='+', type=int, default=[0, 1, 2])
    p.add_argument('--episodes', type=int, default=10_000,
                   help='held-out mixed test episodes per run')
    p.add_argument('--paper-episodes', type=int, default=1_000,
                   help="episodes of each of the paper's scenarios")
    p.add_argument('--ship', action='store_true',
                   help='ship the best seed of each observation as mixed-<obs>-distilled')
    p.add_argument('--policy-dir', type=pathlib.Path, default=POLICY_DIR,
                   help='where --ship writes (the shipped policies)')


def _base_argument(text):
    """``OBS=CHECKPOINT`` of ``--base``, as (observation, checkpoint)."""
    observation, sep, checkpoint = text.partition('=')
    if not sep or observation not in OBSERVATIONS or not checkpoint:
        raise argparse.ArgumentTypeError(f'expected OBS=CHECKPOINT with OBS one of '
                                         f'{", ".join(OBSERVATIONS)}, got {text!r}')
    return observation, checkpoint
