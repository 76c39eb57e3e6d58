#!/usr/bin/env python3
"""Throughput of the in-process decision step, against highway-env where it is installed.

One *env step* is the whole decision step of :mod:`highway_gym.envs`: action decoding, the
quintic planner, the longitudinal controller, 0.2 s of simulation, reward, observation and
same-step autoreset of finished episodes. Actions are random: per environment and step, with
probability ``--replan-prob`` a uniformly drawn target action, else the keep action. The action
arrays are drawn before the clock starts, so the figures are those of the environment alone.

For every scenario and batch size B the benchmark steps a :class:`HighwayVecEnv` of B
environments; at B = 1 it also steps the single-environment :class:`HighwayEnv`, both the raw
class and through ``gymnasium.make`` (with Gymnasium's wrappers). Each measurement is a warm-up
(numba's load or compilation is excluded; it runs until at least one episode has been reset)
followed by ``--repeats`` (5) timed runs of ``--seconds / --repeats`` each; the median is reported.

``highway`` is measured with 4 lanes and 24 same-direction cars that change lanes (MOBIL on;
``BENCH_OVERRIDES``), against its own targets (``SCENARIO_TARGETS``).

The peer, highway-env (``two-way-v0``: the oncoming scenario, ``highway-fast-v0``: overtake and
highway), runs in its
own virtualenv (default ``.venv-peer``, see bench/README.md) as a subprocess of this script,
after our measurements, so that the two never share the CPUs; it is skipped cleanly when that
interpreter or ``highway_env`` is missing.

    .venv/bin/python bench/sim_throughput.py                     # ~1 minute
    .venv/bin/python bench/sim_throughput.py --batch-sizes 1 4096 --no-peer --json out/b.json
"""

import argparse
import json
import os
from pathlib import Path
import platform
import statistics
import subprocess
import sys
import time

REPO = Path(__file__).resolve().parents[1]
DEFAULT_PEER_PYTHON = REPO / '.venv-peer' / 'bin' / 'python'
PEER_ENVS = (('two-way-v0', ('oncoming',)), ('highway-fast-v0', ('overtake', 'highway')))
"""highway-env ids measured, with the scenarios of ours they are compared with."""

BENCH_OVERRIDES = {'highway': {'n_lanes': 4, 'n_slow': 24, 'slow_lanes': 4,
                               'init_range_m': 600.0}}
"""Scenario fields the benchmark sets: ``highway`` is measured with 4 lanes and 24 cars that
change lanes (MOBIL on), denser than the named scenario's 3-4 lanes and 6-12 cars
(``--highway-cars`` sets the count)."""

HIGHWAY_MIN_CARS = 20
"""The highway batch target holds for 4 lanes and at least this many cars."""


def bench_overrides(scenario, highway_cars=None):
    """The scenario fields measured for ``scenario`` (``highway_cars``: its car count)."""
    overrides = dict(BENCH_OVERRIDES.get(scenario, {}))
    if scenario == 'highway' and highway_cars is not None:
        overrides['n_slow'] = int(highway_cars)
    return overrides or None

SCENARIO_TARGETS = {'highway': (10_000, 500_000)}
"""(one env, batch) targets of the scenarios whose targets are not DESIGN.md's."""

TARGET_SINGLE = 20_000
"""DESIGN.md: decision steps/s of one environment."""

TARGET_BATCH = 1_000_000
"""DESIGN.md: env steps/s summed over a vectorised batch at B = TARGET_BATCH_SIZE."""

TARGET_BATCH_SIZE = 4096


# -- helpers shared by both interpreters (standard library only) -----------------------------

def _timed_repeats(step, seconds, repeats):
    """Run ``step()`` for ``repeats`` slices of ``seconds / repeats``; (steps, wall s) each."""
    out = []
    slice_s = seconds / repeats
    clock = time.perf_counter
    for _ in range(repeats):
        n = 0
        t0 = clock()
        deadline = t0 + slice_s
        while True:
            step()
            n += 1
            t = clock()
            if t >= deadline:
                break
        out.append((n, t - t0))
    return out


