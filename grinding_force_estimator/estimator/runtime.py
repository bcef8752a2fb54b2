"""The estimator at run time: every model kind behind one interface, batch and per sample.

Model kinds (:data:`KINDS`) and the features they see:

=============  =====================================  ==========================================
kind           input (``FeatureConfig``)              network (:mod:`~.forward`)
=============  =====================================  ==========================================
``lpf``        raw force samples                      first-order low-pass, 5 Hz (no weights)
``fnn``        raw window, 256 samples at 2 ms        FC 50, FC 50, FC 1
``cnn``        raw window, 256 samples at 2 ms        Conv1d stack on the raw force, FC 30-30-1
``fnn_ms``     log mel, 17 x 45 flattened (765)       FC 50, FC 50, FC 1
``cnn_ms``     log mel, 17 x 45                       TDNN (the paper's table), 5,021 parameters
``cnn_stft``   log linear STFT, 17 x 87               TDNN
``cnn_mfcc``   MFCC, 17 x 20                          TDNN
``cnn_ms_all`` log mel, bands 1-50, 17 x 50           TDNN
``fused``      log mel, 17 x 45 + the wrist force     CNN+MS and the bias observer (:mod:`.fusion`)
=============  =====================================  ==========================================

Everything here is numpy: the node and ``gfe replay`` import no torch. :class:`Estimator` runs
the features (:mod:`~.features`) and the numpy network (:class:`~.forward.Forward`) over whole
signals; :class:`EstimatorStream` does the same one sample at a time through the very same
feature and network code (tested equal).
"""

import functools
import math
import time

import numpy as np

from grinding_force_estimator.errors import ConfigError, InputError, ModelFileError
from grinding_force_estimator.estimator.features import (FeatureConfig, as_windows, features,
                                                         features_of_signal)
from grinding_force_estimator.estimator.filters import FT_LOWPASS_HZ, LowPassFilter
from grinding_force_estimator.estimator.forward import Forward, default_arch
from grinding_force_estimator.estimator.streaming import StreamingWindow
from grinding_force_estimator.estimator.fusion import BiasObserver
from grinding_force_estimator.estimator.fusion_config import FusionConfig, \
    config_from_training, ms_source

KINDS = ('lpf', 'fnn', 'cnn', 'fnn_ms', 'cnn_ms', 'cnn_stft', 'cnn_mfcc', 'cnn_ms_all',
         'fused')
#: Kinds that are neural networks (have weights).
NETWORK_KINDS = KINDS[1:]
#: Kinds whose estimate depends on the whole history, not only on the last window.
STATEFUL_KINDS = ('lpf', 'fused')


def check_kind(kind):
    """Raise :class:`ConfigError` unless ``kind`` is one of :data:`KINDS`."""
    if kind not in KINDS:
        raise ConfigError(f'unknown model kind {kind!r}; expected one of {KINDS}')
    return kind


def feature_config_for(kind, **overrides):
    """The :class:`FeatureConfig` a model kind uses (the paper's settings unless overridden)."""
    check_kind(kind)
    base = {'lpf': {'representation': 'raw', 'raw_decimation': 1},
            'fnn': {'representation': 'raw'}, 'cnn': {'representation': 'raw'},
            'fnn_ms': {}, 'cnn_ms': {}, 'fused': {},
            'cnn_stft': {'representation': 'stft'}, 'cnn_mfcc': {'representation': 'mfcc'},
            'cnn_ms_all': {'drop_low': 0}}[kind]
    base.update(overrides)
    return FeatureConfig(**base)


