"""The Ray Tune side of ``highway-sweep``: the trial, its seeds' runs, the search.

:func:`sweep_trial` is the Tune trainable: it starts one Ray task per seed
(:func:`seed_run`, one ``train()`` each, in its own worker process), hears their evaluations
through a Ray queue (the trainer's ``on_eval`` hook) and reports, once every seed has
evaluated at a step, the mean over the seeds. :func:`run_sweep` runs the baseline and the
search (``OptunaSearch`` with TPE, ASHA or the median stopping rule) and writes the results
(:mod:`decision_node.sweep_report`). Ray is imported only when these run.
"""

import json
import pathlib
import time

from .ray_runs import plain_figures, start_ray
from .sweep import best_so_far, objective_of, tune_space, typed

POLL_S = 0.5
"""Seconds a trial waits for an evaluation before it checks whether its runs ended."""


def seed_run(values, index, queue):
    """One run of a trial (a Ray task): ``train()`` with each evaluation put on ``queue``."""
    from .config import TrainConfig
    from .train import train

    config = TrainConfig(**values)
    return train(config, resume=False, overwrite=True,
                 on_eval=lambda step, result: queue.put((index, step, plain_figures(result))))


def sweep_trial(params, plan):
    """Tune trainable: the trial's configuration trained once per seed; reports the means."""
    import ray
    from ray import tune
    from ray.util.queue import Empty, Queue

    values = {**plan['base'], **{name: typed(name, v) for name, v in params.items()}}
    folder = pathlib.Path(plan['out']) / 'trials' / tune.get_context().get_trial_id()
    queue = Queue(actor_options={'num_cpus': 0})
    task = ray.remote(num_cpus=plan['cpus_per_run'], max_retries=0)(seed_run)
    runs = [task.remote(dict(values, seed=seed, out_dir=str(folder / f's{seed}')), k, queue)
            for k, seed in enumerate(plan['seeds'])]
    start = time.perf_counter()
    reports = _Reports(len(runs), plan['objective'])
    pending = list(runs)
    while pending or not queue.empty():
        try:
            item = queue.get(timeout=POLL_S)
        except Empty:
            _, pending = ray.wait(pending, num_returns=len(pending), timeout=0)
            continue
        for metrics in reports.add(*item):
            tune.report(dict(metrics, wall_s=time.perf_counter() - start))
    ray.get(runs)                             # a run that failed fails the trial


class _Reports:
    """The seeds' evaluations by step; the mean once every seed has evaluated at a step."""

    def __init__(self, seeds, objective):
        self.results = [{} for _ in range(seeds)]
        self.objective = objective
        self.reported = set()

    def add(self, index, step, result):
        """Note seed ``index``'s evaluation at ``step``; the reports it completes."""
        self.results[index][step] = result
        common = set.intersection(*(set(r) for r in self.results)) - self.reported
        out = []
        for s in sorted(common):
            self.reported.add(s)
            now = [objective_of(self.objective, r[s]) for r in self.results]
            kept = [best_so_far(r, s) for r in self.results]
            best = [objective_of(self.objective, r) for r in kept]
            out.append({'step': s, 'objective': _mean(now), 'objective_best': _mean(best),
                        **{f'objective_best/s{k}': b for k, b in enumerate(best)},
                        'completion_pct': _mean(r['completion_pct'] for r in kept),
                        'collision_pct': _mean(r['collision_pct'] for r in kept)})
        return out


def _mean(values):
    values = list(values)
    return sum(values) / len(values)


def _tuner(sweep, space, plan, name, search=True):
    """A Tuner of the search (``search``) or of the baseline's one trial."""
    from ray import tune
    from ray.tune.schedulers import ASHAScheduler, MedianStoppingRule

    base = sweep.base_config()
    trainable = tune.with_resources(
        tune.with_parameters(sweep_trial, plan=plan),
        tune.PlacementGroupFactory([{}] + [{'CPU': sweep.cpus_per_run}] * len(sweep.seeds)))
    scheduler = search_alg = None
    if search:
        from optuna.samplers import TPESampler
        from ray.tune.search.optuna import OptunaSearch

        search_alg = OptunaSearch(sampler=TPESampler(n_startup_trials=sweep.startup_trials,
                                                     seed=sweep.search_seed))
        if sweep.scheduler == 'asha':
            scheduler = ASHAScheduler(time_attr='step', max_t=base.total_steps,
                                      grace_period=sweep.grace_steps,
                                      reduction_factor=sweep.reduction_factor)
        elif sweep.scheduler == 'median':
            scheduler = MedianStoppingRule(time_attr='step', grace_period=sweep.grace_steps,
                                           min_samples_required=3)
    return tune.Tuner(
        trainable, param_space=space,
        tune_config=tune.TuneConfig(metric='objective_best', mode='max',
                                    search_alg=search_alg, scheduler=scheduler,
                                    num_samples=sweep.num_samples if search else 1),
        run_config=tune.RunConfig(name=name, storage_path=str(pathlib.Path(sweep.out,
                                                                           'tune').resolve()),
                                  verbose=0))


def run_sweep(sweep, address=None, num_cpus=None):
    """Run the baseline and the search of ``sweep``; write the results; the summary dict."""
    from .sweep_report import write_results

    start_ray(address, num_cpus, tool='highway-sweep')
    out = pathlib.Path(sweep.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    plan = {'base': sweep.base_values(), 'seeds': list(sweep.seeds), 'out': str(out),
            'objective': sweep.objective, 'cpus_per_run': sweep.cpus_per_run}
    stamp = time.strftime('%Y%m%d-%H%M%S')
    start = time.perf_counter()
    baseline = None
    if sweep.baseline:
        grid = _tuner(sweep, {}, plan, f'baseline-{stamp}', search=False).fit()
        baseline = _rows(grid, sweep)[0]
    baseline_wall = time.perf_counter() - start
    grid = _tuner(sweep, tune_space(sweep.space), plan, f'search-{stamp}').fit()
    rows = _rows(grid, sweep)
    summary = write_results(sweep, rows, baseline, out, {
        'wall_s': time.perf_counter() - start, 'baseline_wall_s': baseline_wall})
    (out / 'summary.json').write_text(json.dumps(summary, indent=2))
    return summary


def _rows(grid, sweep):
    """One dict per trial of a ResultGrid: its values, objective, last step, status."""
    total = sweep.base_config().total_steps
    rows = []
    for result in grid:
        metrics = result.metrics or {}
        step = int(metrics.get('step', 0))
        status = ('failed' if result.error is not None else
                  'finished' if step >= total else 'stopped')
        rows.append({'trial': metrics.get('trial_id', ''), 'status': status, 'step': step,
                     'objective': metrics.get('objective_best'),
                     'completion_pct': metrics.get('completion_pct'),
                     'collision_pct': metrics.get('collision_pct'),
                     'wall_s': metrics.get('wall_s'),
                     **{name: typed(name, result.config[name]) for name in sweep.space
                        if name in result.config}})
    return rows
