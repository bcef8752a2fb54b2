"""Held-out force levels: does a model read the frequency-force law or recognise its levels?

The paper trains and tests on the same five z commands; a network can then score well by
recognising the level. This experiment (issue 13) never trains on the levels it tests:

* held-out levels :data:`HELDOUT_LEVELS_N` (0.5, 2.0, 3.5, 5.0, 6.5 N: the paper's five
  forces), each at least :data:`MIN_GAP_N` (0.5 N) from every training level: 2.0, 3.5 and
  5.0 N lie between the training bands, 0.5 and 6.5 N beyond them;
* training levels in the bands :data:`TRAIN_BANDS_N` (1.0-1.5, 2.5-3.0, 4.0-4.5, 5.5-6.0 N);
  their centres :data:`IN_RANGE_LEVELS_N` are tested too (fresh trials at trained levels: the
  yardstick of "no memorised levels", held-out RMSE <= 1.3x this);
* two recording protocols with the same number of trials (:data:`PROTOCOLS`): ``levels``, the
  paper's protocol on these bands (one level per trial, held, at the four band centres), and
  ``continuous``, the recommended one (random levels drawn uniformly within the bands,
  ``levels_per_contact`` per trial: one held level per trial by default, the measured best;
  ``docs/calibration.md``).

Per seed (the data's and the networks'): the datasets are simulated with
``sim.datasets`` ('continuous', Data1's grinding and sensor model), every model of
:data:`MODELS` is trained on each protocol (the spectral ones with the settings'
``train_options``) and evaluated on the test levels (``test_per_level`` trials each, force
command at z 0), without and with a 2 N wrist offset (Data2's software offset; the fused
estimator's case). Reported per protocol, model and level: RMSE and mean bias [N] pooled
over the seeds, and the spread of the trials' own mean errors (the sampling error of a
level's bias is that over the square root of the trial count). :func:`run` writes
``heldout.json``, ``heldout.md`` (:func:`tables_markdown`) and the calibration figure.
"""

import hashlib
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.training.dataset import load_trials, manifest_hash
from grinding_force_estimator.training.facts import fuse
from grinding_force_estimator.training.windows import DEFAULT_TRAIN_STRIDE
from grinding_force_estimator.evaluation import evaluate as E
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.io import atomic
from grinding_force_estimator.progress import every

HELDOUT_LEVELS_N = (0.5, 2.0, 3.5, 5.0, 6.5)
TRAIN_BANDS_N = ((1.0, 1.5), (2.5, 3.0), (4.0, 4.5), (5.5, 6.0))
IN_RANGE_LEVELS_N = (1.25, 2.75, 4.25, 5.75)
MIN_GAP_N = 0.5
PROTOCOLS = ('levels', 'continuous')
#: ``cnn_ms_paper``: CNN+MS trained as the paper (no options, ``epochs``), beside ``cnn_ms``
#: and ``fnn_ms`` trained with ``train_options`` for ``ms_epochs``; ``fused`` wraps ``cnn_ms``.
MODELS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms', 'cnn_ms_paper', 'fused')
MS_KINDS = ('fnn_ms', 'cnn_ms')
TITLES = {'lpf': 'LPF', 'fnn': 'FNN', 'cnn': 'CNN', 'fnn_ms': 'FNN+MS', 'cnn_ms': 'CNN+MS',
          'cnn_ms_paper': 'CNN+MS (paper training)', 'fused': 'fused'}
#: The issue's targets for CNN+MS at held-out levels [N] (see :func:`targets`).
TARGET_RMSE_N, TARGET_RATIO, TARGET_BIAS_N = 0.3, 1.3, 0.1

