"""The reproduction's figures (matplotlib Agg, PNG): features, estimates, comparisons,
hysteresis, lag.

Every function takes what :func:`grinding_force_estimator.experiments.runner.run` has at hand
and writes one PNG under a temporary name, renamed when complete; :func:`make_all` returns the
file names. This module imports the experiments, never the reverse.
"""

from pathlib import Path

import numpy as np

from grinding_force_estimator.training.dataset import (contact_end_indices, load_trial,
                                                       load_trials, read_manifest)
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.experiments.frequency import METHOD_TITLES
from grinding_force_estimator.experiments.lag import LAG_MODELS
from grinding_force_estimator.experiments.low_band import ABLATION_CASES, ABLATION_K
from grinding_force_estimator.experiments.paper import CASE_TITLES, MAIN_MODELS, MODEL_TITLES
from grinding_force_estimator.io import atomic

DPI = 150
CASE_SHORT = {'a': 'a) Data1\nplain grinding', 'b': 'b) Data2\n+2 N offset',
              'c': 'c) Data3\n2 N weight at tare', 'd': 'd) Data4\nXY motion'}
COLORS = {'reference': 'black', 'wrist': '#9ecae1', 'lpf': '#d62728', 'fnn': '#ff7f0e',
          'cnn': '#8c564b', 'fnn_ms': '#2ca02c', 'cnn_ms': '#1f77b4'}


def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    plt.rcParams.update({'font.size': 9, 'axes.titlesize': 9, 'axes.labelsize': 9,
                         'legend.fontsize': 8, 'xtick.labelsize': 8, 'ytick.labelsize': 8,
                         'axes.grid': True, 'grid.alpha': 0.3, 'figure.dpi': DPI})
    return plt


def _save(fig, path):
    return atomic.save_figure(fig, path, dpi=DPI, bbox_inches='tight')


def _contact_mean(trial):
    sl = contact_end_indices(trial, 512, 1)
    return float(np.mean(trial.reference[sl])) if sl.size else float('nan')


