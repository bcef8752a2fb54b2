"""The spectral shift: the training-time remedy against learning the training levels instead
of the frequency-force law (``TrainConfig.shift_bands``; torch, training only).

Why they exist (issue 13, ``docs/calibration.md``): the TDNN reads the log-mel image with the
mel *bands as input channels*, so every band has its own weights and nothing in the
architecture ties the response to a band to that of its neighbours. Bands that the training
windows never excite (the frequencies of force levels between or beyond the trained ones)
keep untrained weights, and the per-band input normalisation divides their small training
spread into large values at test time: the network then answers with one of its training
levels, or with nonsense, instead of interpolating the law.

:class:`SpectralShift` shifts each training window's log-mel image along the band axis by a
random fraction of bands and moves its label along the frequency-force law by the same
amount (the law fitted to the training windows by :func:`law_fit`, in Hz). Every band in
reach of the shift then sees training data with the label the law gives it.

Why the shift, and what else was tried on held-out force levels: docs/calibration.md.
"""

import math

import numpy as np

from grinding_force_estimator.errors import ConfigError

#: The dominant band is searched above this [Hz]: below, a model that keeps the lowest bands
#: (``drop_low`` < 5) sees the DC force, which would outweigh the spindle's line.
DOMINANT_MIN_HZ = 30.0
#: Windows labelled below this [N] are not shifted (in the air, touching down: below the
#: ~0.25 N preload at which the unbalance lifts the tool off there is no steady contact).
CONTACT_LABEL_N = 0.25


def dominant_band(x, first=0):
    """Fractional index of the strongest band of each log-mel window ``[shape=(m, T, B)]``
    (the time-mean log power, parabolic interpolation around the maximum) ``[shape=(m,)]``,
    searched from band ``first`` on."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 3 or x.shape[-1] < first + 3:
        raise ConfigError(f'dominant_band needs log-mel windows (m, T, B>={first + 3}), got '
                          f'{x.shape}')
    p = x.mean(axis=1)
    k = np.clip(first + np.argmax(p[:, first:], axis=1), first + 1, p.shape[1] - 2)
    r = np.arange(p.shape[0])
    a, b, c = p[r, k - 1], p[r, k], p[r, k + 1]
    den = a - 2.0 * b + c
    delta = np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
    return k + np.clip(delta, -0.5, 0.5)


def band_hz(bands, centres_hz):
    """Frequency [Hz] of fractional band indices: linear between the band centres."""
    c = np.asarray(centres_hz, dtype=np.float64)
    return np.interp(bands, np.arange(c.size), c)


def first_band(centres_hz, min_hz=DOMINANT_MIN_HZ):
    """Index of the first band whose centre is at least ``min_hz``."""
    return int(np.searchsorted(np.asarray(centres_hz, dtype=np.float64), min_hz))


def law_fit(x, y, centres_hz, degree=1):
    """Polynomial (highest coefficient first) of the frequency-force law F(f) [N of Hz] fitted
    by least squares to training windows ``x`` (log-mel ``[shape=(m, T, B)]``, dominant band
    -> Hz through the kept bands' centres ``centres_hz``) and labels ``y`` [N]. Degree 1 by
    default: with a DC motor and Coulomb friction the speed falls linearly with the load
    torque (docs/simulator.md), and a straight line cannot bend at the ends of the data."""
    f = band_hz(dominant_band(x, first_band(centres_hz)), centres_hz)
    y = np.asarray(y, dtype=np.float64)
    if f.size < degree + 2 or np.ptp(f) < 10.0:
        raise ConfigError('spectral shift needs training windows spanning more than 10 Hz '
                          f'(got {f.size} windows over {np.ptp(f) if f.size else 0:.1f} Hz)')
    return np.polyfit(f, y, degree)


class SpectralShift:
    """Random band shift of raw log-mel batches, the label moved along the law.

    ``max_shift_bands``: shifts are uniform in ``[-max_shift_bands, +max_shift_bands]``
    (fractional: linear interpolation between bands, the edge bands repeated); ``law``:
    :func:`law_fit` coefficients, ``centres_hz`` the kept bands' centres: a window whose
    dominant band moves from ``b`` to ``b + s`` gets the label ``y + F(f(b + s)) - F(f(b))``;
    ``dominant``: the :func:`dominant_band` of every (unshifted) training window, by row;
    ``seed``: the torch generator's. Windows labelled below :data:`CONTACT_LABEL_N` (the tool
    in the air or touching down: the law holds in contact only) are not shifted; shifted
    labels are clipped at 0 N.
    """

    def __init__(self, max_shift_bands, law, centres_hz, dominant, seed=0):
        if isinstance(max_shift_bands, bool) or not isinstance(max_shift_bands, (int, float)) \
                or not math.isfinite(max_shift_bands) or max_shift_bands <= 0:
            raise ConfigError(f'max_shift_bands={max_shift_bands!r}: must be a finite number '
                              '> 0')
        import torch
        self.max_shift = float(max_shift_bands)
        self.law = [float(c) for c in law]
        self.centres = torch.as_tensor(np.asarray(centres_hz, np.float32))
        self._dom = torch.as_tensor(np.asarray(dominant, np.float32))
        self.gen = torch.Generator().manual_seed(int(seed) + 7919)

    @classmethod
    def for_windows(cls, x, y, feature_config, max_shift_bands, seed=0):
        """The shift for log-mel training windows ``x`` ``[shape=(m, T, B)]`` and labels ``y``
        [N] (the law fitted to them); None when ``max_shift_bands`` is 0."""
        if not max_shift_bands:
            return None
        from grinding_force_estimator.estimator.features import band_edges_hz
        centres = band_edges_hz(feature_config)[feature_config.kept_bands, 1]
        return cls(max_shift_bands, law_fit(x, y, centres), centres,
                   dominant_band(x, first_band(centres)), seed)

    def _hz(self, b):
        c = self.centres
        b = b.clamp(0.0, c.numel() - 1.0)
        j = b.floor().long().clamp(max=c.numel() - 2)
        return c[j] + (b - j.float()) * (c[j + 1] - c[j])

    def _force_at_band(self, b):
        """The law's force [N] at fractional band ``b`` (tensor), linear between centres."""
        import torch
        f = self._hz(b)
        out = torch.zeros_like(f)
        for coef in self.law:
            out = out * f + coef
        return out

    def batch(self, x_raw, y_raw, idx):
        """Shifted copies of rows ``idx`` of the raw log-mel tensor ``x_raw``
        ``[shape=(m, T, C)]`` and their labels ``y_raw`` [N]."""
        import torch
        xb, yb = x_raw[idx], y_raw[idx]
        n, steps, c = xb.shape
        s = (torch.rand(n, generator=self.gen) * 2.0 - 1.0) * self.max_shift
        s = torch.where(yb >= CONTACT_LABEL_N, s, torch.zeros_like(s))
        # content at band b moves to b + s: read band b from b - s
        src = (torch.arange(c, dtype=torch.float32)[None, :] - s[:, None]).clamp(0.0, c - 1.0)
        j0 = src.floor().long().clamp(max=c - 2)
        w = (src - j0.float())[:, None, :]
        lo = torch.gather(xb, 2, j0[:, None, :].expand(-1, steps, -1))
        hi = torch.gather(xb, 2, (j0 + 1)[:, None, :].expand(-1, steps, -1))
        xb = lo * (1.0 - w) + hi * w
        b0 = self._dom[idx]            # the label moves along the law with the dominant band
        yb = (yb + self._force_at_band(b0 + s) - self._force_at_band(b0)).clamp(min=0.0)
        return xb, yb
