"""Drift immunity (issue 20): a matrix of sensor conditions x estimators on fresh trials.

The physics is simulated once per trial with an ideal wrist sensor (``scenarios.run_trial``,
``sensor=None``; the controller is fed the true force as in Data1-4), and each condition's
sensor errors are added in software by :class:`~grinding_force_estimator.sim.sensor
.FTSensorModel` on the tared true wrist force.z, so that every condition sees the very same
trials and each estimator's ratio to its own clean-sensor RMSE compares like with like.

Trials (``'profile'`` kind, :func:`trial_specs`): 1.5 s in the air, then contacts each holding
one level drawn over 0.5-6.5 N around a force command of 1.5, 3.5 or 5.5 N (+-3 N, the paper's
+-2 mm), with 1 s in the air between them; the contacts last ``contact_s`` (10-30 s: an air
phase at least every 30 s); friction at the session default or drawn over 0.3-0.6. One long
trial holds a single contact for ``long_s`` (>= 60 s) with drift and no air phase.

Estimators (:data:`ESTIMATORS`): the 5 Hz low-pass, the shipped CNN+MS, the fused estimator as
shipped before issue 20 (:data:`LEGACY_FUSION`, the contact-only Kalman filter with its
deadband) and the re-calibrating one as shipped (``models/fused.npz``; :func:`new_fused`
builds it around a CNN+MS with candidate settings, for the development seed). Every fused
run uses the node's plausibility bound (``PipelineConfig().plausibility_n`` resolved for the
model), not inf.

Each cell: RMSE and mean bias [N] over the contact phases (from ``settle_s`` after each
touch-down to the retract) against the reference force, the ratio to the same estimator's
clean RMSE on the same trials, and 95 % bootstrap intervals over trials (:func:`bootstrap`).
Settings are chosen on the development seed (:data:`DEV_SEED`), scored on :data:`TEST_SEED`.
"""

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.estimator.model_file import (SHIPPED_DEFAULT, SHIPPED_MS,
                                                         load_model, shipped_model_path)
from grinding_force_estimator.estimator.fusion_config import FusionConfig
from grinding_force_estimator.estimator.pipeline import PipelineConfig, plausibility_of
from grinding_force_estimator.estimator.runtime import make_fused
from grinding_force_estimator.io import atomic
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.sim import sensor as S
from grinding_force_estimator.sim.scenarios import (TrialSpec, profile_duration_s, run_trial,
                                                    step_profile)

#: Seeds of the development split (settings chosen on it) and of the scored test trials.
DEV_SEED, TEST_SEED = 2011, 2027
FORCE_COMMANDS_N = (1.5, 3.5, 5.5)
LEVEL_RANGE_N = (0.5, 6.5)
#: Level spread around a force command [N]: the paper's +-2 mm at 1.5 N/mm.
LEVEL_SPREAD_N = 3.0
TARE_S = 1.5            #: air before the first approach [s]
SETTLE_S = 1.0          #: scored from this long after each touch-down [s]
TARE_AVERAGE = 200      #: the sensor's tare averages this many samples of the true load
QUICK = {'trials': 3, 'contacts': 2, 'contact_s': 10.0, 'long_s': 60.0, 'boot': 200}
FULL = {'trials': 9, 'contacts': 3, 'contact_s': 20.0, 'long_s': 90.0, 'boot': 1000}
ESTIMATORS = ('lpf', 'cnn_ms', 'fused_legacy', 'fused')
#: The fused settings shipped before issue 20 (models/fused.npz, commit 35988d3).
LEGACY_FUSION = {'air_learning_max_n': 0.2, 'air_margin_n': 0.3, 'bias_tau_s': 4.0,
                 'contact_threshold_n': 0.42938482761383057,
                 'force_max_n': 7.303293228149414, 'force_min_n': 0.35640954971313477,
                 'initial_sigma_n': 3.0, 'lpf_cutoff_hz': 5.0, 'ms_sigma_n': 0.3,
                 'offset_deadband_n': 0.6690401832112155, 'offset_fade_s': 0.2,
                 'sample_rate_hz': 1000.0, 'settle_samples': 20, 'slow_cutoff_hz': 0.5,
                 'steady_band_n': 0.45}