#: Settings of the full and the quick run. ``train_options``/``ms_epochs``: training settings
#: and epochs of the spectral models (those of :data:`training.LAW`; ``epochs`` for the others,
#: the paper's 1000); ``levels_per_contact``/``hold_s``: the
#: continuous protocol's trials (the levels protocol holds one level for the same contact
#: time per trial).
FULL = {'seeds': [0, 1, 2], 'train_trials': 40, 'levels_per_contact': 1, 'hold_s': 7.4,
        'test_per_level': 8, 'test_duration_s': 8.0, 'offset_n': 2.0, 'epochs': 1000,
        'ms_epochs': T.LAW.epochs, 'train_stride': DEFAULT_TRAIN_STRIDE, 'eval_stride': 4,
        'batch_size': 512, 'train_options': {'shift_bands': T.LAW.shift_bands},
        'models': list(MODELS),
        'quick': False}
QUICK = dict(FULL, seeds=[0], train_trials=4, levels_per_contact=1, hold_s=3.0,
             test_per_level=1, test_duration_s=4.0, epochs=20, ms_epochs=20, eval_stride=32,
             quick=True)


def _progress(msg):
    print(msg, file=sys.stderr, flush=True)


def check_design(heldout=HELDOUT_LEVELS_N, bands=TRAIN_BANDS_N, gap=MIN_GAP_N):
    """Raise :class:`ConfigError` unless every held-out level is at least ``gap`` [N] from
    every training band."""
    for lv in heldout:
        for lo, hi in bands:
            d = 0.0 if lo <= lv <= hi else min(abs(lv - lo), abs(lv - hi))
            if d < gap - 1e-9:
                raise ConfigError(f'held-out level {lv:g} N is {d:.2f} N from the training '
                                  f'band ({lo:g}, {hi:g}) N; at least {gap:g} N required')


def dataset_settings(protocol, seed, settings):
    """``sim.datasets`` 'continuous' settings of a protocol's training set (no test trials)."""
    if protocol not in PROTOCOLS:
        raise ConfigError(f'protocol={protocol!r}: expected one of {PROTOCOLS}')
    s = settings
    contact_s = s['levels_per_contact'] * s['hold_s']
    if protocol == 'levels':
        centres = [(lo + hi) / 2 for lo, hi in TRAIN_BANDS_N]
        kw = {'force_bands_n': [[c, c] for c in centres], 'levels_per_contact': 1,
              'hold_s': contact_s}
    else:
        kw = {'force_bands_n': [list(b) for b in TRAIN_BANDS_N],
              'levels_per_contact': s['levels_per_contact'], 'hold_s': s['hold_s']}
    return dict(kw, train_trials=s['train_trials'], test_per_level=0, seed=int(seed))


def test_settings(seed, settings, offset_n=0.0):
    """``sim.datasets`` 'continuous' settings of the test set (no training trials)."""
    levels = sorted(HELDOUT_LEVELS_N + IN_RANGE_LEVELS_N)
    return {'train_trials': 0, 'test_levels_n': levels,
            'test_per_level': settings['test_per_level'],
            'test_duration_s': settings['test_duration_s'], 'offset_n': float(offset_n),
            'seed': 1000 + int(seed)}


def simulate(cache_dir, seed, settings, progress=_progress):
    """Simulate (or reuse) one seed's datasets: ``{'levels', 'continuous', 'test',
    'test_offset'}`` -> directory."""
    from grinding_force_estimator.sim.datasets import simulate_dataset
    cache = Path(cache_dir)
    jobs = {p: dataset_settings(p, seed, settings) for p in PROTOCOLS}
    jobs['test'] = test_settings(seed, settings)
    if settings.get('offset_n'):
        jobs['test_offset'] = test_settings(seed, settings, settings['offset_n'])
    out = {}
    for name, kw in jobs.items():
        out[name] = Path(simulate_dataset('continuous', cache / f'seed{seed}' / name,
                                          progress=None, **kw))
        progress(f'[heldout] seed {seed}: dataset {name} ready ({out[name]})')
    return out


def _key(*parts):
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()) \
        .hexdigest()[:12]


