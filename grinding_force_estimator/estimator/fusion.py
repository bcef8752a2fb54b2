"""The fused estimator: accurate low-pass force with a bias learned from the drift-free MS model.

The wrist sensor's low-passed force ``y_lp`` [N] is accurate but carries the sensor's drift,
hysteresis and offset error ``b`` (slow); the MS model's estimate ``y_ms`` [N] is drift-free but
noisier, lags (512 ms window, spindle inertia) and is off by a per-trial error of its own
(friction, supply, motor heating: about 0.1-0.3 N). A scalar Kalman filter with a random-walk
bias state learns the raw bias ``b_raw`` from ``z = y_lp - y_ms`` while the contact is
steady:

    predict:  P += q
    update:   K = P / (P + r);  b_raw += K (z - b_raw);  P *= 1 - K   (only when the gate is open)

``r`` is the MS model's error variance and ``q`` is chosen so that the steady-state gain
corresponds to ``bias_tau_s``; ``P`` starts at ``initial_sigma_n ** 2``.

**Gate.** Learning needs the MS estimate to say contact (``y_ms >= contact_threshold_n``, or
above the in-air level recorded by :meth:`BiasObserver.tare` plus ``air_margin_n``), the MS
estimate within the trained force range, a steady force (the 5 Hz low-pass and a slower
0.5 Hz low-pass of the wrist force differ by less than ``steady_band_n``) and a plausible
disagreement (``|z - b_raw| <= max_deviation_n``: a sensor error, not a pulling force or a
signal the frequency cannot explain; the node's ``plausibility_n``). These conditions
must hold for ``settle_samples`` consecutive samples before the first learning (after start,
:meth:`BiasObserver.reset` or a tare), and those ``settle_samples`` values of ``z`` are then
applied as one averaged (batch) update: a single MS excursion at a touch-down or in the first
steady samples can no longer set the bias on its own (with the prior of 3 N against
``ms_sigma_n`` 0.3 N the first sample alone would get a gain of about 1). Once learned, the
gain is small and later openings learn from their first sample.

**In-air learning** (``air_learning_max_n``, for MS models trained with in-air windows, which
read about 0 N in the air): an MS estimate at most ``air_learning_max_n`` also opens the gate
(steadiness still required; the force range does not apply): ``y_lp - y_ms`` is the sensor's
offset in the air as well, and an offset present before the first contact is learned before
it (a network trained on contact windows only reads about 1 N in the air and must not).

**Offset detection.** The output is ``y_lp - bias`` with the *applied* bias
``bias = b_ref + w * (b_raw - b_ref)``, ``b_ref`` the trusted zero (0, or the reading at the
last :meth:`BiasObserver.tare`) and ``w`` the weight of an offset *decision* with hysteresis
(``d = offset_deadband_n``): the decision switches on when the learned deviation
``|b_raw - b_ref|`` reaches ``2 d`` and off again only when it falls below ``d``. A deviation
below ``d`` is taken for the MS model's own per-trial error and not applied (the output stays
the tare-accurate low-pass), one above ``2 d`` is an offset and applied in full; in between
the previous decision holds. The decision changes only while learning (the gate closes during
force transients), the first one (at the first, settled update) takes effect at once, and a
later change of the decision is faded in or out over ``offset_fade_s`` (no jump of the
estimate). Why a decision and not a graded ramp: the MS model's per-trial error depends on
the force level (e.g. +0.45 N at 1.5 N and +0.95 N at 4 N in one trial), so in a trial with
force steps the raw bias wanders between the levels' errors after every step; a ramp
``clip(|dev| / d - 1, 0, 1) dev`` between ``d`` and ``2 d`` passed that wander on amplified
(slope up to 3), and the estimate kept moving for seconds after each step (a slower step
response than the low-pass's). With the decision the applied bias is either the trusted zero
or the raw bias, never a steep function of it. ``d = 0`` applies the raw bias always.
:func:`offset_deadband_from_validation` derives ``d`` from the MS model's validation RMSE.

:meth:`BiasObserver.tare` (the node's ``~/tare`` service; call it with the tool in the air and
the spindle running) sets the bias so that the current low-passed reading is zero force, as an
F/T driver's tare does, and records the MS model's in-air output: a network trained on contact
windows only need not read zero in the air, and its in-air level is what "no contact" means.

The fusion state is pure Python floats so that the online stream and the batch path run the
same arithmetic (tested equal).
"""

import dataclasses
import math

from grinding_force_estimator.errors import ConfigError

