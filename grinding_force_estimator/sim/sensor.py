"""An honest strain-gauge force/torque sensor error model (pure numpy/scipy).

:class:`FTSensorModel` turns the true wrench at the sensor (force x y z, torque x y z
[N, Nm], a pressing force is positive force.z) into what a real 1 kHz strain-gauge sensor
reports. Errors, per sample (``t`` = time since the first sample the model saw [s]):

force.z (the pressing axis) only:

* Hysteresis: a Prandtl-Ishlinskii model, a weighted sum of play (backlash) operators with radii
  ``hysteresis_radii_n`` and equal weights scaled so that ``sum(w_i r_i)`` is
  ``hysteresis_residual_n`` times a per-trial scale (lognormal, mean 1, relative spread
  ``hysteresis_spread``). The error term is ``sum_i w_i (play_i(f_lp) - f_0)`` with ``f_0`` the
  relaxed load the plays started from: exactly the residual after 0 -> 100 N -> 0 (any peak >=
  2 max(r_i)), no accumulation under repeated pushes. The sensor is calibrated on its
  small-signal branch: while every play is stuck (loads within the smallest radius, 15 N by
  default, i.e. all grinding forces after a tare at rest) the slope is exactly 1; on the
  large-signal branches it is ``1 + sum(w)`` (1.14 by default: 100 N reads about 110 N).
  (The alternative normalisation, large-signal slope 1, would read every small grinding force
  ``sum(w)`` low, which no calibrated sensor does.) It acts on ``f_lp``, a first-order low-pass
  (``hysteresis_lowpass_hz``)
  of force.z; the vibration ``f - f_lp`` passes through unchanged, so stuck plays do not damp
  the AC gain (a 200 Hz vibration keeps its amplitude to well under 1 %).
* Hysteresis under the grinding load: a second set of plays with small radii
  ``load_hysteresis_radii_n`` (0.5-2 N) and ``sum(w_i r_i) = load_hysteresis_residual_n``
  (scaled like the large plays; 0 = off): every contact moves them, so the zero after a
  contact and the slope within one differ from the tare's (what the large plays, stuck at
  grinding loads, cannot do).
* Thermal drift with load: ``thermal_n_per_n * f`` reached through a first-order lag
  ``thermal_tau_s`` (the bridge heats under load and cools in the air; 0.15 N/N with 60 s gives
  0.3-1 N after a minute at 2-6 N).
* Creep: first order (``creep_tau_s``); under a constant load F the reading creeps by
  ``creep_fraction * F`` after 30 min (0.1 % of full scale at full-scale load).
* Warm-up drift ``A (1 - exp(-t / warmup_tau_s))``; ``A`` drawn per trial in
  ``+-warmup_amplitude_n`` (``randomise=False``: ``A = warmup_amplitude_n``).
* Slow random walk: an Ornstein-Uhlenbeck process, stationary rms ``random_walk_sigma_n``,
  correlation time ``random_walk_tau_s``.
* Linear drift ``drift_rate_n_per_s * t``; software offset ``offset_n`` (Data2); the tare
  weight ``tare_weight_n`` (Data3): a weight present when :meth:`FTSensorModel.tare` zeroes the
  sensor, so that every later reading is low by exactly that much. A physical tare mass is
  part of the true load instead (:func:`tare_mass_load`): the plays, creep and thermal state
  see it hang and come off.

every axis:

* Gain error: per axis ``1 + g``, ``g`` drawn per trial in ``+-gain_error``
  (``randomise=False``: ``g = gain_error`` on every axis).
* White noise (rms ``noise_n``) and quantisation (step ``quantisation_n``) of the reading; the
  torque axes use ``noise_n * torque_scale_m`` [Nm] and ``quantisation_n * torque_scale_m``.
* Saturation of the force axes at ``+-full_scale_n``.

Reading: ``quantise(gain * (true + hysteresis + creep + thermal) + drifts + noise - tare_bias)
+ offset``,
then clipped. The filters (low-pass, creep, random walk) assume the nominal 1 ms sample period;
the warm-up and linear drift use the stamps.

:meth:`FTSensorModel.measure_series` is vectorised (the play operators through an exact
associative scan of clamp maps, the filters through ``scipy.signal.lfilter`` with carried state)
and gives bit-for-bit the same result as calling :meth:`FTSensorModel.measure` once per sample,
for any split of a series into calls. The random streams are seeded per model (``seed``).
"""

