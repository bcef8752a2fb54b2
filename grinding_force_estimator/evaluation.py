"""Evaluation: RMSE, MAE and maximum error against the reference over test contact phases.

Every model is scored on the same samples: the window end indices of
:func:`grinding_force_estimator.training.contact_end_indices` (the grid ``511 + stride * j``
inside the contact phase of each test trial, independent of the model) and the same labels
(reference force.z at those samples). Window models estimate from the 512 samples ending there;
the stateful kinds (``models.STATEFUL_KINDS``: the low-pass baseline and the fused estimator)
run once over the whole trial from its first sample with ``Estimator.estimate_signal`` (as the
online node would) and are read at those samples.
"""

import json
import math
import os
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import GfeError, InputError
from grinding_force_estimator.models import STATEFUL_KINDS
from grinding_force_estimator.training import contact_end_indices, features_at

#: Evaluation stride [samples]: every sample of the contact phase.
DEFAULT_EVAL_STRIDE = 1


def metrics(estimate, reference):
    """``{'rmse', 'mae', 'max_error', 'bias', 'n'}`` of ``estimate - reference`` [N]."""
    e = np.asarray(estimate, np.float64) - np.asarray(reference, np.float64)
    if e.size == 0:
        return {'rmse': None, 'mae': None, 'max_error': None, 'bias': None, 'n': 0}
    return {'rmse': float(np.sqrt(np.mean(e ** 2))), 'mae': float(np.mean(np.abs(e))),
            'max_error': float(np.max(np.abs(e))), 'bias': float(np.mean(e)), 'n': int(e.size)}


def trial_estimates(estimators, trial, stride=DEFAULT_EVAL_STRIDE, window=512):
    """Estimates of several models on one trial's evaluation samples.

    Returns ``(end_indices, reference [N], {name: estimate [N]})``; models sharing a feature
    config share one feature computation. ``estimators``: ``{name: Estimator}``.
    """
    end = contact_end_indices(trial, window, stride)
    ref = trial.reference[end]
    out = {}
    by_config = {}
    for name, est in estimators.items():
        if est.kind in STATEFUL_KINDS:
            if end.size:   # element i of estimate_signal is sample i + warmup_samples
                out[name] = est.estimate_signal(trial.wrist)[end - est.warmup_samples]
            else:
                out[name] = np.empty(0)
        else:
            if est.feature_config.window != window:
                raise InputError(f'model {name!r} has window {est.feature_config.window}; the '
                                 f'evaluation grid uses {window}')
            by_config.setdefault(est.feature_config, []).append(name)
    for config, names in by_config.items():
        if end.size == 0:
            for name in names:
                out[name] = np.empty(0)
            continue
        for name in names:
            out[name] = np.empty(end.size)
        for s in range(0, end.size, 4096):
            feats = features_at(trial.wrist, end[s:s + 4096], config, dtype=np.float64)
            for name in names:
                out[name][s:s + 4096] = estimators[name].predict_features(feats)
    return end, ref, out


def evaluate_trials(estimators, trials, stride=DEFAULT_EVAL_STRIDE, keep_series=False):
    """Metrics of every model per trial and overall (all samples pooled).

    Returns ``{name: {'overall': metrics, 'trials': {trial: metrics}}}`` and, with
    ``keep_series``, a second value ``{trial: {'end', 'reference', name: estimate}}``.
    Raises :class:`InputError` when the trials have no contact-phase window.
    """
    errs = {name: [] for name in estimators}
    refs = []
    per_trial = {name: {} for name in estimators}
    series = {}
    for trial in trials:
        end, ref, est = trial_estimates(estimators, trial, stride)
        if end.size == 0:
            continue
        refs.append(ref)
        for name in estimators:
            per_trial[name][trial.name] = metrics(est[name], ref)
            errs[name].append(est[name])
        if keep_series:
            series[trial.name] = {'end': end, 'reference': ref, **est}
    if not refs:
        raise InputError(f'no contact-phase windows in the {len(trials)} test trial(s) '
                         f'({", ".join(t.name for t in trials[:5])})')
    ref_all = np.concatenate(refs)
    result = {name: {'overall': metrics(np.concatenate(errs[name]), ref_all),
                     'trials': per_trial[name]} for name in estimators}
    return (result, series) if keep_series else result