#: Sensor errors (SensorParams overrides, the hysteresis pushes, the tare mass) by name.
ERRORS = {
    'clean': {},
    'offset_+2': {'offset_n': 2.0},
    'offset_-2': {'offset_n': -2.0},
    'offset_+0.5': {'offset_n': 0.5},
    'tare_mass_1.5': {'tare_mass_kg': 1.5 / 9.81},
    'hysteresis_100N': {'pushes': 9},
    'load_hysteresis': {'load_hysteresis_residual_n': 0.1},
    'drift_0.02': {'drift_rate_n_per_s': 0.02},
    'drift_0.1': {'drift_rate_n_per_s': 0.1},
    'drift_-0.05': {'drift_rate_n_per_s': -0.05},
    'warmup_fast': {'warmup_amplitude_n': 0.5, 'warmup_tau_s': 30.0},
    'thermal_load': {'thermal_n_per_n': 0.15, 'thermal_tau_s': 60.0},
}
#: Conditions: (error, friction 'default' | 'range', trials 'air' | 'long').
CONDITIONS = dict(
    [(e, (e, 'default', 'air')) for e in ERRORS]
    + [(f'mu_0.3-0.6/{e}', (e, 'range', 'air')) for e in ERRORS]
    + [('long/clean', ('clean', 'default', 'long')), ('long/drift_0.05',
                                                     ('drift_0.05', 'default', 'long')),
       ('long/thermal_load', ('thermal_load', 'default', 'long'))])
ERRORS['drift_0.05'] = {'drift_rate_n_per_s': 0.05}


def trial_specs(seed, kind, mu, settings):
    """The TrialSpecs of one trial set: ``kind`` 'air' (``trials`` trials of ``contacts``
    contacts) or 'long' (one contact of ``long_s``); ``mu`` 'default' or 'range'."""
    rng = np.random.default_rng([seed, 0 if kind == 'air' else 1, 0 if mu == 'default' else 1])
    n_trials = settings['trials'] if kind == 'air' else 1
    n_contacts = settings['contacts'] if kind == 'air' else 1
    hold = settings['contact_s'] if kind == 'air' else settings['long_s']
    specs = []
    for i in range(n_trials):
        cmd = FORCE_COMMANDS_N[i % len(FORCE_COMMANDS_N)]
        lo = max(LEVEL_RANGE_N[0], cmd - LEVEL_SPREAD_N)
        hi = min(LEVEL_RANGE_N[1], cmd + LEVEL_SPREAD_N)
        levels = rng.uniform(lo, hi, n_contacts)
        contacts = tuple(step_profile([float(v)], hold) for v in levels)
        specs.append(TrialSpec(
            kind='profile', dataset='drift', split='test', index=i,
            seed=int(rng.integers(2 ** 31)), contacts=contacts, force_command_n=cmd,
            tare_s=TARE_S, duration_s=profile_duration_s(contacts, TARE_S),
            mu_range=None if mu == 'default' else (0.3, 0.6)))
    return specs


