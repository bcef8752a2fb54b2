"""Features of a force window: the paper's log Mel spectrogram ("MS") and its comparison inputs.

One implementation serves training, offline replay and the online node, so that they cannot
disagree: every feature is a Hann-windowed frame -> real FFT -> power -> projection (mel
filterbank, STFT bin selection) -> log, computed by one spectral core (:class:`_Core`), and
centred framing pads with one padder (:class:`_Padder`, numpy.pad's semantics). Three entry
points feed it: :func:`features` (any windows), :func:`features_of_signal` (every window of a
signal: the frames that lie inside a window are shared by its neighbours and computed once)
and :class:`~.streaming.StreamingWindow` (one sample at a time: only the frames that changed;
its own module). They agree bit for bit (tested). Everything here is numpy; no torch or scipy
at run time.

The settings are a :class:`~estimator.feature_config.FeatureConfig` (the paper's
by default: 1 kHz, 512 samples, frame 256, hop 32, Hann, 64 HTK mel bands, bands 1-5 and 51-64
dropped -> 17 x 45).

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

import functools
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache

import numpy as np

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.feature_config import (
    DEFAULT_CONFIG, MEL_NORMS, PAD_MODES, REPRESENTATIONS, FeatureConfig, band_edges_hz,
    dct_matrix, hann_window, hz_to_mel, mel_filterbank, mel_to_hz, stft_bins)
from grinding_force_estimator.estimator.linalg import blocks_rowwise, matmul_rowwise, padded_rows

__all__ = ['DEFAULT_CONFIG', 'MEL_NORMS', 'PAD_MODES', 'REPRESENTATIONS', 'FeatureConfig',
           'as_windows', 'band_edges_hz', 'features', 'features_of_signal',
           'hz_to_mel', 'mel_filterbank', 'mel_spectrogram', 'mel_to_hz', 'power_spectrogram',
           'sliding_windows', 'window_end_indices']


# ----- validation -------------------------------------------------------------------------
def as_windows(x, config):
    """``x`` as real windows ``[shape=(..., window)]`` (float32 kept, other numbers as
    float64); raises :class:`InputError` naming a wrong shape, dtype or non-finite sample."""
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


# ----- the padder: centred framing ---------------------------------------------------------
class _Padder:
    """Pads ``rows`` windows at a time into a preallocated buffer ``[shape=(rows, window + 2
    pad)]``, with ``pad = frame // 2`` when centred (else 0), exactly as
    ``numpy.pad(mode=pad_mode)`` (tested): zeros, or the window reflected about its first
    and last samples. :attr:`frames` is the strided view of every frame ``[shape=(rows,
    n_frames, frame)]`` over the buffer."""

    def __init__(self, config, dtype, rows):
        p = config.frame // 2 if config.center else 0
        n = config.window
        self.buf = np.zeros((rows, n + 2 * p), dtype)
        self.body = self.buf[:, p:p + n]
        self.reflect = ()
        if p and config.pad_mode == 'reflect':
            b = self.buf
            self.reflect = ((b[:, :p], b[:, 2 * p:p:-1]), (b[:, p + n:], b[:, p + n - 2:n - 2:-1]))
        self.frames = np.lib.stride_tricks.sliding_window_view(
            self.buf, config.frame, axis=-1)[:, ::config.hop]

    def calls(self):
        """The reflection copies (after the body was written), as prebuilt calls."""
        return [functools.partial(np.copyto, d, s) for d, s in self.reflect]

    def pad(self, windows):
        """Write ``windows`` ``[shape=(rows, window)]`` (rows <= capacity) and pad them;
        returns the padded rows ``[shape=(rows, window + 2 pad)]``."""
        r = windows.shape[0]
        np.copyto(self.body[:r], windows)
        for d, s in self.reflect:
            np.copyto(d[:r], s[:r])
        return self.buf[:r]


def _interior(config):
    """Indices of the frames that lie wholly inside the window (no padding)."""
    p = config.frame // 2 if config.center else 0
    return [k for k in range(config.n_frames)
            if k * config.hop - p >= 0 and k * config.hop - p + config.frame <= config.window]


# ----- the spectral core: every feature goes through _Core -----------------------------------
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


@lru_cache(maxsize=64)
def _projection(config, dtype, what):
    """``(b0, b1, m)``: the matrix ``m`` ``[shape=(b1 - b0, n_out)]`` mapping the power of FFT
    bins b0..b1-1 to ``what``: ``'features'`` (the kept mel bands, the STFT bins or all mel
    bands for MFCC, before the log), ``'mel'`` (all mel bands) or ``'power'`` (every bin).
    Bins outside b0..b1 have zero weight (45 kept mel bands use bins 8..94 by default)."""
    dtype = np.dtype(dtype)
    rep = config.representation
    if what == 'power':
        m = np.eye(config.frame // 2 + 1)
    elif what == 'mel' or rep == 'mfcc':
        m = mel_filterbank(config).T
    elif rep == 'ms':
        m = mel_filterbank(config)[config.kept_bands].T
    else:  # 'stft': a selection of bins
        m = np.eye(config.frame // 2 + 1)[:, stft_bins(config)]
    used = np.flatnonzero(np.any(m != 0, axis=1))
    b0, b1 = int(used[0]), int(used[-1]) + 1
    m = np.ascontiguousarray(m[b0:b1], dtype=dtype)
    m.setflags(write=False)
    return b0, b1, m


class _Core:
    """Hann-windowed frames ``[shape=(r, frame)]`` -> ``log(|rfft|^power @ m + log_floor)``
    ``[shape=(r, n_out)]`` (``what='features'``), or the power projected without the log
    (``'mel'``, ``'power'``), for up to ``rows`` frames with preallocated buffers.

    ``|X|^2`` is ``re^2 + im^2`` over the bins the projection uses; for the log the power
    buffer carries a trailing column of ones and the projection a last row of ``log_floor``,
    so the floor is added inside the product, in row blocks (:func:`~.linalg.blocks_rowwise`:
    a frame's features are the same in a batch and in the stream). :meth:`calls`: the steps
    for fixed buffers as prebuilt calls (the 1 kHz path); :meth:`run`: any r <= rows.
    """

    def __init__(self, config, dtype, rows, what='features'):
        dtype = np.dtype(dtype)
        self.b0, self.b1, m = _projection(config, dtype, what)
        self.log = what == 'features'
        nb = self.b1 - self.b0
        if self.log:
            m = np.vstack([m, np.full((1, m.shape[1]), config.log_floor, dtype)])
        self.m = m
        self.n_out = m.shape[1]
        self.rows = rows
        self.dtype = dtype
        self.half_power = None if config.power == 2.0 else config.power / 2.0
        self.spec = np.empty((rows, config.frame // 2 + 1), np.result_type(dtype, np.complex64))
        self.sq = np.empty((rows, 2 * nb), dtype)
        self.pw = np.ones((padded_rows(rows), nb + self.log), dtype)
        self.proj = np.empty((padded_rows(rows), self.n_out), dtype)

    def _views(self, rows):
        spec, sq = self.spec[:rows], self.sq[:rows]
        nb = self.b1 - self.b0
        return (spec, spec.view(self.dtype)[:, 2 * self.b0:2 * self.b1], sq, sq[:, 0::2],
                sq[:, 1::2], self.pw[:rows, :nb])

    def calls(self, windowed, out):
        """The steps of :meth:`run` for fixed ``windowed`` and ``out`` buffers, as partials
        (None when this numpy's FFT cannot write into a buffer)."""
        if not _NP_FFT_OUT:
            return None
        spec, real, sq, even, odd, pw = self._views(windowed.shape[0])
        n = windowed.shape[1]
        ufunc = _fft_ufunc(n) if n % 2 == 0 and windowed.dtype == np.float64 else None
        fft = (functools.partial(ufunc, windowed, 1, out=spec) if ufunc is not None
               else functools.partial(np.fft.rfft, windowed, axis=-1, out=spec))
        calls = [fft, functools.partial(np.square, real, out=sq),
                 functools.partial(np.add, even, odd, out=pw)]
        if self.half_power is not None:
            calls.append(functools.partial(np.power, pw, self.half_power, out=pw))
        r, rp = windowed.shape[0], padded_rows(windowed.shape[0])
        calls += blocks_rowwise(self.pw[:rp], self.m, self.proj[:rp])
        proj = self.proj[:r].reshape(out.shape)      # ``out`` may group the rows
        calls.append(functools.partial(np.log, proj, out=out) if self.log
                     else functools.partial(np.copyto, out, proj))
        return calls

    def run(self, windowed, out):
        """``windowed`` ``[shape=(r, frame)]``, r <= rows -> ``out`` ``[shape=(r, n_out)]``."""
        spec, real, sq, even, odd, pw = self._views(windowed.shape[0])
        if _NP_FFT_OUT:
            np.fft.rfft(windowed, axis=-1, out=spec)
        else:
            spec[...] = np.fft.rfft(windowed, axis=-1)
        np.square(real, out=sq)
        np.add(even, odd, out=pw)
        if self.half_power is not None:
            pw **= self.half_power
        r, rp = windowed.shape[0], padded_rows(windowed.shape[0])
        proj = matmul_rowwise(self.pw[:rp], self.m, self.proj[:rp])[:r]
        if self.log:
            return np.log(proj, out=out)
        np.copyto(out, proj)
        return out


def _finish(out, config):
    """MFCC: the DCT of the log mel power; other representations are done after the log."""
    if config.representation == 'mfcc':
        return out @ dct_matrix(config.n_mels, config.n_mfcc).T.astype(out.dtype, copy=False)
    return out


#: frames per block in the batch paths: the frame, spectrum and power buffers stay in L2
_BLOCK_FRAMES = 256


def _window_rows(x, config, what='features'):
    """``_Core`` rows of every frame of windows ``x`` ``[shape=(B, window)]`` ->
    ``[shape=(B, n_frames, n_out)]`` (before any DCT), in blocks of windows."""
    b = x.shape[0]
    per = max(1, _BLOCK_FRAMES // config.n_frames)
    padder = _Padder(config, x.dtype, min(per, b))
    core = _Core(config, x.dtype, padder.frames.shape[0] * config.n_frames, what)
    hann = hann_window(config.frame, x.dtype)
    out = np.empty((b, config.n_frames, core.n_out), x.dtype)
    windowed = np.empty((padder.buf.shape[0], config.n_frames, config.frame), x.dtype)
    for s in range(0, b, per):
        r = min(per, b - s)
        padder.pad(x[s:s + r])
        np.multiply(padder.frames[:r], hann, out=windowed[:r])
        core.run(windowed[:r].reshape(-1, config.frame),
                 out[s:s + r].reshape(-1, core.n_out))
    return out


# ----- public functions -------------------------------------------------------------------
def power_spectrogram(x, config=DEFAULT_CONFIG):
    """STFT power ``|X|^power`` of windows ``x`` [N] ``[shape=(..., window)]``.

    Returns ``[shape=(..., n_frames, frame // 2 + 1)]`` [N^power], same dtype as ``x``.
    """
    x = as_windows(x, config)
    rows = _window_rows(x.reshape(-1, config.window), config, 'power')
    b0, b1, _ = _projection(config, x.dtype, 'power')
    full = np.zeros(rows.shape[:-1] + (config.frame // 2 + 1,), x.dtype)
    full[..., b0:b1] = rows
    return full.reshape(x.shape[:-1] + full.shape[1:])


def mel_spectrogram(x, config=DEFAULT_CONFIG):
    """Power mel spectrogram of windows ``x`` [N] ``[shape=(..., window)]``.

    Returns ``[shape=(..., n_frames, n_mels)]`` = (..., 17, 64) by default [N^2], same dtype as
    ``x``; equals ``librosa.feature.melspectrogram(y=x, sr=1000, n_fft=256, hop_length=32,
    n_mels=64, htk=True, center=True, pad_mode='constant', power=2.0, fmin=0, fmax=500,
    norm=None)`` transposed. Raises :class:`InputError` on a wrong shape or non-finite sample.
    """
    x = as_windows(x, config)
    rows = _window_rows(x.reshape(-1, config.window), config, 'mel')
    return rows.reshape(x.shape[:-1] + rows.shape[1:])


def features(x, config=DEFAULT_CONFIG):
    """The model input for windows ``x`` [N] ``[shape=(..., window)]``.

    Returns ``[shape=(...,) + config.shape]``: (..., 17, 45) for the default log mel ('ms'),
    or the STFT / MFCC / raw representation (see the module docstring); same dtype as ``x``.
    Raises :class:`InputError` on a wrong shape or non-finite sample.
    """
    x = as_windows(x, config)
    lead = x.shape[:-1]
    x = x.reshape(-1, config.window)
    if config.representation == 'raw':
        d = config.raw_decimation
        out = x.reshape(x.shape[0], -1, d).mean(axis=-1)
    else:
        out = _finish(_window_rows(x, config), config)
    return out.reshape(lead + out.shape[1:])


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


def _signal_rows(signal, config, s0, count, stride):
    """Features (before any DCT) of ``count`` windows of the contiguous ``signal`` starting
    at samples ``s0, s0 + stride, ...`` ``[shape=(count, n_frames, n_out)]``.

    A frame wholly inside its window is the same frame for every window that contains it: a
    table of every distinct interior frame of these windows is computed once; the frames that
    reach into the padding (8 of 17 by default) are computed per window from padded blocks.
    """
    dtype = signal.dtype
    n, h = config.frame, config.hop
    p = n // 2 if config.center else 0
    hann = hann_window(n, dtype)
    interior = _interior(config)
    edges = [k for k in range(config.n_frames) if k not in interior]
    block = _BLOCK_FRAMES
    core = _Core(config, dtype, block)
    out = np.empty((count, config.n_frames, core.n_out), dtype=dtype)
    windowed = np.empty((block, n), dtype)
    if interior:
        # frame k of the window starting at s begins at sample s - p + k h (>= s here)
        g = int(np.gcd(stride, h))
        first = s0 - p + interior[0] * h
        last = s0 + (count - 1) * stride - p + interior[-1] * h
        frames = np.lib.stride_tricks.sliding_window_view(signal[first:last + n], n)[::g]
        table = np.empty((frames.shape[0], core.n_out), dtype)
        for b in range(0, frames.shape[0], block):
            rows = min(block, frames.shape[0] - b)
            np.multiply(frames[b:b + rows], hann, out=windowed[:rows])
            core.run(windowed[:rows], table[b:b + rows])
        step = stride // g
        for k in interior:
            a = (k - interior[0]) * h // g
            out[:, k] = table[a:a + (count - 1) * step + 1:step]
    if edges:
        per = max(1, block // len(edges))          # windows per block
        padder = _Padder(config, dtype, per)
        groups = []                                # runs of consecutive edge frames as slices
        for k in edges:
            if groups and groups[-1][1] == k:
                groups[-1][1] = k + 1
            else:
                groups.append([k, k + 1])
        wins = np.lib.stride_tricks.sliding_window_view(signal, config.window)
        ewin = np.empty((per, len(edges), n), dtype)
        logged = np.empty((per * len(edges), core.n_out), dtype)
        for b in range(0, count, per):
            c = min(per, count - b)
            sb = s0 + b * stride
            padder.pad(wins[sb:sb + (c - 1) * stride + 1:stride])
            e = 0
            for a, z in groups:
                np.multiply(padder.frames[:c, a:z], hann, out=ewin[:c, e:e + z - a])
                e += z - a
            core.run(ewin[:c].reshape(-1, n), logged[:c * len(edges)])
            done = logged[:c * len(edges)].reshape(c, len(edges), -1)
            e = 0
            for a, z in groups:
                out[b:b + c, a:z] = done[:, e:e + z - a]
                e += z - a
    return out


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

    The frames a window shares with its neighbours are computed once per chunk (see
    :func:`_signal_rows`); the result equals :func:`features` of each window bit for bit
    (tested).
    """
    signal = np.ascontiguousarray(signal, dtype=dtype)
    windows = sliding_windows(signal, config, stride)
    finite = np.isfinite(signal)
    if not finite.all():
        raise InputError(f'signal contains {int(finite.size - finite.sum())} non-finite '
                         'sample(s) (NaN or Inf)')
    m = windows.shape[0]
    out = None if apply is not None else np.empty((m,) + config.shape, dtype=dtype)
    results = {}

    def job(start):
        stop = min(start + chunk, m)
        if config.representation == 'raw':
            f = features(windows[start:stop], config)
        else:
            f = _finish(_signal_rows(signal, config, start * stride, stop - start, stride),
                        config)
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


# ----- the streaming window: the 1 kHz path ------------------------------------------------