def write_json(path, data):
    """Write ``data`` as indented JSON to ``path`` (temporary name, then rename)."""
    path = Path(path)
    tmp = path.with_name(f'.{path.name}.tmp-{os.getpid()}')
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        try:
            tmp.write_text(json.dumps(_jsonable(data), indent=1, sort_keys=False) + '\n')
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    except OSError as exc:
        raise GfeError(f'cannot write {str(path)!r}: {exc}') from None
    return path


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


# ----- per force level ------------------------------------------------------------------------
#: Static force law of the impedance controller on z [N/mm] (``Kp / Kf`` of the default gains):
#: a z command of +1 mm (above the contact point) gives 1.5 N less force.
N_PER_MM = 1.5


def trial_level_n(metadata):
    """The nominal force level [N] of a trial from its manifest ``metadata``: ``force_command_n
    - N_PER_MM * z_command_mm`` for a trial held at one command ('hold' kind: the paper's z
    commands, the continuous dataset's test levels), rounded to 0.01 N; None for a trial
    without one level ('profile' steps and sweeps, 'force_step', a trial without commands)."""
    meta = metadata or {}
    if meta.get('kind', 'hold') != 'hold':
        return None
    f, z = meta.get('force_command_n'), meta.get('z_command_mm')
    ok = all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
             for v in (f, z))
    return round(float(f) - N_PER_MM * float(z), 2) if ok else None


def per_level(result, trials, level=trial_level_n):
    """Errors per force level from :func:`evaluate_trials`' per-trial metrics (no recompute).

    ``trials``: the evaluated trials (their ``metadata`` gives the level, ``level(metadata)``);
    returns ``{name: {level: {'level_n', 'rmse', 'bias', 'mae', 'max_error', 'n', 'trials',
    'trial_bias_sd'}}}`` [N], levels sorted, trials without a level under ``None``. RMSE and
    bias are pooled over the level's samples (each trial weighted by its sample count);
    ``trial_bias_sd`` is the spread (ddof 1) of the trials' own mean errors: the per-trial part
    of the error that more trials per level average down, and the fair yardstick for a level's
    mean bias (its standard error is ``trial_bias_sd / sqrt(trials)``).
    """
    levels = {t.name: level(t.metadata) for t in trials}
    out = {}
    for name, res in result.items():
        groups = {}
        for trial, m in res['trials'].items():
            if m['n']:
                groups.setdefault(levels.get(trial), []).append(m)
        rows = {}
        for lv in sorted(groups, key=lambda v: (v is None, v if v is not None else 0.0)):
            ms = groups[lv]
            n = np.array([m['n'] for m in ms], dtype=np.float64)
            bias = np.array([m['bias'] for m in ms])
            rows[lv] = {
                'level_n': lv, 'n': int(n.sum()), 'trials': len(ms),
                'rmse': float(np.sqrt(np.sum(n * np.array([m['rmse'] for m in ms]) ** 2)
                                      / n.sum())),
                'bias': float(np.sum(n * bias) / n.sum()),
                'mae': float(np.sum(n * np.array([m['mae'] for m in ms])) / n.sum()),
                'max_error': float(max(m['max_error'] for m in ms)),
                'trial_bias_sd': float(np.std(bias, ddof=1)) if len(ms) > 1 else None}
        out[name] = rows
    return out


def per_level_lines(levels, models=None):
    """Plain-text lines of :func:`per_level` (one row per level, RMSE / mean bias per model)
    for ``gfe evaluate``."""
    models = list(models or levels)
    head = 'level [N]  trials  ' + '  '.join(f'{m:>17}' for m in models)
    lines = [head, ' ' * 19 + '  '.join(f'{"RMSE / bias [N]":>17}' for _ in models)]
    keys = sorted({k for m in models for k in levels[m]},
                  key=lambda v: (v is None, v if v is not None else 0.0))
    for lv in keys:
        rows = [levels[m].get(lv) for m in models]
        count = next((r['trials'] for r in rows if r), 0)
        cells = [f'{r["rmse"]:8.3f} / {r["bias"]:+6.3f}' if r else f'{"-":>17}' for r in rows]
        label = 'mixed' if lv is None else f'{lv:g}'
        lines.append(f'{label:>9}  {count:6d}  ' + '  '.join(cells))
    return lines