def train_models(data_dir, seed, settings, model_dir, progress=_progress):
    """Train (or reuse) every model of ``settings['models']`` on ``data_dir``: ``{name:
    Estimator}``; model files in ``model_dir`` keyed by data, settings and seed."""
    from grinding_force_estimator.estimator.model_file import load_model
    est = {}
    model_dir = Path(model_dir)
    model_dir.mkdir(parents=True, exist_ok=True)
    mhash = manifest_hash(data_dir)
    trials = load_trials(data_dir, split='train')
    names = [m for m in settings['models'] if m != 'fused']
    if 'fused' in settings['models'] and 'cnn_ms' not in names:
        names.append('cnn_ms')
    for name in names:
        kind = 'cnn_ms' if name == 'cnn_ms_paper' else name
        recipe = name in MS_KINDS
        opts = dict(settings['train_options']) if recipe else {}
        epochs = settings['ms_epochs'] if recipe else settings['epochs']
        key = _key(mhash, kind, seed, opts, epochs, settings['train_stride'],
                   settings['batch_size'])
        path = model_dir / f'{name}-{key}.pt'
        if path.is_file():
            est[name] = load_model(path)
            continue
        progress(f'[heldout] seed {seed}: training {name} on {Path(data_dir).name} '
                 f'({epochs} epochs{", " + str(opts) if opts else ""})')
        e, meta = T.train_on_dataset(data_dir, kind, epochs=epochs, seed=seed,
                                     batch_size=settings['batch_size'],
                                     stride=settings['train_stride'], trials=trials,
                                     progress=every(progress, 5), name=name, **opts)
        T.save_trained(e, meta, path)
        est[name] = load_model(path)
    if 'fused' in settings['models']:
        est['fused'], _ = fuse(est['cnn_ms'], data_dir, trials=trials,
                                 stride=settings['train_stride'], progress=lambda m: None)
    return {m: est[m] for m in settings['models']}


def evaluate(estimators, test_dir, stride):
    """Per-level errors of ``estimators`` on the test trials of ``test_dir``:
    ``{name: {level: row}}`` (:func:`evaluation.per_level` rows plus ``reference_mean`` and
    ``estimate_mean`` [N], the trials' mean reference and mean estimate)."""
    trials = load_trials(test_dir, split='test')
    result, series = E.evaluate_trials(estimators, trials, stride=stride, keep_series=True)
    levels = E.per_level(result, trials)
    for name, rows in levels.items():
        for lv, row in rows.items():
            refs = [float(np.mean(series[t.name]['reference'])) for t in trials
                    if E.trial_level_n(t.metadata) == lv and t.name in series]
            row['reference_mean'] = float(np.mean(refs))
            row['estimate_mean'] = row['reference_mean'] + row['bias']
    return levels


def pool_levels(runs):
    """Pool per-level rows of several seeds (sample-weighted RMSE and bias; the trials'
    mean-error spread from the per-seed spreads and biases)."""
    out = {}
    for name in runs[0]:
        rows = {}
        for lv in runs[0][name]:
            rs = [r[name][lv] for r in runs if lv in r[name]]
            n = np.array([r['n'] for r in rs], float)
            k = np.array([r['trials'] for r in rs], float)
            b = np.array([r['bias'] for r in rs])
            sd = np.array([r['trial_bias_sd'] or 0.0 for r in rs])
            # total spread of the trial means: within-seed spread plus between-seed means
            ss = np.sum((k - 1) * sd ** 2) + np.sum(k * (b - np.average(b, weights=k)) ** 2)
            rows[lv] = {
                'level_n': lv, 'trials': int(k.sum()), 'n': int(n.sum()),
                'rmse': float(np.sqrt(np.sum(n * np.array([r['rmse'] for r in rs]) ** 2)
                                      / n.sum())),
                'bias': float(np.sum(n * b) / n.sum()),
                'trial_bias_sd': float(np.sqrt(ss / max(1.0, k.sum() - 1))),
                'reference_mean': float(np.mean([r['reference_mean'] for r in rs])),
                'estimate_mean': float(np.mean([r['estimate_mean'] for r in rs]))}
        out[name] = rows
    return out


