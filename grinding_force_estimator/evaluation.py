"""Evaluation: RMSE, MAE and maximum error against the reference over test contact phases.

Every model is scored on the same samples: the window end indices of
:func:`grinding_force_estimator.training.contact_end_indices` (the grid ``511 + stride * j``
inside the contact phase of each test trial, independent of the model) and the same labels
(reference force.z at those samples). Window models estimate from the 512 samples ending there;
the stateful kinds (``models.STATEFUL_KINDS``: the low-pass baseline and the fused estimator)
run once over the whole trial from its first sample with ``Estimator.estimate_signal`` (as the
online node would) and are read at those samples.
"""

import numpy as np

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.runtime import STATEFUL_KINDS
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
