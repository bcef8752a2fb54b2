"""What the force_estimator node does with each wrench sample, as pure Python (no rclpy).

The node's callback converts a message and calls :meth:`EstimatorPipeline.step`; the offline
replay runs the same policy over a whole bag. Everything the node decides lives here:

* :class:`PipelineConfig` - every setting, with its default, range and description (the node's
  parameters, the YAML, the ``gfe replay`` options are derived from it).
* :class:`InputGuard` - the bad-input policy per sample (non-finite, out of order, gaps, jumps
  back, frame changes).
* :class:`RateCheck` - the input rate from the stamps against the model's.
* :class:`EstimatorPipeline` - guard + silence check (arrival clock injected) + rate check +
  :class:`~estimator.runtime.EstimatorStream` + self-diagnosis + fallback +
  warm-up + pass-through + decimation + the tare.
"""

import dataclasses
import math

from grinding_force_estimator import settings
from grinding_force_estimator.estimator.diagnosis import ValidityConfig, ValidityMonitor
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.settings import setting

WARMUP_MODES = ('lowpass', 'none')
PASSTHROUGH_MODES = ('raw', 'lowpass')
INVALID_OUTPUT_MODES = ('fallback', 'estimate', 'none')
#: Why an output is not the model's estimate: the self-diagnosis plus the input checks.
REASONS = ('ok', 'warming_up', 'spindle_out_of_range', 'implausible', 'no_contact',
           'lateral_motion', 'saturated', 'rate_mismatch')