class Estimator:
    """One interface for every model kind, batch and single window.

    * :meth:`estimate_windows` ``[shape=(..., window)]`` -> ``[shape=(...)]`` [N]
    * :meth:`estimate_window` one window -> float [N]
    * :meth:`estimate_signal` a 1-D signal -> one estimate per sample from sample
      ``warmup_samples`` on ``[shape=(n - warmup_samples,)]``
    * :meth:`stream` a stateful online object fed one sample at a time (the node's path);
      it gives what :meth:`estimate_signal` gives on the same signal (to rounding, tested).

    Input is the wrist ``force.z`` [N] at ``feature_config.sample_rate_hz``. ``weights``:
    ``{name: array}`` in the torch layout of :func:`~.forward.parameter_shapes` (kept as
    given; the model file stores them), ``arch`` the architecture dict (default
    :func:`~.forward.default_arch`), ``normalisation`` a :class:`~.forward.Normalisation`.
    """

    def __init__(self, kind, feature_config, weights=None, normalisation=None, meta=None,
                 arch=None, lpf_cutoff_hz=FT_LOWPASS_HZ, fusion=None):
        self.kind = check_kind(kind)
        if not isinstance(feature_config, FeatureConfig):
            raise ConfigError(f'feature_config must be a FeatureConfig, got '
                              f'{type(feature_config).__name__}')
        self.feature_config = feature_config
        self.meta = dict(meta or {})
        self.name = self.meta.get('name', kind)
        self.fusion = None
        if kind == 'fused':
            self.fusion = fusion if fusion is not None else FusionConfig(
                sample_rate_hz=feature_config.sample_rate_hz)
            lpf_cutoff_hz = self.fusion.lpf_cutoff_hz
            if feature_config.hop % self.fusion.ms_every:
                raise ConfigError(f'FusionConfig.ms_every={self.fusion.ms_every!r} must '
                                  f'divide the features\' hop ({feature_config.hop})')
        self.lpf_cutoff_hz = float(lpf_cutoff_hz)
        LowPassFilter(lpf_cutoff_hz, feature_config.sample_rate_hz)   # validates
        self.weights = self.arch = self.normalisation = self.forward = None
        if kind != 'lpf':
            if weights is None or normalisation is None:
                raise ConfigError(f'model kind {kind!r} needs weights and a normalisation')
            width = feature_config.shape[-1] if len(feature_config.shape) > 1 else 1
            n_mean = np.size(normalisation.input_mean)
            if n_mean not in (1, width) or np.size(normalisation.input_std) != n_mean:
                raise ModelFileError(f'normalisation has {n_mean} channels; the features '
                                     f'have {width}')
            self.arch = dict(arch or default_arch(kind, feature_config.shape))
            self.weights = {k: np.asarray(v) for k, v in weights.items()}
            self.normalisation = normalisation
            self.forward = Forward(self.arch, self.weights, normalisation,
                                   feature_config.shape)

    # -- properties
    @property
    def window(self):
        """Samples an estimate needs (1 for the low-pass and the fused estimator)."""
        return 1 if self.kind in STATEFUL_KINDS else self.feature_config.window

    @property
    def warmup_samples(self):
        """Samples before the first estimate of :meth:`estimate_signal`/:meth:`stream`."""
        return self.window - 1

    @property
    def sample_rate_hz(self):
        """The input rate the model was built for [Hz]."""
        return float(self.feature_config.sample_rate_hz)

    # -- batch
    def predict_features(self, feats):
        """Network output [N] for precomputed features ``[shape=(B,) + feature shape]``
        (a new array ``[shape=(B,)]``)."""
        if self.forward is None:
            raise ConfigError('the low-pass baseline takes force samples, not features')
        return self.forward.batch(feats)

    def estimate_windows(self, windows):
        """Estimates [N] for windows ``[shape=(..., window)]`` of wrist force.z [N].

        The low-pass runs over each window seeded with its first sample and returns the last
        output (a 512-sample window is 16 time constants at 5 Hz).
        """
        if self.kind == 'fused':
            raise ConfigError('the fused estimator depends on the history of the signal; use '
                              'estimate_signal or stream')
        if self.kind == 'lpf':
            w = np.asarray(windows, dtype=np.float64)
            if w.ndim < 1 or not np.isfinite(w).all():
                raise InputError('force windows must be finite with at least one axis')
            return LowPassFilter(self.lpf_cutoff_hz, self.sample_rate_hz).filter(w)[..., -1]
        w = as_windows(windows, self.feature_config)
        lead = w.shape[:-1]
        feats = features(w.reshape((-1, w.shape[-1])), self.feature_config)
        return self.predict_features(feats).reshape(lead)

    def estimate_window(self, window):
        """Estimate [N] for one window ``[shape=(window,)]``."""
        return float(self.estimate_windows(np.asarray(window)[None])[0])

    def estimate_signal(self, signal, chunk=512, workers=1):
        """Per-sample estimates [N] for a 1-D signal, ``[shape=(n - warmup_samples,)]``.

        Element ``i`` is the estimate at sample ``i + warmup_samples``. Raises
        :class:`InputError` for non-finite samples or a signal shorter than one window.
        Window models compute features and network together ``chunk`` windows at a time (the
        chunk's features stay in cache) on ``workers`` threads (one by default: on the shared
        2-core machine two threads were measured slower, 37x against 52x real time).
        """
        signal = np.asarray(signal, dtype=np.float64)
        if signal.ndim != 1:
            raise InputError(f'signal must be 1-D, got shape {signal.shape}')
        if self.kind == 'lpf':
            if signal.size == 0:
                raise InputError('signal is empty')
            return LowPassFilter(self.lpf_cutoff_hz, self.sample_rate_hz).filter(signal)
        if self.kind == 'fused':
            return self.fused_trace(signal)['estimate']
        return self.ms_signal(signal, chunk, workers)

    def ms_signal(self, signal, chunk=512, workers=1, stride=1):
        """The network's estimates [N] of the windows ending at samples ``window - 1 + i *
        stride``, ``[shape=((n - window) // stride + 1,)]``; per sample with ``stride=1`` (for
        the fused kind: its CNN+MS estimate, which it uses every ``ms_every`` samples, see
        :meth:`fused_trace`)."""
        if self.forward is None:
            raise ConfigError('the low-pass baseline has no network')
        return features_of_signal(signal, self.feature_config, stride=stride,
                                  dtype=np.float64, chunk=chunk, workers=workers,
                                  apply=self.predict_features)

    def held_ms(self, n, ms=None, signal=None):
        """The MS estimate the fused estimator holds at each of ``n`` samples [N]
        ``[shape=(n,)]`` (NaN before the first): window ``ms_source(q, ms_every, ms_delay)``
        of :func:`~.fusion_config.ms_source` at sample ``q + window - 1``, as the stream's
        schedule. ``ms``: the per-sample :meth:`ms_signal` (``[shape=(n - window + 1,)]``,
        or NaN-led ``[shape=(n,)]``) when already computed; else the scheduled windows of
        ``signal`` only are computed."""
        w, every = self.feature_config.window, self.fusion.ms_every
        out = np.full(n, np.nan)
        if n < w:
            return out
        src = ms_source(np.arange(n - w + 1), every, self.fusion.ms_delay)
        if ms is not None:
            per = np.asarray(ms, dtype=np.float64)[-(n - w + 1):]
            win, idx = per, src
        else:
            win, idx = self.ms_signal(signal, stride=every), src // every
        has = src >= 0
        out[w - 1:][has] = win[idx[has]]
        return out

    def fused_trace(self, signal, initial_bias_n=0.0, max_deviation_n=math.inf, ms=None):
        """Run the fused estimator over a signal; every intermediate, per sample.

        Returns a dict of arrays ``[shape=(n,)]``: ``estimate``, ``bias`` (applied),
        ``raw_bias`` (the Kalman state before the offset decision), ``bias_sigma``,
        ``lowpass``, ``ms`` (NaN during the MS warm-up) and ``state`` (index into
        :attr:`BiasObserver.STATES`). ``ms``: this model's per-sample :meth:`ms_signal` of
        ``signal`` when already computed (``[shape=(n - window + 1,)]`` or NaN-led
        ``[shape=(n,)]``); the observer sees it as the stream does (:meth:`held_ms`).
        """
        if self.kind != 'fused':
            raise ConfigError(f'fused_trace needs a fused model, this one is {self.kind!r}')
        signal = np.asarray(signal, dtype=np.float64)
        if signal.ndim != 1 or signal.size == 0:
            raise InputError(f'signal must be 1-D and non-empty, got shape {signal.shape}')
        c = self.fusion
        lp = LowPassFilter(c.lpf_cutoff_hz, c.sample_rate_hz).filter(signal)
        slow = LowPassFilter(c.slow_cutoff_hz, c.sample_rate_hz).filter(signal)
        ms = self.held_ms(signal.size, ms, signal)
        obs = BiasObserver(c, initial_bias_n, max_deviation_n)
        n = signal.size
        est, bias, raw, sigma = (np.empty(n) for _ in range(4))
        state = np.empty(n, dtype=np.int8)
        codes = {name: i for i, name in enumerate(BiasObserver.STATES)}
        lp_l, slow_l, ms_l = lp.tolist(), slow.tolist(), ms.tolist()
        for i in range(n):
            m = ms_l[i]
            est[i] = obs.update(lp_l[i], slow_l[i], None if m != m else m)
            bias[i] = obs.bias
            raw[i] = obs.raw_bias
            sigma[i] = obs.p
            state[i] = codes[obs.state]
        return {'estimate': est, 'bias': bias, 'raw_bias': raw, 'bias_sigma': np.sqrt(sigma),
                'lowpass': lp, 'ms': ms, 'state': state}

    def stream(self, lowpass_cutoff_hz=None, max_deviation_n=math.inf):
        """A fresh :class:`EstimatorStream` (online, one sample at a time)."""
        return EstimatorStream(self, lowpass_cutoff_hz, max_deviation_n)