def feature_figure(path, trials, config):
    """Wrist force, its 5 Hz low-pass and the reference, a zoom on the vibration, and the MS
    image of one window, for the trials whose contact force is nearest 1 N and 3 N.

    ``trials``: Data1 trials; ``config``: the MS feature config."""
    from grinding_force_estimator.estimator.features import band_edges_hz, features
    from grinding_force_estimator.estimator.filters import LowPassFilter
    plt = _plt()
    means = np.array([_contact_mean(t) for t in trials])
    picks = []
    for target in (1.0, 3.0):
        i = int(np.nanargmin(np.abs(means - target)))
        picks.append((target, trials[i], means[i]))
    fig, axes = plt.subplots(3, 2, figsize=(9.0, 8.2), layout='constrained',
                             gridspec_kw={'height_ratios': [1, 0.8, 1.1]})
    edges = band_edges_hz(config)[config.kept_bands]
    images = []
    for col, (target, trial, mean) in enumerate(picks):
        t = (trial.stamps_ns - trial.stamps_ns[0]) / 1e9
        phase = [(c - trial.stamps_ns[0]) / 1e9 for c in trial.contact_ns]
        end = contact_end_indices(trial, 512, 1)
        i_end = int(end[len(end) * 3 // 4])
        lpf = LowPassFilter(5.0).filter(trial.wrist)
        ax = axes[0, col]
        ax.axvspan(*phase, color='0.93', zorder=0)
        ax.axvspan(t[i_end - 511], t[i_end], color='0.78', zorder=0)
        ax.plot(t, trial.wrist, color=COLORS['wrist'], lw=0.4)
        ax.plot(t, lpf, color=COLORS['lpf'], lw=1.0)
        ax.plot(t, trial.reference, color=COLORS['reference'], lw=0.9)
        ax.set_xlim(t[0], t[-1])
        ax.set_title(f'nearest {target:.0f} N: {trial.name}, mean contact force {mean:.2f} N')
        ax.set_xlabel('time [s]')
        ax.set_ylabel('force z [N]')
        ax = axes[1, col]
        z = slice(i_end - 59, i_end + 1)
        ax.plot(t[z] * 1e3, trial.wrist[z], '.-', color=COLORS['wrist'], lw=0.8, ms=2)
        ax.plot(t[z] * 1e3, lpf[z], color=COLORS['lpf'], lw=1.0)
        ax.plot(t[z] * 1e3, trial.reference[z], color=COLORS['reference'], lw=0.9)
        ax.set_xlabel('time [ms] (last 60 ms of the MS window)')
        ax.set_ylabel('force z [N]')
        images.append((features(trial.wrist[i_end - 511:i_end + 1], config), t[i_end]))
    vmin = min(m.min() for m, _ in images)
    vmax = max(m.max() for m, _ in images)
    for col, (ms, t_end) in enumerate(images):
        ax = axes[2, col]
        frame_t = np.arange(ms.shape[0]) * config.hop / config.sample_rate_hz
        im = ax.pcolormesh(frame_t, edges[:, 1], ms.T, shading='nearest', vmin=vmin, vmax=vmax,
                           cmap='magma')
        ax.set_xlabel('STFT frame centre in the window [s]')
        ax.set_ylabel('mel band centre [Hz]')
        ax.set_title(f'MS (log mel, bands {config.drop_low + 1}-'
                     f'{config.n_mels - config.drop_high}), window ending at {t_end:.2f} s')
        ax.grid(False)
    fig.colorbar(im, ax=axes[2, :].tolist(), label='log power [log N$^2$]', shrink=0.9)
    handles = [plt.Line2D([], [], color=COLORS['wrist'], label='wrist F/T force.z'),
               plt.Line2D([], [], color=COLORS['lpf'], label='wrist, 5 Hz low-pass (LPF)'),
               plt.Line2D([], [], color=COLORS['reference'], label='reference (worktable)'),
               plt.Rectangle((0, 0), 1, 1, color='0.93', label='contact phase (evaluated)'),
               plt.Rectangle((0, 0), 1, 1, color='0.78', label='512-sample MS window')]
    fig.legend(handles=handles, loc='outside lower center', ncol=5, fontsize=7)
    fig.suptitle('Data1 test trials: the force signals and the MS feature')
    return _save(fig, path)


def estimate_figure(path, series, report):
    """Estimate vs reference, one representative test trial per case (rows) and model (cols)."""
    plt = _plt()
    cases = [c for c in CASE_TITLES if c in series and series[c]]
    fig, axes = plt.subplots(len(cases), len(MAIN_MODELS), figsize=(13.0, 2.2 * len(cases)),
                             sharex='row', sharey='row', squeeze=False, layout='constrained')
    for row, case in enumerate(cases):
        name = _representative(series[case])
        s = series[case][name]
        t = (s['end'] - s['end'][0]) / 1000.0
        for col, m in enumerate(MAIN_MODELS):
            ax = axes[row, col]
            ax.plot(t, s['reference'], color=COLORS['reference'], lw=0.9, label='reference')
            ax.plot(t, s[m], color=COLORS[m], lw=0.8, label=MODEL_TITLES[m])
            rmse = float(np.sqrt(np.mean((s[m] - s['reference']) ** 2)))
            overall = report['rmse'][case][m]
            ax.set_title(f'{case}) {MODEL_TITLES[m]}: {rmse:.3f} N (case {overall:.3f} N)')
            if col == 0:
                ax.set_ylabel(f'{CASE_TITLES[case].split(":")[0]} {name}\nforce z [N]')
            if row == len(cases) - 1:
                ax.set_xlabel('time in contact phase [s]')
    handles = [plt.Line2D([], [], color=COLORS['reference'], label='reference')] + \
        [plt.Line2D([], [], color=COLORS[m], label=MODEL_TITLES[m]) for m in MAIN_MODELS]
    fig.legend(handles=handles, loc='outside lower center', ncol=6)
    fig.suptitle('Estimate vs reference on one test trial per case (trained on Data1); '
                 'titles: RMSE on this trial (over all test trials of the case)')
    return _save(fig, path)


def _representative(case_series):
    """The trial whose mean reference is closest to the median of the case (a middle force)."""
    names = sorted(case_series)
    means = np.array([float(np.mean(case_series[n]['reference'])) for n in names])
    return names[int(np.argmin(np.abs(means - np.median(means))))]


def _bars(ax, groups, labels, values, paper=None, log=True):
    n = len(labels)
    width = 0.8 / n
    x = np.arange(len(groups))
    cmap = _plt().get_cmap('tab10')
    for j, label in enumerate(labels):
        vals = [np.nan if v is None else v for v in values[j]]
        bars = ax.bar(x + (j - (n - 1) / 2) * width, vals, width, label=label, color=cmap(j))
        for b, v in zip(bars, vals):
            if np.isfinite(v):
                ax.text(b.get_x() + b.get_width() / 2, v * (1.05 if log else 1.0) + (
                    0 if log else 0.01), f'{v:.2f}', ha='center', va='bottom', fontsize=6,
                    rotation=90)
        if paper is not None:
            pv = [np.nan if v is None else v for v in paper[j]]
            ax.scatter(x + (j - (n - 1) / 2) * width, pv, marker='_', s=120, color='k',
                       zorder=3, label='paper' if j == 0 else None)
    ax.set_xticks(x, groups)
    if log:
        ax.set_yscale('log')
    ax.set_ylabel('RMSE [N]')


def frequency_figure(path, report):
    """Bar chart: RMSE of the frequency-analysis methods per case (paper values as ticks)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8.0, 3.8))
    cases = list(CASE_TITLES)
    methods = list(METHOD_TITLES)
    vals = [[report['frequency_methods'][c][m] for c in cases] for m in methods]
    paper = [[report['paper']['frequency_methods'][c][m] for c in cases] for m in methods]
    _bars(ax, [CASE_SHORT[c] for c in cases], [METHOD_TITLES[m] for m in methods], vals, paper)
    top = max(v for row in vals + paper for v in row if v is not None)
    ax.set_ylim(top=top * 2.5)
    ax.set_title('Frequency-analysis methods, trained on Data1 (black ticks: the paper)')
    ax.legend(ncol=1, loc='upper left', bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return _save(fig, path)


def ablation_figure(path, report):
    """Bar chart: RMSE of CNN+MS vs number of lowest mel bands removed, cases a and c."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(8.0, 3.2))
    for ax, case in zip(axes, ABLATION_CASES):
        ours = [report['low_band_deletion'][case][str(k)] for k in ABLATION_K]
        paper = [report['paper']['low_band_deletion'][case][str(k)] for k in ABLATION_K]
        x = np.arange(len(ABLATION_K))
        ax.bar(x - 0.2, ours, 0.4, label='this reproduction', color='#1f77b4')
        ax.bar(x + 0.2, paper, 0.4, label='paper', color='0.7')
        ax.set_xticks(x, ['none' if k == 0 else str(k) for k in ABLATION_K])
        ax.set_xlabel('lowest mel bands removed')
        ax.set_ylabel('RMSE [N]')
        ax.set_yscale('log')
        ax.set_title(CASE_SHORT[case].replace('\n', ': '))
    axes[0].legend()
    fig.suptitle('Low-band deletion: CNN+MS with the k lowest mel bands removed')
    fig.tight_layout()
    return _save(fig, path)


def hysteresis_figure(path, data_dir, summary):
    """The hysteresis test: wrist force.z during the pushes of the first trial (full scale and
    zoomed on the rests), and the residual after every release of every trial beside the
    paper's mean."""
    from grinding_force_estimator.estimator.filters import LowPassFilter
    plt = _plt()
    manifest = read_manifest(data_dir)
    entry = manifest['trials'][0]
    meta = entry.get('metadata') or {}
    trial = load_trial(Path(data_dir) / entry['path'], entry.get('name', 'hysteresis'),
                         entry.get('split'), tuple(meta.get('contact_phase_ns', (0, 0))), meta)
    t = (trial.stamps_ns - trial.stamps_ns[0]) / 1e9
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 7.0), layout='constrained',
                             gridspec_kw={'height_ratios': [1, 1, 1]})
    lpf = LowPassFilter(5.0).filter(trial.wrist)
    for ax, zoom in zip(axes[:2], (False, True)):
        ax.plot(t, trial.wrist, color=COLORS['wrist'], lw=0.6, label='wrist F/T force.z')
        ax.plot(t, lpf, color=COLORS['lpf'], lw=0.9, label='wrist, 5 Hz low-pass')
        ax.axhline(0.0, color='k', lw=0.8, ls='--', label='true force after release (0 N)')
        ax.set_ylabel('force z [N]')
        ax.set_xlim(t[0], t[-1])
        if zoom:
            ax.set_ylim(-15, 15)
            ax.set_title('zoom: the force reported at rest after each release is the residual')
        else:
            ax.legend(loc='upper right', ncol=3, fontsize=7)
            ax.set_title(f'Hysteresis test ({trial.name}): alternating pushes of about '
                         f'{summary.get("push_peak_n") or 100:.0f} N on the tool, spindle off')
    axes[1].set_xlabel('time [s]')
    ax = axes[2]
    for name, values in sorted(summary['residuals_n'].items()):
        ax.plot(np.arange(1, len(values) + 1), values, 'o-', ms=3, lw=0.7, label=name)
    ax.axhline(summary['residual_mean_n'], color='k', lw=1.0,
               label=f'mean {summary["residual_mean_n"]:.2f} N (variance '
                     f'{summary["residual_variance_n2"] or 0:.2f} N$^2$)')
    ax.axhline(summary['paper']['residual_mean_n'], color='k', ls='--', lw=1.0,
               label='paper: mean 4.31 N (variance 1.54 N$^2$)')
    ax.set_xlabel('push number')
    ax.set_ylabel('|residual| after release [N]')
    ax.set_ylim(0, None)
    ax.legend(fontsize=7, ncol=2, loc='lower right')
    return _save(fig, path)


