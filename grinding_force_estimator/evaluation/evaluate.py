"""Evaluation: RMSE, MAE and maximum error against the labels over test contact phases.

Every model is scored on the same samples: the window end indices of
:func:`training.trainer.contact_end_indices` (the grid ``511 + stride * j``
inside the contact phase of each test trial, independent of the model) and the same labels
(the reference force.z at those samples, or the tared wrist sensor's). Window models estimate
from the 512 samples ending there (the features of :func:`~.training.features_at`, the network
in blocks of :data:`BLOCK` grid points from the trial's first); the stateful kinds
(``runtime.STATEFUL_KINDS``: the low-pass baseline and the fused estimator) run over the whole
trial from its first sample as the node's stream does
(:class:`~estimator.batch_pipeline.BatchPipeline`'s raw estimate) and are read
at those samples.

A trial is fed in chunks (:class:`TrialScorer`): :func:`evaluate_dataset` (``gfe evaluate``)
reads each test bag a chunk at a time and keeps only running sums of the errors, so a trial of
any length is scored in bounded memory; :func:`evaluate_trials` scores trials already in
memory with the same code. The result does not depend on the chunking.
"""

import math

import numpy as np

from grinding_force_estimator.training.dataset import (entry_fields, manifest_labels,
                                                       manifest_path, read_manifest)
from grinding_force_estimator.control.impedance import N_PER_MM
from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.feature_config import WINDOW
from grinding_force_estimator.evaluation.metrics import Errors
from grinding_force_estimator.estimator.runtime import STATEFUL_KINDS, check_rate, stream_rate_hz
from grinding_force_estimator.training.windows import features_at

#: Evaluation stride [samples]: every sample of the contact phase.
DEFAULT_EVAL_STRIDE = 1
#: Grid points per network block of a window model.
BLOCK = 4096
#: Samples on each side of a chunk for the zero-phase tared-sensor labels (the filter's
#: response has decayed below 1e-15 of a step by then: equal to the whole-trial filter).
LABEL_MARGIN = 2000


