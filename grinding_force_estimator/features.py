"""Features of a force window: the paper's log Mel spectrogram ("MS") and its comparison inputs.

One set of functions serves training, offline replay and the online node, so that they cannot
disagree. Everything here is numpy; no torch is needed at run time.

Default settings (the paper's): 1000 Hz input, the last 512 samples, STFT frame 256, hop 32,
periodic Hann window, centred framing with zero padding (``pad_mode='constant'``, librosa's
default) giving 1 + 512 // 32 = 17 frames, power spectrum (power 2), 64 HTK-mel bands over
0..500 Hz with triangles of peak 1 (``mel_norm=None``, librosa ``norm=None``), natural log with
a floor of ``log_floor``. Bands 1-5 and 51-64 (1-based) are dropped, leaving 45 bands whose
centre frequencies run from 35.7 Hz (band 6, edges 29.6-41.8 Hz) to 359.6 Hz (band 50, edges
350.9-368.5 Hz): the paper's "about 40 to 400 Hz". See :func:`band_edges_hz`.

Representations (``FeatureConfig.representation``):

* ``'ms'``: log mel power, configured bands dropped ``[shape=(..., 17, 45)]``; with
  ``drop_low=0`` it is the paper's MS(all) ``[shape=(..., 17, 50)]``.
* ``'stft'``: log power of the linear STFT bins whose centre frequency lies in the kept mel
  bands' range (lower edge of the first kept band .. upper edge of the last)
  ``[shape=(..., 17, 87)]`` by default.
* ``'mfcc'``: DCT-II (orthonormal) of the log mel power of all 64 bands, the first ``n_mfcc``
  coefficients ``[shape=(..., 17, 20)]``.
* ``'raw'``: the window itself, downsampled to 2 ms by averaging sample pairs
  ``[shape=(..., 256)]`` [N].
"""

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numpy as np
import scipy.fft

from grinding_force_estimator.errors import ConfigError, InputError

REPRESENTATIONS = ('ms', 'stft', 'mfcc', 'raw')
PAD_MODES = ('constant', 'reflect')
MEL_NORMS = (None, 'slaney')


def hz_to_mel(f):
    """HTK mel scale: ``2595 log10(1 + f / 700)``. ``f`` [Hz] -> [mel]."""
    return 2595.0 * np.log10(1.0 + np.asarray(f, dtype=np.float64) / 700.0)


def mel_to_hz(m):
    """Inverse of :func:`hz_to_mel`. ``m`` [mel] -> [Hz]."""
    return 700.0 * (10.0 ** (np.asarray(m, dtype=np.float64) / 2595.0) - 1.0)


# ----- cached constants -------------------------------------------------------------------
@lru_cache(maxsize=64)
def _mel_points_hz(n_mels, fmin_hz, fmax_hz):
    return mel_to_hz(np.linspace(hz_to_mel(fmin_hz), hz_to_mel(fmax_hz), n_mels + 2))


def _filterbank(config):
    return _filterbank_cached(config.sample_rate_hz, config.frame, config.n_mels,
                              float(config.fmin_hz), float(config.fmax_hz), config.mel_norm)


@lru_cache(maxsize=64)
def _filterbank_cached(sr, n_fft, n_mels, fmin, fmax, norm):
    fftfreqs = np.fft.rfftfreq(n_fft, 1.0 / sr)
    hz = _mel_points_hz(n_mels, fmin, fmax)
    fdiff = np.diff(hz)
    ramps = hz[:, None] - fftfreqs[None, :]
    lower = -ramps[:-2] / fdiff[:-1, None]
    upper = ramps[2:] / fdiff[1:, None]
    weights = np.maximum(0.0, np.minimum(lower, upper))
    if norm == 'slaney':
        weights *= (2.0 / (hz[2:n_mels + 2] - hz[:n_mels]))[:, None]
    weights.setflags(write=False)
    return weights


def mel_filterbank(config=None):
    """HTK mel filterbank ``[shape=(n_mels, frame // 2 + 1)]``, as librosa's ``htk=True``."""
    return _filterbank(config or DEFAULT_CONFIG)


def band_edges_hz(config=None):
    """Lower edge, centre and upper edge of every mel band [Hz] ``[shape=(n_mels, 3)]``."""
    config = config or DEFAULT_CONFIG
    hz = _mel_points_hz(config.n_mels, float(config.fmin_hz), float(config.fmax_hz))
    return np.stack([hz[:-2], hz[1:-1], hz[2:]], axis=1)


