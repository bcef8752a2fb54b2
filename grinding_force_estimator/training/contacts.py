"""Contact phases in a recording of the wrist force, from the force level (pure numpy/scipy).

A calibration recording is: the tool in the air, the approach, a contact (touch-down, grinding
at one or several force levels, retract), the air again, and so on. This module finds every
contact's start and end from the wrist ``force.z`` alone, relative to the in-air level, so a
user's own ``ros2 bag record`` needs no hand-written contact times. It reads only the force
*level* (below the band the estimator reads); the spectrum is not needed for timing: the
spindle's speed follows the force with its mechanical lag (about 0.2 s).

Every constant derives from the model's features or from the recording's own noise:

* **Level trace** :math:`L`: ``force.z`` low-passed (4th-order Butterworth, forwards at the
  sample rate, then backwards on the decimated trace: no lag) at the lower edge of the model's
  lowest kept mel band (29.6 Hz by default): everything the estimator reads (the spindle
  vibration) is above it, the force level below. Decimated to four times that frequency
  (125 Hz at 1 kHz), so 8 ms resolution.
* **Noise** :math:`\\sigma`: the robust standard deviation of the trace's changes over its
  correlation length (``1.4826 * MAD / sqrt(2)`` of differences at lag ``1 / (2 f_lo)``);
  contacts and transitions are a small share of the differences, so it is the noise of the
  level in the air and in steady contact.
* **Window** :math:`W`: the model's window (512 samples = 0.512 s): the in-air level is the
  median of the trace over the window before a sample; a contact closer than one window to a
  bag's start, to another contact, or to a second touch cannot be told apart by the estimator
  either.
* **Thresholds** in units of :math:`\\sigma`, from a false-alarm probability
  :data:`FALSE_ALARM` (1 %): ``k_hi`` so that noise alone crosses it with probability
  ``FALSE_ALARM`` anywhere in the bag (about ``duration * 2 f_lo`` independent samples;
  4.3 for 20 s, 4.9 for an hour), ``k_lo`` so that it does with that probability within one
  window (3.4). A contact *core* is the trace above ``air + k_hi sigma`` for two correlation
  lengths (48 ms): a lone spike is not a contact.
* **Start**: the first sample above ``air + k_lo sigma`` within one STFT frame (256 ms)
  before the core: a light tool touches, bounces and settles over 100-200 ms before the force
  builds up; the first touch is the contact's start. Searched in the contact force seen by
  all six axes (:func:`_combined`: each axis scaled by its response to force.z over the
  cores, weighted by its noise; the lever arm puts the force in the torques, the grinding
  friction in the lateral force, and their sensor noise is independent), whose noise is
  lower than force.z's alone (0.011 against 0.017 N in the simulator).
* **End**: the core ends where the trace falls below the pre-contact air level plus half the
  lowest level held in the contact (robust to drift and hysteresis during the contact, and to
  force steps within it); the end is the last sample above the post-contact air level (median
  of the following window) plus ``k_lo sigma``.

Accuracy against the simulator's true contact times: ``test/test_contacts.py``.
"""

import dataclasses
import math

import numpy as np

from grinding_force_estimator.errors import InputError

#: Probability of a false contact (noise alone crossing the threshold) per bag, and of a
#: false early start per contact.
FALSE_ALARM = 0.01


def _model_constants(feature_config=None):
    """(lower band edge [Hz], window [s], frame [s]) of the model's features."""
    from grinding_force_estimator.estimator.features import band_edges_hz
    from grinding_force_estimator.estimator.runtime import feature_config_for
    fc = feature_config if feature_config is not None else feature_config_for('cnn_ms')
    edges = band_edges_hz(fc)[fc.kept_bands]
    return float(edges[0, 0]), fc.window / fc.sample_rate_hz, fc.frame / fc.sample_rate_hz