class TrialScorer:
    """Estimates of several models at one trial's evaluation grid, fed the trial in chunks.

    ``estimators`` ``{name: Estimator}``, ``contact_ns`` (start, end) [ns], ``stride``,
    ``window`` (the grid's, 512). :meth:`add` ``stamps_ns``, wrench ``values`` ``[shape=(n,
    6)]`` (force.z the input; the other axes may be zeros) and the ``labels`` [N]; :meth:`finish`
    returns ``{name: Errors}`` and, with ``keep``, the grid series ``(end, reference,
    {name: estimate})``.
    """

    def __init__(self, estimators, contact_ns, stride=DEFAULT_EVAL_STRIDE, window=WINDOW,
                 keep=False):
        from grinding_force_estimator.estimator.batch_pipeline import BatchPipeline
        from grinding_force_estimator.estimator.pipeline import PipelineConfig
        if stride < 1:
            raise InputError(f'stride must be >= 1, got {stride}')
        self.contact_ns, self.stride, self.window, self.keep = contact_ns, stride, window, keep
        self.names = list(estimators)
        self._stream = {}                       # stateful kinds: the node's stream
        self._configs = {}                      # window kinds by feature config
        for name, est in estimators.items():
            if est.kind in STATEFUL_KINDS:
                cfg = PipelineConfig(sample_rate_hz=est.sample_rate_hz,
                                     plausibility_n=math.inf)
                self._stream[name] = BatchPipeline(est, cfg, record_estimates=True)
            else:
                if est.feature_config.window != window:
                    raise InputError(f'model {name!r} has window {est.feature_config.window}; '
                                     f'the evaluation grid uses {window}')
                self._configs.setdefault(est.feature_config, []).append((name, est))
        self.errors = {name: Errors() for name in self.names}
        self._n = 0                             # samples fed
        self._fz = np.empty(0)                  # force.z from global index _fz0 on
        self._fz0 = 0
        self._grid = np.empty(0, np.int64)      # grid points not yet scored by every model
        self._label = np.empty(0)
        self._done = dict.fromkeys(self.names, 0)   # grid points scored, per model
        self._scored0 = 0
        self._kept = {'end': [], 'reference': [], **{n: [] for n in self.names}}

    def add(self, stamps_ns, values, labels, final=False):
        stamps = np.asarray(stamps_ns, dtype=np.int64)
        values = np.asarray(values, dtype=np.float64)
        labels = np.asarray(labels, dtype=np.float64)
        g = self._n + np.arange(stamps.size)
        on = (g >= self.window - 1) & ((g - (self.window - 1)) % self.stride == 0) & \
            (stamps >= self.contact_ns[0]) & (stamps <= self.contact_ns[1])
        self._grid = np.concatenate([self._grid, g[on]])
        self._label = np.concatenate([self._label, labels[on]])
        self._n += stamps.size
        self._fz = np.concatenate([self._fz, values[:, 2]])
        for name, pipe in self._stream.items():
            pipe.feed(stamps, values, 'trial')
            if final:
                pipe.finish()
            self._score(name, *pipe.take_estimates())
        for config, models in self._configs.items():
            self._windows(models, final)
        self._trim()

    def _score(self, name, idx, est):
        """Score the grid points among ``idx`` (increasing) with ``est``."""
        k0 = self._done[name]
        grid = self._grid[k0 - self._offset():]
        if grid.size == 0 or idx.size == 0:
            return
        pos = np.searchsorted(idx, grid)
        ok = pos < idx.size
        ok[ok] = idx[pos[ok]] == grid[ok]
        # grid points before the last estimate that have none were dropped: skip them
        upto = int(np.searchsorted(grid, idx[-1], side='right'))
        sel = np.flatnonzero(ok[:upto])
        self._take(name, k0, sel, est[pos[sel]])
        self._done[name] = k0 + upto

    def _windows(self, models, final):
        """Window models: grid points in blocks of BLOCK from the trial's first."""
        name0 = models[0][0]
        k0 = self._done[name0]
        grid = self._grid[k0 - self._offset():]
        avail = grid.size if final else int(np.searchsorted(grid, self._n, side='left'))
        count = avail if final else avail // BLOCK * BLOCK
        for s in range(0, count, BLOCK):
            end = grid[s:min(s + BLOCK, count)]
            feats = features_at(self._fz, end - self._fz0, models[0][1].feature_config,
                                dtype=np.float64)
            for name, est in models:
                self._take(name, self._done[name] + s, np.arange(end.size),
                           est.predict_features(feats))
        for name, _ in models:
            self._done[name] = k0 + count

    def _offset(self):
        return self._scored0      # grid points forgotten (scored by every model)

    def _take(self, name, k0, sel, est):
        rel = k0 - self._offset()
        ref = self._label[rel + sel]
        self.errors[name].add(est - ref)
        if self.keep:
            if name == self.names[0]:
                self._kept['end'].append(self._grid[rel + sel])
                self._kept['reference'].append(ref)
            self._kept[name].append(est)

    def _trim(self):
        """Forget the grid points every model scored and the samples no window needs."""
        done = min(self._done.values())
        drop = done - self._scored0
        if drop > 0:
            self._grid, self._label = self._grid[drop:], self._label[drop:]
            self._scored0 = done
        first = self._grid[0] if self._grid.size else self._n
        keep_from = max(self._fz0, int(first) - (self.window - 1)) if self._configs else \
            self._n
        cut = keep_from - self._fz0
        if cut > 0:
            self._fz = self._fz[cut:]
            self._fz0 = keep_from

    def finish(self):
        self.add(np.empty(0, np.int64), np.empty((0, 6)), np.empty(0), final=True)
        series = None
        if self.keep:
            cat = {k: np.concatenate(v) if v else np.empty(0) for k, v in self._kept.items()}
            series = (cat['end'].astype(np.int64), cat['reference'],
                      {n: cat[n] for n in self.names})
        return self.errors, series