def _pooled(rows, levels):
    sel = [rows[lv] for lv in levels if lv in rows]
    n = np.array([r['n'] for r in sel], float)
    return float(np.sqrt(np.sum(n * np.array([r['rmse'] for r in sel]) ** 2) / n.sum()))


def targets(pooled, model='cnn_ms'):
    """The issue's checks on one protocol's pooled rows for ``model``."""
    rows = pooled[model]
    held = _pooled(rows, HELDOUT_LEVELS_N)
    inr = _pooled(rows, IN_RANGE_LEVELS_N)
    biases = {lv: rows[lv]['bias'] for lv in HELDOUT_LEVELS_N if lv in rows}
    se = {lv: rows[lv]['trial_bias_sd'] / math.sqrt(rows[lv]['trials'])
          for lv in HELDOUT_LEVELS_N if lv in rows}
    return {'heldout_rmse_n': held, 'in_range_rmse_n': inr, 'ratio': held / inr,
            'max_abs_bias_n': max(abs(b) for b in biases.values()),
            'bias_n': biases, 'bias_standard_error_n': se,
            'rmse_ok': held <= TARGET_RMSE_N, 'ratio_ok': held / inr <= TARGET_RATIO,
            'bias_ok': all(abs(b) <= TARGET_BIAS_N for b in biases.values())}


def run(out_dir, quick=False, seeds=None, progress=_progress, figure=None, **overrides):
    """The whole experiment; returns the report dict (also ``OUT/heldout.json``).

    ``figure``: the calibration figure's path (default ``OUT/fig_heldout_calibration.png``).
    """
    check_design()
    settings = dict(QUICK if quick else FULL, **overrides)
    if seeds is not None:
        settings['seeds'] = list(seeds)
    unknown = set(settings) - set(FULL)
    if unknown:
        raise ConfigError(f'unknown held-out setting(s) {sorted(unknown)}')
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    units = len(settings['seeds']) * (1 + len(PROTOCOLS))
    done = 0

    def step(msg):
        nonlocal done
        done += 1
        el = time.perf_counter() - t0
        progress(f'[heldout] {done}/{units} {msg} ({el:.0f} s, ETA '
                 f'{el / done * (units - done):.0f} s)')

    runs = {p: {'test': [], 'test_offset': []} for p in PROTOCOLS}
    for seed in settings['seeds']:
        dirs = simulate(out / 'cache', seed, settings, progress)
        step(f'seed {seed}: datasets')
        for p in PROTOCOLS:
            est = train_models(dirs[p], seed, settings, out / 'models', progress)
            for case in ('test', 'test_offset'):
                if case in dirs:
                    runs[p][case].append(evaluate(est, dirs[case], settings['eval_stride']))
            step(f'seed {seed}: protocol {p} trained and evaluated')
    pooled = {p: {c: pool_levels(v) for c, v in cases.items() if v}
              for p, cases in runs.items()}
    report = {'settings': settings, 'design': {
        'heldout_levels_n': list(HELDOUT_LEVELS_N), 'train_bands_n': [list(b) for b in
                                                                      TRAIN_BANDS_N],
        'in_range_levels_n': list(IN_RANGE_LEVELS_N), 'min_gap_n': MIN_GAP_N},
        'per_seed': runs, 'pooled': pooled,
        'targets': {p: targets(pooled[p]['test']) for p in PROTOCOLS
                    if 'cnn_ms' in pooled[p].get('test', {})},
        'wall_time_s': time.perf_counter() - t0}
    atomic.write_json(out / 'heldout.json', report)
    atomic.write_text(out / 'heldout.md', tables_markdown(report))
    report['figure'] = str(calibration_figure(figure or out / 'fig_heldout_calibration.png',
                                              report))
    return report


def _cell(row):
    return '-' if row is None else f'{row["rmse"]:.3f} / {row["bias"]:+.3f}'


