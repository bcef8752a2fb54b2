"""The lag experiment: the step response of every model on force-step trials (1.5 N <-> 4 N),
relative to the reference sensor (:func:`evaluation.lag.step_response`)."""

import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.experiments.common import rounded, simulator_key
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.io import atomic

#: Force-step trials of the lag test: Data1's sensor model, (trials, duration [s]) per mode.
LAG_TRIALS = {'full': (3, 12.0), 'quick': (2, 8.0)}
LAG_PERIOD_S = 2.0
LAG_MODELS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms', 'fused')


def lag_trials(cache_dir, quick, progress=to_stderr):
    """Simulate (or reuse from ``cache_dir``) the force-step trials of the lag test.

    Data1's sensor model and per-trial randomisation; the force command alternates 1.5 N /
    4.0 N every :data:`LAG_PERIOD_S`. Returns a list of dicts: ``wrist``, ``reference`` [N]
    force.z ``[shape=(n,)]``, ``steps`` (command-step sample indices), ``seed``.
    """
    from grinding_force_estimator.sim.scenarios import TrialSpec, run_trial
    from grinding_force_estimator.sim.sensor import SensorParams
    n, duration = LAG_TRIALS['quick' if quick else 'full']
    cache_dir = Path(cache_dir)
    path = cache_dir / f'force_step-{simulator_key(n, duration, LAG_PERIOD_S)}.npz'
    if path.is_file():
        with np.load(path) as z:
            return [{'wrist': z[f'wrist{i}'], 'reference': z[f'reference{i}'],
                     'steps': z[f'steps{i}'], 'seed': int(z[f'seed{i}'])} for i in range(n)]
    out = []
    for i in range(n):
        seed = int(np.random.SeedSequence([0, 99, i]).generate_state(1)[0])
        spec = TrialSpec(kind='force_step', dataset='lag', split='test', index=i, seed=seed,
                         duration_s=duration, step_period_s=LAG_PERIOD_S,
                         sensor=SensorParams(randomise=True, drift_rate_n_per_s=0.0))
        t0 = time.perf_counter()
        r = run_trial(spec)
        first = int(np.searchsorted(r.stamps_ns, r.metadata['first_step_ns']))
        period = int(round(LAG_PERIOD_S * 1000))
        steps = np.arange(first, r.stamps_ns.size - period + 1, period, dtype=np.int64)
        out.append({'wrist': r.wrist[:, 2].copy(), 'reference': r.reference[:, 2].copy(),
                    'steps': steps, 'seed': seed})
        progress(f'[lag] force-step trial {i + 1}/{n} ({time.perf_counter() - t0:.0f} s)')
    cache_dir.mkdir(parents=True, exist_ok=True)
    arrays = {}
    for i, t in enumerate(out):
        arrays.update({f'wrist{i}': t['wrist'], f'reference{i}': t['reference'],
                       f'steps{i}': t['steps'], f'seed{i}': np.int64(t['seed'])})
    atomic.save_npz(path, **arrays)
    return out


def lag_experiment(cache_dir, paths, quick, progress=to_stderr):
    """Step response of every model on the force-step trials (:func:`lag.step_response`
    against the reference force, at the command steps; every step pooled).

    Returns ``(report['lag'], series)``: ``{model: {'delay_50_s', 'delay_90_s', 'overshoot'
    (medians over the steps), 'mean' (the means), 'steps', 'per_step'}}`` plus ``'trials'``,
    ``'period_s'``, ``'seeds'``; ``series`` the first trial's signals for :func:`lag_figure`.
    """
    from grinding_force_estimator.evaluation.lag import KEYS, step_response, summarise
    from grinding_force_estimator.estimator.model_file import load_model
    trials = lag_trials(cache_dir, quick, progress)
    result = {'trials': len(trials), 'period_s': LAG_PERIOD_S,
              'seeds': [t['seed'] for t in trials]}
    series = {'reference': trials[0]['reference'], 'steps': trials[0]['steps']}
    for name in LAG_MODELS:
        est = load_model(paths[name])
        rows = []
        for k, t in enumerate(trials):
            stop = int(t['steps'][-1]) + int(round(LAG_PERIOD_S * 1000))
            full = np.full(t['wrist'].size, np.nan)
            full[est.warmup_samples:] = est.estimate_signal(t['wrist'])
            if k == 0:
                series[name] = full
            r = step_response(t['reference'][:stop], full[:stop], t['steps'])
            rows += r['per_step']
        s = summarise(rows)
        result[name] = {**{k: rounded(s[k]) for k in KEYS},
                        'mean': {k: rounded(s['mean'][k]) for k in KEYS}, 'steps': s['steps'],
                        'per_step': [{k: rounded(row[k]) for k in KEYS} for row in rows]}
        progress(f'[lag] {name}: {result[name]}')
    return result, series