def _values(trial):
    v = np.zeros((trial.wrist.size, 6))
    v[:, 2] = trial.wrist
    if trial.wrist_xy is not None:
        v[:, :2] = trial.wrist_xy
    return v


def trial_estimates(estimators, trial, stride=DEFAULT_EVAL_STRIDE, window=WINDOW):
    """Estimates of several models on one trial's evaluation samples.

    Returns ``(end_indices, reference [N], {name: estimate [N]})``; models sharing a feature
    config share one feature computation. ``estimators``: ``{name: Estimator}``.
    """
    scorer = TrialScorer(estimators, trial.contact_ns, stride, window, keep=True)
    scorer.add(trial.stamps_ns, _values(trial), trial.reference)
    return scorer.finish()[1]


def _combine(per_trial_errors, names, what):
    if not per_trial_errors:
        raise InputError(f'no contact-phase windows in the {what}')
    overall = {name: Errors() for name in names}
    result = {name: {'trials': {}} for name in names}
    for trial, errs in per_trial_errors.items():
        for name in names:
            result[name]['trials'][trial] = errs[name].metrics()
            overall[name].merge(errs[name])
    for name in names:
        result[name]['overall'] = overall[name].metrics()
    return result


def evaluate_trials(estimators, trials, stride=DEFAULT_EVAL_STRIDE, keep_series=False):
    """Metrics of every model per trial and overall (all samples pooled).

    Returns ``{name: {'overall': metrics, 'trials': {trial: metrics}}}`` and, with
    ``keep_series``, a second value ``{trial: {'end', 'reference', name: estimate}}``.
    Raises :class:`InputError` when the trials have no contact-phase window.
    """
    per, series = {}, {}
    for trial in trials:
        scorer = TrialScorer(estimators, trial.contact_ns, stride, keep=keep_series)
        scorer.add(trial.stamps_ns, _values(trial), trial.reference)
        errs, ser = scorer.finish()
        if errs[next(iter(errs))].n == 0:
            continue
        per[trial.name] = errs
        if keep_series:
            series[trial.name] = {'end': ser[0], 'reference': ser[1], **ser[2]}
    result = _combine(per, list(estimators), f'{len(trials)} test trial(s) ('
                      + ', '.join(t.name for t in trials[:5]) + ')')
    return (result, series) if keep_series else result


def evaluate_dataset(estimators, data_dir, split='test', stride=DEFAULT_EVAL_STRIDE,
                     wrench_topic=None, reference_topic=None, labels=None, chunk=None):
    """:func:`evaluate_trials` over the ``split`` trials of dataset ``data_dir``, each bag read a
    chunk at a time (bounded memory). ``labels``: 'reference' or 'tared-sensor' (None: the
    dataset's); the trials' rate is checked against every model's."""
    from grinding_force_estimator.io import bags, topics
    wrench_topic = wrench_topic or topics.WRIST
    reference_topic = reference_topic or topics.REFERENCE
    labels = labels or manifest_labels(data_dir)
    manifest = read_manifest(data_dir)
    path = manifest_path(data_dir)
    chunk = chunk or bags.CHUNK_MESSAGES
    per, names = {}, []
    for entry in manifest['trials']:
        name, rel, sp, contact, _ = entry_fields(entry, path)
        if sp != split:
            continue
        names.append(name)
        errs = _score_bag(estimators, data_dir / rel, contact, stride, wrench_topic,
                          reference_topic, labels, chunk)
        if errs[next(iter(errs))].n:
            per[name] = errs
    if not names:
        raise InputError(f'data dir {str(data_dir)!r} has no {split} trials')
    return _combine(per, list(estimators), f'{len(names)} {split} trial(s) ('
                    + ', '.join(names[:5]) + ')')