def lag_figure(path, series):
    """Estimates vs reference around the first up-step of the first force-step trial."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    steps = series['steps']
    k = 1 if len(steps) > 1 else 0
    a, b = max(0, int(steps[k]) - 500), int(steps[k]) + 1500
    t = (np.arange(a, b) - int(steps[k])) / 1000.0
    fig, ax = plt.subplots(figsize=(9.0, 4.5))
    ax.plot(t, series['reference'][a:b], color='0.6', lw=0.8, label='reference')
    for name in LAG_MODELS:
        ax.plot(t, series[name][a:b], lw=1.2 if name in ('fused', 'lpf') else 0.8,
                label=MODEL_TITLES[name])
    ax.axvline(0.0, color='k', lw=0.5, ls=':')
    ax.set_xlabel('time after the force-command step [s]')
    ax.set_ylabel('force.z [N]')
    ax.set_title('Force step 1.5 N -> 4 N: estimates vs reference')
    ax.legend(ncol=4, fontsize=8)
    fig.tight_layout()
    return atomic.save_figure(fig, path, dpi=110)


def make_all(out_dir, report, dirs, series, model_paths, progress, lag_series=None):
    """Every figure into ``out_dir``; returns ``{figure: file name}``. A figure that fails is
    reported on stderr and skipped (the numbers in report.json do not depend on it).
    ``lag_series``: the lag experiment's signals (``lag_experiment``), for ``fig_lag.png``."""
    out_dir = Path(out_dir)
    made = {}
    jobs = [
        ('features', lambda: feature_figure(
            out_dir / 'fig_features.png', load_trials(dirs['data1'], 'test'),
            T.model_feature_config('cnn_ms'))),
        ('estimates', lambda: estimate_figure(out_dir / 'fig_estimates.png', series, report)),
        ('frequency_methods', lambda: frequency_figure(out_dir / 'fig_frequency_methods.png',
                                                       report)),
        ('low_band_deletion', lambda: ablation_figure(out_dir / 'fig_low_band_deletion.png',
                                                      report)),
    ]
    if dirs.get('hysteresis') is not None:
        jobs.append(('hysteresis', lambda: hysteresis_figure(
            out_dir / 'fig_hysteresis.png', dirs['hysteresis'], report.get('hysteresis'))))
    if lag_series is not None:
        jobs.append(('lag', lambda: lag_figure(out_dir / 'fig_lag.png', lag_series)))
    for name, job in jobs:
        try:
            made[name] = job()
            progress(f'[reproduce] figure {made[name]}')
        except Exception as exc:  # noqa: BLE001 - a figure must not lose the numbers
            progress(f'[reproduce] figure {name} failed: {type(exc).__name__}: {exc}')
    return made