class EstimatorStream:
    """Online estimation: :meth:`push` one sample [N], get the estimate or None in warm-up.

    Every kind keeps the low-pass of the wrist force.z (:attr:`lowpass`): it is the low-pass
    baseline's estimate, the fused estimator's accurate part, and everybody's warm-up output
    and fallback (:meth:`fallback`). Its cut-off is the model's for ``lpf`` and ``fused``, else
    ``lowpass_cutoff_hz`` (default 5 Hz). Window models keep a :class:`StreamingWindow` and
    run the very same feature and numpy network code as the batch path.

    **The tare** (:meth:`tare`, the node's ``~/tare``; call it with the tool in the air and
    the spindle running) makes the current low-passed reading mean zero force: the fused
    estimator's bias becomes that reading and the MS model's current output is recorded as
    its in-air level (:meth:`BiasObserver.tare`); the low-pass baseline and the fallback of the
    window models subtract it as their zero. The MS estimate itself is drift-free and does not
    change. A :meth:`reset` (a gap in the input) keeps the tare and everything learned.
    """

    def __init__(self, estimator, lowpass_cutoff_hz=None, max_deviation_n=math.inf):
        self.estimator = estimator
        kind = estimator.kind
        fs = estimator.sample_rate_hz
        cutoff = estimator.lpf_cutoff_hz if kind in STATEFUL_KINDS else \
            (FT_LOWPASS_HZ if lowpass_cutoff_hz is None else lowpass_cutoff_hz)
        self._lpf = LowPassFilter(cutoff, fs)
        self._ring = self._job = None
        if kind != 'lpf':
            fusion = estimator.fusion
            if kind == 'fused' and (fusion.ms_every > 1 or fusion.ms_delay > 0):
                # on a schedule (_scheduled): the features into the ring's own buffer, then
                # copied into the network's input, and the held ones into a third
                inp, calls, self._output = estimator.forward.bound_calls()
                self._input = inp[0]
                self._every, self._delay = fusion.ms_every, fusion.ms_delay
                self._ring = StreamingWindow(estimator.feature_config, stride=self._every)
                self._net_calls = (functools.partial(np.copyto, self._input,
                                                     self._ring.buffer),) + tuple(calls)
                self._held = np.empty_like(self._input)
                self._job = [None, 0, 0]        # calls, next call, sample the estimate is due
            else:
                # every sample: the features straight into the network's input buffer
                inp, self._run = estimator.forward.bound()
                self._input = inp[0]
                self._ring = StreamingWindow(estimator.feature_config, out=self._input)
        self._q = 0                 # samples since the window was full (the schedule)
        #: True when :attr:`last_features` changed in the last push
        self.features_fresh = False
        self._slow = self.observer = None
        if kind == 'fused':
            c = estimator.fusion
            self._slow = LowPassFilter(c.slow_cutoff_hz, c.sample_rate_hz)
            self.observer = BiasObserver(c, max_deviation_n=max_deviation_n)
        #: the zero of the low-pass and the fallback for non-fused kinds [N] (set by tare)
        self.tare_offset_n = 0.0
        #: the last MS estimate [N] (None before the window is full or for the low-pass)
        self.last_ms = None
        #: the last window's features (a buffer reused by the next push; None in warm-up)
        self.last_features = None

    @property
    def lowpass(self):
        """The low-passed wrist force.z [N] (None before the first sample)."""
        return self._lpf.y

    @property
    def lowpass_cutoff_hz(self):
        """Cut-off of :attr:`lowpass` [Hz]."""
        return self._lpf.cutoff_hz

    @property
    def ready(self):
        """True once an estimate is available (the low-pass is seeded / the buffer is full)."""
        if self._ring is not None and self.observer is None:
            return self._ring.full
        return self._lpf.y is not None

    @property
    def window_full(self):
        """True once the MS window is full (always True for the low-pass)."""
        return self._ring is None or self._ring.full

    @property
    def bias_n(self):
        """The zero subtracted from the low-pass [N]: the fused estimator's applied bias, or
        the tare offset."""
        return self.observer.bias if self.observer is not None else self.tare_offset_n

    @property
    def deviation_n(self):
        """``|MS estimate - (low-pass - learned zero)|`` [N] after the last push: how far the
        frequency and the tared force disagree (None in warm-up or for the low-pass)."""
        ms = self.last_ms
        if ms is None:
            return None
        zero = self.observer.raw_bias if self.observer is not None else self.tare_offset_n
        return abs(ms - (self._lpf.y - zero))

    def fallback(self):
        """The safe output [N]: the low-passed force.z minus :attr:`bias_n`; None before the
        first sample."""
        y = self._lpf.y
        return None if y is None else y - self.bias_n

    def reset(self):
        """Forget all samples and warm up again (the tare and a learned bias are kept)."""
        self._lpf.reset()
        if self._slow is not None:
            self._slow.reset()
        if self._ring is not None:
            self._ring.reset()
        if self.observer is not None:
            self.observer.restart()
        self.last_ms = None
        self.last_features = None
        self.features_fresh = False
        self._q = 0
        if self._job is not None:
            self._job[0] = None

    def tare(self):
        """Zero force now (see the class docstring); returns the new zero [N]
        (:attr:`bias_n`). Raises :class:`InputError` before the first sample."""
        y = self._lpf.y
        if y is None:
            raise InputError('cannot tare before the first sample')
        if self.observer is not None:
            self.observer.tare(y, self.last_ms)
        else:
            self.tare_offset_n = y
        return self.bias_n

    def push(self, sample, use_ms=True):
        """Add one sample [N]; return the estimate [N] or None while warming up.

        ``use_ms=False``: store the sample but compute no MS estimate, its window is not to be
        trusted (it joins the two sides of a saturation): window models return None, the
        fused estimator its output without an MS estimate (:attr:`last_ms` None).
        Non-finite samples raise :class:`InputError` and are not stored.
        """
        y_lp = self._lpf.update(sample)
        if self._ring is None:
            return y_lp - self.tare_offset_n
        ring = self._ring
        ring.push(sample)
        if self._job is None:
            ms = feats = None
            if use_ms and ring.full:
                feats = ring.features(copy=False)
                if feats is not self._input:        # MFCC, raw: computed after the window
                    np.copyto(self._input, feats)
                ms = self._run()
            self.last_ms = ms
            self.last_features = feats
            self.features_fresh = feats is not None
        elif ring.full:
            self._scheduled(use_ms)
        if self.observer is None:
            return self.last_ms
        return self.observer.update(y_lp, self._slow.update(sample), self.last_ms)

    def _scheduled(self, use_ms):
        """The MS estimate on the fused estimator's schedule
        (:func:`~.fusion_config.ms_source`): the window ``0, every, 2 every, ...`` samples
        after the window is full is copied at its last sample, its features and network run
        over that sample and the ``delay`` after it, a slice of about
        :data:`SLICE_NS` of work per sample (the last one does what is left), and the
        estimate is out at the last: :attr:`last_ms` and :attr:`last_features` hold it
        until the next. Where the work runs does not change the result. A sample with
        ``use_ms=False`` (a splice in its window) has no estimate and drops the held one and
        the job under way: the next comes from a window after the splice."""
        q = self._q
        self._q = q + 1
        self.features_fresh = False
        job = self._job
        if not use_ms:
            job[0] = None
            self.last_ms = self.last_features = None
            return
        if q % self._every == 0:
            job[0] = self._ring.feature_calls() + self._net_calls
            job[1] = 0                          # next call
            job[2] = q + self._delay            # the estimate's sample
        calls = job[0]
        if calls is None:
            return
        i, n = job[1], len(calls)
        if q >= job[2]:                         # the estimate is due: all that is left
            for k in range(i, n):
                calls[k]()
            job[0] = None
            np.copyto(self._held, self._input)
            self.last_ms = float(self._output[0])
            self.last_features = self._held
            self.features_fresh = True
            return
        clock = time.perf_counter_ns
        end = clock() + SLICE_NS
        while i < n:
            calls[i]()
            i += 1
            if clock() >= end:
                break
        job[1] = i