# -- the peer (runs under the peer's interpreter) ---------------------------------------------

def peer_worker(env_id, seconds, repeats, seed):
    """Measure highway-env ``env_id`` with random actions; print one JSON object."""
    os.environ.setdefault('PYGAME_HIDE_SUPPORT_PROMPT', '1')
    os.environ.setdefault('SDL_VIDEODRIVER', 'dummy')
    try:
        import gymnasium as gym
        import highway_env
        import numpy as np
    except Exception as exc:                                  # noqa: BLE001 - report any
        print(json.dumps({'env_id': env_id, 'error': f'import failed: {exc!r}'}))
        return
    gym.register_envs(highway_env)
    t0 = time.perf_counter()
    env = gym.make(env_id)
    env.reset(seed=seed)
    n_actions = int(env.action_space.n)
    actions = np.random.default_rng(seed).integers(0, n_actions, 1 << 16).tolist()
    state = {'i': 0, 'episodes': 0}

    def step():
        i = state['i']
        state['i'] = i + 1
        _, _, terminated, truncated, _ = env.step(actions[i & 0xFFFF])
        if terminated or truncated:
            state['episodes'] += 1
            env.reset()

    step()
    first_s = time.perf_counter() - t0
    for _ in range(3):
        step()
    state['episodes'] = 0
    runs = _timed_repeats(step, seconds, repeats)
    cfg = env.unwrapped.config
    env.reset(seed=seed)
    n_vehicles = len(env.unwrapped.road.vehicles)
    steps = sum(n for n, _ in runs)
    print(json.dumps({
        'env_id': env_id, 'highway_env': getattr(highway_env, '__version__', '?'),
        'gymnasium': gym.__version__, 'numpy': np.__version__, 'python': platform.python_version(),
        'steps_per_s': statistics.median(n / t for n, t in runs),
        'runs': [[n, t] for n, t in runs], 'steps': steps, 'episodes': state['episodes'],
        'first_step_s': first_s, 'n_actions': n_actions,
        'policy_frequency': cfg.get('policy_frequency'),
        'simulation_frequency': cfg.get('simulation_frequency'),
        'vehicles_count': cfg.get('vehicles_count'), 'vehicles_after_reset': n_vehicles,
        'duration': cfg.get('duration'),
        'observation': (cfg.get('observation') or {}).get('type'),
    }))


def run_peer(peer_python, env_id, seconds, repeats, seed):
    """Run :func:`peer_worker` under ``peer_python``; a dict, with 'error' when it failed."""
    if not Path(peer_python).exists():
        return {'env_id': env_id, 'error': f'no peer interpreter at {peer_python}'}
    cmd = [str(peer_python), str(Path(__file__).resolve()), '--peer-worker', env_id,
           '--seconds', str(seconds), '--repeats', str(repeats), '--seed', str(seed)]
    env = dict(os.environ, PYGAME_HIDE_SUPPORT_PROMPT='1', SDL_VIDEODRIVER='dummy')
    env.pop('PYTHONPATH', None)
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env,
                              timeout=3 * seconds + 120)
    except subprocess.TimeoutExpired:
        return {'env_id': env_id, 'error': 'timed out'}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith('{')]
    if proc.returncode != 0 or not lines:
        tail = (proc.stderr or proc.stdout).strip().splitlines()[-1:] or ['?']
        return {'env_id': env_id, 'error': f'exit {proc.returncode}: {tail[0]}'}
    return json.loads(lines[-1])


# -- ours ------------------------------------------------------------------------------------