def _stft_bins(config):
    edges = band_edges_hz(config)[config.kept_bands]
    freqs = np.fft.rfftfreq(config.frame, 1.0 / config.sample_rate_hz)
    return np.flatnonzero((freqs >= edges[0, 0]) & (freqs <= edges[-1, 2]))


@lru_cache(maxsize=16)
def _hann(n, dtype):
    # Periodic Hann (scipy.signal.get_window('hann', n, fftbins=True)), as librosa uses.
    w = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)
    w = w.astype(dtype)
    w.setflags(write=False)
    return w


@lru_cache(maxsize=16)
def _dct_matrix(n_in, n_out):
    # Orthonormal DCT-II, as scipy.fft.dct(type=2, norm='ortho') and librosa.feature.mfcc.
    k = np.arange(n_out)[:, None]
    n = np.arange(n_in)[None, :]
    m = np.cos(np.pi * k * (2 * n + 1) / (2 * n_in)) * np.sqrt(2.0 / n_in)
    m[0] /= np.sqrt(2.0)
    m.setflags(write=False)
    return m


@dataclasses.dataclass(frozen=True)
class FeatureConfig:
    """Every setting the features need; a model file carries one, so training and serving agree.

    Validates itself on construction and raises :class:`ConfigError` naming the bad value.
    """

    sample_rate_hz: float = 1000.0   #: input sample rate [Hz]
    window: int = 512                #: samples per estimate (the last ``window`` samples)
    frame: int = 256                 #: STFT frame length = FFT size [samples]
    hop: int = 32                    #: STFT hop [samples]
    n_mels: int = 64                 #: number of HTK-mel bands over fmin..fmax
    fmin_hz: float = 0.0             #: lower edge of the mel filterbank [Hz]
    fmax_hz: float = 500.0           #: upper edge of the mel filterbank [Hz]
    power: float = 2.0               #: exponent of the STFT magnitude (2: power)
    center: bool = True              #: centred framing (pad frame // 2 on both sides)
    pad_mode: str = 'constant'       #: padding for centred framing: 'constant' (zeros), 'reflect'
    mel_norm: object = None          #: None (triangle peak 1) or 'slaney' (unit area)
    drop_low: int = 5                #: lowest mel bands dropped (drift lives there)
    drop_high: int = 14              #: highest mel bands dropped
    representation: str = 'ms'       #: 'ms', 'stft', 'mfcc' or 'raw'
    n_mfcc: int = 20                 #: MFCC coefficients kept (representation 'mfcc')
    raw_decimation: int = 2          #: averaging factor for 'raw' (2: 256 samples at 2 ms)
    log_floor: float = 1e-10         #: added before the log [N^2]

    def __post_init__(self):
        def bad(name, why):
            raise ConfigError(f'FeatureConfig.{name}={getattr(self, name)!r}: {why}')

        for name in ('window', 'frame', 'hop', 'n_mels', 'drop_low', 'drop_high', 'n_mfcc',
                     'raw_decimation'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                bad(name, 'must be an integer')
        for name in ('sample_rate_hz', 'fmin_hz', 'fmax_hz', 'power', 'log_floor'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) \
                    or not np.isfinite(value):
                bad(name, 'must be a finite number')
        if self.sample_rate_hz <= 0:
            bad('sample_rate_hz', 'must be > 0')
        if self.frame < 2:
            bad('frame', 'must be >= 2')
        if self.window < self.frame:
            bad('window', f'must be >= frame ({self.frame})')
        if not 1 <= self.hop <= self.frame:
            bad('hop', f'must be in 1..frame ({self.frame})')
        if self.n_mels < 1:
            bad('n_mels', 'must be >= 1')
        if self.fmin_hz < 0:
            bad('fmin_hz', 'must be >= 0')
        if self.fmax_hz > self.sample_rate_hz / 2:
            bad('fmax_hz', f'must be <= Nyquist ({self.sample_rate_hz / 2} Hz)')
        if self.fmax_hz <= self.fmin_hz:
            bad('fmax_hz', f'must be > fmin_hz ({self.fmin_hz})')
        if self.power <= 0:
            bad('power', 'must be > 0')
        if self.log_floor <= 0:
            bad('log_floor', 'must be > 0')
        if self.pad_mode not in PAD_MODES:
            bad('pad_mode', f'must be one of {PAD_MODES}')
        if self.mel_norm not in MEL_NORMS:
            bad('mel_norm', f'must be one of {MEL_NORMS}')
        if self.representation not in REPRESENTATIONS:
            bad('representation', f'must be one of {REPRESENTATIONS}')
        if not isinstance(self.center, bool):
            bad('center', 'must be a bool')
        if self.drop_low < 0 or self.drop_high < 0:
            bad('drop_low' if self.drop_low < 0 else 'drop_high', 'must be >= 0')
        if self.drop_low + self.drop_high >= self.n_mels:
            bad('drop_low', f'drop_low + drop_high ({self.drop_low} + {self.drop_high}) leaves '
                f'no band of n_mels={self.n_mels}')
        if not 1 <= self.n_mfcc <= self.n_mels:
            bad('n_mfcc', f'must be in 1..n_mels ({self.n_mels})')
        if self.raw_decimation < 1 or self.window % self.raw_decimation:
            bad('raw_decimation', f'must be >= 1 and divide window ({self.window})')
        if self.center and self.pad_mode == 'reflect' and self.window <= self.frame // 2:
            bad('window', 'reflect padding needs window > frame // 2')
        empty = np.flatnonzero(_filterbank(self).max(axis=1) <= 0)
        if empty.size:
            bad('n_mels', f'mel bands {[int(i) + 1 for i in empty]} (1-based) contain no FFT '
                f'bin at frame={self.frame}, sample_rate_hz={self.sample_rate_hz}')

    # ----- derived quantities -------------------------------------------------------------
    @property
    def n_frames(self):
        """STFT frames per window (17 by default)."""
        if self.center:
            return 1 + self.window // self.hop
        return 1 + (self.window - self.frame) // self.hop

    @property
    def kept_bands(self):
        """0-based indices of the kept mel bands (5..49 by default)."""
        return np.arange(self.drop_low, self.n_mels - self.drop_high)

    @property
    def shape(self):
        """Shape of :func:`features` for one window, e.g. ``(17, 45)`` or ``(256,)``."""
        if self.representation == 'raw':
            return (self.window // self.raw_decimation,)
        if self.representation == 'ms':
            return (self.n_frames, len(self.kept_bands))
        if self.representation == 'mfcc':
            return (self.n_frames, self.n_mfcc)
        return (self.n_frames, len(_stft_bins(self)))

    def to_dict(self):
        """JSON-serialisable dict (the form stored in model files)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data):
        """Build from :meth:`to_dict` output; unknown keys raise :class:`ConfigError`."""
        if not isinstance(data, dict):
            raise ConfigError(f'feature config must be a dict, got {type(data).__name__}')
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'unknown feature config keys {unknown}')
        return cls(**data)

    def replace(self, **changes):
        """A copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)


DEFAULT_CONFIG = FeatureConfig()


# ----- validation -------------------------------------------------------------------------
def _as_windows(x, config):
    x = np.asarray(x)
    if x.dtype not in (np.float32, np.float64):
        if not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x):
            raise InputError(f'force window must be real numbers, got dtype {x.dtype}')
        x = x.astype(np.float64)
    if x.ndim < 1 or x.shape[-1] != config.window:
        raise InputError(f'force window must have shape (..., {config.window}), got {x.shape}')
    if not np.isfinite(x).all():
        bad = int(np.size(x) - np.count_nonzero(np.isfinite(x)))
        raise InputError(f'force window contains {bad} non-finite sample(s) (NaN or Inf)')
    return x


