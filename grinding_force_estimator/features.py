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
import functools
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
    frames = np.lib.stride_tricks.sliding_window_view(x, config.frame, axis=-1)
    frames = frames[..., ::config.hop, :]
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
    lead = x.shape[:-1]
    x = x.reshape((-1, x.shape[-1]))
    if config.center:
        pad = config.frame // 2
        x = np.pad(x, [(0, 0), (pad, pad)], mode=config.pad_mode)
    frames = np.lib.stride_tricks.sliding_window_view(x, config.frame, axis=-1)[:, ::config.hop]
    windowed = (frames * _hann(config.frame, x.dtype)).reshape((-1, config.frame))
    out = np.empty((windowed.shape[0], _band_projection(config, x.dtype)[2].shape[1]), x.dtype)
    _log_projected(windowed, config, out)
    return _finish(out.reshape(lead + (config.n_frames, -1)), config)


def _finish(out, config):
    """MFCC: the DCT of the log mel power; other representations are done after the log."""
    if config.representation == 'mfcc':
        return out @ _dct_matrix(config.n_mels, config.n_mfcc).T.astype(out.dtype, copy=False)
    return out


# ----- the spectral core: every feature path goes through _log_projected -------------------
_NP_FFT_OUT = np.lib.NumpyVersion(np.__version__) >= '2.0.0'