def simulate(cache_dir, seed, kind, mu, settings, progress=to_stderr):
    """Simulate (or reuse) one trial set; a list of dicts of arrays: ``stamps_ns``,
    ``wrist`` (the tared true wrist force.z [N]), ``reference`` [N], ``scored`` (bool mask of
    the contact phases), ``tare_k`` and ``mu``."""
    specs = trial_specs(seed, kind, mu, settings)
    key = json.dumps([seed, kind, mu, {k: settings[k] for k in
                                       ('trials', 'contacts', 'contact_s', 'long_s')}],
                     sort_keys=True)
    from grinding_force_estimator.experiments.common import simulator_key
    key += simulator_key(len(specs), specs[0].duration_s, 0.0)
    import hashlib
    path = Path(cache_dir) / f'drift_{hashlib.sha256(key.encode()).hexdigest()[:16]}.npz'
    if path.is_file():
        with np.load(path, allow_pickle=False) as z:
            n = int(z['n'])
            return [{k: z[f'{i}_{k}'] for k in ('stamps_ns', 'wrist', 'reference', 'scored')}
                    | {'tare_k': int(z[f'{i}_tare_k']), 'mu': float(z[f'{i}_mu'])}
                    for i in range(n)]
    out, t0 = [], time.perf_counter()
    for i, spec in enumerate(specs):
        r = run_trial(spec)
        scored = np.zeros(r.stamps_ns.size, bool)
        for c in r.metadata['contacts']:
            a = c['detected_ns'] + int(SETTLE_S * 1e9)
            scored |= (r.stamps_ns >= a) & (r.stamps_ns <= c['retract_ns'])
        out.append({'stamps_ns': r.stamps_ns, 'wrist': r.wrist_true[:, 2].copy(),
                    'reference': r.reference[:, 2].copy(), 'scored': scored,
                    'tare_k': int(round(spec.tare_s * 1000)),
                    'mu': float(r.metadata['grinder']['mu'])})
        progress(f'[drift] {kind}/{mu} trial {i + 1}/{len(specs)} '
                 f'({time.perf_counter() - t0:.0f} s)')
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {'n': np.array(len(out))}
    for i, t in enumerate(out):
        for k, v in t.items():
            arrays[f'{i}_{k}'] = np.asarray(v)
    np.savez(path, **arrays)
    return out


def measured(trial, error, seed):
    """The wrist force.z [N] a sensor with ``error`` (a key of :data:`ERRORS`) reports for
    one simulated ``trial``: tared at the trial's tare sample (with the tare mass hanging
    there, removed 0.5 s later), after the hysteresis pushes if any. The sensor is tared
    over the first :data:`TARE_AVERAGE` samples (at rest in the air)."""
    spec = dict(ERRORS[error])
    pushes = spec.pop('pushes', 0)
    mass = spec.pop('tare_mass_kg', 0.0)
    params = S.SensorParams(**spec)
    sensor = S.FTSensorModel(params, seed=seed)
    z = np.asarray(trial['wrist'], dtype=np.float64)
    stamps = np.asarray(trial['stamps_ns'], dtype=np.int64)
    true = np.zeros((z.size, 6))
    true[:, 2] = z
    if mass:
        true[:, 2] += S.tare_mass_load(z.size, TARE_AVERAGE, mass)
    t_first = stamps[0]
    if pushes:                      # the hand pushes, then the tool rests 1 s before the run
        prof, _, _ = S._push_profile(100.0, pushes)
        prof = np.concatenate([prof, np.zeros(1000)])
        pt = np.zeros((prof.size, 6))
        pt[:, 2] = prof
        pre = t_first - (np.arange(prof.size, 0, -1, dtype=np.int64) * 1_000_000)
        sensor.tare(true[:TARE_AVERAGE].mean(axis=0))
        sensor.measure_series(pt, pre)
        return sensor.measure_series(true, stamps)[:, 2]
    k = TARE_AVERAGE                # tared at rest in the air, before the MS window is full
    first = sensor.measure_series(true[:k], stamps[:k])
    sensor.tare(true[:k].mean(axis=0))      # the static load, as a driver's tare averages
    # (one sample would take the 315 Hz vibration for the zero)
    return np.concatenate([first[:, 2], sensor.measure_series(true[k:], stamps[k:])[:, 2]])


def estimators(fused_path=None, ms_path=None):
    """``{name: Estimator}`` of :data:`ESTIMATORS`: the shipped files by default (the
    re-calibrating fused one is ``models/fused.npz``, what the node runs)."""
    ms = load_model(ms_path or shipped_model_path(SHIPPED_MS))
    new = load_model(fused_path or shipped_model_path(SHIPPED_DEFAULT))
    return {'lpf': None, 'cnn_ms': ms,
            'fused_legacy': make_fused(ms, FusionConfig.from_dict(LEGACY_FUSION)),
            'fused': new}


