"""What the force_estimator node does with each wrench sample, as pure Python (no rclpy).

The node's callback converts a message and calls :meth:`EstimatorPipeline.step`; the offline
replay runs the same policy over a whole bag. Everything the node decides lives here:

* :class:`PipelineConfig` - every setting, with its default, range and description (the node's
  parameters, the YAML, the ``gfe replay`` options are derived from it).
* The input rules (:mod:`~estimator.input_rules`): :class:`InputGuard` (non-finite, out of
  order, gaps, jumps back, frame changes), :class:`SilenceCheck` (a stop on the arrival
  clock), :class:`RateCheck` (the rate from the stamps), :class:`SaturationCheck`.
* :class:`EstimatorPipeline` - guard + silence check (arrival clock injected) + rate check +
  saturation + :class:`~estimator.runtime.EstimatorStream` + self-diagnosis
  (:class:`~estimator.diagnosis.ValidityMonitor`) + fallback + warm-up + pass-through +
  decimation + the tare.

Each rule lives once, in its class, with a per-sample method (the node) and a vectorised one
(:class:`~estimator.batch_pipeline.BatchPipeline`, replay), tested equal.
"""

import dataclasses
import math

from grinding_force_estimator import settings
from grinding_force_estimator.estimator.diagnosis import REASONS as VALIDITY_REASONS
from grinding_force_estimator.estimator.diagnosis import ValidityConfig, ValidityMonitor
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ
from grinding_force_estimator.estimator.filters import FT_LOWPASS_HZ, LowPassFilter
from grinding_force_estimator.estimator.input_rules import NS_PER_S, InputGuard, RateCheck, \
    SaturationCheck, SilenceCheck
from grinding_force_estimator.settings import setting

