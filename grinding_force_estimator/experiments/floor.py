"""The simulator's floor for a one-dimensional frequency map (issue 20: a number no code
produced before).

The spindle's vibration frequency encodes the friction torque ``mu F r``, not ``F``, so any
estimate that reads one frequency has an error floor set by the per-trial spread of friction
(and grain noise, supply level, heating). This experiment measures it the way
docs/calibration.md describes: one global map ``F = p(f)`` (a cubic) from the wrist's spectral
peak to the reference force, fitted on the calibration recording's training trials, scored on
its fresh test trials at every test level. It bounds only this one-dimensional map: a model
that sees more than the peak (the CNN+MS sees 45 bands x 17 frames) can do better.
"""

import numpy as np

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ, WINDOW
from grinding_force_estimator.evaluation.evaluate import trial_level_n
from grinding_force_estimator.evaluation.metrics import Errors
from grinding_force_estimator.training.dataset import contact_end_indices, load_trials

#: Window [samples], zero-padded FFT size and the band searched for the peak [Hz].
NFFT = 8192
PEAK_BAND_HZ = (20.0, 400.0)
#: Degree of the map and stride of the scored windows [samples].
DEGREE = 3
STRIDE = {'full': 25, 'quick': 100}


def spectral_peak_hz(windows, sample_rate_hz=SAMPLE_RATE_HZ):
    """Frequency of the largest spectral line in :data:`PEAK_BAND_HZ` [Hz] ``[shape=(m,)]`` of
    ``windows`` ``[shape=(m, WINDOW)]`` (mean removed, Hann, zero-padded FFT, parabolic
    interpolation of the peak bin)."""
    x = np.asarray(windows, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] < 16 or not np.isfinite(x).all():
        raise InputError(f'windows shape {x.shape}: expected finite (m, >= 16) samples')
    x = (x - x.mean(axis=1, keepdims=True)) * np.hanning(x.shape[1])
    spec = np.abs(np.fft.rfft(x, NFFT, axis=1))
    freqs = np.fft.rfftfreq(NFFT, 1.0 / sample_rate_hz)
    band = np.flatnonzero((freqs >= PEAK_BAND_HZ[0]) & (freqs <= PEAK_BAND_HZ[1]))
    k = band[0] + np.argmax(spec[:, band], axis=1)
    a, b, c = (np.log(spec[np.arange(k.size), k + d] + 1e-300) for d in (-1, 0, 1))
    den = a - 2 * b + c
    shift = np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
    return freqs[k] + shift * (freqs[1] - freqs[0])


def _samples(trials, stride):
    """Peak frequency [Hz] and reference force [N] at the contact-phase windows, per trial."""
    out = []
    for t in trials:
        ends = contact_end_indices(t, WINDOW, stride)
        if ends.size == 0:
            continue
        idx = ends[:, None] + np.arange(-WINDOW + 1, 1)[None, :]
        out.append((t, spectral_peak_hz(t.wrist[idx]), t.reference[ends]))
    return out


def frequency_floor(data_dir, quick=False, progress=None):
    """Fit the map on ``data_dir``'s training trials, score it on its test trials
    (:func:`floor_of_trials`)."""
    return floor_of_trials(load_trials(data_dir, split='train'),
                           load_trials(data_dir, split='test'),
                           STRIDE['quick' if quick else 'full'], progress, str(data_dir))


def floor_of_trials(train_trials, test_trials, stride, progress=None, source='trials'):
    """Fit the map on ``train_trials``, score it on ``test_trials`` (contact phases, every
    ``stride`` samples).

    Returns ``{'rmse', 'bias', 'n', 'per_level': {level: {'rmse', 'bias', 'trials'}},
    'train_trials', 'test_trials', 'degree', 'coefficients', 'stride'}`` [N].
    """
    train = _samples(train_trials, stride)
    test = _samples(test_trials, stride)
    if len(train) < 2 or not test:
        raise InputError(f'{source}: the floor needs >= 2 training and >= 1 test trial with '
                         f'a contact phase, got {len(train)} and {len(test)}')
    f = np.concatenate([s[1] for s in train])
    y = np.concatenate([s[2] for s in train])
    coef = np.polyfit(f, y, DEGREE)
    pooled, levels = Errors(), {}
    for trial, freq, ref in test:
        e = np.polyval(coef, freq) - ref
        pooled.add(e)
        levels.setdefault(trial_level_n(trial.metadata), []).append(e)
    per_level = {}
    for lv in sorted(levels, key=lambda v: (v is None, v or 0.0)):
        acc = Errors()
        for e in levels[lv]:
            acc.add(e)
        m = acc.metrics()
        per_level['mixed' if lv is None else f'{lv:g}'] = {
            'rmse': round(m['rmse'], 4), 'bias': round(m['bias'], 4),
            'trials': len(levels[lv])}
    m = pooled.metrics()
    result = {'rmse': round(m['rmse'], 4), 'bias': round(m['bias'], 4), 'n': m['n'],
              'per_level': per_level, 'train_trials': len(train), 'test_trials': len(test),
              'degree': DEGREE, 'coefficients': [float(c) for c in coef], 'stride': stride}
    if progress:
        progress(f'[floor] one frequency map, {len(train)} training / {len(test)} test '
                 f'trials: RMSE {result["rmse"]:.3f} N')
    return result


def floor_lines(floor):
    """Markdown lines of :func:`frequency_floor` for tables.md."""
    lines = ['', "## The simulator's floor for a one-dimensional frequency map", '',
             f'One cubic map from the wrist\'s spectral peak to the reference force, fitted on '
             f'{floor["train_trials"]} calibration trials, scored on {floor["test_trials"]} '
             f'fresh test trials: RMSE {floor["rmse"]:.3f} N, mean bias {floor["bias"]:+.3f} N. '
             'It bounds this map only, not a model that reads the whole spectrogram.', '',
             '| level [N] | RMSE [N] | mean bias [N] | trials |', '|---|---|---|---|']
    for lv, row in floor['per_level'].items():
        lines.append(f'| {lv} | {row["rmse"]:.3f} | {row["bias"]:+.3f} | {row["trials"]} |')
    return lines