def _action_pool(rng, n_envs, n_targets, keep, replan_prob):
    """(P, n_envs) int64 random actions: a target with ``replan_prob``, else keep."""
    import numpy as np
    rows = max(64, min(1 << 16, (1 << 21) // n_envs))
    acts = np.full((rows, n_envs), keep, dtype=np.int64)
    mask = rng.random((rows, n_envs)) < replan_prob
    acts[mask] = rng.integers(0, n_targets, int(mask.sum()))
    return acts


def measure_ours(kind, scenario, batch, observation, replan_prob, seconds, repeats, seed,
                 highway_cars=None):
    """Measure one configuration of ours; ``kind`` is 'vec', 'single' or 'make'."""
    import gymnasium as gym
    import numpy as np

    from highway_gym import ENV_IDS
    from highway_gym.envs import HighwayEnv, HighwayVecEnv

    t0 = time.perf_counter()
    overrides = bench_overrides(scenario, highway_cars)
    if kind == 'vec':
        env = HighwayVecEnv(batch, scenario, observation=observation,
                            scenario_overrides=overrides)
        codec = env.core.codec
    elif kind == 'single':
        env = HighwayEnv(scenario, observation=observation, scenario_overrides=overrides)
        codec = env.core.codec
    else:
        env = gym.make(ENV_IDS[scenario], observation=observation,
                       scenario_overrides=overrides)
        codec = env.unwrapped.core.codec
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    pool = _action_pool(rng, batch, codec.keep_action, codec.keep_action, replan_prob)
    row_replans = np.count_nonzero(pool != codec.keep_action, axis=1)
    n_rows = pool.shape[0]
    state = {'i': 0}
    infeasible, done = [], []

    if kind == 'vec':
        rows = list(pool)                    # row views: no indexing cost inside the loop

        def step():
            i = state['i']
            state['i'] = i + 1
            _, _, terminated, truncated, info = env.step(rows[i % n_rows])
            infeasible.append(info['infeasible'])
            done.append(terminated)
            done.append(truncated)
    else:
        actions = pool[:, 0].tolist()

        def step():
            i = state['i']
            state['i'] = i + 1
            _, _, terminated, truncated, info = env.step(actions[i % n_rows])
            infeasible.append(info['infeasible'])
            if terminated or truncated:
                done.append(True)
                env.reset()

    step()                                   # loads (or compiles) the numba kernels
    first_s = time.perf_counter() - t0
    # Warm up until an episode has ended and been reset (every code path has run), >= 0.2 s.
    w0 = time.perf_counter()
    reset_seen = False
    while time.perf_counter() - w0 < 3.0:
        step()
        reset_seen = reset_seen or any(np.any(d) for d in done[-2:])
        if reset_seen and time.perf_counter() - w0 >= 0.2:
            break
    start = state['i']
    infeasible.clear()
    done.clear()
    runs = _timed_repeats(step, seconds, repeats)
    steps = sum(n for n, _ in runs)
    env_steps = steps * batch
    used = np.arange(start, start + steps) % n_rows
    replans = int(row_replans[used].sum())
    n_infeasible = int(sum(np.count_nonzero(x) for x in infeasible))
    n_done = int(sum(np.count_nonzero(x) for x in done))
    rates = [n * batch / t for n, t in runs]
    env.close()
    return {
        'interface': {'vec': 'HighwayVecEnv', 'single': 'HighwayEnv',
                      'make': 'gymnasium.make'}[kind],
        'kind': kind, 'scenario': scenario, 'batch': batch, 'observation': observation,
        'overrides': overrides or {}, 'steps_per_s': statistics.median(rates),
        'min_steps_per_s': min(rates), 'max_steps_per_s': max(rates),
        'runs': [[n * batch, t] for n, t in runs],
        'env_steps': env_steps, 'replan_rate': replans / env_steps,
        'infeasible_per_step': n_infeasible / env_steps,
        'infeasible_per_target': n_infeasible / max(replans, 1),
        'episodes_ended': n_done, 'done_rate': n_done / env_steps, 'first_step_s': first_s,
    }


# -- report ----------------------------------------------------------------------------------

def source_digest():
    """Short SHA-256 of the core packages' Python sources (identifies the measured tree)."""
    import hashlib
    h = hashlib.sha256()
    for pkg in ('sim_node', 'planner_node', 'controller_node', 'decision_node'):
        for f in sorted((REPO / pkg / pkg).rglob('*.py')):
            h.update(str(f.relative_to(REPO)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:12]


def machine_info():
    """Hardware and software facts for the report."""
    import gymnasium
    import numba
    import numpy as np
    model = '?'
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                model = line.split(':', 1)[1].strip()
                break
    except OSError:
        pass
    return {
        'nproc': len(os.sched_getaffinity(0)) if hasattr(os, 'sched_getaffinity')
        else os.cpu_count(),
        'cpu_model': model, 'python': platform.python_version(), 'numpy': np.__version__,
        'numba': numba.__version__, 'gymnasium': gymnasium.__version__,
        'platform': platform.platform(), 'loadavg_start': list(os.getloadavg()),
        'source_sha256': source_digest(),
    }


def _fmt_rate(x):
    return f'{x:,.0f}'


def print_table(results):
    """Print the measured configurations."""
    head = (f"{'interface':<15} {'scenario':<9} {'B':>5} {'env steps/s':>12} "
            f"{'min..max':>21} {'replan':>7} {'infeas/step':>11} {'infeas/target':>13} "
            f"{'done':>6} {'1st step':>9}")
    print(head)
    print('-' * len(head))
    for r in results:
        span = f"{_fmt_rate(r['min_steps_per_s'])}..{_fmt_rate(r['max_steps_per_s'])}"
        print(f"{r['interface']:<15} {r['scenario']:<9} {r['batch']:>5} "
              f"{_fmt_rate(r['steps_per_s']):>12} {span:>21} {r['replan_rate']:>7.1%} "
              f"{r['infeasible_per_step']:>11.2%} {r['infeasible_per_target']:>13.1%} "
              f"{r['done_rate']:>6.2%} {r['first_step_s'] * 1e3:>7.0f}ms")


def find(results, kind, scenario, batch):
    """The result of one configuration, or None."""
    for r in results:
        if r['kind'] == kind and r['scenario'] == scenario and r['batch'] == batch:
            return r
    return None


def targets(results, batch_sizes):
    """Rows (name, measured, target, met) of the DESIGN.md simulator targets."""
    rows = []
    big = TARGET_BATCH_SIZE if TARGET_BATCH_SIZE in batch_sizes else max(batch_sizes)
    for scenario in dict.fromkeys(r['scenario'] for r in results):
        single, batch = SCENARIO_TARGETS.get(scenario, (TARGET_SINGLE, TARGET_BATCH))
        for kind, label in (('single', 'HighwayEnv'), ('vec', 'HighwayVecEnv B=1')):
            r = find(results, kind, scenario, 1)
            if r:
                rows.append((f'one env, {label}, {scenario}', r['steps_per_s'], single, True))
        r = find(results, 'vec', scenario, big)
        if r and big > 1:
            note = '' if big == TARGET_BATCH_SIZE else f' (target is at B={TARGET_BATCH_SIZE})'
            cars = r.get('overrides', {}).get('n_slow')
            if scenario == 'highway' and cars is not None:
                note = f', 4 lanes, {cars} cars' + note
            counts = not (scenario == 'highway' and cars is not None
                          and cars < HIGHWAY_MIN_CARS)
            if not counts:
                note += f' (target is for >= {HIGHWAY_MIN_CARS})'
            rows.append((f'batch B={big}, {scenario}{note}', r['steps_per_s'], batch, counts))
    return [(name, x, t, applies and x >= t) for name, x, t, applies in rows]


def peer_ratios(results, peers, batch_sizes):
    """Rows (ours, peer, ours/s, peer/s, ratio) for every successful peer measurement."""
    big = max(batch_sizes)
    rows = []
    for p in peers:
        if 'error' in p:
            continue
        for scenario in dict(PEER_ENVS).get(p['env_id'], ()):
            for kind, batch, label in (('single', 1, 'HighwayEnv B=1'),
                                       ('vec', 1, 'HighwayVecEnv B=1'),
                                       ('vec', big, f'HighwayVecEnv B={big}')):
                r = find(results, kind, scenario, batch)
                if r and not (kind == 'vec' and batch == 1 and big == 1):
                    rows.append((f'{label}, {scenario}', p['env_id'], r['steps_per_s'],
                                 p['steps_per_s'], r['steps_per_s'] / p['steps_per_s']))
    return rows


def main(argv=None):
    """Command line entry point."""
    ap = argparse.ArgumentParser(
        description='Env steps/s of the full decision step (planner, controller, simulator, '
                    'reward, observation, autoreset) with random actions, per batch size, '
                    'against highway-env when its virtualenv is present.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument('--batch-sizes', type=int, nargs='+', default=[1, 64, 1024, 4096],
                    metavar='B', help='numbers of environments of HighwayVecEnv')
    ap.add_argument('--seconds', type=float, default=3.0,
                    help='timed seconds per measurement (split into --repeats runs)')
    ap.add_argument('--repeats', type=int, default=5, help='timed runs per measurement; '
                    'the median is reported')
    ap.add_argument('--scenario', choices=('overtake', 'oncoming', 'highway', 'both', 'all'),
                    default='all', help="'both': the paper's two; 'all': and highway (4 lanes, "
                                        '--highway-cars cars changing lanes)')
    ap.add_argument('--highway-cars', type=int, default=BENCH_OVERRIDES['highway']['n_slow'],
                    metavar='N', help='cars of the 4-lane highway measured (its batch target '
                                      f'holds for >= {HIGHWAY_MIN_CARS})')
    ap.add_argument('--observation', choices=('full', 'limited', 'grid'), default='full')
    ap.add_argument('--replan-prob', type=float, default=0.2,
                    help='probability per env and step of a random target action instead of '
                         'keep')
    ap.add_argument('--single', action=argparse.BooleanOptionalAction, default=True,
                    help='at B=1 also measure HighwayEnv raw and through gymnasium.make')
    ap.add_argument('--peer', action=argparse.BooleanOptionalAction, default=True,
                    help='measure highway-env (two-way-v0, highway-fast-v0) in a subprocess')
    ap.add_argument('--peer-python', default=str(DEFAULT_PEER_PYTHON),
                    help="interpreter of the peer's virtualenv (with highway-env)")
    ap.add_argument('--seed', type=int, default=0)
    ap.add_argument('--json', metavar='PATH', help='also write the results as JSON')
    ap.add_argument('--peer-worker', metavar='ENV_ID', help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.seconds <= 0 or args.repeats < 1:
        ap.error('--seconds must be > 0 and --repeats >= 1')
    if not 0.0 <= args.replan_prob <= 1.0:
        ap.error('--replan-prob must be in [0, 1]')
    if any(b < 1 for b in args.batch_sizes):
        ap.error('batch sizes must be >= 1')
    if args.highway_cars < 1:
        ap.error('--highway-cars must be >= 1')
    if args.peer_worker:
        peer_worker(args.peer_worker, args.seconds, args.repeats, args.seed)
        return 0

    t_start = time.perf_counter()
    machine = machine_info()
    scenarios = {'both': ['overtake', 'oncoming'],
                 'all': ['overtake', 'oncoming', 'highway']}.get(args.scenario, [args.scenario])
    batch_sizes = list(dict.fromkeys(args.batch_sizes))
    print(f"machine: {machine['nproc']} cores, {machine['cpu_model']}; python "
          f"{machine['python']}, numpy {machine['numpy']}, numba {machine['numba']}, "
          f"gymnasium {machine['gymnasium']}; load average "
          f"{' '.join(f'{x:.2f}' for x in machine['loadavg_start'])}; sources "
          f"{machine['source_sha256']}")
    print(f'observation {args.observation}, replan probability {args.replan_prob} '
          f'(per env and step: a random target action, else keep), {args.seconds:g} s per '
          f'measurement in {args.repeats} runs (median), seed {args.seed}')
    print()

    results = []
    for scenario in scenarios:
        for batch in batch_sizes:
            kinds = ['vec'] + (['single', 'make'] if batch == 1 and args.single else [])
            for kind in kinds:
                r = measure_ours(kind, scenario, batch, args.observation, args.replan_prob,
                                 args.seconds, args.repeats, args.seed, args.highway_cars)
                results.append(r)
                print(f"  {r['interface']:<15} {scenario:<9} B={batch:<5} "
                      f"{_fmt_rate(r['steps_per_s']):>12} env steps/s", flush=True)
    if args.single and 1 not in batch_sizes:
        for scenario in scenarios:
            for kind in ('single', 'make'):
                results.append(measure_ours(kind, scenario, 1, args.observation,
                                            args.replan_prob, args.seconds, args.repeats,
                                            args.seed, args.highway_cars))
    peers = []
    if args.peer:
        for env_id, _ in PEER_ENVS:
            p = run_peer(args.peer_python, env_id, args.seconds, args.repeats, args.seed)
            peers.append(p)
            if 'error' in p:
                print(f'  peer {env_id}: skipped ({p["error"]})', flush=True)
                if p['error'].startswith(('no peer interpreter', 'import failed')):
                    break
            else:
                print(f"  peer {env_id:<22} {p['steps_per_s']:>12.1f} env steps/s", flush=True)
    print()

    print('Measured (env steps/s = decision steps/s summed over the batch; median of runs):')
    print_table(results)
    print('  replan: share of env steps given a target action; infeas/step: share of env '
          'steps whose target was rejected\n  (info["infeasible"]); infeas/target: the same '
          'per target action; done: share of env steps that ended an episode\n  (then '
          'autoreset); 1st step: construction, reset and first step (numba cache load, or\n'
          '  compilation when the cache is stale).')
    print()

    print('Targets (DESIGN.md; single process, the simulator runs on one core):')
    rows = targets(results, batch_sizes)
    for name, x, t, met in rows:
        print(f"  {name:<44} {_fmt_rate(x):>12} >= {_fmt_rate(t):>9}  "
              f"{'met' if met else 'NOT MET'}")
    print()

    ratios = []
    if args.peer:
        ok = [p for p in peers if 'error' not in p]
        if ok:
            print(f"Peer: highway-env {ok[0]['highway_env']} (gymnasium {ok[0]['gymnasium']}, "
                  f"python {ok[0]['python']}), random actions, default configs:")
            for p in ok:
                print(f"  {p['env_id']:<16} {p['steps_per_s']:>8.1f} env steps/s "
                      f"(policy {p['policy_frequency']} Hz, simulation "
                      f"{p['simulation_frequency']} Hz, {p['vehicles_after_reset']} vehicles "
                      f"incl. ego, "
                      f"{p['steps']} steps, {p['episodes']} episodes)")
            ratios = peer_ratios(results, ok, batch_sizes)
            print('Ratios ours / peer (env steps/s; our step is 0.2 s of simulated time, the '
                  "peer's 1/policy_frequency):")
            for ours, peer, x, y, ratio in ratios:
                print(f'  {ours:<36} / {peer:<16} {_fmt_rate(x):>12} / {y:>7.1f} = '
                      f'{ratio:>10,.0f}x')
        else:
            print(f'Peer: skipped ({peers[0]["error"] if peers else "not run"}); install it '
                  'as bench/README.md says.')
    else:
        print('Peer: not measured (--no-peer).')
    total_s = time.perf_counter() - t_start
    print(f'\ntotal wall time {total_s:.0f} s')

    if args.json:
        out = {'args': vars(args), 'machine': machine, 'results': results, 'peers': peers,
               'targets': [{'name': n, 'measured': x, 'target': t, 'met': m}
                           for n, x, t, m in rows],
               'ratios': [{'ours': o, 'peer': p, 'ours_steps_per_s': x,
                           'peer_steps_per_s': y, 'ratio': q} for o, p, x, y, q in ratios],
               'total_wall_s': total_s}
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out, indent=2) + '\n')
        print(f'wrote {path}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