def new_fused(ms, **overrides):
    """The re-calibrating fused estimator around the CNN+MS ``ms`` (facts.fused_config)."""
    from grinding_force_estimator.training.facts import fused_config
    training = dict(ms.meta.get('training') or {})
    c = fused_config(training, ms.sample_rate_hz)
    return make_fused(ms, dataclasses.replace(c, **overrides) if overrides else c)


def run_estimators(ests, signal):
    """``{name: estimate [N], shape=(n,)}`` for one measured signal (NaN in warm-up); the
    fused ones with the node's plausibility bound."""
    out = {}
    ms_est = None
    for name, est in ests.items():
        if est is None:
            out[name] = LowPassFilter(5.0, 1000.0).filter(signal)
            continue
        if est.kind == 'cnn_ms':
            y = np.full(signal.size, np.nan)
            y[est.window - 1:] = est.ms_signal(signal)
            out[name] = ms_est = y
            continue
        bound = plausibility_of(est, PipelineConfig())
        out[name] = est.fused_trace(signal, max_deviation_n=bound, ms=ms_est)['estimate'] \
            if ms_est is not None and _same_net(est, ests.get('cnn_ms')) else \
            est.fused_trace(signal, max_deviation_n=bound)['estimate']
    return out


def _same_net(a, b):
    return b is not None and a.weights is not None and all(
        np.array_equal(a.weights[k], b.weights[k]) for k in a.weights)


def bootstrap(sq, err, n_boot, rng):
    """95 % intervals of RMSE and mean bias over trials: ``sq``/``err`` per trial (sum of
    squared errors, sum of errors, count)."""
    sq, err = np.asarray(sq), np.asarray(err)
    idx = rng.integers(0, len(sq), (n_boot, len(sq)))
    s, e, n = sq[idx, 0].sum(1), err[idx, 0].sum(1), sq[idx, 1].sum(1)
    return ([float(np.percentile(np.sqrt(s / n), q)) for q in (2.5, 97.5)],
            [float(np.percentile(e / n, q)) for q in (2.5, 97.5)])


def run_matrix(cache_dir, seed, settings, ests, conditions=None, progress=to_stderr):
    """The matrix ``{condition: {estimator: cell}}`` on the trials of ``seed``."""
    conditions = conditions or list(CONDITIONS)
    sets = {}
    per_trial = {}
    for cond in conditions:
        error, mu, kind = CONDITIONS[cond]
        if (kind, mu) not in sets:
            sets[kind, mu] = simulate(cache_dir, seed, kind, mu, settings, progress)
        rows = {name: [] for name in ests}
        for i, trial in enumerate(sets[kind, mu]):
            sig = measured(trial, error, seed * 1000 + i)
            est = run_estimators(ests, sig)
            m = trial['scored']
            for name, y in est.items():
                e = y[m] - trial['reference'][m]
                rows[name].append(((float(e @ e), e.size), (float(e.sum()), e.size)))
        per_trial[cond] = rows
        progress(f'[drift] {cond}: ' + ', '.join(
            f'{n} {math.sqrt(sum(r[0][0] for r in v) / sum(r[0][1] for r in v)):.3f}'
            for n, v in rows.items()))
    rng = np.random.default_rng(seed)
    out = {}
    for cond, rows in per_trial.items():
        error, mu, kind = CONDITIONS[cond]
        clean = per_trial.get({'air': '', 'long': 'long/'}[kind] + (
            'clean' if mu == 'default' or kind == 'long' else 'mu_0.3-0.6/clean'))
        cells = {}
        for name, v in rows.items():
            sq = [r[0] for r in v]
            er = [r[1] for r in v]
            n = sum(x[1] for x in sq)
            rmse = math.sqrt(sum(x[0] for x in sq) / n)
            ci_r, ci_b = bootstrap(sq, er, settings['boot'], rng)
            cell = {'rmse': rmse, 'bias': sum(x[0] for x in er) / n, 'rmse_ci': ci_r,
                    'bias_ci': ci_b, 'trials': len(v)}
            if clean is not None:
                c = clean[name]
                cell['ratio'] = rmse / math.sqrt(sum(x[0][0] for x in c)
                                                 / sum(x[0][1] for x in c))
            cells[name] = cell
        out[cond] = cells
    return out