def _fft_ufunc(n):
    """numpy's real-FFT gufunc for even ``n`` (``np.fft.rfft`` without its Python wrapper,
    about 1.3 us less per call), or None when this numpy has none or it disagrees with
    ``np.fft.rfft`` on a test frame."""
    try:
        from numpy.fft import _pocketfft_umath
        ufunc = _pocketfft_umath.rfft_n_even
        x = np.cos(np.arange(2 * n, dtype=np.float64) * 0.7).reshape(2, n)
        out = np.empty((2, n // 2 + 1), np.complex128)
        ufunc(x, 1, out=out)
        return ufunc if np.array_equal(out, np.fft.rfft(x, axis=-1)) else None
    except Exception:      # private API: any failure means "use np.fft.rfft"
        return None


def _rfft(frames, out=None):
    """Real FFT along the last axis, into ``out`` (complex, preallocated) when numpy allows."""
    if out is not None and _NP_FFT_OUT:
        return np.fft.rfft(frames, axis=-1, out=out)
    return scipy.fft.rfft(frames, axis=-1)


@lru_cache(maxsize=64)
def _band_projection(config, dtype):
    """``(b0, b1, m)``: :func:`_projection` restricted to the FFT bins b0..b1-1 it uses.

    ``m`` ``[shape=(b1 - b0, n_out)]`` maps the power of those bins to the representation before
    the log (45 kept mel bands over bins 8..94 by default); the other bins have zero weight.
    """
    full = _projection(config, dtype)
    used = np.flatnonzero(np.any(full != 0, axis=1))
    b0, b1 = int(used[0]), int(used[-1]) + 1
    m = np.ascontiguousarray(full[b0:b1])
    m.setflags(write=False)
    return b0, b1, m


#: multiply-adds per matrix product in the batch paths. OpenBLAS spreads larger products over
#: its own threads (measured with OpenBLAS 0.3.31: 0.86 M multiply-adds stay on the calling
#: thread, 1.0 M do not), which on a shared 2-core machine and next to our own worker
#: threads costs several times the CPU it saves; half the measured limit leaves a margin
_MATMUL_MACS = 1 << 19


def _matmul(a, b, out):
    """``a @ b`` into ``out`` for 2-D ``a`` ``[shape=(rows, k)]``, in row blocks small enough
    that the BLAS stays on the calling thread (see :data:`_MATMUL_MACS`)."""
    rows = a.shape[0]
    step = max(1, _MATMUL_MACS // max(1, a.shape[1] * b.shape[1]))
    if rows <= step:
        return np.matmul(a, b, out=out)
    for r in range(0, rows, step):
        np.matmul(a[r:r + step], b, out=out[r:r + step])
    return out


class _SpectralWork:
    """Preallocated buffers and constants of :func:`_log_projected` for up to ``rows`` frames.

    The power buffer carries a trailing column of ones and the projection a last row of
    ``log_floor``, so the floor is added inside the matrix product. :meth:`run` with exactly
    ``rows`` frames uses views made once (the per-window path); fewer rows slice the buffers.
    """

    def __init__(self, config, dtype, rows):
        dtype = np.dtype(dtype)
        self.b0, self.b1, m = _band_projection(config, dtype)
        nb = self.b1 - self.b0
        self.m = np.vstack([m, np.full((1, m.shape[1]), config.log_floor, dtype)])
        complex_dtype = np.result_type(dtype, np.complex64)
        self.rows = rows
        self.dtype = dtype
        self.half_power = None if config.power == 2.0 else config.power / 2.0
        self.spec = np.empty((rows, config.frame // 2 + 1), complex_dtype)
        self.sq = np.empty((rows, 2 * nb), dtype)
        self.pw = np.ones((rows, nb + 1), dtype)
        self._full = self._views(rows)

    def _views(self, rows):
        spec = self.spec[:rows]
        sq = self.sq[:rows]
        return (spec, spec.view(self.dtype)[:, 2 * self.b0:2 * self.b1], sq, sq[:, 0::2],
                sq[:, 1::2], self.pw[:rows, :-1], self.pw[:rows])

    def calls(self, windowed, out):
        """The steps of :meth:`run` for fixed ``windowed`` and ``out`` buffers, as partials."""
        spec, real, sq, even, odd, pw, pw1 = self._views(windowed.shape[0])
        if not _NP_FFT_OUT:
            return None
        n = windowed.shape[1]
        ufunc = _fft_ufunc(n) if n % 2 == 0 and windowed.dtype == np.float64 else None
        fft = (functools.partial(ufunc, windowed, 1, out=spec) if ufunc is not None
               else functools.partial(np.fft.rfft, windowed, axis=-1, out=spec))
        calls = [fft, functools.partial(np.square, real, out=sq),
                 functools.partial(np.add, even, odd, out=pw)]
        if self.half_power is not None:
            calls.append(functools.partial(np.power, pw, self.half_power, out=pw))
        calls += [functools.partial(np.matmul, pw1, self.m, out=out),
                  functools.partial(np.log, out, out=out)]
        return calls

    def run(self, windowed, out):
        """``windowed`` ``[shape=(r, frame)]``, r <= rows -> ``out`` ``[shape=(r, n_out)]``."""
        rows = windowed.shape[0]
        spec, real, sq, even, odd, pw, pw1 = (self._full if rows == self.rows
                                              else self._views(rows))
        _rfft(windowed, spec)
        np.square(real, out=sq)
        np.add(even, odd, out=pw)
        if self.half_power is not None:
            pw **= self.half_power
        _matmul(pw1, self.m, out)
        np.log(out, out=out)
        return out


def _log_projected(windowed, config, out, work=None):
    """Log projected power of Hann-windowed frames, the one spectral path of every feature.

    ``windowed`` [N] ``[shape=(rows, frame)]`` -> ``out`` ``[shape=(rows, n_out)]`` (written
    and returned): ``log(|rfft|^power @ m + log_floor)`` over the bins the projection ``m``
    uses (see :func:`_band_projection`), with ``|X|^2`` as ``re^2 + im^2``. ``work`` is a
    :class:`_SpectralWork` with at least ``rows`` rows (allocated when None).
    """
    if work is None:
        work = _SpectralWork(config, windowed.dtype, windowed.shape[0])
    return work.run(windowed, out)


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
                       workers=2, apply=None):
    """:func:`features` of the windows of :func:`sliding_windows`, computed in chunks.

    Returns ``[shape=(m,) + config.shape]`` in ``dtype``; row ``i`` is the window ending at
    sample ``window - 1 + i * stride``. This is the batch path for training and offline replay;
    chunks of ``chunk`` windows run on ``workers`` threads. Raises :class:`InputError` on a
    non-finite sample.

    With ``apply`` (a function of one chunk's features ``[shape=(c,) + config.shape]`` that
    returns ``[shape=(c,) + r]``, called on the worker threads), the result is ``apply`` of
    every chunk, ``[shape=(m,) + r]``, and the features of the whole signal are never held at
    once (the estimators run their network this way).

    With centred framing, a frame that lies wholly inside its window is the same frame for
    every window that contains it, so it is computed once for the whole chunk; only the frames
    that reach into the padding (8 of 17 by default) are computed per window: with zero
    padding the Hann window is masked where the padding is, with reflect padding the frame is
    read from the window's own samples through strided views. The result equals
    :func:`features` of each window to rounding (tested).
    """
    signal = np.ascontiguousarray(signal, dtype=dtype)
    windows = sliding_windows(signal, config, stride)
    finite = np.isfinite(signal)
    if not finite.all():
        raise InputError(f'signal contains {int(finite.size - finite.sum())} non-finite '
                         'sample(s) (NaN or Inf)')
    shared = config.representation != 'raw' and config.center
    m = windows.shape[0]
    out = None if apply is not None else np.empty((m,) + config.shape, dtype=dtype)
    results = {}

    def job(start):
        stop = min(start + chunk, m)
        if shared:
            f = _features_shared(signal, config, start * stride, stop - start, stride)
        else:
            f = _features(windows[start:stop], config)
        if apply is None:
            out[start:stop] = f
        else:
            results[start] = apply(f)

    starts = range(0, m, chunk)
    if workers > 1 and len(starts) > 1:
        # numpy and the FFT release the GIL: chunks run in parallel threads
        with ThreadPoolExecutor(max_workers=workers) as pool:
            list(pool.map(job, starts))
    else:
        for start in starts:
            job(start)
    if apply is None:
        return out
    return np.concatenate([results[start] for start in starts])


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


@lru_cache(maxsize=64)
def _edge_segments(config, k):
    """Frame ``k`` (one that reaches into the padding) as runs of the window's samples.

    Returns ``((j0, j1, u0, step), ...)``: frame samples ``j0..j1-1`` are window samples
    ``u0, u0 + step, ...`` (step +1 or -1); frame samples in no run are zero padding.
    """
    if config.pad_mode == 'constant':
        lo, hi = _frame_masks(config)[k]
        return ((lo, hi, lo + k * config.hop - config.frame // 2, 1),)
    u = _reflect_offsets(config, k)
    runs, j0 = [], 0
    while j0 < len(u):
        step = int(u[j0 + 1] - u[j0]) if j0 + 1 < len(u) else 1
        j1 = j0 + 1
        while j1 < len(u) and u[j1] - u[j1 - 1] == step:
            j1 += 1
        runs.append((j0, j1, int(u[j0]), step))
        j0 = j1
    return tuple(runs)


#: frames per block in the batch path: the frame, spectrum and power buffers stay in L2
_BLOCK_FRAMES = 256


def _features_shared(signal, config, s0, count, stride):
    """Features of ``count`` windows starting at samples ``s0, s0 + stride, ...``.

    ``signal`` [N] ``[shape=(n,)]`` contiguous; returns ``[shape=(count,) + config.shape]``.
    Interior frames come from a table of every distinct frame the windows share (computed
    once, already logged); edge frames are gathered per window from strided views, in blocks
    of about :data:`_BLOCK_FRAMES` frames so the buffers stay in cache.
    """
    dtype = signal.dtype
    p, h, n = config.frame // 2, config.hop, config.frame
    hann = _hann(n, dtype)
    width = _band_projection(config, dtype)[2].shape[1]
    masks = _frame_masks(config)
    interior = [k for k, (lo, hi) in enumerate(masks) if lo == 0 and hi == n]
    edges = [k for k, (lo, hi) in enumerate(masks) if not (lo == 0 and hi == n)]
    out = np.empty((count, config.n_frames, width), dtype=dtype)
    block = max(1, _BLOCK_FRAMES)
    work = _SpectralWork(config, dtype, block)
    windowed = np.empty((block, n), dtype)
    if interior:
        # frame k of the window starting at s begins at sample s - p + k h (>= s here)
        g = int(np.gcd(stride, h))
        first = s0 - p + interior[0] * h
        last = s0 + (count - 1) * stride - p + interior[-1] * h
        frames = np.lib.stride_tricks.sliding_window_view(signal[first:last + n], n)[::g]
        table = np.empty((frames.shape[0], width), dtype)
        for b in range(0, frames.shape[0], block):
            rows = min(block, frames.shape[0] - b)
            np.multiply(frames[b:b + rows], hann, out=windowed[:rows])
            _log_projected(windowed[:rows], config, table[b:b + rows], work)
        step = stride // g
        for k in interior:
            a = (k - interior[0]) * h // g
            out[:, k] = table[a:a + (count - 1) * step + 1:step]
    if edges:
        per = max(1, block // len(edges))          # windows per block
        ebuf = np.zeros((per, len(edges), n), dtype)
        logged = np.empty((per * len(edges), width), dtype)
        segments = [_edge_segments(config, k) for k in edges]
        # runs of consecutive edge frames (0..3 and 13..16 by default): copied as slices
        groups = [[0, 1]]
        for e in range(1, len(edges)):
            if edges[e] == edges[e - 1] + 1:
                groups[-1][1] = e + 1
            else:
                groups.append([e, e + 1])
        # reflected runs read the signal backwards: read them forwards from a reversed copy
        # of the stretch of signal these windows cover (rev[i] = signal[top - i])
        top = s0 + (count - 1) * stride + config.window - 1
        rev = signal[s0:top + 1][::-1].copy()
        views = {}
        for b in range(0, count, per):
            c = min(per, count - b)
            sb = s0 + b * stride                   # first window's start sample
            for e, runs in enumerate(segments):
                for j0, j1, u0, st in runs:
                    length = j1 - j0
                    key = (length, st)
                    if key not in views:
                        views[key] = np.lib.stride_tricks.sliding_window_view(
                            signal if st == 1 else rev, length)
                    v = views[key]
                    if st == 1:
                        src = v[sb + u0:sb + u0 + (c - 1) * stride + 1:stride]
                    else:
                        # window sample u0 - i of the window starting at sb + q stride
                        r = top - sb - u0
                        lo = r - (c - 1) * stride
                        src = v[lo:r + 1:stride][::-1]
                    np.multiply(src, hann[j0:j1], out=ebuf[:c, e, j0:j1])
            rows = c * len(edges)
            _log_projected(ebuf[:c].reshape(rows, n), config, logged[:rows], work)
            done = logged[:rows].reshape(c, len(edges), width)
            for e0, e1 in groups:
                out[b:b + c, edges[e0]:edges[e0] + e1 - e0] = done[:, e0:e1]
    return _finish(out, config)


class FeaturePlan:
    """Precomputed buffers for the features of one window at a time (the 1 kHz path).

    :meth:`compute` gives the same numbers as :func:`features` for one window
    ``[shape=(window,)]`` through the same spectral core, but reuses a padded buffer, a strided
    frame view and the spectral buffers, so one call costs a copy (plus two for reflect
    padding), the Hann product, one FFT, two elementwise steps, one matrix product and the log.
    :meth:`compute_stream` is the same for a window that advanced by one sample since the last
    call: frame ``k`` of the window ending at sample ``i`` is frame ``k + 1`` of the window
    ending at ``i - hop``, so once the previous ``(interior frames - 1) * hop`` windows were
    computed (256 by default), only the frames that reach into the padding and the newest
    interior frame (9 of 17) are computed; the other interior rows come from a ring of the
    rows computed before (tested equal to :func:`features`).
    Not thread-safe; one plan per stream. The returned array is reused by the next call unless
    ``copy=True``.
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
            self._work = _SpectralWork(config, self.dtype, self._frames.shape[0])
            self._out = np.empty((self._frames.shape[0], self._work.m.shape[1]), self.dtype)
        p, n = self._pad, config.window
        self._body = self._buf[p:p + n]
        self._reflect = None
        if p and config.pad_mode == 'reflect':
            # (destination, source) views: buf[:p] = buf[2p:p:-1], buf[p + n:] = ...
            self._reflect = ((self._buf[:p], self._buf[2 * p:p:-1]),
                             (self._buf[p + n:], self._buf[p + n - 2:n - 2:-1]))
        # every step after copying the window in, as prebuilt calls (None: numpy < 2.0)
        self._calls = None
        if config.representation != 'raw':
            spectral = self._work.calls(self._windowed, self._out)
            if spectral is not None:
                self._calls = [functools.partial(np.copyto, d, s)
                               for d, s in (self._reflect or ())]
                self._calls.append(functools.partial(np.multiply, self._frames, self._hann,
                                                     out=self._windowed))
                self._calls += spectral
        self._stream = self._stream_plan() if self._calls is not None else None
        self._mfcc = config.representation == 'mfcc'
        self.reset()

    def _stream_plan(self):
        """Buffers and prebuilt calls of :meth:`compute_stream` (None if nothing is shared)."""
        cfg = self.config
        masks = _frame_masks(cfg)
        inner = [k for k, (lo, hi) in enumerate(masks) if lo == 0 and hi == cfg.frame]
        if len(inner) < 2 or inner != list(range(inner[0], inner[-1] + 1)):
            return None
        k0, k1 = inner[0], inner[-1]
        n_in, h = len(inner), cfg.hop
        ring_len = n_in * h                    # ring slots: one per window index mod ring_len
        calc = [k for k in range(len(masks)) if not k0 <= k < k1]     # edges + newest interior
        runs = []                              # consecutive frames: (first, stop, row in calc)
        for i, k in enumerate(calc):
            if runs and runs[-1][1] == k:
                runs[-1][1] = k + 1
            else:
                runs.append([k, k + 1, i])
        windowed = np.empty((len(calc), cfg.frame), self.dtype)
        new = np.empty((len(calc), self._out.shape[1]), self.dtype)
        work = _SpectralWork(cfg, self.dtype, len(calc))
        calls = [functools.partial(np.copyto, d, s) for d, s in (self._reflect or ())]
        calls += [functools.partial(np.multiply, self._frames[a:b], self._hann,
                                    out=windowed[i:i + b - a]) for a, b, i in runs]
        calls += work.calls(windowed, new)
        calls += [functools.partial(np.copyto, self._out[a:b], new[i:i + b - a])
                  for a, b, i in runs]
        # the ring is written twice (slot and slot + ring_len) so that the rows of the
        # previous windows are always a strided view: rows start..start + n_in - 2 of the
        # (2 n_in, hop, width) view at the window's phase
        ring = np.zeros((2 * ring_len, self._out.shape[1]), self.dtype)
        pair = ring.reshape(2, ring_len, -1)
        rows = ring.reshape(2 * n_in, h, -1)
        slots = []
        for slot in range(ring_len):
            start = (slot // h + 1) % n_in
            slots.append((functools.partial(np.copyto, pair[:, slot], new[calc.index(k1)]),
                          functools.partial(np.copyto, self._out[k0:k1],
                                            rows[start:start + n_in - 1, slot % h]),
                          functools.partial(np.copyto, pair[:, slot], self._out[k1])))
        self._keep = (windowed, new, work, ring)
        return calls, slots, ring_len, (n_in - 1) * h

    def reset(self):
        """Forget the rows :meth:`compute_stream` keeps (call when the stream restarts)."""
        self._last_index = None
        self._run = 0

    def _log_rows(self, window):
        """Fill ``self._out`` with the log projected rows of one window (before any DCT)."""
        np.copyto(self._body, window)
        if self._calls is not None:
            for call in self._calls:
                call()
        else:
            if self._reflect is not None:
                (d0, s0), (d1, s1) = self._reflect
                np.copyto(d0, s0)
                np.copyto(d1, s1)
            np.multiply(self._frames, self._hann, out=self._windowed)
            self._work.run(self._windowed, self._out)
        return self._out

    def compute(self, window, copy=False):
        """Features of one window [N] ``[shape=(window,)]`` -> ``config.shape``.

        The caller guarantees a finite window of the right length (a
        :class:`StreamingWindow` does); use :func:`features` for untrusted input.
        """
        cfg = self.config
        if cfg.representation == 'raw':
            d = cfg.raw_decimation
            return np.asarray(window, dtype=self.dtype).reshape(-1, d).mean(axis=-1)
        out = self._log_rows(window)
        if cfg.representation == 'mfcc':
            out = _finish(out, cfg)
        return out.copy() if copy else out

    def compute_stream(self, window, index, copy=False):
        """:meth:`compute` for the window whose newest sample has the integer ``index``.

        Consecutive calls (``index`` one more than the last call's, since :meth:`reset`) reuse
        the interior rows of earlier windows; a gap or a reset starts the count again and
        computes whole windows until it is long enough.
        """
        st = self._stream
        if st is None:
            return self.compute(window, copy)
        calls, slots, ring_len, need = st
        last = self._last_index
        if last is None or index != last:   # a repeated call keeps the run (same rows)
            self._run = self._run + 1 if last is not None and index == last + 1 else 1
        self._last_index = index
        store, load, store_full = slots[index % ring_len]
        if self._run > need:
            np.copyto(self._body, window)
            for call in calls:
                call()
            store()
            load()
        else:
            self._log_rows(window)
            store_full()
        out = self._out
        if self._mfcc:
            out = _finish(out, self.config)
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
        self._pushed = 0    # samples stored since construction (the newest sample's index + 1)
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
        self._plan.reset()

    def push(self, sample):
        """Store one sample [N]; raises :class:`InputError` if it is not finite."""
        value = float(sample)
        if value != value or value in (float('inf'), float('-inf')):
            raise InputError(f'non-finite sample {value!r} refused')
        h = self._head
        self._buf[h] = value
        self._buf[h + self._n] = value
        self._head = h + 1 if h + 1 < self._n else 0
        self._pushed += 1
        if self._count < self._n:
            self._count += 1

    def window(self):
        """The last ``window`` samples, oldest first ``[shape=(window,)]`` (a view)."""
        if not self.full:
            raise InputError(f'window not full yet: {self._count} of {self._n} samples')
        return self._buf[self._head:self._head + self._n]

    def features(self, copy=True):
        """:func:`features` of :meth:`window` (through a :class:`FeaturePlan`).

        Called at every sample, it reuses the interior frames of earlier windows (see
        :meth:`FeaturePlan.compute_stream`). With ``copy=False`` the returned array is reused
        by the next call.
        """
        return self._plan.compute_stream(self.window(), self._pushed, copy=copy)