import dataclasses
import math

import numpy as np
from scipy.signal import lfilter

from grinding_force_estimator.errors import ConfigError, InputError

SAMPLE_PERIOD_S = 1e-3
"""The nominal sample period the filters assume [s] (1 kHz)."""

_CREEP_REFERENCE_S = 1800.0   # creep_fraction is the creep reached after this long [s]


@dataclasses.dataclass(frozen=True)
class SensorParams:
    """Parameters of :class:`FTSensorModel`. Frozen and validated on construction.

    Forces [N], times [s]. ``randomise=True`` draws the per-trial quantities (hysteresis scale,
    gain errors, warm-up amplitude) from the model's seed; ``False`` uses the nominal values
    given here, deterministically (the noise processes stay seeded random; set ``noise_n``,
    ``random_walk_sigma_n`` to 0 to silence them).
    """

    hysteresis_residual_n: float = 4.31
    """Residual after 0 -> 100 N -> 0 [N] (paper: mean 4.31 N, variance 1.54 N^2)."""
    hysteresis_spread: float = math.sqrt(1.54) / 4.31
    """Relative standard deviation of the per-trial hysteresis scale (lognormal, mean 1):
    residual variance ``(4.31 * 0.288)^2 = 1.54 N^2`` across trials."""
    hysteresis_radii_n: tuple = (15.0, 30.0, 45.0)
    """Radii of the play operators [N], strictly increasing, positive."""
    hysteresis_lowpass_hz: float = 5.0
    """Cut-off of the first-order low-pass whose output the hysteresis acts on [Hz]."""
    creep_fraction: float = 1e-3
    """Creep after 30 min under a constant load, as a fraction of that load."""
    creep_tau_s: float = 600.0
    """Time constant of the first-order creep [s]."""
    full_scale_n: float = 200.0
    """Force full scale [N]; the force axes saturate there."""
    warmup_amplitude_n: float = 0.5
    """Bound of the warm-up drift amplitude ``A`` [N] (``|A| <= 0.5 N`` by default)."""
    warmup_tau_s: float = 900.0
    random_walk_sigma_n: float = 0.05
    random_walk_tau_s: float = 120.0
    noise_n: float = 0.05
    """White-noise rms on each force axis [N]."""
    quantisation_n: float = 1.0 / 16.0
    """Quantisation step of the force axes [N]; 0 disables quantisation."""
    torque_scale_m: float = 0.01
    """Torque noise and quantisation are the force ones times this [m]."""
    gain_error: float = 0.005
    """Bound of the per-axis relative gain error (``randomise=False``: the gain error itself)."""
    offset_n: float = 0.0
    """Software offset added to force.z [N] (Data2)."""
    drift_rate_n_per_s: float = 0.0
    """Slow linear ramp added to force.z [N/s]."""
    tare_weight_n: float = 0.0
    """Weight present at tare time [N] (Data3): afterwards force.z reads low by this much."""
    load_hysteresis_residual_n: float = 0.0
    """Residual of the small plays after a load beyond 2x their largest radius [N] (0: off)."""
    load_hysteresis_radii_n: tuple = (0.5, 1.0, 2.0)
    """Radii of the small plays that grinding loads move [N], strictly increasing."""
    thermal_n_per_n: float = 0.0
    """Thermal drift with load: reading error per newton of load, settled [N/N] (0: off)."""
    thermal_tau_s: float = 60.0
    """Time constant of the thermal drift with load [s]."""
    randomise: bool = True

    def __post_init__(self):
        def bad(name, value, why):
            raise ConfigError(f'SensorParams.{name}={value!r}: {why}')

        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == 'randomise':
                if not isinstance(value, bool):
                    bad(f.name, value, 'must be a bool')
            elif f.name in ('hysteresis_radii_n', 'load_hysteresis_radii_n'):
                continue
            elif isinstance(value, bool) or not isinstance(value, (int, float)):
                bad(f.name, value, 'must be a real number')
            elif not math.isfinite(value):
                bad(f.name, value, 'must be finite')
        for name in ('load_hysteresis_radii_n', 'hysteresis_radii_n'):
            radii = getattr(self, name)
            if isinstance(radii, list):     # e.g. from JSON metadata
                radii = tuple(radii)
                object.__setattr__(self, name, radii)
            if (not isinstance(radii, tuple) or len(radii) == 0
                    or not all(isinstance(r, (int, float)) and not isinstance(r, bool)
                               and math.isfinite(r) and r > 0 for r in radii)
                    or any(b <= a for a, b in zip(radii, radii[1:]))):
                bad(name, radii,
                    'must be a non-empty tuple of positive, strictly increasing radii [N]')
        nonneg = ('hysteresis_residual_n', 'hysteresis_spread', 'creep_fraction',
                  'random_walk_sigma_n', 'noise_n', 'quantisation_n',
                  'load_hysteresis_residual_n')
        for name in nonneg:
            if getattr(self, name) < 0:
                bad(name, getattr(self, name), 'must be >= 0')
        positive = ('creep_tau_s', 'full_scale_n', 'warmup_tau_s', 'random_walk_tau_s',
                    'torque_scale_m', 'thermal_tau_s')
        for name in positive:
            if getattr(self, name) <= 0:
                bad(name, getattr(self, name), 'must be > 0')
        if self.hysteresis_spread > 1.0:
            bad('hysteresis_spread', self.hysteresis_spread, 'must be <= 1 (relative std)')
        if not 0 < self.hysteresis_lowpass_hz < 0.5 / SAMPLE_PERIOD_S:
            bad('hysteresis_lowpass_hz', self.hysteresis_lowpass_hz,
                'must be in (0, 500) Hz')
        if self.creep_fraction > 0.1:
            bad('creep_fraction', self.creep_fraction, 'must be <= 0.1')
        if abs(self.gain_error) >= 0.5:
            bad('gain_error', self.gain_error, 'must satisfy |gain_error| < 0.5')
        if abs(self.warmup_amplitude_n) > self.full_scale_n:
            bad('warmup_amplitude_n', self.warmup_amplitude_n, 'must be within full scale')
        # equal weights w with sum(w r) = residual; the nominal hysteretic slope loss sum(w)
        # must leave a monotonic sensor
        if self.hysteresis_residual_n * len(radii) / sum(radii) > 0.5:
            bad('hysteresis_residual_n', self.hysteresis_residual_n,
                f'too large for radii {radii}: sum of play weights would exceed 0.5')
        small = self.load_hysteresis_radii_n
        if self.load_hysteresis_residual_n * len(small) / sum(small) > 0.5:
            bad('load_hysteresis_residual_n', self.load_hysteresis_residual_n,
                f'too large for radii {small}: sum of play weights would exceed 0.5')
        if abs(self.thermal_n_per_n) > 0.5:
            bad('thermal_n_per_n', self.thermal_n_per_n, 'must satisfy |thermal_n_per_n| <= 0.5')

    def to_dict(self):
        """JSON-ready dict of the fields (radii as a list)."""
        d = dataclasses.asdict(self)
        d['hysteresis_radii_n'] = list(d['hysteresis_radii_n'])
        d['load_hysteresis_radii_n'] = list(d['load_hysteresis_radii_n'])
        return d

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`; unknown keys raise ConfigError."""
        if not isinstance(d, dict):
            raise ConfigError(f'SensorParams.from_dict expects a dict, got {type(d).__name__}')
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f'SensorParams: unknown fields {unknown}')
        return cls(**d)

    def play_weights(self):
        """Nominal play weights ``[shape=(len(radii),)]``, ``sum(w * r) = residual``."""
        radii = np.asarray(self.hysteresis_radii_n, dtype=np.float64)
        return np.full(radii.shape, self.hysteresis_residual_n / radii.sum())

    def play_radii_and_weights(self):
        """Every play the model runs: radii and nominal weights ``[shape=(m,)]``, the large
        plays first, then the small load plays when their residual is above 0."""
        radii = np.asarray(self.hysteresis_radii_n, dtype=np.float64)
        weights = self.play_weights()
        if self.load_hysteresis_residual_n > 0:
            small = np.asarray(self.load_hysteresis_radii_n, dtype=np.float64)
            radii = np.concatenate([radii, small])
            weights = np.concatenate([weights, np.full(
                small.shape, self.load_hysteresis_residual_n / small.sum())])
        return radii, weights


def _clamp_scan(lo, hi, y0):
    """Play-operator outputs ``y[k] = clamp(y[k-1], lo[k], hi[k])`` with ``y[-1] = y0``.

    ``lo``, ``hi`` ``[shape=(n, m)]``, ``y0`` ``[shape=(m,)]``. An inclusive Hillis-Steele scan
    of clamp maps (the composition of clamps is a clamp); min/max are exact, so the result is
    bit-identical to the sequential recursion.
    """
    lo = lo.copy()
    hi = hi.copy()
    n = lo.shape[0]
    d = 1
    while d < n:
        lo_late, hi_late = lo[d:], hi[d:]
        new_lo = np.minimum(np.maximum(lo[:-d], lo_late), hi_late)
        new_hi = np.minimum(np.maximum(hi[:-d], lo_late), hi_late)
        lo[d:] = new_lo
        hi[d:] = new_hi
        d *= 2
    return np.minimum(np.maximum(y0[None, :], lo), hi)


class FTSensorModel:
    """A stateful 1 kHz F/T sensor: true wrench in, measured wrench out.

    ``params``: :class:`SensorParams`; ``seed``: int seeding the per-trial draws and the noise
    streams. The sensor is "powered on" at the first stamp it measures (warm-up and linear drift
    start there). Its internal state (low-pass, plays, creep) starts relaxed at the first true
    wrench it sees (in :meth:`tare` or :meth:`measure`).
    """

    def __init__(self, params=SensorParams(), seed=0):
        if not isinstance(params, SensorParams):
            raise ConfigError(f'params={params!r}: expected a SensorParams')
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f'seed={seed!r}: expected a non-negative int')
        self.params = params
        self.seed = int(seed)
        trial_ss, noise_ss, walk_ss = np.random.SeedSequence(self.seed).spawn(3)
        trial_rng = np.random.default_rng(trial_ss)
        self._noise_rng = np.random.default_rng(noise_ss)
        self._walk_rng = np.random.default_rng(walk_ss)
        p = params
        if p.randomise:
            s2 = math.log1p(p.hysteresis_spread ** 2)
            self.hysteresis_scale = float(trial_rng.lognormal(-0.5 * s2, math.sqrt(s2)))
            g = abs(p.gain_error)
            self.gain = 1.0 + trial_rng.uniform(-g, g, size=6)
            a = abs(p.warmup_amplitude_n)
            self.warmup_amplitude_n = float(trial_rng.uniform(-a, a))
        else:
            self.hysteresis_scale = 1.0
            self.gain = np.full(6, 1.0 + p.gain_error)
            self.warmup_amplitude_n = float(p.warmup_amplitude_n)
        self._radii, self._weights = p.play_radii_and_weights()
        self._weights = self._weights * self.hysteresis_scale
        self._th_a = math.exp(-SAMPLE_PERIOD_S / p.thermal_tau_s)
        self._lp_a = math.exp(-2.0 * math.pi * p.hysteresis_lowpass_hz * SAMPLE_PERIOD_S)
        self._creep_a = math.exp(-SAMPLE_PERIOD_S / p.creep_tau_s)
        self._creep_k = p.creep_fraction / -math.expm1(-_CREEP_REFERENCE_S / p.creep_tau_s)
        self._walk_a = math.exp(-SAMPLE_PERIOD_S / p.random_walk_tau_s)
        self._walk_b = p.random_walk_sigma_n * math.sqrt(-math.expm1(-2 * SAMPLE_PERIOD_S
                                                                     / p.random_walk_tau_s))
        scale = np.array([1.0, 1.0, 1.0, p.torque_scale_m, p.torque_scale_m, p.torque_scale_m])
        self._noise_sigma = p.noise_n * scale
        self._quant = p.quantisation_n * scale
        self._bias = np.zeros(6)
        self._initialised = False
        self._t0_ns = None
        self._last_ns = None

    # ----- state -------------------------------------------------------------------------
    def _init_state(self, true_wrench):
        z = float(true_wrench[2])
        self._lp = z                                 # last low-passed force.z [N]
        self._plays = np.full(self._radii.shape, z)  # play operator outputs [N]
        self._play_ref = z                           # relaxed load the plays started from [N]
        self._creep = self._creep_k * z              # creep settled on the initial load [N]
        self._thermal = self.params.thermal_n_per_n * z   # thermal state, settled [N]
        self._walk = float(self._walk_rng.standard_normal()) * self.params.random_walk_sigma_n
        self._initialised = True

    def _drift_at(self, t_s):
        p = self.params
        return (self.warmup_amplitude_n * -np.expm1(-t_s / p.warmup_tau_s)
                + p.drift_rate_n_per_s * t_s)

    @staticmethod
    def _wrench(true_wrench):
        w = np.asarray(true_wrench, dtype=np.float64)
        if w.shape != (6,):
            raise InputError(f'true_wrench shape {w.shape}: expected (6,) '
                             '[force x y z N, torque x y z Nm]')
        if not np.all(np.isfinite(w)):
            raise InputError(f'true_wrench {w.tolist()} has non-finite values')
        return w

    def tare(self, true_wrench):
        """Zero the sensor on the current true wrench ``[shape=(6,)]`` [N, Nm].

        Afterwards a noise-free reading of this wrench is zero, except force.z, which reads
        ``-tare_weight_n`` (the weight present during the tare). Uses the current hysteresis,
        creep and drift state; does not advance the state or consume random numbers.
        """
        w = self._wrench(true_wrench)
        if not self._initialised:
            self._init_state(w)
        z = w[2]
        plays = np.minimum(np.maximum(self._plays, z - self._radii), z + self._radii)
        e_h = 0.0
        for i in range(len(self._radii)):
            e_h = e_h + self._weights[i] * (plays[i] - self._play_ref)
        det = w.copy()
        det[2] = z + e_h + self._creep + self._thermal
        det = det * self.gain
        t_s = 0.0 if self._t0_ns is None else (self._last_ns - self._t0_ns) * 1e-9
        det[2] += float(self._drift_at(t_s)) + self._walk
        det[2] += self.params.tare_weight_n
        self._bias = det

    def measure(self, true_wrench, stamp_ns):
        """One 1 ms sample: true wrench ``[shape=(6,)]`` [N, Nm] at ``stamp_ns`` [int ns] ->
        measured wrench ``[shape=(6,)]``. Stateful; identical to :meth:`measure_series`."""
        w = self._wrench(true_wrench)
        if isinstance(stamp_ns, bool) or not isinstance(stamp_ns, (int, np.integer)):
            raise InputError(f'stamp_ns={stamp_ns!r}: expected integer nanoseconds')
        stamp = int(stamp_ns)
        if self._last_ns is not None and stamp <= self._last_ns:
            raise InputError(f'stamps_ns[0]={stamp} not after the previous stamp '
                             f'{self._last_ns}')
        if not self._initialised:
            self._init_state(w)
        if self._t0_ns is None:
            self._t0_ns = stamp
        # the scalar twin of measure_series: the same IEEE operations in the same order
        # (lfilter's direct form II transposed is y = b0 x + a y_prev), so bit-identical
        p = self.params
        z = float(w[2])
        a = self._lp_a
        lp = (1.0 - a) * z + a * self._lp
        e_h = 0.0
        plays = self._plays
        for i in range(plays.shape[0]):
            r = float(self._radii[i])
            y = min(max(float(plays[i]), lp - r), lp + r)
            plays[i] = y
            e_h = e_h + float(self._weights[i]) * (y - self._play_ref)
        ac = self._creep_a
        creep = ((1.0 - ac) * self._creep_k) * z + ac * self._creep
        at = self._th_a
        thermal = ((1.0 - at) * p.thermal_n_per_n) * z + at * self._thermal
        aw = self._walk_a
        walk = self._walk_b * float(self._walk_rng.standard_normal(1)[0]) + aw * self._walk
        t_s = np.array([(stamp - self._t0_ns) * 1e-9])
        out = w.copy()
        out[2] = z + e_h + creep + thermal
        out = out * self.gain
        out[2] += float(self._drift_at(t_s)[0]) + walk
        out += self._noise_rng.standard_normal((1, 6))[0] * self._noise_sigma
        out -= self._bias
        if p.quantisation_n > 0:
            out = np.round(out / self._quant) * self._quant
        out[2] += p.offset_n
        fs = p.full_scale_n
        np.clip(out[:3], -fs, fs, out=out[:3])
        self._lp = lp
        self._creep = creep
        self._thermal = thermal
        self._walk = walk
        self._last_ns = stamp
        return out

    def measure_series(self, true_wrench, stamps_ns):
        """Vectorised :meth:`measure`: ``true_wrench [shape=(n, 6)]`` [N, Nm] and ``stamps_ns
        [shape=(n,)]`` (integers, strictly increasing, after any earlier stamp) ->
        ``[shape=(n, 6)]`` measured wrench. Advances the state."""
        w = np.asarray(true_wrench, dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != 6:
            raise InputError(f'true_wrench shape {w.shape}: expected (n, 6)')
        stamps = np.asarray(stamps_ns)
        if stamps.shape != (w.shape[0],):
            raise InputError(f'stamps_ns shape {stamps.shape}: expected ({w.shape[0]},)')
        n = w.shape[0]
        if n == 0:
            return np.zeros((0, 6))
        if not np.issubdtype(stamps.dtype, np.integer):
            raise InputError(f'stamps_ns dtype {stamps.dtype}: expected integer nanoseconds')
        stamps = stamps.astype(np.int64)
        if not np.all(np.isfinite(w)):
            bad = int(np.argwhere(~np.isfinite(w))[0][0])
            raise InputError(f'true_wrench row {bad} is non-finite: {w[bad].tolist()}')
        if n > 1 and np.any(np.diff(stamps) <= 0):
            bad = int(np.argmax(np.diff(stamps) <= 0))
            raise InputError(f'stamps_ns not strictly increasing at index {bad + 1}: '
                             f'{stamps[bad]} -> {stamps[bad + 1]}')
        if self._last_ns is not None and stamps[0] <= self._last_ns:
            raise InputError(f'stamps_ns[0]={stamps[0]} not after the previous stamp '
                             f'{self._last_ns}')
        if not self._initialised:
            self._init_state(w[0])
        if self._t0_ns is None:
            self._t0_ns = int(stamps[0])
        p = self.params
        z = w[:, 2]

        # low-pass copy of force.z; hysteresis acts on it, the vibration passes unchanged
        a = self._lp_a
        lp, _ = lfilter([1.0 - a], [1.0, -a], z, zi=[a * self._lp])
        plays = _clamp_scan(lp[:, None] - self._radii, lp[:, None] + self._radii, self._plays)
        e_h = np.zeros(n)
        for i in range(len(self._radii)):
            e_h = e_h + self._weights[i] * (plays[:, i] - self._play_ref)

        ac = self._creep_a
        creep, _ = lfilter([(1.0 - ac) * self._creep_k], [1.0, -ac], z, zi=[ac * self._creep])
        at = self._th_a
        thermal, _ = lfilter([(1.0 - at) * p.thermal_n_per_n], [1.0, -at], z,
                             zi=[at * self._thermal])
        aw = self._walk_a
        walk, _ = lfilter([self._walk_b], [1.0, -aw], self._walk_rng.standard_normal(n),
                          zi=[aw * self._walk])

        t_s = (stamps - self._t0_ns) * 1e-9
        out = w.copy()
        out[:, 2] = z + e_h + creep + thermal
        out = out * self.gain
        out[:, 2] += self._drift_at(t_s) + walk
        out += self._noise_rng.standard_normal((n, 6)) * self._noise_sigma
        out -= self._bias
        if p.quantisation_n > 0:
            out = np.round(out / self._quant) * self._quant
        out[:, 2] += p.offset_n
        fs = p.full_scale_n
        np.clip(out[:, :3], -fs, fs, out=out[:, :3])

        self._lp = float(lp[-1])
        self._plays = plays[-1].copy()
        self._creep = float(creep[-1])
        self._thermal = float(thermal[-1])
        self._walk = float(walk[-1])
        self._last_ns = int(stamps[-1])
        return out


def tare_mass_load(n, tare_index, mass_kg, remove_s=0.5, ramp_s=0.3, g=9.81):
    """Force.z [N] ``[shape=(n,)]`` of a mass hanging on the tool while the sensor is tared:
    ``-mass_kg * g`` (it pulls the tool down, against the pressing axis) from the start, taken
    off ``remove_s`` after sample ``tare_index`` over a ``ramp_s`` cosine ramp, 0 after. Add it
    to the true wrench (a load, not a subtraction): the plays, creep and thermal state see the
    mass come off, and as the tare took its pull for zero, later readings are high by it."""
    if not 0 <= tare_index <= n:
        raise ConfigError(f'tare_index={tare_index!r}: must be in [0, {n}]')
    if not math.isfinite(mass_kg) or mass_kg < 0:
        raise ConfigError(f'mass_kg={mass_kg!r}: must be a finite mass >= 0 [kg]')
    k = np.arange(n) * SAMPLE_PERIOD_S
    t_off = tare_index * SAMPLE_PERIOD_S + remove_s
    q = np.clip((k - t_off) / ramp_s, 0.0, 1.0) if ramp_s > 0 else (k >= t_off) * 1.0
    return -mass_kg * g * (0.5 + 0.5 * np.cos(np.pi * q))


def _push_profile(peak_n, pushes, rest_s=0.6, ramp_s=0.4, hold_s=0.1):
    """Force.z profile of alternating pushes: rest, then per push ramp to +-peak, hold, ramp
    down, rest. Returns (z [N], signs, index ranges of the last 0.3 s of each rest)."""
    dt = SAMPLE_PERIOD_S
    ramp = 0.5 - 0.5 * np.cos(np.pi * np.arange(round(ramp_s / dt)) / round(ramp_s / dt))
    rest = np.zeros(round(rest_s / dt))
    parts, windows, signs, start = [rest], [], [], rest.size
    window = round(0.3 / dt)
    for k in range(pushes):
        sign = 1.0 if k % 2 == 0 else -1.0
        push = sign * peak_n * np.concatenate(
            [ramp, np.ones(round(hold_s / dt)), ramp[::-1]])
        parts += [push, rest]
        start += push.size + rest.size
        windows.append((start - window, start))
        signs.append(sign)
    return np.concatenate(parts), np.array(signs), windows


def hysteresis_push_test(params=SensorParams(), seed=0, pushes=9, peak_n=100.0, trials=1):
    """The paper's hysteresis experiment on the bare sensor model.

    Per trial a fresh :class:`FTSensorModel` (seed ``seed + trial``) is tared at rest, then
    given ``pushes`` alternating pushes (+peak, -peak, ...; 0.4 s cosine ramps, 0.1 s hold,
    0.6 s rest). The residual of a push is the reading (mean over the last 0.3 s of the rest
    after it) times the push's sign [N]. Within one trial the model's residuals differ only by
    noise and drift; the paper's spread (variance 1.54 N^2) is reproduced *between* trials
    (``trials`` of about 50 or more), where the hysteresis scale is drawn.

    Returns a dict: ``residuals_n`` (list of ``trials`` lists of ``pushes`` floats),
    ``mean_n``, ``variance_n2`` (over all residuals, ddof=1; 0.0 for a single one),
    ``within_trial_variance_n2`` (mean of per-trial variances), ``first_residuals_n`` (one
    per trial), ``peak_n``, ``pushes``, ``trials``, ``seed``.
    """
    for name, value, lo in (('pushes', pushes, 1), ('trials', trials, 1)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
            raise ConfigError(f'{name}={value!r}: expected an int >= {lo}')
    if not isinstance(peak_n, (int, float)) or not math.isfinite(peak_n) or peak_n <= 0:
        raise ConfigError(f'peak_n={peak_n!r}: expected a positive force [N]')
    if peak_n > params.full_scale_n:
        raise ConfigError(f'peak_n={peak_n!r} exceeds full_scale_n={params.full_scale_n}')
    z, signs, windows = _push_profile(float(peak_n), int(pushes))
    true = np.zeros((z.size, 6))
    true[:, 2] = z
    stamps = np.arange(z.size, dtype=np.int64) * round(SAMPLE_PERIOD_S * 1e9)
    residuals = []
    for trial in range(int(trials)):
        sensor = FTSensorModel(params, seed=int(seed) + trial)
        sensor.tare(true[0])
        meas = sensor.measure_series(true, stamps)[:, 2]
        residuals.append([float(s * meas[a:b].mean()) for s, (a, b) in zip(signs, windows)])
    r = np.asarray(residuals)
    flat = r.ravel()
    return {
        'residuals_n': residuals,
        'first_residuals_n': r[:, 0].tolist(),
        'mean_n': float(flat.mean()),
        'variance_n2': float(flat.var(ddof=1)) if flat.size > 1 else 0.0,
        'within_trial_variance_n2': float(r.var(axis=1, ddof=1).mean()) if pushes > 1 else 0.0,
        'peak_n': float(peak_n), 'pushes': int(pushes), 'trials': int(trials),
        'seed': int(seed),
    }
