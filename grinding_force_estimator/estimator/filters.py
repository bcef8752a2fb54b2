"""The first-order low-pass: the conventional F/T filter, the paper's 5 Hz baseline, and every
smoothing step of the package (fallback, pass-through, fusion, diagnosis, controller feedback).

Discrete form (exact zero-order-hold pole): ``y[n] = a y[n-1] + (1 - a) x[n]`` with
``a = exp(-2 pi fc / fs)``. The state is seeded with the first sample (``y[0] = x[0]``) unless
an initial value is given. One implementation for the sample-by-sample path
(:meth:`LowPassFilter.update`) and the whole-signal path (:meth:`LowPassFilter.filter`), tested
equal.
"""

import math

import numpy as np

from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ

#: The F/T low-pass cut-off [Hz]: the conventional filter and the paper's baseline; every
#: default cut-off of the package is this one.
FT_LOWPASS_HZ = 5.0


def _positive(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or \
            not math.isfinite(value) or value <= 0:
        raise ConfigError(f'LowPassFilter {name}={value!r}: must be a finite number > 0')
    return float(value)


class LowPassFilter:
    """First-order low-pass; ``cutoff_hz`` [Hz], ``sample_rate_hz`` [Hz].

    ``initial``: the state before the first sample [same unit as the input] (None: seed with
    the first sample).
    """

    __slots__ = ('cutoff_hz', 'sample_rate_hz', 'a', 'b', 'y', '_initial')

    def __init__(self, cutoff_hz=FT_LOWPASS_HZ, sample_rate_hz=SAMPLE_RATE_HZ, initial=None):
        self.cutoff_hz = _positive('cutoff_hz', cutoff_hz)
        self.sample_rate_hz = _positive('sample_rate_hz', sample_rate_hz)
        if cutoff_hz >= sample_rate_hz / 2:
            raise ConfigError(f'LowPassFilter cutoff_hz={cutoff_hz!r}: must be below Nyquist '
                              f'({sample_rate_hz / 2} Hz)')
        self.a = math.exp(-2.0 * math.pi * cutoff_hz / sample_rate_hz)
        self.b = 1.0 - self.a
        self._initial = None if initial is None else float(initial)
        self.y = self._initial

    def reset(self):
        """Back to the initial state (None: the next sample seeds the filter)."""
        self.y = self._initial

    def update(self, x):
        """Filter one sample; returns the output. Refuses non-finite samples
        (:class:`InputError`) without changing the state."""
        x = float(x)
        if x - x != 0.0:        # NaN or +-Inf, without a function call on the 1 kHz path
            raise InputError(f'non-finite sample {x!r} refused by LowPassFilter')
        y = self.y
        self.y = x if y is None else self.a * y + self.b * x
        return self.y

    def update_many(self, x):
        """:meth:`update` over the 1-D signal ``x`` (finite, not checked), as one
        :meth:`filter` call continued from the state; returns the outputs
        ``[shape=(n,)]`` and leaves the state at the last one (bit-identical to
        :meth:`update` sample by sample, tested)."""
        x = np.asarray(x, dtype=np.float64)
        if x.size == 0:
            return x.copy()
        if self.y is None:
            y = np.empty_like(x)
            y[0] = x[0]
            if x.size > 1:
                y[1:] = LowPassFilter(self.cutoff_hz, self.sample_rate_hz,
                                      initial=x[0]).filter(x[1:])
        else:
            y = LowPassFilter(self.cutoff_hz, self.sample_rate_hz, initial=self.y).filter(x)
        self.y = float(y[-1])
        return y

    def filter(self, x, axis=-1):
        """Filter a whole signal ``x`` along ``axis`` from the initial state (seeded with its
        first sample when there is none); the filter's own state is not changed.

        Equals :meth:`update` sample by sample to rounding (tested).
        """
        from scipy.signal import lfilter, lfiltic
        x = np.asarray(x, dtype=np.float64)
        if not np.isfinite(x).all():
            raise InputError('signal contains non-finite samples (NaN or Inf)')
        x = np.moveaxis(x, axis, -1)
        if x.shape[-1] == 0:
            return np.moveaxis(x.copy(), -1, axis)
        if self._initial is None:
            first = x[..., :1]
            y = lfilter([self.b], [1.0, -self.a], x - first, axis=-1) + first
        else:
            zi = lfiltic([self.b], [1.0, -self.a], [self._initial])
            zi = np.broadcast_to(zi, x.shape[:-1] + (1,))
            y = lfilter([self.b], [1.0, -self.a], x, axis=-1, zi=zi)[0]
        return np.moveaxis(y, -1, axis)