#: Offset deadband = this many times the MS model's validation RMSE [N] (see
#: :func:`offset_deadband_from_validation`).
DEADBAND_PER_VAL_RMSE = 4.0
#: The same for an MS model trained with the spectral shift on data covering the force range
#: (``training.LAW``; ``meta['training']['shift_bands'] > 0``). Its validation RMSE (0.34 N on
#: the calibration data) is mostly per-trial bias (the friction spread over 0.4-7.5 N: bias rms
#: 0.85x the RMSE, against 0.2-0.3x for a model of the five Data1 levels), so 4x put the
#: decision at 2.7 N and left a 2 N offset uncorrected (fused RMSE in b) 1.93 N, 13 Data2
#: trials; with 2: 0.32 N, switched on at 1.34 N, twice the largest per-trial bias measured,
#: 0.68 N). For the Data1 model 2 was worse in d) (0.173 against 0.110 N: the XY motion's MS
#: error, which its validation does not show, then passed as an offset).
DEADBAND_PER_VAL_RMSE_SHIFTED = 2.0


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Settings of the bias observer (stored in the fused model file)."""

    lpf_cutoff_hz: float = 5.0        #: conventional low-pass of the wrist force [Hz]
    slow_cutoff_hz: float = 0.5       #: slower low-pass for the steadiness gate [Hz]
    bias_tau_s: float = 4.0           #: time constant of the converged bias observer [s]
    ms_sigma_n: float = 0.3           #: MS model error standard deviation [N]
    initial_sigma_n: float = 3.0      #: prior standard deviation of the bias [N]
    contact_threshold_n: float = 0.5  #: learn only above this MS estimate [N]
    steady_band_n: float = 0.3        #: learn only while |lp5 - lp0.5| is below this [N]
    air_margin_n: float = 0.3         #: contact = MS estimate above its tared in-air level + this
    force_min_n: float = -math.inf    #: trained force range (MS estimates outside: no learning)
    force_max_n: float = math.inf
    sample_rate_hz: float = 1000.0    #: [Hz]
    #: consecutive gate-open samples before learning; they form one averaged update [samples]
    settle_samples: int = 1
    #: learned deviations from the trusted zero below this are not applied, above 2x in full [N]
    offset_deadband_n: float = 0.0
    #: also learn while the MS estimate is at most this (in the air; -inf: never) [N]
    air_learning_max_n: float = -math.inf
    #: a change of the offset decision (after the first) fades in/out over this time [s]:
    #: about the 5 Hz low-pass's own settling time (6 time constants, 6 / (2 pi 5 Hz) = 0.19
    #: s), so the estimate moves no faster than after a real force step of the same size
    offset_fade_s: float = 0.2

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or v != v:
                raise ConfigError(f'FusionConfig.{f.name}={v!r}: must be a number')
        for name in ('lpf_cutoff_hz', 'slow_cutoff_hz', 'bias_tau_s', 'ms_sigma_n',
                     'initial_sigma_n', 'steady_band_n', 'sample_rate_hz'):
            if not getattr(self, name) > 0 or math.isinf(getattr(self, name)):
                raise ConfigError(f'FusionConfig.{name}={getattr(self, name)!r}: must be a '
                                  'finite number > 0')
        if self.lpf_cutoff_hz >= self.sample_rate_hz / 2:
            raise ConfigError(f'FusionConfig.lpf_cutoff_hz={self.lpf_cutoff_hz!r}: must be '
                              'below Nyquist')
        if self.force_min_n >= self.force_max_n:
            raise ConfigError(f'FusionConfig force range [{self.force_min_n}, '
                              f'{self.force_max_n}] is empty')
        s = self.settle_samples
        if s != int(s) or not 1 <= s <= 10 * self.sample_rate_hz:
            raise ConfigError(f'FusionConfig.settle_samples={s!r}: must be an integer in '
                              f'[1, {10 * self.sample_rate_hz:g}] (at most 10 s)')
        object.__setattr__(self, 'settle_samples', int(s))
        d = self.offset_deadband_n
        if not 0 <= d < math.inf:
            raise ConfigError(f'FusionConfig.offset_deadband_n={d!r}: must be a finite '
                              'number >= 0')
        if not 0 <= self.offset_fade_s < math.inf:
            raise ConfigError(f'FusionConfig.offset_fade_s={self.offset_fade_s!r}: must be a '
                              'finite number >= 0')

    def to_dict(self):
        """JSON-serialisable dict (infinite bounds become None)."""
        d = dataclasses.asdict(self)
        for k in ('force_min_n', 'force_max_n', 'air_learning_max_n'):
            if math.isinf(d[k]):
                d[k] = None
        return d

    @classmethod
    def from_dict(cls, data):
        """Inverse of :meth:`to_dict`; unknown keys raise :class:`ConfigError`."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f'unknown fusion config keys {unknown}')
        data = dict(data)
        if data.get('force_min_n') is None:
            data['force_min_n'] = -math.inf
        if data.get('force_max_n') is None:
            data['force_max_n'] = math.inf
        if data.get('air_learning_max_n', 0.0) is None:
            data['air_learning_max_n'] = -math.inf
        return cls(**data)