WARMUP_MODES = ('lowpass', 'none')
PASSTHROUGH_MODES = ('raw', 'lowpass')
INVALID_OUTPUT_MODES = ('fallback', 'estimate', 'none')
#: Why an output is not the model's estimate: the self-diagnosis (its codes first, the same
#: indices) plus the input checks.
REASONS = VALIDITY_REASONS + ('saturated', 'rate_mismatch')


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """The estimator's settings (the force_estimator node's parameters of the same names)."""

    sample_rate_hz: float = setting(
        SAMPLE_RATE_HZ, "Expected input rate [Hz]; must equal the model's sample rate", low=1.0,
        high=100000.0, read_only=True, cli=False)
    warmup: str = setting(
        'lowpass', 'Output until the 512-sample buffer is full (after start and every reset): '
        'lowpass = the low-passed force.z minus the tare/bias, none = publish nothing',
        choices=WARMUP_MODES)
    decimation: int = setting(
        1, 'Publish every k-th output (every sample is still estimated)', low=1, high=1000)
    passthrough: str = setting(
        'lowpass', 'The five other axes: raw = copied from the input, lowpass = low-passed at '
        'lowpass_cutoff_hz', choices=PASSTHROUGH_MODES)
    lowpass_cutoff_hz: float = setting(
        FT_LOWPASS_HZ, 'Cut-off of the pass-through low-pass, and of the warm-up and fallback '
        'low-pass of window models (lpf and fused models use their own, from the model file) '
        '[Hz]',
        low=0.01, high=400.0, read_only=True)
    max_gap: float = setting(
        0.05, 'A stamp gap (or jump back) above this resets the buffer and warms up again [s]',
        low=0.001, high=10.0, read_only=True)
    max_silence: float = setting(
        0.25, 'No input for this long on the arrival clock (the stream stopped, or this node '
        'was stalled) also resets and warms up again, even if the stamps continue (a paused '
        'simulator) [s]', low=0.01, high=60.0, read_only=True)
    invalid_output: str = setting(
        'fallback', 'Output when the self-diagnosis finds the estimate invalid: fallback = the '
        'low-passed force.z minus the learned bias (fused) or the tare offset (others), '
        'estimate = the model anyway (never at a wrong input rate), none = publish nothing',
        choices=INVALID_OUTPUT_MODES)
    saturation_n: float = setting(
        1000.0, '|force x, y or z| above this is a saturated sensor: invalid, fallback [N]',
        low=0.1, high=1e6)
    rate_tolerance: float = setting(
        0.25, 'A stamp interval within this fraction of the period counts as on-rate; fewer '
        'than half of the last second on-rate is a rate mismatch', low=0.01, high=0.99,
        read_only=True)
    plausibility_n: float = setting(
        0.0, 'Largest difference between the MS estimate and the low-passed force.z (minus '
        'the tare or learned bias) that a sensor error can explain; beyond it the estimate '
        'is implausible: invalid, fallback, and the bias does not learn from it. 0 = from '
        'the model file (training.plausibility_n, else 4 N); .inf = off [N]', low=0.0,
        allow_inf=True)
    tare_max_age: float = setting(
        0.1, '~/tare is refused when the newest input sample is older than this (the stream '
        'stopped) [s]', low=0.001, high=60.0)

    def __post_init__(self):
        settings.validate(self)

    def replace(self, **changes):
        """A copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)


#: Settings changeable at run time (the node's on-set-parameters callback applies them).
RUNTIME = tuple(name for name, _, spec in settings.specs(PipelineConfig) if not spec.read_only)
#: Plausibility bound without a training fact: a sensor error up to this [N] is taken for
#: drift, hysteresis or offset (the paper's hysteresis residual after 100 N pushes: 4.31 N).
DEFAULT_PLAUSIBILITY_N = 4.0


def _finite6(v):
    return (math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])
            and math.isfinite(v[3]) and math.isfinite(v[4]) and math.isfinite(v[5]))


def plausibility_of(estimator, config):
    """The plausibility bound [N] of ``config`` for ``estimator`` (see
    :attr:`PipelineConfig.plausibility_n`)."""
    if config.plausibility_n > 0:
        return config.plausibility_n
    v = (estimator.meta.get('training') or {}).get('plausibility_n')
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0:
        return float(v)
    return DEFAULT_PLAUSIBILITY_N


class EstimatorPipeline:
    """The node's per-sample logic; see the module docstring and :class:`PipelineConfig`.

    :meth:`step` takes ``stamp_ns`` [ns], ``frame_id``, ``values`` ``[shape=(6,)]`` (fx, fy, fz
    [N], tx, ty, tz [N m]) and ``arrival_ns`` (the arrival clock [ns], e.g. the node's
    monotonic clock or a bag's log time; None: no silence check) and returns the output
    ``force.z`` [N] to publish, or None when nothing is published for this sample (dropped,
    warming up with ``warmup='none'``, or thinned out by ``decimation``). The five other axes
    to publish: :attr:`others` (fx, fy, tx, ty, tz) when :attr:`others_held` is True (always
    with ``passthrough='lowpass'``, and for a saturated sample), else the input's.

    * Warm-up: until the window is full (``warmup_samples`` after a start or reset) the output
      is the fallback (``warmup='lowpass'``) or nothing (``'none'``).
    * ``decimation=k``: every k-th output after a (re)start is published, the first one
      included; every sample is still estimated, so the output does not depend on the phase.
    * Self-diagnosis (:class:`~estimator.diagnosis.ValidityMonitor` with the
      model's training ranges and the plausibility bound) plus ``saturated`` and
      ``rate_mismatch``: :attr:`reason` (one of :data:`REASONS`) and :attr:`valid` after each
      step; :attr:`reason_counts` counts them. Not valid -> ``invalid_output``.
    * Saturation (:class:`SaturationCheck`, ``|fx|``, ``|fy|`` or ``|fz|`` >
      ``saturation_n``): the sample enters no state, the output is the fallback of the state
      before it (the last clean low-passed force.z minus the bias: a hold; nothing with
      ``invalid_output='none'``), the other axes are held at the last clean sample's (or its
      low-pass), and the ``window - 1`` clean samples after it are still ``saturated``
      (their window holds a splice) while the fallback published meanwhile is the low-pass of
      clean samples only. :attr:`saturated` counts the samples, :attr:`saturation_events` the
      transitions into saturation (log once per event); :attr:`saturating` is True while the
      last accepted sample was saturated.
    * The published force.z is never beyond ``+-saturation_n`` (an estimate or fallback beyond
      it is clamped to it).
    * A silence (no sample for ``max_silence`` on the arrival clock) resets like a gap.
    * :meth:`tare` is the one tare (:meth:`EstimatorStream.tare`), refused on stale,
      unsettled or saturated input and while the estimate says contact.
    """

    def __init__(self, estimator, config=PipelineConfig()):
        if not isinstance(config, PipelineConfig):
            raise ConfigError(f'config must be a PipelineConfig, got {type(config).__name__}')
        model_rate = estimator.sample_rate_hz
        if abs(config.sample_rate_hz - model_rate) > 1e-6 * model_rate:
            raise ConfigError(f'sample_rate_hz={config.sample_rate_hz!r} does not match the '
                              f'model {estimator.name!r}, which was built for {model_rate} Hz')
        self.estimator = estimator
        self.config = config
        fs = config.sample_rate_hz
        self.guard = InputGuard(int(round(config.max_gap * NS_PER_S)),
                                int(round(NS_PER_S / fs)))
        self.silence = SilenceCheck(int(round(config.max_silence * NS_PER_S)))
        self.rate = RateCheck(fs, config.rate_tolerance)
        self.plausibility_n = plausibility_of(estimator, config)
        self.stream = estimator.stream(config.lowpass_cutoff_hz, self.plausibility_n)
        #: the window an estimate needs (1: the low-pass, which has none) [samples]
        self.window = 1 if estimator.kind == 'lpf' else estimator.feature_config.window
        self.saturation = SaturationCheck(config.saturation_n, self.window - 1)
        self._lpf_others = [LowPassFilter(config.lowpass_cutoff_hz, fs) for _ in range(5)]
        self.others = [0.0] * 5
        self.others_held = config.passthrough == 'lowpass'
        self._clean_others = (0.0,) * 5     # the last clean sample's other axes (raw)
        self.monitor = ValidityMonitor(
            ValidityConfig.from_training(estimator.meta.get('training')),
            estimator.feature_config, fs)
        self._tare_age_ns = int(round(config.tare_max_age * NS_PER_S))
        # a tare needs the low-pass settled after a reset: 6 time constants
        self._tare_samples = math.ceil(6.0 * fs / (2.0 * math.pi * self.stream.lowpass_cutoff_hz))
        self.fused = estimator.kind == 'fused'
        self.ready = False
        self.reason = 'warming_up'
        self.valid = False
        self.since_reset = 0        # clean samples (into the state) since the last reset
        self._count = 0             # outputs since the last (re)start, for decimation
        self.outputs = 0
        self.invalid = 0            # outputs that were not the model's estimate (after warm-up)
        self.reason_counts = dict.fromkeys(REASONS, 0)

    # -- settings changeable at run time
    def set(self, name, value):
        """Change one run-time setting (:data:`RUNTIME`); raises :class:`ConfigError`."""
        if name not in RUNTIME:
            raise ConfigError(f'{name!r} cannot be changed at run time (changeable: {RUNTIME})')
        self.config = self.config.replace(**{name: value})
        if name == 'passthrough':
            for f in self._lpf_others:
                f.reset()
            self.others_held = self.config.passthrough == 'lowpass'
        elif name == 'plausibility_n':
            self.plausibility_n = plausibility_of(self.estimator, self.config)
            if self.stream.observer is not None:
                self.stream.observer.max_deviation_n = self.plausibility_n
        elif name == 'tare_max_age':
            self._tare_age_ns = int(round(self.config.tare_max_age * NS_PER_S))
        elif name == 'saturation_n':
            self.saturation.limit_n = self.config.saturation_n

    # -- state
    @property
    def stamp_rate_hz(self):
        """Input rate from the stamps [Hz] (NaN if unknown)."""
        return self.rate.rate_hz

    @property
    def rate_mismatch(self):
        """True while the input rate from the stamps is not the model's."""
        return self.rate.mismatch

    @property
    def silences(self):
        """Silences on the arrival clock (each reset the pipeline)."""
        return self.silence.silences

    @property
    def last_arrival_ns(self):
        """Arrival time of the newest sample [ns] (None: none, or no arrival clock)."""
        return self.silence.last_arrival_ns

    @property
    def saturated(self):
        """Saturated input samples (:class:`SaturationCheck`)."""
        return self.saturation.samples

    @property
    def saturation_events(self):
        """Transitions into saturation: log one line when this changes."""
        return self.saturation.events

    @property
    def saturating(self):
        """True while the last accepted sample was saturated."""
        return self.saturation.active

    @property
    def bias_n(self):
        """The learned bias [N] (fused models) or the tare offset (others)."""
        return self.stream.bias_n

    def calibration(self):
        """What the fused estimator has learned and when, or None for other kinds: ``bias_n``
        [N], ``rate_n_per_s`` (the drift rate it carries the bias with) [N/s],
        ``rate_sigma_n_per_s`` (that rate's uncertainty: one air phase's slope, or two zeros)
        [N/s], ``scale`` (the MS law's re-fitted scale), ``zeros`` (air zeros so far),
        ``since_zero_s`` [s] and ``last_zero_stamp_ns`` (the input stamp the trusted zero was
        measured at: the middle of its air phase, or the tare; None before one) and the
        observer's ``state``."""
        obs = self.stream.observer
        if obs is None:
            return None
        since = stamp = None
        if obs.zero_measured_at is not None:
            since = (obs.samples - obs.zero_measured_at) / self.config.sample_rate_hz
            last = self.guard.last_stamp_ns
            stamp = None if last is None else last - int(round(since * NS_PER_S))
        return {'bias_n': self.bias_n, 'rate_n_per_s': obs.rate,
                'rate_sigma_n_per_s': obs.rate_sigma, 'scale': obs.scale,
                'zeros': obs.zeros, 'since_zero_s': since, 'last_zero_stamp_ns': stamp,
                'state': obs.state}

    def fallback(self):
        """The safe output [N]: the low-passed force.z minus :attr:`bias_n`."""
        return self.stream.fallback()

    def reset(self):
        """Forget every sample: warm up again from the next one (bias and tare are kept)."""
        self.stream.reset()
        self.monitor.reset()
        self.rate.reset()
        self.saturation.reset()
        for f in self._lpf_others:
            f.reset()
        self.ready = False
        self._count = 0
        self.since_reset = 0

    def contact_evidence(self):
        """``(reading, threshold)`` [N]: what says whether the tool is in contact now.

        The reading is the model's drift-free MS estimate (window and fused models: the
        vibration, which a sensor offset does not change) or, for the low-pass baseline
        (which has no other evidence), its estimate, the low-passed force.z minus the tare.
        The threshold is the validity monitor's ``contact_threshold_n`` (below it the pipeline
        reports ``no_contact``), for fused models at least the bias observer's (its
        in-air level recorded at the last tare plus margin). ``reading`` is None while it is
        unknown (the window not full yet, or still holding a saturation).
        """
        stream = self.stream
        thr = self.monitor.config.contact_threshold_n
        if stream.observer is not None:
            thr = max(thr, stream.observer.contact_threshold_n)
        if self.window == 1:
            lp = stream.lowpass
            return (None if lp is None else lp - stream.bias_n), thr
        return stream.last_ms, thr

    def tare(self, now_ns=None, force=False):
        """Make the current low-passed reading mean zero force (call it in the air, spindle
        running); returns the new zero [N] (:attr:`bias_n`).

        Refused (:class:`InputError`, the message says why; the node answers the service
        with ``success=False`` and that message):

        * before the first sample since the last reset;
        * when the newest sample is older than ``tare_max_age`` on the arrival clock
          ``now_ns`` [ns] (None: not checked): the stream has stopped;
        * while the input is saturated, or was within the last window (the low-pass holds
          the force before the saturation, the window a splice);
        * until the low-pass has settled after a reset (6 time constants);
        * **while the estimate says contact** (:meth:`contact_evidence`: the MS estimate at or
          above the contact threshold, for the low-pass baseline its estimate), or while that
          is unknown (the window not full): a tare in contact would take the contact force
          for the sensor's zero and remove it from every later estimate (3.4 N of contact
          would read 0 N, and a force controller would press 3.4 N harder). ``force=True``
          skips this one rule (an operator who knows the tool is in the air, e.g. with a
          model whose in-air reading is above the threshold, or a low-pass baseline whose
          sensor offset is).
        """
        last = self.last_arrival_ns
        if self.stream.lowpass is None or self.since_reset == 0:
            raise InputError('tare refused: no input sample since the last reset')
        if now_ns is not None and last is not None and now_ns - last > self._tare_age_ns:
            raise InputError(f'tare refused: the newest input sample is '
                             f'{(now_ns - last) / NS_PER_S:.3f} s old (tare_max_age '
                             f'{self.config.tare_max_age} s): the stream has stopped')
        if self.saturation.active or self.saturation.holding:
            raise InputError(f'tare refused: the input is saturated (|force| > saturation_n '
                             f'{self.config.saturation_n} N) or was within the last '
                             f'{self.window} samples')
        if self.since_reset < self._tare_samples:
            raise InputError(f'tare refused: only {self.since_reset} samples since the last '
                             f'reset; the low-pass settles after {self._tare_samples}')
        if not force:
            reading, thr = self.contact_evidence()
            if reading is None:
                raise InputError(f'tare refused: cannot tell whether the tool is in contact '
                                 f'until the window is full ({self.window} samples since '
                                 'the last reset); tare(force=True) tares anyway')
            if reading >= thr:
                what = 'its estimate' if self.window == 1 else 'the MS estimate (vibration)'
                raise InputError(f'tare refused: the tool is in contact ({what} {reading:.2f}'
                                 f' N >= contact threshold {thr:.2f} N); a tare now would '
                                 'remove that force from every later estimate. Lift the '
                                 'tool, or tare(force=True) if it is in the air')
        return self.stream.tare()

    # -- the per-sample path
    def step(self, stamp_ns, frame_id, values, arrival_ns=None):
        """One sample in; the ``force.z`` [N] to publish or None (see the class docstring).

        Afterwards :attr:`reason` says why the output is (``'ok'``) or is not the model's
        estimate, :attr:`valid` is ``reason == 'ok'``.
        """
        if arrival_ns is not None and self.silence.check(arrival_ns):
            # the stream stopped and came back (stamps alone cannot tell: a paused
            # simulator continues them): the buffer is stale, warm up again
            self.reset()
        action = self.guard.check(stamp_ns, frame_id, _finite6(values))
        if action >= InputGuard.NONFINITE:
            return None
        if action == InputGuard.RESET:
            self.reset()
        mismatch = self.rate.update(stamp_ns)
        fx, fy, fz = values[0], values[1], values[2]
        sat = self.saturation.check(fx, fy, fz)
        stream = self.stream
        cfg = self.config
        if sat == SaturationCheck.SATURATED:
            estimate = None
            reason = 'saturated'
            if cfg.passthrough == 'raw':
                self.others[:] = self._clean_others
            self.others_held = True
        else:
            self.since_reset += 1
            estimate = stream.push(fz, sat == SaturationCheck.CLEAN)
            full = stream.window_full
            if full:
                self.ready = True
            reason = self.monitor.update(estimate if full else None, stream.last_features, fx,
                                         fy, stream.deviation_n, self.plausibility_n,
                                         stream.features_fresh)
            if sat:
                reason = 'saturated'
            if cfg.passthrough == 'lowpass':
                o, lpf = self.others, self._lpf_others
                o[0] = lpf[0].update(fx)
                o[1] = lpf[1].update(fy)
                o[2] = lpf[2].update(values[3])
                o[3] = lpf[3].update(values[4])
                o[4] = lpf[4].update(values[5])
            else:
                self._clean_others = (fx, fy, values[3], values[4], values[5])
                self.others_held = False
        if mismatch:
            reason = 'rate_mismatch'
        self.reason = reason
        self.reason_counts[reason] += 1
        self.valid = reason == 'ok'
        if self.valid:
            out = estimate
        elif reason == 'warming_up':
            out = stream.fallback() if cfg.warmup == 'lowpass' else None
        else:
            self.invalid += 1
            mode = cfg.invalid_output
            if mode == 'fallback' or (mode == 'estimate' and reason in _NO_ESTIMATE):
                out = stream.fallback()     # never an estimate at a wrong rate or saturated
            elif mode == 'estimate':
                out = estimate
            else:
                out = None
        if out is None:
            return None
        k = self._count
        self._count = k + 1
        if k % cfg.decimation:
            return None
        self.outputs += 1
        s = cfg.saturation_n
        return s if out > s else -s if out < -s else out


#: Reasons for which ``invalid_output='estimate'`` still publishes the fallback.
_NO_ESTIMATE = ('rate_mismatch', 'saturated')