def check_settings(settings):
    """``settings`` with every key of :data:`QUICK`; ConfigError naming a bad one."""
    for k in QUICK:
        if k not in settings:
            raise ConfigError(f'drift settings lack {k!r}')
    if settings['contact_s'] > 30.0:
        raise ConfigError(f"contact_s={settings['contact_s']!r}: an air phase at least every "
                          '30 s')
    if settings['long_s'] < 60.0:
        raise ConfigError(f"long_s={settings['long_s']!r}: the long contact is >= 60 s")
    return settings


def run(out_dir, quick=False, seed=TEST_SEED, progress=to_stderr, conditions=None,
        figure_path=None):
    """The matrix on fresh trials into ``out_dir/drift.json`` and ``drift.md`` (and the
    figure at ``figure_path``); returns the report."""
    t0 = time.perf_counter()
    settings = check_settings(dict(QUICK if quick else FULL))
    ests = estimators()
    matrix = run_matrix(Path(out_dir) / 'cache', seed, settings, ests, conditions, progress)
    report = {'settings': dict(settings, seed=seed, quick=quick), 'matrix': matrix,
              'targets': targets(matrix), 'fusion': ests['fused'].fusion.to_dict(),
              'wall_time_s': round(time.perf_counter() - t0, 1)}
    atomic.write_json(Path(out_dir) / 'drift.json', report)
    atomic.write_text(Path(out_dir) / 'drift.md', tables_markdown(report))
    if figure_path is not None:
        figure(figure_path, report)
    return report


TITLES = {'lpf': '5 Hz low-pass', 'cnn_ms': 'CNN+MS', 'fused_legacy': 'fused (before)',
          'fused': 'fused (re-calibrating)'}
#: Issue 20's targets: RMSE ratio to clean, RMSE [N], |bias| [N]; clean vs low-pass ratio.
TARGET_RATIO, TARGET_RMSE_N, TARGET_BIAS_N, TARGET_CLEAN_RATIO = 1.3, 0.15, 0.05, 1.05


def targets(matrix):
    """Each of issue 20's targets for the re-calibrating estimator: measured value(s), met."""
    air = {c: v['fused'] for c, v in matrix.items() if CONDITIONS[c][2] == 'air'}
    worst_ratio = max(v.get('ratio', 0.0) for v in air.values())
    worst_rmse = max(v['rmse'] for v in air.values())
    worst_bias = max(abs(v['bias']) for v in air.values())
    clean = [c for c in ('clean', 'mu_0.3-0.6/clean') if c in matrix]
    clean_ratio = max(matrix[c]['fused']['rmse'] / matrix[c]['lpf']['rmse'] for c in clean) \
        if clean else None
    vs_ms = max(v['fused']['rmse'] / v['cnn_ms']['rmse'] for v in matrix.values())
    long = {c: v['fused']['rmse'] for c, v in matrix.items() if CONDITIONS[c][2] == 'long'}
    return {
        'air_ratio_max': {'value': worst_ratio, 'target': TARGET_RATIO,
                          'met': worst_ratio <= TARGET_RATIO},
        'air_rmse_max_n': {'value': worst_rmse, 'target': TARGET_RMSE_N,
                           'met': worst_rmse <= TARGET_RMSE_N},
        'air_abs_bias_max_n': {'value': worst_bias, 'target': TARGET_BIAS_N,
                               'met': worst_bias <= TARGET_BIAS_N},
        'clean_vs_lowpass_max': {'value': clean_ratio, 'target': TARGET_CLEAN_RATIO,
                                 'met': clean_ratio is not None
                                 and clean_ratio <= TARGET_CLEAN_RATIO},
        'vs_cnn_ms_max': {'value': vs_ms, 'target': 1.0, 'met': vs_ms <= 1.0},
        'long_contact_floor_n': {'value': long, 'target': 'stated', 'met': None},
    }