class LevelTrace:
    """The level traces of the six wrench axes of a stream fed in chunks (bounded memory:
    only the decimated traces, 6 floats per 8 samples at 1 kHz, are kept).

    ``sample_rate_hz`` [Hz]; ``feature_config`` the model's (its band edge; default the
    package's). :meth:`add` ``stamps_ns`` and wrench ``values`` ``[shape=(n, 6)]`` chunks
    (or ``force.z`` alone ``[shape=(n,)]``), then :meth:`finish` returns ``(stamps_ns
    [shape=(m,)], levels [shape=(m, 6)] (or (m,)))`` at ``sample_rate_hz / decimation``.
    """

    def __init__(self, sample_rate_hz, feature_config=None):
        from scipy.signal import butter
        self.f_lo, self.window_s, self.frame_s = _model_constants(feature_config)
        if not sample_rate_hz > 2.0 * self.f_lo:
            raise InputError(f'a {sample_rate_hz:g} Hz stream cannot carry the force level up '
                             f'to {self.f_lo:.1f} Hz (needs > {2 * self.f_lo:.0f} Hz)')
        self.sample_rate_hz = float(sample_rate_hz)
        self.decimation = max(1, int(sample_rate_hz // (4.0 * self.f_lo)))
        self.trace_rate_hz = self.sample_rate_hz / self.decimation
        self._sos = butter(4, self.f_lo, fs=self.sample_rate_hz, output='sos')
        self._sos_back = butter(4, self.f_lo, fs=self.trace_rate_hz, output='sos')
        self._zi = None
        self._phase = 0           # index of the next sample within the decimation period
        self._stamps, self._level = [], []

    def add(self, stamps_ns, values):
        """One chunk of samples (finite, in order)."""
        from scipy.signal import sosfilt, sosfilt_zi
        x = np.asarray(values, dtype=np.float64)
        if x.shape[0] == 0:
            return
        if self._zi is None:
            zi = sosfilt_zi(self._sos)
            self._zi = zi[..., None] * x[0] if x.ndim == 2 else zi * x[0]
        y, self._zi = sosfilt(self._sos, x, axis=0, zi=self._zi)
        take = np.arange((-self._phase) % self.decimation, x.shape[0], self.decimation)
        self._phase = (self._phase + x.shape[0]) % self.decimation
        self._stamps.append(np.asarray(stamps_ns, dtype=np.int64)[take])
        self._level.append(y[take])

    def finish(self):
        """``(stamps_ns, level)`` of the whole stream (the backward pass removes the lag)."""
        from scipy.signal import sosfilt, sosfilt_zi
        if not self._level:
            return np.empty(0, np.int64), np.empty(0)
        level = np.concatenate(self._level)
        rev = level[::-1]
        zi = sosfilt_zi(self._sos_back)
        zi = zi[..., None] * rev[0] if rev.ndim == 2 else zi * rev[0]
        back = sosfilt(self._sos_back, rev, axis=0, zi=zi)[0][::-1]
        return np.concatenate(self._stamps), np.ascontiguousarray(back)


@dataclasses.dataclass
class Contact:
    """One detected contact: ``start_ns``/``end_ns`` (first and last sample in contact [ns]),
    ``level_n`` (median force over it relative to the air before it [N]), ``air_before_n``/
    ``air_after_n`` (in-air levels [N]), ``complete`` (False when the bag ends in contact)."""

    start_ns: int
    end_ns: int
    level_n: float
    air_before_n: float
    air_after_n: float
    complete: bool = True

    @property
    def duration_s(self):
        return (self.end_ns - self.start_ns) / 1e9


@dataclasses.dataclass
class Detection:
    """The result of :func:`detect`: ``contacts``, the noise ``sigma_n`` [N], the thresholds
    ``k_hi``/``k_lo`` [sigma], and the ``trace`` (stamps, level) it was found in."""

    contacts: list
    sigma_n: float
    k_hi: float
    k_lo: float
    trace: tuple


def noise_sigma(level, lag):
    """Robust noise of a level trace [N]: 1.4826 MAD of its differences at ``lag`` / sqrt 2."""
    d = level[lag:] - level[:-lag]
    if d.size < 2:
        return float('nan')
    return 1.4826 * float(np.median(np.abs(d - np.median(d)))) / math.sqrt(2.0)


def _medians(x, w):
    """``(before, ahead)``: the median of the ``w`` samples before each index
    (``x[i - w:i]``, fewer at the start; ``before[0] = x[0]``) and of the ``w`` samples from
    it on (``x[i:i + w]``, fewer at the end); ``w`` odd (scipy's median filter takes the
    middle element, which for an odd count is numpy's median)."""
    from scipy.ndimage import median_filter
    m, h = x.size, (w - 1) // 2
    med = median_filter(x, size=w, mode='nearest')     # med[c] = median(x[c - h:c + h + 1])
    before, ahead = np.empty(m), np.empty(m)
    before[w:] = med[w - h - 1:m - h - 1]
    before[0] = x[0]
    for i in range(1, min(w, m)):
        before[i] = np.median(x[:i])
    ahead[:max(0, m - w + 1)] = med[h:m - h]
    for i in range(max(0, m - w + 1), m):
        ahead[i] = np.median(x[i:])
    return before, ahead


def _scan(L, sigma, k_hi, q, w):
    """Contact cores of the force.z trace ``L``: ``[(core, core_end, complete, air), ...]``
    (trace indices; ``air`` the level before the touch-down [N])."""
    m = L.size
    s = 2 * q
    air, ahead = _medians(L, w)
    above = L - air > k_hi * sigma
    run = np.convolve(above.astype(np.int32), np.ones(s, np.int32), 'valid') == s
    out = []
    i = w // 4
    while i < run.size:
        cand = np.flatnonzero(run[i:])
        if cand.size == 0:
            break
        core = i + int(cand[0])
        j0 = core + s
        if j0 >= m:
            break
        a = float(air[core])
        held = np.empty(m - j0)        # median of the window ending at j, inside the core
        for j in range(j0, min(m, core + w)):
            held[j - j0] = np.median(L[core:j + 1])
        if core + w < m:
            held[core + w - j0:] = ahead[core + 1:m - w + 1]
        # the core ends below the air before it plus half the lowest level held in it
        thr = a + np.maximum(k_hi * sigma, (np.minimum.accumulate(held) - a) / 2.0)
        below = np.flatnonzero(L[j0:] < thr)
        complete = below.size > 0
        core_end = j0 + int(below[0]) if complete else m - 1
        out.append((core, core_end, complete))
        i = core_end + w // 2 + w // 4
    return out


def _combined(levels, cores, q):
    """The contact force seen in all six axes: ``(trace [N of force.z], noise [N])``, or
    None. Each axis relative to its in-air median is regressed on force.z over the cores (its
    response: 1 for force.z, the lever arm for the torques, the friction for the lateral
    force); the noise-weighted sum of the axes scaled by their responses estimates force.z
    with the axes' independent noise averaged down."""
    m = levels.shape[0]
    inside = np.zeros(m, bool)
    for core, core_end, _ in cores:
        inside[core:core_end + 1] = True
    if inside.all() or not inside.any():
        return None
    x = levels - np.median(levels[~inside], axis=0)
    z = x[inside, 2]
    den = float(z @ z)
    if den <= 0:
        return None
    resp = (x[inside].T @ z) / den
    sig = np.array([noise_sigma(levels[:, k], q) for k in range(levels.shape[1])])
    use = np.isfinite(sig) & (sig > 0) & np.isfinite(resp)
    if not use[2]:
        return None
    wgt = np.where(use, resp / np.where(use, sig, 1.0) ** 2, 0.0)
    c = (x @ wgt) / float(wgt @ resp)
    return c, noise_sigma(c, q)


def detect(stamps_ns, levels, trace_rate_hz, f_lo, window_s, frame_s,
           false_alarm=FALSE_ALARM):
    """Contacts in level traces (:class:`LevelTrace`); see the module docstring.

    ``stamps_ns`` int64 ``[shape=(m,)]`` and ``levels`` [N] ``[shape=(m, 6)]`` (or force.z
    ``[shape=(m,)]``) at ``trace_rate_hz`` [Hz]; ``f_lo`` [Hz], ``window_s``/``frame_s``
    [s]: the model's band edge, window and frame. The cores are found in force.z; the starts
    and ends are refined in the combined trace of all axes (:func:`_combined`) when there are
    six. Returns a :class:`Detection`.
    """
    from scipy.stats import norm
    levels = np.asarray(levels, dtype=np.float64)
    L = levels[:, 2] if levels.ndim == 2 else levels
    m = L.size
    q = max(1, int(math.ceil(trace_rate_hz / (2.0 * f_lo))))       # correlation length
    w = max(2 * q, int(round(window_s * trace_rate_hz))) | 1        # one model window, odd
    hb = max(q, int(round(frame_s * trace_rate_hz)))                # one STFT frame
    duration = m / trace_rate_hz
    k_hi = float(norm.isf(false_alarm / max(duration * 2.0 * f_lo, 1.0)))
    k_lo = float(norm.isf(false_alarm / max(window_s * 2.0 * f_lo, 1.0)))
    sigma = noise_sigma(L, q)
    if m < w // 4 + 2 * q or not np.isfinite(sigma) or sigma <= 0:
        return Detection([], sigma, k_hi, k_lo, (stamps_ns, L))
    cores = _scan(L, sigma, k_hi, q, w)
    fine, fsig = L, sigma
    if levels.ndim == 2 and cores:
        comb = _combined(levels, cores, q)
        if comb is not None and np.isfinite(comb[1]) and 0 < comb[1] < sigma:
            fine, fsig = comb
    air_f, _ = _medians(fine, w)
    air_z, _ = _medians(L, w)
    contacts = []
    for core, core_end, complete in cores:
        lo = max(0, core - hb)
        a = float(air_f[lo])            # the air before the touch-down (not its bounce)
        first = np.flatnonzero(fine[lo:core + 1] > a + k_lo * fsig)
        start = lo + int(first[0]) if first.size else core
        # the end in force.z: the force falls smoothly to the air (no faint touch to find),
        # while the retract's motion loads the other axes
        tail = L[core_end + w // 4:core_end + w]
        post = float(np.median(tail)) if tail.size else float(L[-1])
        last = np.flatnonzero(L[core_end:core_end + w] > post + k_lo * sigma)
        end = min(core_end + (int(last[-1]) if last.size else 0), m - 1)
        a_z = float(air_z[lo])
        contacts.append(Contact(int(stamps_ns[start]), int(stamps_ns[end]),
                                float(np.median(L[start:end + 1])) - a_z, a_z, post,
                                complete))
    return Detection(contacts, sigma, k_hi, k_lo, (stamps_ns, L))


def detect_signal(stamps_ns, values, sample_rate_hz, feature_config=None,
                  false_alarm=FALSE_ALARM):
    """:func:`detect` on a whole signal: stamps [ns] and the wrench ``values``
    ``[shape=(n, 6)]`` (or force.z ``[shape=(n,)]``) [N, N m] at ``sample_rate_hz``."""
    tr = LevelTrace(sample_rate_hz, feature_config)
    tr.add(stamps_ns, values)
    st, lv = tr.finish()
    return detect(st, lv, tr.trace_rate_hz, tr.f_lo, tr.window_s, tr.frame_s, false_alarm)