def offset_deadband_from_validation(val_rmse_n, factor=DEADBAND_PER_VAL_RMSE):
    """Offset deadband [N] for an MS model of validation RMSE ``val_rmse_n`` [N].

    The learned bias averages the MS error over a few seconds; if that error were entirely a
    per-trial constant, its size would be the MS RMSE. ``factor`` (4) times the validation
    RMSE bounds it with room for conditions the validation trials do not show (a false offset
    at 4 sigma of a normal per-trial error is rare), while a 2 N offset is still detected
    (full correction above ``2 d``, about 1.1 N for the Data1 CNN+MS). None or a non-positive
    RMSE gives 0 (no deadband).
    """
    if val_rmse_n is None:
        return 0.0
    v = float(val_rmse_n)
    if not math.isfinite(v) or v <= 0:
        return 0.0
    return factor * v


class BiasObserver:
    """The scalar Kalman filter of the module docstring; one :meth:`update` per sample."""

    #: Reasons the gate is closed (reported by :attr:`state`).
    STATES = ('learning', 'warming_up', 'no_contact', 'out_of_range', 'unsteady', 'settling',
              'implausible')

    def __init__(self, config=FusionConfig(), initial_bias_n=0.0, max_deviation_n=math.inf):
        #: the gate also needs ``|y_lp - y_ms - raw_bias| <= max_deviation_n`` [N]: a larger
        #: disagreement is no sensor error the observer may learn (the pipeline's
        #: plausibility bound, :attr:`PipelineConfig.plausibility_n`)
        self.max_deviation_n = float(max_deviation_n)
        self.config = config
        # steady-state gain of a random-walk KF: K ~ sqrt(q / r) for small K
        k_inf = 1.0 / (config.bias_tau_s * config.sample_rate_hz)
        self._r = config.ms_sigma_n ** 2
        self._q = self._r * k_inf ** 2 / (1.0 - k_inf)
        self.reset(initial_bias_n)

    def reset(self, bias_n=0.0, sigma_n=None):
        """Trust ``bias_n`` [N] as the zero (raw and applied bias, the deadband's reference),
        with standard deviation ``sigma_n`` [N] (default: the prior)."""
        self.raw_bias = float(bias_n)
        #: the trusted zero the deadband is measured from [N] (initial bias or last tare)
        self.reference_bias = float(bias_n)
        s = self.config.initial_sigma_n if sigma_n is None else float(sigma_n)
        self.p = s * s
        self.state = 'warming_up'
        self._run = 0           # consecutive gate-open samples
        self._z_sum = 0.0       # sum of z over the current opening's settling samples
        self.learned = False    # True after the first (settled, averaged) update
        #: the offset decision (module docstring): True = the raw bias is an offset
        self.offset_detected = False
        self._w = 0.0           # weight of the raw bias in the applied one (fades to the decision)
        if not hasattr(self, 'air_level_n'):
            #: MS estimate in the air recorded by :meth:`tare` [N] (None: not tared)
            self.air_level_n = None

    def restart(self):
        """Warm up again (e.g. after an input gap) keeping everything learned."""
        self._run = 0
        self._z_sum = 0.0
        self.state = 'warming_up'

    def tare(self, y_lp, y_ms=None):
        """Zero force now (tool in the air): bias = the low-passed reading ``y_lp`` [N].

        ``y_ms``: the MS estimate at this moment [N], recorded as the in-air level (None keeps
        the previous one). The bias is then trusted as a measurement of the MS model's
        accuracy (standard deviation ``ms_sigma_n``).
        """
        self.reset(float(y_lp), self.config.ms_sigma_n)
        if y_ms is not None:
            self.air_level_n = float(y_ms)

    @property
    def bias(self):
        """The applied bias [N]: the raw bias weighted by the offset decision (module
        docstring)."""
        if self.config.offset_deadband_n <= 0.0:
            return self.raw_bias
        if self._w <= 0.0:
            return self.reference_bias
        if self._w >= 1.0:
            return self.raw_bias
        return self.reference_bias + self._w * (self.raw_bias - self.reference_bias)

    def _decide(self, first):
        """The offset decision with hysteresis after a learning step; ``first``: the first
        update (the decision takes effect at once)."""
        d = self.config.offset_deadband_n
        dev = abs(self.raw_bias - self.reference_bias)
        if not self.offset_detected and dev >= 2.0 * d:
            self.offset_detected = True
        elif self.offset_detected and dev < d:
            self.offset_detected = False
        if first:
            self._w = 1.0 if self.offset_detected else 0.0

    def _fade(self):
        """One sample of fading the applied weight towards the decision."""
        target = 1.0 if self.offset_detected else 0.0
        if self._w == target:
            return
        c = self.config
        step = 1.0 if c.offset_fade_s <= 0.0 else 1.0 / (c.offset_fade_s * c.sample_rate_hz)
        self._w = min(target, self._w + step) if target > self._w else max(target,
                                                                            self._w - step)

    @property
    def contact_threshold_n(self):
        """The MS estimate [N] above which the tool is taken to be in contact."""
        c = self.config
        if self.air_level_n is None:
            return c.contact_threshold_n
        return max(c.contact_threshold_n, self.air_level_n + c.air_margin_n)

    @property
    def sigma_n(self):
        """Standard deviation of the raw bias estimate [N]."""
        return math.sqrt(self.p)

    def update(self, y_lp, y_slow, y_ms):
        """One sample: low-passed force, slow low-pass, MS estimate (None in warm-up) [N]."""
        c = self.config
        self.p += self._q
        if y_ms is None:
            self.state = 'warming_up'
        elif y_ms < self.contact_threshold_n and not y_ms <= c.air_learning_max_n:
            self.state = 'no_contact'
        elif not (c.force_min_n <= y_ms <= c.force_max_n or y_ms <= c.air_learning_max_n):
            self.state = 'out_of_range'
        elif abs(y_lp - y_slow) > c.steady_band_n:
            self.state = 'unsteady'
        elif abs(y_lp - y_ms - self.raw_bias) > self.max_deviation_n:
            self.state = 'implausible'
        else:
            z = y_lp - y_ms
            self._run += 1
            n = c.settle_samples
            if not self.learned and self._run < n:
                self._z_sum += z
                self.state = 'settling'
            else:
                first = not self.learned
                if first:               # the settling samples as one batch of n measurements
                    n_eff, z = n, (self._z_sum + z) / n
                    self._z_sum = 0.0
                    self.learned = True
                else:
                    n_eff = 1
                self.state = 'learning'
                k = self.p * n_eff / (self.p * n_eff + self._r)
                self.raw_bias += k * (z - self.raw_bias)
                self.p *= 1.0 - k
                self._decide(first)
            self._fade()
            return y_lp - self.bias
        self._run = 0
        self._z_sum = 0.0
        self._fade()
        return y_lp - self.bias