# ----- public functions -------------------------------------------------------------------
def power_spectrogram(x, config=DEFAULT_CONFIG):
    """STFT power ``|X|^power`` of windows ``x`` [N] ``[shape=(..., window)]``.

    Returns ``[shape=(..., n_frames, frame // 2 + 1)]`` [N^power], same dtype as ``x``.
    """
    x = _as_windows(x, config)
    return _power_spectrogram(x, config)


def _power_spectrogram(x, config, workers=1):
    if config.center:
        pad = config.frame // 2
        widths = [(0, 0)] * (x.ndim - 1) + [(pad, pad)]
        x = np.pad(x, widths, mode=config.pad_mode)
    frames = np.lib.stride_tricks.sliding_window_view(x, config.frame, axis=-1)[..., ::config.hop, :]
    spec = scipy.fft.rfft(frames * _hann(config.frame, x.dtype), axis=-1, workers=workers)
    power = spec.real ** 2
    power += spec.imag ** 2
    if config.power != 2.0:
        power **= config.power / 2.0
    return power


@lru_cache(maxsize=64)
def _projection(config, dtype):
    """The matrix that maps a power spectrum row to the representation (before the log)."""
    dtype = np.dtype(dtype)
    rep = config.representation
    if rep == 'ms':
        m = _filterbank(config)[config.kept_bands].T
    elif rep == 'mfcc':
        m = _filterbank(config).T
    else:  # 'stft': a selection of bins
        m = np.eye(config.frame // 2 + 1)[:, _stft_bins(config)]
    m = np.ascontiguousarray(m, dtype=dtype)
    m.setflags(write=False)
    return m


def mel_spectrogram(x, config=DEFAULT_CONFIG):
    """Power mel spectrogram of windows ``x`` [N] ``[shape=(..., window)]``.

    Returns ``[shape=(..., n_frames, n_mels)]`` = (..., 17, 64) by default [N^2], same dtype as
    ``x``; equals ``librosa.feature.melspectrogram(y=x, sr=1000, n_fft=256, hop_length=32,
    n_mels=64, htk=True, center=True, pad_mode='constant', power=2.0, fmin=0, fmax=500,
    norm=None)`` transposed. Raises :class:`InputError` on a wrong shape or non-finite sample.
    """
    x = _as_windows(x, config)
    return _mel(x, config)


def _mel(x, config, workers=1):
    fb = _filterbank(config).T.astype(x.dtype, copy=False)
    return _power_spectrogram(x, config, workers) @ fb


def features(x, config=DEFAULT_CONFIG):
    """The model input for windows ``x`` [N] ``[shape=(..., window)]``.

    Returns ``[shape=(...,) + config.shape]``: (..., 17, 45) for the default log mel ('ms'),
    or the STFT / MFCC / raw representation (see the module docstring); same dtype as ``x``.
    Raises :class:`InputError` on a wrong shape or non-finite sample.
    """
    return _features(_as_windows(x, config), config)


def _features(x, config, workers=1):
    rep = config.representation
    if rep == 'raw':
        d = config.raw_decimation
        return x.reshape(x.shape[:-1] + (x.shape[-1] // d, d)).mean(axis=-1)
    out = _power_spectrogram(x, config, workers) @ _projection(config, x.dtype)
    out += x.dtype.type(config.log_floor)
    np.log(out, out=out)
    if rep == 'mfcc':
        out = out @ _dct_matrix(config.n_mels, config.n_mfcc).T.astype(x.dtype, copy=False)
    return out


def sliding_windows(signal, config=DEFAULT_CONFIG, stride=1):
    """Windows ending at every ``stride``-th sample of a 1-D signal, as a read-only view.

    ``signal`` [N] ``[shape=(n,)]`` -> ``[shape=(m, window)]`` where window ``i`` ends at sample
    ``window - 1 + i * stride``. Raises :class:`InputError` when the signal is shorter than one
    window or not one-dimensional.
    """
    signal = np.asarray(signal)
    if signal.ndim != 1:
        raise InputError(f'signal must be 1-D, got shape {signal.shape}')
    if signal.shape[0] < config.window:
        raise InputError(f'signal has {signal.shape[0]} samples, fewer than one window '
                         f'({config.window})')
    if stride < 1:
        raise InputError(f'stride must be >= 1, got {stride}')
    return np.lib.stride_tricks.sliding_window_view(signal, config.window)[::stride]


def window_end_indices(n, config=DEFAULT_CONFIG, stride=1):
    """Sample index at which each window of :func:`sliding_windows` ends."""
    return np.arange(config.window - 1, n, stride)


def features_of_signal(signal, config=DEFAULT_CONFIG, stride=1, chunk=4096, dtype=np.float32,
                       workers=2):
    """:func:`features` of the windows of :func:`sliding_windows`, computed in chunks.

    Returns ``[shape=(m,) + config.shape]`` in ``dtype``; row ``i`` is the window ending at
    sample ``window - 1 + i * stride``. This is the batch path for training and offline replay;
    chunks of ``chunk`` windows run on ``workers`` threads. Raises :class:`InputError` on a
    non-finite sample.

    With centred zero-padded framing, a frame that lies wholly inside its window is the same
    frame for every window that contains it, so it is computed once for the whole signal; only
    the frames that reach into the padding (8 of 17 by default) are computed per window, with
    the Hann window masked where the padding is. The result equals :func:`features` of each
    window to rounding (tested).
    """
    signal = np.asarray(signal, dtype=dtype)
    windows = sliding_windows(signal, config, stride)
    finite = np.isfinite(signal)
    if not finite.all():
        raise InputError(f'signal contains {int(finite.size - finite.sum())} non-finite '
                         'sample(s) (NaN or Inf)')
    out = np.empty((windows.shape[0],) + config.shape, dtype=dtype)
    shared = config.representation != 'raw' and config.center

    def job(start):
        stop = min(start + chunk, windows.shape[0])
        if shared:
            out[start:stop] = _features_shared(signal, config, start * stride, stop - start,
                                               stride)
        else:
            out[start:stop] = _features(windows[start:stop], config)

    starts = range(0, windows.shape[0], chunk)
    if workers > 1 and len(starts) > 1:
        # numpy and scipy.fft release the GIL: chunks run in parallel threads
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(job, starts))
    else:
        for start in starts:
            job(start)
    return out


def _frame_masks(config):
    """Per frame ``k``: the valid sample range [lo, hi) inside the frame (rest is padding)."""
    p, h, n, w = config.frame // 2, config.hop, config.frame, config.window
    return [(max(0, p - k * h), min(n, w + p - k * h)) for k in range(config.n_frames)]


@lru_cache(maxsize=64)
def _reflect_offsets(config, k):
    """Sample offsets (from the window's start) of frame ``k`` under reflect padding."""
    p, w = config.frame // 2, config.window
    u = k * config.hop + np.arange(config.frame) - p      # position relative to the window
    u = np.where(u < 0, -u, u)                              # numpy 'reflect': x[-i] -> x[i]
    u = np.where(u >= w, 2 * (w - 1) - u, u)
    u.setflags(write=False)
    return u


def _features_shared(signal, config, s0, count, stride):
    """Features of ``count`` windows starting at samples ``s0, s0 + stride, ...``."""
    dtype = signal.dtype
    p, h, n = config.frame // 2, config.hop, config.frame
    hann = _hann(n, dtype)
    proj = _projection(config, dtype)
    starts = s0 + stride * np.arange(count)
    masks = _frame_masks(config)
    interior = [k for k, (lo, hi) in enumerate(masks) if lo == 0 and hi == n]
    # frame k of the window starting at s begins at sample s - p + k h of the signal
    first, last = starts[0] - p, starts[-1] - p + (config.n_frames - 1) * h
    lo_pad, hi_pad = max(0, -first), max(0, last + n - signal.shape[0])
    seg = signal[max(first, 0):min(last + n, signal.shape[0])]
    if lo_pad or hi_pad:
        seg = np.concatenate([np.zeros(lo_pad, dtype), seg, np.zeros(hi_pad, dtype)])
    # seg[j] is signal[first + j]
    all_frames = np.lib.stride_tricks.sliding_window_view(seg, n)
    out = np.empty((count, config.n_frames, proj.shape[1]), dtype=dtype)

    def project(frames, window):
        spec = scipy.fft.rfft(frames * window, axis=-1)
        power = spec.real ** 2
        power += spec.imag ** 2
        if config.power != 2.0:
            power **= config.power / 2.0
        return power @ proj

    if interior:
        g = int(np.gcd(stride, h))
        k0, k1 = interior[0], interior[-1]
        u0 = starts[0] - p + k0 * h - first
        u1 = starts[-1] - p + k1 * h - first
        shared = project(all_frames[u0:u1 + 1:g], hann)
        ks = np.asarray(interior)
        idx = ((starts[:, None] - p + ks[None, :] * h - first) - u0) // g
        out[:, ks] = shared[idx]
    for k, (lo, hi) in enumerate(masks):
        if lo == 0 and hi == n:
            continue
        if config.pad_mode == 'constant':
            # the padding is zeros: the frame is the signal's frame with the Hann window
            # masked where the padding is
            window = hann.copy()
            window[:lo] = 0
            window[hi:] = 0
            a = starts[0] - p + k * h - first
            out[:, k] = project(all_frames[a:a + count * stride:stride], window)
        else:
            # reflected padding: gather the frame from the window's own samples
            offsets = _reflect_offsets(config, k)
            out[:, k] = project(signal[starts[:, None] + offsets[None, :]], hann)
    out += dtype.type(config.log_floor)
    np.log(out, out=out)
    if config.representation == 'mfcc':
        out = out @ _dct_matrix(config.n_mels, config.n_mfcc).T.astype(dtype, copy=False)
    return out


class FeaturePlan:
    """Precomputed buffers for the features of one window at a time (the 1 kHz path).

    :meth:`compute` gives the same numbers as :func:`features` for one window
    ``[shape=(window,)]`` but reuses a padded buffer and a strided frame view, so one call
    costs a copy, one FFT and two small matrix products. Not thread-safe; one plan per stream.
    The returned array is reused by the next call unless ``copy=True``.
    """

    def __init__(self, config=DEFAULT_CONFIG, dtype=np.float64):
        self.config = config
        self.dtype = np.dtype(dtype)
        self._pad = config.frame // 2 if config.center else 0
        self._buf = np.zeros(config.window + 2 * self._pad, dtype=self.dtype)
        self._frames = np.lib.stride_tricks.sliding_window_view(
            self._buf, config.frame)[::config.hop]
        self._windowed = np.empty(self._frames.shape, dtype=self.dtype)
        self._hann = _hann(config.frame, self.dtype)
        if config.representation != 'raw':
            self._proj = _projection(config, self.dtype)
        self._floor = self.dtype.type(config.log_floor)
        if config.representation == 'mfcc':
            self._dct = np.ascontiguousarray(
                _dct_matrix(config.n_mels, config.n_mfcc).T.astype(self.dtype))

    def compute(self, window, copy=False):
        """Features of one window [N] ``[shape=(window,)]`` -> ``config.shape``.

        The caller guarantees a finite window of the right length (a
        :class:`StreamingWindow` does); use :func:`features` for untrusted input.
        """
        cfg = self.config
        if cfg.representation == 'raw':
            d = cfg.raw_decimation
            return np.asarray(window, dtype=self.dtype).reshape(-1, d).mean(axis=-1)
        p, n = self._pad, cfg.window
        buf = self._buf
        buf[p:p + n] = window
        if p and cfg.pad_mode == 'reflect':
            buf[:p] = buf[2 * p:p:-1]
            buf[p + n:] = buf[p + n - 2:n - 2:-1]
        np.multiply(self._frames, self._hann, out=self._windowed)
        spec = scipy.fft.rfft(self._windowed, axis=-1)
        power = spec.real ** 2
        power += spec.imag ** 2
        if cfg.power != 2.0:
            power **= cfg.power / 2.0
        out = power @ self._proj
        out += self._floor
        np.log(out, out=out)
        if cfg.representation == 'mfcc':
            out = out @ self._dct
        return out.copy() if copy else out


class StreamingWindow:
    """A ring buffer of the last ``config.window`` samples, fed one sample at a time.

    :meth:`push` stores a sample; :meth:`window` returns the last ``window`` samples oldest
    first without copying (the buffer is written twice so the window is always contiguous);
    :meth:`features` gives exactly :func:`features` of that window. Non-finite samples are
    refused with :class:`InputError` and not stored, so they never reach a later window.
    """

    def __init__(self, config=DEFAULT_CONFIG, dtype=np.float64):
        self.config = config
        self._n = config.window
        self._buf = np.zeros(2 * self._n, dtype=dtype)
        self._head = 0      # index where the next sample goes (0..n-1)
        self._count = 0     # samples stored since the last reset (saturates at n)
        self._plan = FeaturePlan(config, dtype)

    @property
    def full(self):
        """True once ``window`` samples have been pushed since the last reset."""
        return self._count >= self._n

    @property
    def count(self):
        """Samples stored since the last reset, at most ``window``."""
        return self._count

    def reset(self):
        """Forget every sample (the next window needs ``window`` new samples)."""
        self._head = 0
        self._count = 0

    def push(self, sample):
        """Store one sample [N]; raises :class:`InputError` if it is not finite."""
        value = float(sample)
        if value != value or value in (float('inf'), float('-inf')):
            raise InputError(f'non-finite sample {value!r} refused')
        h = self._head
        self._buf[h] = value
        self._buf[h + self._n] = value
        self._head = h + 1 if h + 1 < self._n else 0
        if self._count < self._n:
            self._count += 1

    def window(self):
        """The last ``window`` samples, oldest first ``[shape=(window,)]`` (a view)."""
        if not self.full:
            raise InputError(f'window not full yet: {self._count} of {self._n} samples')
        return self._buf[self._head:self._head + self._n]

    def features(self, copy=True):
        """:func:`features` of :meth:`window` (through a :class:`FeaturePlan`).

        With ``copy=False`` the returned array is reused by the next call.
        """
        return self._plan.compute(self.window(), copy=copy)