def _score_bag(estimators, bag_dir, contact_ns, stride, wrench_topic, reference_topic, labels,
               chunk):
    """One trial bag streamed through a :class:`TrialScorer` with its labels."""
    from grinding_force_estimator.io import bags
    need = (wrench_topic, reference_topic) if labels == 'reference' else (wrench_topic,)
    scorer = TrialScorer(estimators, contact_ns, stride)
    t0 = None
    w_st, w_v = np.empty(0, np.int64), np.empty((0, 6))      # wrist samples not yet scored
    r_st, r_z = np.empty(0, np.int64), np.empty(0)           # reference samples kept
    hist = np.empty(0)                                       # force.z before w (labels)
    options = {wrench_topic: '--wrench-topic', reference_topic: '--reference-topic'}
    with bags.open_bag(bag_dir, require=need, wrench=need, options=options) as reader:
        rate_checked = False
        for ch in reader.chunks(list(need), max_messages=chunk):
            for topic, tc in ch.items():
                s = tc.wrenches()
                bad = s.non_finite_rows
                if bad.size:
                    raise InputError(f'trial bag {str(bag_dir)!r}: topic {topic} has '
                                     f'{bad.size} non-finite sample(s) (NaN or Inf), the first '
                                     f'at stamp {int(s.stamps_ns[bad[0]])} ns; refusing the '
                                     'trial')
                if topic == wrench_topic:
                    if not rate_checked:
                        _check_rate(estimators, s.stamps_ns, bag_dir, topic)
                        rate_checked = True
                    t0 = int(s.stamps_ns[0]) if t0 is None else t0
                    w_st = np.concatenate([w_st, s.stamps_ns])
                    w_v = np.concatenate([w_v, s.values])
                else:
                    r_st = np.concatenate([r_st, s.stamps_ns])
                    r_z = np.concatenate([r_z, s.values[:, 2]])
            w_st, w_v, r_st, r_z, hist = _flush(scorer, labels, t0, w_st, w_v, r_st, r_z,
                                                hist, final=False)
        _flush(scorer, labels, t0, w_st, w_v, r_st, r_z, hist, final=True)
    return scorer.finish()[0]


def _flush(scorer, labels, t0, w_st, w_v, r_st, r_z, hist, final):
    """Feed the wrist samples whose labels are known; returns what is kept."""
    n = w_st.size
    if labels == 'reference':
        # the reference interpolated onto the wrist stamps (relative to the first, as
        # load_trial does): known up to the last reference stamp read
        ready = n if final else int(np.searchsorted(w_st, r_st[-1], side='right')) \
            if r_st.size else 0
        if ready == 0 or r_st.size == 0:
            return w_st, w_v, r_st, r_z, hist
        lab = np.interp((w_st[:ready] - t0).astype(np.float64),
                        (r_st - t0).astype(np.float64), r_z)
        scorer.add(w_st[:ready], w_v[:ready], lab)
        keep_r = max(0, int(np.searchsorted(r_st, w_st[ready - 1], side='right')) - 1)
        return w_st[ready:], w_v[ready:], r_st[keep_r:], r_z[keep_r:], hist
    # tared-sensor: the zero-phase filter needs LABEL_MARGIN samples of future and past
    ready = n if final else max(0, n - LABEL_MARGIN)
    if ready == 0:
        return w_st, w_v, r_st, r_z, hist
    from grinding_force_estimator.training.dataset import tared_sensor_label
    # the buffer starts at the trial's start or LABEL_MARGIN samples before the first label,
    # and ends at the trial's end or LABEL_MARGIN samples after the last
    buf = np.concatenate([hist, w_v[:, 2]])
    lab = tared_sensor_label(buf)[hist.size:hist.size + ready]
    scorer.add(w_st[:ready], w_v[:ready], lab)
    hist = buf[max(0, hist.size + ready - LABEL_MARGIN):hist.size + ready]
    return w_st[ready:], w_v[ready:], r_st, r_z, hist


def _check_rate(estimators, stamps, bag_dir, topic):
    rate = stream_rate_hz(stamps)
    for est in estimators.values():
        ok, msg = check_rate(est, rate)
        if not ok:
            raise InputError(f'trial bag {str(bag_dir)!r} topic {topic}: {msg}; refusing the '
                             'trial')


# ----- per force level ------------------------------------------------------------------------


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