def tables_markdown(report, title_level='##'):
    """Markdown tables of a report: per protocol (and offset case) RMSE / mean bias per level
    and model, then the targets for CNN+MS."""
    s = report['settings']
    lines = [f'{title_level} Held-out force levels: RMSE / mean bias [N]', '',
             f'Trained on the bands {", ".join(f"{a:g}-{b:g}" for a, b in TRAIN_BANDS_N)} N; '
             f'held-out levels (never trained, >= {MIN_GAP_N:g} N away) marked *; '
             f'{len(s["seeds"])} seed(s) x {s["test_per_level"]} trials per level; '
             f'spectral models trained with {s["train_options"] or "the paper settings"}.',
             '']
    for p, cases in report['pooled'].items():
        for case, rows in cases.items():
            what = 'no offset' if case == 'test' else f'{s["offset_n"]:g} N wrist offset'
            models = [m for m in MODELS if m in rows]
            lines += [f'**protocol `{p}`, {what}**', '',
                      '| level [N] | ' + ' | '.join(TITLES[m] for m in models) + ' |',
                      '|---|' + '---|' * len(models)]
            # level keys are floats in memory, strings once read back from the JSON report
            for lv in sorted(rows[models[0]], key=float):
                mark = '*' if float(lv) in HELDOUT_LEVELS_N else ''
                lines.append(f'| {float(lv):g}{mark} | '
                             + ' | '.join(_cell(rows[m].get(lv)) for m in models) + ' |')
            lines.append('')
    if report.get('targets'):
        lines += ['**CNN+MS against the targets** (held-out RMSE <= 0.3 N and <= 1.3x the '
                  'in-range RMSE; |mean bias| <= 0.1 N at every held-out level)', '',
                  '| protocol | held-out RMSE | in-range RMSE | ratio | max abs bias | '
                  'bias per held-out level (standard error) |', '|---|---|---|---|---|---|']
        for p, t in report['targets'].items():
            per = ', '.join(f'{float(lv):g}: {b:+.2f} ({t["bias_standard_error_n"][lv]:.2f})'
                            for lv, b in t['bias_n'].items())
            lines.append(f'| {p} | {t["heldout_rmse_n"]:.3f} | {t["in_range_rmse_n"]:.3f} | '
                         f'{t["ratio"]:.2f} | {t["max_abs_bias_n"]:.3f} | {per} |')
        lines.append('')
    return '\n'.join(lines)


def calibration_figure(path, report, models=('cnn_ms_paper', 'cnn_ms', 'fnn_ms')):
    """Estimate against reference per level (mean, +- the error's spread) for each protocol,
    identity line, training bands shaded, held-out levels marked; PNG at ``path``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    prot = [p for p in PROTOCOLS if 'test' in report['pooled'].get(p, {})]
    fig, axes = plt.subplots(1, len(prot), figsize=(6.5 * len(prot), 5.5), squeeze=False)
    for ax, p in zip(axes[0], prot):
        rows = report['pooled'][p]['test']
        for lo, hi in TRAIN_BANDS_N:
            ax.axvspan(lo, hi, color='0.9')
        for lv in HELDOUT_LEVELS_N:
            ax.axvline(lv, color='C3', lw=0.6, ls=':')
        ax.plot([0, 7], [0, 7], 'k--', lw=1, label='identity')
        for i, m in enumerate(m for m in models if m in rows):
            r = [rows[m][lv] for lv in sorted(rows[m])]
            x = np.array([v['reference_mean'] for v in r]) + (i - 1) * 0.05
            spread = [math.sqrt(max(0.0, v['rmse'] ** 2 - v['bias'] ** 2)) for v in r]
            ax.errorbar(x, [v['estimate_mean'] for v in r], yerr=spread, fmt='o', ms=4,
                        capsize=3, label=TITLES[m])
        ax.set_xlim(0, 7)
        ax.set_ylim(0, 7.5)
        ax.set_xlabel('reference force (level mean) [N]')
        ax.set_ylabel('estimate: level mean +- error spread [N]')
        ax.set_title(f'protocol {p} (grey: training bands, red: held-out levels)')
        ax.legend(loc='upper left')
        ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic.save_figure(fig, path, dpi=110)
    return Path(path)