NS_PER_S = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """The estimator's settings (the force_estimator node's parameters of the same names)."""

    sample_rate_hz: float = setting(
        1000.0, "Expected input rate [Hz]; must equal the model's sample rate", low=1.0,
        high=100000.0, read_only=True, cli=False)
    warmup: str = setting(
        'lowpass', 'Output until the 512-sample buffer is full (after start and every reset): '
        'lowpass = the low-passed force.z minus the tare/bias, none = publish nothing',
        choices=WARMUP_MODES)
    decimation: int = setting(
        1, 'Publish every k-th output (every sample is still estimated)', low=1, high=1000)
    passthrough: str = setting(
        'raw', 'The five other axes: raw = copied from the input, lowpass = low-passed at '
        'lowpass_cutoff_hz', choices=PASSTHROUGH_MODES)
    lowpass_cutoff_hz: float = setting(
        5.0, 'Cut-off of the pass-through low-pass, and of the warm-up and fallback low-pass '
        'of window models (lpf and fused models use their own, from the model file) [Hz]',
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


class InputGuard:
    """Per-sample input policy of the estimator (shared by node and replay).

    :meth:`check` returns one of:

    * ``ACCEPT`` - use the sample.
    * ``RESET`` - use the sample, but first forget the buffer and warm up again. Happens when
      the stamp advanced by more than ``max_gap_ns`` since the last accepted sample (a gap:
      the window would mix two unrelated stretches of signal), when it jumped BACK by more
      than ``max_gap_ns`` (a bag replayed in a loop, a simulator restarted), and when the
      ``frame_id`` changed (a different sensor).
    * ``NONFINITE`` - drop: a NaN/Inf value in the wrench. Never stored, never published.
    * ``OUT_OF_ORDER`` - drop: the stamp repeats or went back by at most ``max_gap_ns``
      (a duplicated or re-ordered message).

    Counters (since construction): ``accepted``, ``resets``, ``gaps``, ``jumps_back``,
    ``frame_changes``, ``nonfinite``, ``out_of_order`` and ``missing`` (samples missing in the
    stamp sequence at ``sample_period_ns``, counted on gaps of more than 1.5 periods that are
    not long enough to reset).
    """

    ACCEPT, RESET, NONFINITE, OUT_OF_ORDER = 0, 1, 2, 3

    def __init__(self, max_gap_ns=50_000_000, sample_period_ns=1_000_000):
        if int(max_gap_ns) <= 0 or int(sample_period_ns) <= 0:
            raise ConfigError(f'InputGuard max_gap_ns={max_gap_ns!r} and sample_period_ns='
                              f'{sample_period_ns!r} must be > 0')
        self.max_gap_ns = int(max_gap_ns)
        self.sample_period_ns = int(sample_period_ns)
        self._late_ns = self.sample_period_ns * 3 // 2
        self.last_stamp_ns = None
        self.frame_id = None
        self.accepted = self.resets = self.gaps = self.jumps_back = self.frame_changes = 0
        self.nonfinite = self.out_of_order = self.missing = 0

    def check(self, stamp_ns, frame_id, finite):
        """Classify one sample: ``stamp_ns`` int [ns], ``frame_id`` str, ``finite`` bool."""
        if not finite:
            self.nonfinite += 1
            return self.NONFINITE
        last = self.last_stamp_ns
        action = self.ACCEPT
        if last is None:
            self.frame_id = frame_id
        else:
            dt = stamp_ns - last
            if dt <= 0:
                if -dt <= self.max_gap_ns:
                    self.out_of_order += 1
                    return self.OUT_OF_ORDER
                self.jumps_back += 1
                action = self.RESET
            elif dt > self.max_gap_ns:
                self.gaps += 1
                action = self.RESET
            elif dt > self._late_ns:
                self.missing += (dt + self.sample_period_ns // 2) // self.sample_period_ns - 1
            if frame_id != self.frame_id:
                self.frame_changes += 1
                self.frame_id = frame_id
                action = self.RESET
        if action == self.RESET:
            self.resets += 1
        self.last_stamp_ns = stamp_ns
        self.accepted += 1
        return action


class RateCheck:
    """The input rate from the stamps of the last second of samples, against the model's.

    A mismatch: fewer than half of the last ``round(sample_rate_hz)`` stamp intervals (at
    least ``max(5, n // 20)`` of them) lie within ``tolerance`` of the period.
    """

    def __init__(self, sample_rate_hz, tolerance):
        self.period_ns = int(round(NS_PER_S / sample_rate_hz))
        self._tol_ns = int(tolerance * self.period_ns)
        self._n = max(10, int(round(sample_rate_hz)))
        self._min = max(5, self._n // 20)
        self.mismatches = 0         # transitions into a mismatch
        self.reset()

    def reset(self):
        """Forget the intervals (after an input reset): the new stream's rate is unknown, no
        mismatch until its own intervals show one (they do within ``max(5, n // 20)`` samples,
        long before the window of a model is full)."""
        self.mismatch = False
        self._dt = [0] * self._n
        self._on = [False] * self._n
        self._i = self._count = self._on_count = self._dt_sum = 0
        self._prev_ns = None

    @property
    def rate_hz(self):
        """Input rate [Hz] from the stamps of the last (up to 1 s of) samples; NaN if unknown."""
        return self._count * NS_PER_S / self._dt_sum if self._dt_sum > 0 else math.nan

    def update(self, stamp_ns):
        """One accepted sample's stamp [ns]; returns :attr:`mismatch`."""
        prev = self._prev_ns
        self._prev_ns = stamp_ns
        if prev is None:
            return self.mismatch
        dt = stamp_ns - prev
        on = abs(dt - self.period_ns) <= self._tol_ns
        i = self._i
        if self._count == self._n:
            self._dt_sum -= self._dt[i]
            self._on_count -= self._on[i]
        else:
            self._count += 1
        self._dt[i], self._on[i] = dt, on
        self._dt_sum += dt
        self._on_count += on
        self._i = i + 1 if i + 1 < self._n else 0
        mismatch = self._count >= self._min and 2 * self._on_count < self._count
        if mismatch and not self.mismatch:
            self.mismatches += 1
        self.mismatch = mismatch
        return mismatch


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
    warming up with ``warmup='none'``, or thinned out by ``decimation``). With
    ``passthrough='lowpass'`` :attr:`others` then holds the low-passed (fx, fy, tx, ty, tz);
    with ``'raw'`` the caller passes its input through.

    * Warm-up: until the window is full (``warmup_samples`` after a start or reset) the output
      is the fallback (``warmup='lowpass'``) or nothing (``'none'``).
    * ``decimation=k``: every k-th output after a (re)start is published, the first one
      included; every sample is still estimated, so the output does not depend on the phase.
    * Self-diagnosis (:class:`~estimator.diagnosis.ValidityMonitor` with the
      model's training ranges and the plausibility bound) plus ``saturated`` and
      ``rate_mismatch``: :attr:`reason` (one of :data:`REASONS`) and :attr:`valid` after each
      step; :attr:`reason_counts` counts them. Not valid -> ``invalid_output``.
    * A silence (no sample for ``max_silence`` on the arrival clock) resets like a gap.
    * :meth:`tare` is the stream's tare (:meth:`EstimatorStream.tare`), refused on stale or
      unsettled input.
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
        self.rate = RateCheck(fs, config.rate_tolerance)
        self.plausibility_n = plausibility_of(estimator, config)
        self.stream = estimator.stream(config.lowpass_cutoff_hz, self.plausibility_n)
        self._lpf_others = [LowPassFilter(config.lowpass_cutoff_hz, fs) for _ in range(5)]
        self.others = [0.0] * 5
        self.monitor = ValidityMonitor(
            ValidityConfig.from_training(estimator.meta.get('training')),
            estimator.feature_config, config.lowpass_cutoff_hz, fs)
        self._silence_ns = int(round(config.max_silence * NS_PER_S))
        self._tare_age_ns = int(round(config.tare_max_age * NS_PER_S))
        # a tare needs the low-pass settled after a reset: 6 time constants
        self._tare_samples = math.ceil(6.0 * fs / (2.0 * math.pi * self.stream.lowpass_cutoff_hz))
        self.fused = estimator.kind == 'fused'
        self.ready = False
        self.reason = 'warming_up'
        self.valid = False
        self.last_arrival_ns = None
        self.since_reset = 0        # samples since the last reset
        self._count = 0             # outputs since the last (re)start, for decimation
        self.outputs = 0
        self.invalid = 0            # outputs that were not the model's estimate (after warm-up)
        self.saturated = 0          # samples with |force| > saturation_n
        self.silences = 0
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
        elif name == 'plausibility_n':
            self.plausibility_n = plausibility_of(self.estimator, self.config)
            if self.stream.observer is not None:
                self.stream.observer.max_deviation_n = self.plausibility_n
        elif name == 'tare_max_age':
            self._tare_age_ns = int(round(self.config.tare_max_age * NS_PER_S))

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
    def bias_n(self):
        """The learned bias [N] (fused models) or the tare offset (others)."""
        return self.stream.bias_n

    def fallback(self):
        """The safe output [N]: the low-passed force.z minus :attr:`bias_n`."""
        return self.stream.fallback()

    def reset(self):
        """Forget every sample: warm up again from the next one (bias and tare are kept)."""
        self.stream.reset()
        self.monitor.reset()
        self.rate.reset()
        for f in self._lpf_others:
            f.reset()
        self.ready = False
        self._count = 0
        self.since_reset = 0

    def tare(self, now_ns=None):
        """Make the current low-passed reading mean zero force (call it in the air, spindle
        running); returns the new zero [N].

        Refused (:class:`InputError`, saying why) before the first sample, when the newest
        sample is older than ``tare_max_age`` on the arrival clock ``now_ns`` (None: not
        checked), and until the low-pass has settled after a reset (6 time constants).
        """
        last = self.last_arrival_ns
        if self.stream.lowpass is None or self.since_reset == 0:
            raise InputError('tare refused: no input sample since the last reset')
        if now_ns is not None and last is not None and now_ns - last > self._tare_age_ns:
            raise InputError(f'tare refused: the newest input sample is '
                             f'{(now_ns - last) / NS_PER_S:.3f} s old (tare_max_age '
                             f'{self.config.tare_max_age} s): the stream has stopped')
        if self.since_reset < self._tare_samples:
            raise InputError(f'tare refused: only {self.since_reset} samples since the last '
                             f'reset; the low-pass settles after {self._tare_samples}')
        return self.stream.tare()

    # -- the per-sample path
    def step(self, stamp_ns, frame_id, values, arrival_ns=None):
        """One sample in; the ``force.z`` [N] to publish or None (see the class docstring).

        Afterwards :attr:`reason` says why the output is (``'ok'``) or is not the model's
        estimate, :attr:`valid` is ``reason == 'ok'``.
        """
        if arrival_ns is not None:
            last = self.last_arrival_ns
            self.last_arrival_ns = arrival_ns
            if last is not None and arrival_ns - last > self._silence_ns:
                # the stream stopped and came back (stamps alone cannot tell: a paused
                # simulator continues them): the buffer is stale, warm up again
                self.silences += 1
                self.reset()
        action = self.guard.check(stamp_ns, frame_id, _finite6(values))
        if action >= InputGuard.NONFINITE:
            return None
        if action == InputGuard.RESET:
            self.reset()
        self.since_reset += 1
        mismatch = self.rate.update(stamp_ns)
        fz = values[2]
        stream = self.stream
        estimate = stream.push(fz)
        full = estimate is not None and stream.window_full
        reason = self.monitor.update(estimate if full else None, stream.last_features,
                                     values[0], values[1], stream.deviation_n,
                                     self.plausibility_n)
        cfg = self.config
        s = cfg.saturation_n
        if abs(fz) > s or abs(values[0]) > s or abs(values[1]) > s:
            self.saturated += 1
            reason = 'saturated'
        if mismatch:
            reason = 'rate_mismatch'
        self.reason = reason
        self.reason_counts[reason] += 1
        self.valid = reason == 'ok'
        if full:
            self.ready = True
        if self.valid:
            out = estimate
        else:
            fb = stream.fallback()
            if reason == 'warming_up':
                out = fb if cfg.warmup == 'lowpass' else None
            else:
                self.invalid += 1
                mode = cfg.invalid_output
                if mode == 'fallback' or (mode == 'estimate' and reason == 'rate_mismatch'):
                    out = fb        # an estimate at the wrong input rate is never published
                elif mode == 'estimate':
                    out = estimate
                else:
                    out = None
        if cfg.passthrough == 'lowpass':
            o, lpf = self.others, self._lpf_others
            o[0] = lpf[0].update(values[0])
            o[1] = lpf[1].update(values[1])
            o[2] = lpf[2].update(values[3])
            o[3] = lpf[3].update(values[4])
            o[4] = lpf[4].update(values[5])
        if out is None:
            return None
        k = self._count
        self._count = k + 1
        if k % cfg.decimation:
            return None
        self.outputs += 1
        return out
