"""The 1 kHz stream's features: :class:`StreamingWindow`, a ring buffer of the last window and
:func:`~.features.features` of it at every call, computed only for the frames that changed.

It runs the very same spectral core and padder as the batch paths of
:mod:`~grinding_force_estimator.estimator.features` (their private building blocks, imported
from there), so the three agree bit for bit (tested in test_features.py).
"""

import functools

import numpy as np

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.feature_config import DEFAULT_CONFIG, hann_window
from grinding_force_estimator.estimator.features import _Core, _finish, _interior, _Padder


class StreamingWindow:
    """A ring buffer of the last ``config.window`` samples, fed one sample at a time, and
    :func:`features` of that window at every sample (the node's path).

    :meth:`push` stores a sample; :meth:`window` returns the last ``window`` samples oldest
    first without copying (the buffer is written twice so the window is always contiguous);
    :meth:`features` gives exactly :func:`features` of that window. Non-finite samples are
    refused with :class:`InputError` and not stored, so they never reach a later window.

    Streaming reuse: frame ``k`` of the window ending at sample ``i`` is frame ``k + 1`` of
    the window ending at ``i - hop``, so once ``(interior frames - 1) * hop`` consecutive
    windows were computed (256 by default), only the frames that reach into the padding and
    the newest interior frame (9 of 17) are computed; the other interior rows come from a
    ring of the rows computed before. Every step runs as a prebuilt numpy call on fixed
    buffers (padder, core). Not thread-safe; one per stream.

    ``out``: a buffer ``[shape=config.shape]`` the features are written into (log mel and
    STFT; e.g. the network's input, so that they are not copied there); ignored for MFCC and
    raw windows, whose features are computed from the window afterwards.

    ``stride``: the features are asked for every ``stride`` samples (1: every sample; the
    hop: one new frame per call, the fused estimator's schedule). The reuse above follows
    windows ``stride`` samples apart; it needs ``stride`` to divide the hop (otherwise every
    call computes the whole window, which is still exact). A call after another interval
    computes the whole window too.
    """

    def __init__(self, config=DEFAULT_CONFIG, dtype=np.float64, out=None, stride=1):
        if isinstance(stride, bool) or not isinstance(stride, int) or stride < 1:
            raise InputError(f'StreamingWindow stride={stride!r}: must be an integer >= 1')
        self.config = config
        self.stride = stride
        self.dtype = np.dtype(dtype)
        self._n = config.window
        self._given = out       # the features' buffer (:meth:`features` writes into it)
        self._buf = np.zeros(2 * self._n, dtype=self.dtype)
        self._head = 0      # index where the next sample goes (0..n-1)
        self._count = 0     # samples stored since the last reset (saturates at n)
        self._pushed = 0    # samples stored since construction (the newest sample's index + 1)
        self._spectral = config.representation != 'raw'
        if self._spectral:
            self._build()
        self.reset()

    def _build(self):
        cfg = self.config
        self._padder = _Padder(cfg, self.dtype, 1)
        self._body = self._padder.body[0]
        frames = self._padder.frames[0]
        hann = hann_window(cfg.frame, self.dtype)
        n_frames = cfg.n_frames
        self._windowed = np.empty((n_frames, cfg.frame), self.dtype)
        self._core = _Core(cfg, self.dtype, n_frames)
        shape = (n_frames, self._core.n_out)
        self._out = np.empty(shape, self.dtype)
        if self._given is not None and cfg.representation != 'mfcc':
            if self._given.shape != shape or self._given.dtype != self.dtype or \
                    not self._given.flags.c_contiguous:
                raise InputError(f'StreamingWindow out= must be a contiguous {self.dtype} '
                                 f'array of shape {shape}, got {self._given.shape} '
                                 f'{self._given.dtype}')
            self._out = self._given
        reflect = self._padder.calls()
        spectral = self._core.calls(self._windowed, self._out)
        self._full_calls = None
        if spectral is not None:
            self._full_calls = reflect + [functools.partial(np.multiply, frames, hann,
                                                            out=self._windowed)] + spectral
        self._stream = None
        inner = _interior(cfg)
        if spectral is None or len(inner) < 2:
            return
        k0, k1 = inner[0], inner[-1]
        n_in, h = len(inner), cfg.hop
        ring_len = n_in * h                    # ring slots: one per window index mod ring_len
        calc = [k for k in range(n_frames) if not k0 <= k < k1]     # edges + newest interior
        runs = []                              # consecutive frames: (first, stop, row in calc)
        for i, k in enumerate(calc):
            if runs and runs[-1][1] == k:
                runs[-1][1] = k + 1
            else:
                runs.append([k, k + 1, i])
        # at least two rows: BLAS computes a one-row product with another kernel (gemv), whose
        # rounding differs from the batch path's
        g = max(k0, n_frames - k1)         # the longer of the two edge runs
        if [r[:2] for r in runs] == [[0, k0], [k1, n_frames]] and 2 * g <= n_frames:
            # two groups of g frames, at the start and at the end of the window, as strided
            # views: one Hann multiply, and the log written straight into the features
            # (the interior rows a group also covers are overwritten by the ring's below)
            st, width = np.lib.stride_tricks.as_strided, self._out.shape[1]
            step, fs = (n_frames - g) * frames.strides[0], frames.strides
            windowed = np.zeros((2 * g, cfg.frame), self.dtype)
            core = _Core(cfg, self.dtype, 2 * g)
            calls = list(reflect) + [functools.partial(
                np.multiply, st(frames, (2, g, cfg.frame), (step,) + fs, writeable=False),
                hann, out=windowed.reshape(2, g, cfg.frame))]
            o = self._out.strides
            calls += core.calls(windowed, st(self._out, (2, g, width),
                                              ((n_frames - g) * o[0],) + o))
            new, newest = self._out, self._out[k1]
        else:
            m = max(2, len(calc))
            windowed = np.zeros((m, cfg.frame), self.dtype)
            new = np.empty((m, self._out.shape[1]), self.dtype)
            newest = new[calc.index(k1)]
            core = _Core(cfg, self.dtype, m)
            calls = list(reflect)
            calls += [functools.partial(np.multiply, frames[a:b], hann,
                                        out=windowed[i:i + b - a]) for a, b, i in runs]
            calls += core.calls(windowed, new)
            calls += [functools.partial(np.copyto, self._out[a:b], new[i:i + b - a])
                      for a, b, i in runs]
        # the ring is written twice (slot and slot + ring_len) so that the rows of the
        # previous windows are always a strided view: rows start..start + n_in - 2 of the
        # (2 n_in, hop, width) view at the window's phase
        ring = np.zeros((2 * ring_len, self._out.shape[1]), self.dtype)
        pair = ring.reshape(2, ring_len, -1)
        rows = ring.reshape(2 * n_in, h, -1)
        # per ring slot the two jobs (tuples of calls, built once): reuse the ring's rows, or
        # compute every frame and store the newest interior one
        slots = []
        full = tuple(self._full_calls)
        for slot in range(ring_len):
            start = (slot // h + 1) % n_in
            store = functools.partial(np.copyto, pair[:, slot], newest)
            load = functools.partial(np.copyto, self._out[k0:k1],
                                     rows[start:start + n_in - 1, slot % h])
            store_full = functools.partial(np.copyto, pair[:, slot], self._out[k1])
            slots.append((tuple(calls) + (store, load), full + (store_full,)))
        self._keep = (windowed, new, core, ring)
        self._stream = (slots, ring_len, (n_in - 1) * h)

    @property
    def buffer(self):
        """The buffer :meth:`features` writes the log-mel or STFT features into
        ``[shape=config.shape]`` (``out`` when given)."""
        return self._out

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
        self._last_index = None
        self._run = 0

    def push(self, sample):
        """Store one sample [N]; raises :class:`InputError` if it is not finite."""
        value = float(sample)
        if value - value != 0.0:      # NaN or +-Inf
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

    def feature_calls(self):
        """The work of :meth:`features` for the current window, as a tuple of functions of no
        argument (built once, no allocation per call) to run in order, now or spread over the
        next samples (log mel and STFT): the window is copied now, so later pushes do not
        change the result; after the last call the features are in :attr:`buffer` (a
        configuration without prebuilt calls computes them at once and returns none). One
        job at a time: the next call of this or :meth:`features` may reuse its buffers."""
        cfg = self.config
        st = self._stream
        if st is None:
            np.copyto(self._body, self.window())
            if self._full_calls is not None:
                return tuple(self._full_calls)
            self._padder.pad(self.window()[None])
            np.multiply(self._padder.frames[0], hann_window(cfg.frame, self.dtype),
                        out=self._windowed)
            self._core.run(self._windowed, self._out)
            return ()
        slots, ring_len, need = st
        index = self._pushed
        last = self._last_index
        if last is None or index != last:   # a repeated call keeps the run (same rows)
            # the run counts the samples back to its first window: windows `stride` apart
            # fill the ring slots of their phase, which is all a window reads
            s = self.stride
            self._run = self._run + s if last is not None and index == last + s \
                and cfg.hop % s == 0 else 1
        self._last_index = index
        reuse, full = slots[index % ring_len]
        np.copyto(self._body, self.window())
        return reuse if self._run > need else full

    def features(self, copy=True):
        """:func:`features` of :meth:`window`. Called every ``stride`` samples, it reuses the
        interior frames of earlier windows (class docstring). With ``copy=False`` the returned
        array is reused by the next call."""
        cfg = self.config
        if not self._spectral:
            d = cfg.raw_decimation
            return self.window().reshape(-1, d).mean(axis=-1)
        for call in self.feature_calls():
            call()
        out = _finish(self._out, cfg) if cfg.representation == 'mfcc' else self._out
        return out.copy() if copy else out
