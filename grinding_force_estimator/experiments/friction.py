"""The friction diagnostic: how much of each model's error the per-trial friction coefficient
explains (not in the paper)."""

from pathlib import Path

import numpy as np

from grinding_force_estimator.training.dataset import read_manifest
from grinding_force_estimator.experiments.common import rounded
from grinding_force_estimator.experiments.paper import CASES


def friction_diagnostic(series, dirs, models=('fnn_ms', 'cnn_ms', 'lpf')):
    """How much of each model's error the per-trial friction coefficient explains.

    The spindle's speed drop, hence the vibration frequency, depends on the friction torque
    mu * F * r, not on F: from frequency alone, a trial with a low mu looks like a lighter
    force. For each case and model: the RMSE [N]; the correlation between the trial's relative
    bias mean(estimate - reference) / mean(reference) and mu; and the RMSE after scaling each
    trial's estimate by c / mu_trial, c one constant fitted over all trials of the case (an
    oracle that knows each trial's mu; a diagnostic, not an estimator). Also, per case, the
    rms of the label's own vibration (reference minus its zero-phase 20 Hz low-pass), an
    error floor no smooth estimate can get below.
    """
    out = {}
    for case, name in CASES.items():
        if case not in series or not series[case]:
            continue
        mus = {}
        for e in read_manifest(dirs[name])['trials']:
            mu = ((e.get('metadata') or {}).get('grinder') or {}).get('mu')
            if mu is not None:
                mus[e.get('name') or Path(e['path']).name] = float(mu)
        names = [n for n in sorted(series[case]) if n in mus]
        if len(names) < 3:
            continue
        ref_all = np.concatenate([series[case][n]['reference'] for n in names])
        smooth = np.concatenate([_smooth(series[case][n]['reference'], series[case][n]['end'])
                                 for n in names])
        case_out = {'mu_range': [rounded(min(mus[n] for n in names)),
                                 rounded(max(mus[n] for n in names))],
                    'label_vibration_rms': rounded(float(np.sqrt(np.mean(
                        (ref_all - smooth) ** 2))))}
        for m in models:
            est = [series[case][n][m] for n in names]
            ref = [series[case][n]['reference'] for n in names]
            mu = np.array([mus[n] for n in names])
            rel_bias = np.array([np.mean(e - r) / max(np.mean(r), 1e-6)
                                 for e, r in zip(est, ref)])
            scaled = np.concatenate([e / u for e, u in zip(est, mu)])
            r_all = np.concatenate(ref)
            c = float(np.dot(scaled, r_all) / np.dot(scaled, scaled))
            e_all = np.concatenate(est)
            case_out[m] = {
                'rmse': rounded(float(np.sqrt(np.mean((e_all - r_all) ** 2)))),
                'corr_rel_bias_mu': rounded(float(np.corrcoef(rel_bias, mu)[0, 1])),
                'rmse_mu_oracle': rounded(float(np.sqrt(np.mean((c * scaled - r_all) ** 2))))}
        out[case] = case_out
    return out


def _smooth(reference, end):
    """Zero-phase 20 Hz low-pass of a label series sampled at window ends ``end``."""
    from scipy.signal import butter, sosfiltfilt
    step = int(end[1] - end[0]) if len(end) > 1 else 1
    fs = 1000.0 / step
    if len(reference) < 32 or fs <= 40.0:
        return np.asarray(reference, dtype=float)
    return sosfiltfilt(butter(2, 20.0, fs=fs, output='sos'), reference)
