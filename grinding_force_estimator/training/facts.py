"""Training facts a model file records, and the fused estimator built from them.

:func:`training_extras` measures on the training data what the node's self-diagnosis and the
fused estimator's gate need (label range, spindle frequency range, lateral force, the network's
in-air level); :func:`fuse` wraps a trained CNN+MS model in the fused estimator with the
:class:`~grinding_force_estimator.estimator.fusion_config.FusionConfig` of :func:`fused_config`.
"""

import time

import numpy as np

from grinding_force_estimator.training.dataset import (load_trials, manifest_hash,
                                                       split_validation, with_labels)
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ
from grinding_force_estimator.estimator.filters import FT_LOWPASS_HZ, LowPassFilter
from grinding_force_estimator.estimator.fusion_config import CONTACT_GATE_N, config_from_training
from grinding_force_estimator.estimator.runtime import make_fused
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.training.windows import (DEFAULT_TRAIN_STRIDE, cached_window_set,
                                                       features_at)


#: Lowest contact gate of a fused model [N] (see :func:`fused_config`).
MIN_CONTACT_GATE_N = 0.3


#: In-air windows for ``air_level_n``: those ending in the last this-many ns before contact.
AIR_SPAN_NS = 1_000_000_000


def training_extras(est, trials, ws, config, stride):
    """Training-data facts a model file records for the fused gate and the validity checks.

    ``label_min_n`` / ``label_max_n`` [N]: range of the training labels ``ws.y``;
    ``spindle_hz_range`` [Hz]: 1st-99th percentile of
    :func:`estimator.diagnosis.dominant_frequency_hz` over the training windows
    (log-mel models only); ``lateral_max_n`` [N]: 99th percentile of the 5 Hz low-passed wrist
    ``|(fx, fy)|`` over the training contact phases (when the trials carry ``wrist_xy``);
    ``air_level_n`` [N]: the network's median output on the in-air windows ending in the
    :data:`AIR_SPAN_NS` before contact (``metadata['contact_start_ns']``, else the contact
    phase's start; log-mel models only). Missing facts are None.
    """
    from grinding_force_estimator.estimator.diagnosis import dominant_frequency_hz
    out = {'label_min_n': None, 'label_max_n': None, 'spindle_hz_range': None,
           'lateral_max_n': None, 'air_level_n': None}
    if len(ws):
        out['label_min_n'] = float(np.min(ws.y))
        out['label_max_n'] = float(np.max(ws.y))
    ms = config.representation == 'ms'
    if ms and len(ws):
        f = dominant_frequency_hz(ws.x, config)
        out['spindle_hz_range'] = [float(np.percentile(f, 1)), float(np.percentile(f, 99))]
    lateral = []
    for t in trials:
        if t.wrist_xy is None:
            continue
        lp = LowPassFilter(FT_LOWPASS_HZ, config.sample_rate_hz).filter(
            np.hypot(t.wrist_xy[:, 0], t.wrist_xy[:, 1]))
        inside = (t.stamps_ns >= t.contact_ns[0]) & (t.stamps_ns <= t.contact_ns[1])
        lateral.append(lp[inside])
    if lateral and sum(x.size for x in lateral):
        out['lateral_max_n'] = float(np.percentile(np.concatenate(lateral), 99))
        out['lateral_cutoff_hz'] = FT_LOWPASS_HZ
    if ms and getattr(est, 'forward', None) is not None:
        air = []
        for t in trials:
            start = t.metadata.get('contact_start_ns') or t.contact_ns[0]
            idx = np.arange(config.window - 1, t.stamps_ns.size, stride, dtype=np.int64)
            idx = idx[(t.stamps_ns[idx] >= start - AIR_SPAN_NS) & (t.stamps_ns[idx] < start)]
            if idx.size:
                air.append(est.predict_features(features_at(t.wrist, idx, config,
                                                            dtype=np.float64)))
        if air:
            out['air_level_n'] = float(np.median(np.concatenate(air)))
    return out


def fused_config(extras, sample_rate_hz=SAMPLE_RATE_HZ, **overrides):
    """The :class:`FusionConfig` of a fused model from its training facts ``extras``
    (:func:`training_extras` plus the MS model's ``val_rmse`` and ``label_p1_n``).

    :func:`estimator.fusion_config.config_from_training` (force range of the training
    labels, offset deadband from the validation RMSE, tuned steadiness and settling), with the
    contact gate ``max(0.5, air_level_n + 0.3)``, but at most the 1st percentile of the
    training labels (and at least :data:`MIN_CONTACT_GATE_N`), so that every trained force
    level can teach the bias (a contact-only network reads about 1.1 N in the air on Data1,
    above the lowest trained force, 0.5 N: a gate above it never opens in the 0.5 N trials).
    """
    overrides.setdefault('contact_threshold_n', contact_gate_n(extras.get('air_level_n'),
                                                              extras.get('label_p1_n')))
    return config_from_training(extras, sample_rate_hz, **overrides)