#: Tuned fused settings (Data1 training/validation split only, the validation trials also
#: shifted by +-2 N in software; docs/reproduction.md): a wider steadiness band lets the bias
#: start learning before the contact phase at high forces; a short settling keeps one
#: sample's MS excursion from setting the bias.
TUNED_STEADY_BAND_N = 0.45
TUNED_SETTLE_SAMPLES = 20
#: In-air learning of an MS model trained with in-air windows (``training.air_windows``): its
#: estimate at most this means "in the air" [N], where it is as trained as in contact.
AIR_LEARNING_MAX_N = 0.2


def config_from_training(training, sample_rate_hz=1000.0, **overrides):
    """The :class:`FusionConfig` for an MS model from its ``meta['training']`` facts.

    Force range: ``label_min_n`` .. ``label_max_n`` (unbounded where missing); offset
    deadband: :func:`offset_deadband_from_validation` of ``val_rmse`` (factor
    :data:`DEADBAND_PER_VAL_RMSE_SHIFTED` for a model trained with ``shift_bands``);
    steadiness band and settling: :data:`TUNED_STEADY_BAND_N`, :data:`TUNED_SETTLE_SAMPLES`;
    a model trained with in-air windows (``air_windows`` true) also learns in the air
    (``air_learning_max_n`` = :data:`AIR_LEARNING_MAX_N`): it reads about 0 N there, so
    ``y_lp - y_ms`` is the sensor's offset as well as in contact. ``overrides``: any other
    :class:`FusionConfig` field (e.g. ``contact_threshold_n``).
    """
    training = training if isinstance(training, dict) else {}

    def num(key, default):
        v = training.get(key)
        ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        return float(v) if ok else default

    kw = dict(sample_rate_hz=sample_rate_hz, steady_band_n=TUNED_STEADY_BAND_N,
              settle_samples=TUNED_SETTLE_SAMPLES,
              offset_deadband_n=offset_deadband_from_validation(
                  num('val_rmse', None), DEADBAND_PER_VAL_RMSE_SHIFTED
                  if num('shift_bands', 0.0) > 0 else DEADBAND_PER_VAL_RMSE),
              force_min_n=num('label_min_n', -math.inf),
              force_max_n=num('label_max_n', math.inf),
              air_learning_max_n=AIR_LEARNING_MAX_N if training.get('air_windows') is True
              else -math.inf)
    kw.update(overrides)
    return FusionConfig(**kw)