def tables_markdown(report, title_level='##'):
    """The matrix as Markdown: RMSE / mean bias [N] (ratio to own clean) and the 95 % interval
    of the RMSE over trials, one row per condition; then the targets."""
    s = report['settings']
    names = list(ESTIMATORS)
    lines = [f'{title_level} Drift immunity: sensor conditions x estimators (issue 20)', '',
             f"Fresh trials (seed {s['seed']}, {'quick' if s['quick'] else 'full'} run): "
             f"{s['trials']} trials of {s['contacts']} contacts of {s['contact_s']:g} s with "
             f"1 s of air between them, levels over 0.5-6.5 N around force commands "
             f"1.5/3.5/5.5 N; the long contact {s['long_s']:g} s without air. Cell: RMSE / "
             'mean bias [N] (ratio to the same estimator\'s clean RMSE on the same trials) '
             '[95 % bootstrap interval of the RMSE over trials]. Settings chosen on the '
             f'development seed {DEV_SEED} only.', '',
             '| condition | ' + ' | '.join(TITLES[n] for n in names) + ' |',
             '|---|' + '---|' * len(names)]
    for cond, cells in report['matrix'].items():
        row = []
        for n in names:
            c = cells[n]
            r = '' if c.get('ratio') is None else f" ({c['ratio']:.2f}x)"
            row.append(f"{c['rmse']:.3f} / {c['bias']:+.3f}{r} "
                       f"[{c['rmse_ci'][0]:.3f}, {c['rmse_ci'][1]:.3f}]")
        lines.append(f'| {cond} | ' + ' | '.join(row) + ' |')
    t = report.get('targets') or {}
    if t:
        lines += ['', '| target (re-calibrating fused) | measured | target | met |',
                  '|---|---|---|---|']
        for k, v in t.items():
            val = v['value']
            val = ', '.join(f'{a} {b:.3f} N' for a, b in val.items()) \
                if isinstance(val, dict) else ('-' if val is None else f'{val:.3f}')
            met = '-' if v['met'] is None else ('yes' if v['met'] else 'no')
            lines.append(f"| {k} | {val} | {v['target']} | {met} |")
    return '\n'.join(lines) + '\n'


def figure(path, report):
    """A PNG: RMSE per condition (log scale) for each estimator, with the 95 % intervals."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    conds = list(report['matrix'])
    fig, ax = plt.subplots(figsize=(max(8.0, 0.35 * len(conds)), 4.0))
    width = 0.8 / len(ESTIMATORS)
    for j, name in enumerate(ESTIMATORS):
        x = np.arange(len(conds)) + (j - 1.5) * width
        v = np.array([report['matrix'][c][name]['rmse'] for c in conds])
        lo = np.array([report['matrix'][c][name]['rmse_ci'][0] for c in conds])
        hi = np.array([report['matrix'][c][name]['rmse_ci'][1] for c in conds])
        ax.bar(x, v, width, label=TITLES[name], yerr=[v - lo, hi - v], capsize=1.5)
    ax.axhline(TARGET_RMSE_N, color='k', lw=0.8, ls='--', label=f'{TARGET_RMSE_N} N target')
    ax.set_yscale('log')
    ax.set_xticks(np.arange(len(conds)))
    ax.set_xticklabels(conds, rotation=70, ha='right', fontsize=7)
    ax.set_ylabel('RMSE [N]')
    ax.legend(fontsize=7, ncol=5)
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=120, bbox_inches='tight')
    plt.close(fig)
    return Path(path).name