#: What :func:`fuse` measures or records beyond the CNN+MS model's own training facts.
FUSED_FACTS = ('label_min_n', 'label_max_n', 'spindle_hz_range', 'lateral_max_n',
               'air_level_n', 'label_p1_n', 'kind', 'ms_kind', 'labels', 'fuse_wall_time_s')


#: FusionConfig fields a fused model keeps when re-shipped (:func:`refused`): its MS
#: schedule is checked per model (fusion_config.HOP_SCHEDULE), not derived from its facts.
KEPT_FUSION = ('ms_every', 'ms_delay')


def refused(fused_est, ms_est, **overrides):
    """The fused model ``fused_est`` with the :class:`FusionConfig` that :func:`fused_config`
    gives today for its recorded training facts: how a fused model is re-shipped after a change
    of the fusion rules or settings, with no training and no data. ``ms_est``: the CNN+MS
    model it wraps (the same weights; ConfigError otherwise); its training meta is the base,
    plus the fused model's own :data:`FUSED_FACTS`, as :func:`fuse` writes them. The fields
    of :data:`KEPT_FUSION` are the fused model's; ``overrides`` sets any field (e.g.
    ``**fusion_config.HOP_SCHEDULE``)."""
    if fused_est.kind != 'fused' or ms_est.kind != 'cnn_ms':
        raise ConfigError(f'refused needs a fused and a cnn_ms model, not {fused_est.kind!r} '
                          f'and {ms_est.kind!r}')
    a, b = fused_est.weights or {}, ms_est.weights or {}
    if sorted(a) != sorted(b) or not all(np.array_equal(a[k], b[k]) for k in a):
        raise ConfigError('refused: the fused model does not wrap this cnn_ms model (the '
                          'weights differ)')
    old = fused_est.meta.get('training') or {}
    training = dict(ms_est.meta.get('training') or {},
                    **{k: old[k] for k in FUSED_FACTS if k in old})
    kept = {k: getattr(fused_est.fusion, k) for k in KEPT_FUSION}
    out = make_fused(ms_est, fused_config(training, ms_est.sample_rate_hz,
                                          **dict(kept, **overrides)))
    out.meta['training'] = training
    return out


def contact_gate_n(air_level_n=None, label_p1_n=None):
    """The fused estimator's contact gate [N]: ``max(CONTACT_GATE_N, air_level_n + 0.3)``
    above the MS network's in-air level ``air_level_n`` [N] (CONTACT_GATE_N without one), at
    most the 1st percentile ``label_p1_n`` [N] of the training labels when known, and at least
    :data:`MIN_CONTACT_GATE_N` then (see :func:`fused_config`). The one rule for the fused
    models of training, the reproduction and the demo."""
    threshold = CONTACT_GATE_N if air_level_n is None else \
        max(CONTACT_GATE_N, float(air_level_n) + 0.3)
    if label_p1_n is not None:
        threshold = max(MIN_CONTACT_GATE_N, min(threshold, float(label_p1_n)))
    return threshold


def fuse(ms_est, data_dir, trials=None, stride=DEFAULT_TRAIN_STRIDE, cache=True,
         validation=True, labels=None, progress=to_stderr):
    """A fused model around the trained CNN+MS estimator ``ms_est`` (kind 'cnn_ms', e.g. from
    ``gfe train --model fused --from FILE``): the training facts of :func:`training_extras`
    are computed from the training trials of ``data_dir`` (preloaded ``trials``, else read) and
    recorded; returns ``(fused estimator, training metadata)``."""
    t_start = time.perf_counter()
    if ms_est.kind != 'cnn_ms':
        raise ConfigError(f'a fused model wraps a cnn_ms model, not {ms_est.kind!r}')
    base = dict(ms_est.meta.get('training') or {})
    labels = labels or base.get('labels', 'reference')
    if trials is None:
        trials = load_trials(data_dir, split='train')
    train_trials = split_validation(trials)[0] if validation else list(trials)
    train_trials = with_labels(train_trials, labels)
    config = ms_est.feature_config
    ws = cached_window_set(data_dir, train_trials, config, stride, cache, labels)
    extras = training_extras(ms_est, train_trials, ws, config, stride)
    extras['label_p1_n'] = float(np.percentile(ws.y, 1)) if len(ws) else None
    fusion = fused_config(dict(extras, val_rmse=base.get('val_rmse'),
                               air_windows=base.get('air_windows'),
                               shift_bands=base.get('shift_bands')), config.sample_rate_hz)
    fused = make_fused(ms_est, fusion)
    training = dict(base, **extras, kind='fused', ms_kind='cnn_ms', labels=labels,
                    fuse_wall_time_s=time.perf_counter() - t_start)
    training.setdefault('manifest_sha256', manifest_hash(data_dir))
    fused.meta['training'] = training
    progress(f'[train fused] contact gate {fusion.contact_threshold_n:.2f} N (air level '
             f'{_fmt_n(extras["air_level_n"])}), force range '
             f'[{fusion.force_min_n:.2f}, {fusion.force_max_n:.2f}] N')
    return fused, training


def _fmt_n(x):
    return '-' if x is None else f'{x:.2f} N'