#: Work per sample of the fused estimator's scheduled MS estimate [ns], but for the sample
#: it is due in, which does what is left (EstimatorStream._scheduled).
SLICE_NS = 10_000


def make_fused(ms_estimator, fusion=None):
    """A fused estimator around a trained CNN+MS model (same weights and features).

    ``fusion`` defaults to :func:`estimator.fusion_config.config_from_training` of the
    MS model's training metadata: the force range of its training labels, the offset
    deadband from its validation RMSE and the tuned settling and steadiness settings.
    """
    if ms_estimator.kind not in ('cnn_ms', 'fused'):
        raise ConfigError(f'a fused estimator wraps a cnn_ms model, not {ms_estimator.kind!r}')
    if fusion is None:
        fusion = config_from_training(ms_estimator.meta.get('training') or {},
                                      ms_estimator.sample_rate_hz)
    meta = dict(ms_estimator.meta)
    meta['name'] = 'fused'
    meta['kind'] = 'fused'
    return Estimator('fused', ms_estimator.feature_config, ms_estimator.weights,
                     ms_estimator.normalisation, meta=meta, arch=ms_estimator.arch,
                     fusion=fusion)


def stream_rate_hz(stamps_ns):
    """The sample rate of a stream from its header stamps [Hz]: 1e9 / the median positive
    interval (robust to gaps and repeated stamps); NaN with fewer than two intervals."""
    d = np.diff(np.asarray(stamps_ns, dtype=np.int64))
    d = d[d > 0]
    return 1e9 / float(np.median(d)) if d.size else float('nan')


def check_rate(estimator, rate_hz, tolerance=0.05):
    """Whether a stream at ``rate_hz`` [Hz] suits the model: ``(ok, message)``.

    ``ok`` is False when the rate differs from the model's by more than ``tolerance``
    (relative) or is unknown (NaN); the message names both rates and what that means.
    """
    need = estimator.sample_rate_hz
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        return False, f'the stream rate is unknown; the model {estimator.name!r} needs {need:g} Hz'
    if abs(rate_hz - need) <= tolerance * need:
        return True, f'{rate_hz:.1f} Hz, the model {estimator.name!r} needs {need:g} Hz'
    return False, (f'the stream is at {rate_hz:.1f} Hz but the model {estimator.name!r} needs '
                   f'{need:g} Hz: its spectrum cannot be read at another rate')
