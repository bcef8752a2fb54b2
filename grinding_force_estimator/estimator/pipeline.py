"""What the force_estimator node does with each wrench sample, as pure Python (no rclpy).

The node's callback converts a message and calls :meth:`EstimatorPipeline.step`; the offline
replay runs the same policy over a whole bag. Everything the node decides lives here:

* :class:`PipelineConfig` - every setting, with its default, range and description (the node's
  parameters, the YAML, the ``gfe replay`` options are derived from it).
* :class:`InputGuard` - the bad-input policy (non-finite, out of order, gaps, jumps back,
  frame changes); :class:`SilenceCheck` - a stop on the arrival clock.
* :class:`RateCheck` - the input rate from the stamps against the model's.
* :class:`SaturationCheck` - a saturated sensor, kept out of every state.
* :class:`EstimatorPipeline` - guard + silence check (arrival clock injected) + rate check +
  saturation + :class:`~estimator.runtime.EstimatorStream` + self-diagnosis
  (:class:`~estimator.diagnosis.ValidityMonitor`) + fallback + warm-up + pass-through +
  decimation + the tare.

Each rule lives once, in its class, with a per-sample method (the node) and a vectorised one
(:class:`~estimator.batch_pipeline.BatchPipeline`, replay), tested equal.
"""

import dataclasses
import math

import numpy as np

from grinding_force_estimator import settings
from grinding_force_estimator.estimator.diagnosis import REASONS as VALIDITY_REASONS
from grinding_force_estimator.estimator.diagnosis import ValidityConfig, ValidityMonitor
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.feature_config import SAMPLE_RATE_HZ
from grinding_force_estimator.estimator.filters import FT_LOWPASS_HZ, LowPassFilter
from grinding_force_estimator.settings import setting

WARMUP_MODES = ('lowpass', 'none')
PASSTHROUGH_MODES = ('raw', 'lowpass')
INVALID_OUTPUT_MODES = ('fallback', 'estimate', 'none')
#: Why an output is not the model's estimate: the self-diagnosis (its codes first, the same
#: indices) plus the input checks.
REASONS = VALIDITY_REASONS + ('saturated', 'rate_mismatch')
NS_PER_S = 1_000_000_000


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


class InputGuard:
    """The bad-input policy (shared by node and replay): :meth:`check` per sample,
    :meth:`check_many` for a chunk (the same decisions and counters, tested).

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
    COUNTERS = ('accepted', 'resets', 'gaps', 'jumps_back', 'frame_changes', 'nonfinite',
                'out_of_order', 'missing')

    def __init__(self, max_gap_ns=50_000_000, sample_period_ns=1_000_000):
        if int(max_gap_ns) <= 0 or int(sample_period_ns) <= 0:
            raise ConfigError(f'InputGuard max_gap_ns={max_gap_ns!r} and sample_period_ns='
                              f'{sample_period_ns!r} must be > 0')
        self.max_gap_ns = int(max_gap_ns)
        self.sample_period_ns = int(sample_period_ns)
        #: a stamp interval above this (1.5 periods) counts missing samples [ns]
        self.late_ns = self.sample_period_ns * 3 // 2
        self.last_stamp_ns = None
        self.frame_id = None
        self.accepted = self.resets = self.gaps = self.jumps_back = self.frame_changes = 0
        self.nonfinite = self.out_of_order = self.missing = 0

    def counters(self):
        """The counters as a dict (:data:`COUNTERS`)."""
        return {k: getattr(self, k) for k in self.COUNTERS}

    def _missing(self, dt):
        """Samples missing in a stamp interval ``dt`` [ns] above :attr:`late_ns`."""
        return (dt + self.sample_period_ns // 2) // self.sample_period_ns - 1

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
            elif dt > self.late_ns:
                self.missing += self._missing(dt)
            if frame_id != self.frame_id:
                self.frame_changes += 1
                self.frame_id = frame_id
                action = self.RESET
        if action == self.RESET:
            self.resets += 1
        self.last_stamp_ns = stamp_ns
        self.accepted += 1
        return action

    def check_many(self, stamps_ns, frames, finite):
        """:meth:`check` over a chunk: ``stamps_ns`` int64 ``[shape=(n,)]`` [ns], ``frames``
        one str or ``n`` of them, ``finite`` bool ``[shape=(n,)]``. Returns ``(accepted,
        reset)``: the indices of the accepted samples ``[shape=(m,)]`` and whether each resets
        first ``[shape=(m,)]``. Stamps that only increase are decided with numpy; a chunk with
        a repeated or older stamp runs :meth:`check` sample by sample."""
        n = stamps_ns.shape[0]
        one = isinstance(frames, str)
        fi = np.flatnonzero(finite)
        sf = stamps_ns[fi]
        last = self.last_stamp_ns
        dt = np.diff(sf, prepend=sf[:1] if last is None else np.int64(last))
        if fi.size and not (np.all(dt[1:] > 0) and (last is None or dt[0] > 0)):
            acc, reset = [], []
            seq = [frames] * n if one else frames
            for i, (s, f, ok) in enumerate(zip(stamps_ns.tolist(), seq, finite.tolist())):
                a = self.check(s, f, ok)
                if a <= self.RESET:
                    acc.append(i)
                    reset.append(a == self.RESET)
            return np.asarray(acc, np.int64), np.asarray(reset, bool)
        self.nonfinite += int(n - fi.size)
        if not fi.size:
            return fi, np.zeros(0, bool)
        gap = dt > self.max_gap_ns
        if one:
            change = np.zeros(fi.size, bool)
            change[0] = self.frame_id is not None and frames != self.frame_id
            self.frame_id = frames
        else:
            fr = np.asarray([frames[i] for i in fi.tolist()], dtype=object)
            prev = np.empty(fi.size, dtype=object)
            prev[1:] = fr[:-1]
            prev[0] = fr[0] if self.frame_id is None else self.frame_id
            change = fr != prev
            self.frame_id = fr[-1]
        if last is None:
            gap[0] = change[0] = False
        late = (dt > self.late_ns) & ~gap
        self.missing += int(self._missing(dt[late]).sum())
        reset = gap | change
        self.gaps += int(gap.sum())
        self.frame_changes += int(change.sum())
        self.resets += int(reset.sum())
        self.accepted += int(fi.size)
        self.last_stamp_ns = int(sf[-1])
        return fi, reset


class SilenceCheck:
    """A silence: more than ``max_silence_ns`` on the arrival clock since the previous sample
    (accepted or not); the pipeline then resets. :meth:`check` per sample, :meth:`check_many`
    for a chunk; :attr:`silences` counts them."""

    def __init__(self, max_silence_ns):
        self.max_silence_ns = int(max_silence_ns)
        self.last_arrival_ns = None
        self.silences = 0

    def check(self, arrival_ns):
        """One sample's arrival time [ns]; True when a silence ends at it."""
        last = self.last_arrival_ns
        self.last_arrival_ns = arrival_ns
        if last is not None and arrival_ns - last > self.max_silence_ns:
            self.silences += 1
            return True
        return False

    def check_many(self, arrival_ns):
        """:meth:`check` over int64 arrival times ``[shape=(n,)]`` [ns]; bool ``[shape=(n,)]``."""
        n = arrival_ns.shape[0]
        if n == 0:
            return np.zeros(0, bool)
        prev = np.empty(n, np.int64)
        prev[1:] = arrival_ns[:-1]
        prev[0] = arrival_ns[0] if self.last_arrival_ns is None else self.last_arrival_ns
        silent = arrival_ns - prev > self.max_silence_ns
        self.last_arrival_ns = int(arrival_ns[-1])
        self.silences += int(silent.sum())
        return silent


class RateCheck:
    """The input rate from the stamps of the last second of samples, against the model's.

    A mismatch: fewer than half of the last ``round(sample_rate_hz)`` stamp intervals (at
    least ``max(5, n // 20)`` of them) lie within ``tolerance`` of the period (``|interval -
    period| <= tolerance * period`` is on-rate, both edges included). :meth:`update` per
    sample, :meth:`update_many` for a chunk (the same flags and state, tested).
    """

    def __init__(self, sample_rate_hz, tolerance):
        self.period_ns = int(round(NS_PER_S / sample_rate_hz))
        #: an interval within this of the period is on-rate [ns]
        self.tolerance_ns = int(tolerance * self.period_ns)
        #: intervals judged (the last second)
        self.intervals = max(10, int(round(sample_rate_hz)))
        #: intervals needed before a mismatch is reported
        self.min_intervals = max(5, self.intervals // 20)
        self.mismatches = 0         # transitions into a mismatch
        self.reset()

    def reset(self):
        """Forget the intervals (after an input reset): the new stream's rate is unknown, no
        mismatch until its own intervals show one (they do within ``max(5, n // 20)`` samples,
        long before the window of a model is full)."""
        self.mismatch = False
        self._dt = [0] * self.intervals
        self._on = [False] * self.intervals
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
        on = abs(dt - self.period_ns) <= self.tolerance_ns
        i = self._i
        if self._count == self.intervals:
            self._dt_sum -= self._dt[i]
            self._on_count -= self._on[i]
        else:
            self._count += 1
        self._dt[i], self._on[i] = dt, on
        self._dt_sum += dt
        self._on_count += on
        self._i = i + 1 if i + 1 < self.intervals else 0
        mismatch = self._count >= self.min_intervals and 2 * self._on_count < self._count
        if mismatch and not self.mismatch:
            self.mismatches += 1
        self.mismatch = mismatch
        return mismatch

    def update_many(self, stamps_ns):
        """:meth:`update` over int64 stamps ``[shape=(n,)]`` [ns]; the flags ``[shape=(n,)]``."""
        m = stamps_ns.shape[0]
        flags = np.empty(m, bool)
        if m == 0:
            return flags
        if self._prev_ns is None:
            flags[0] = self.mismatch
            dts, first = np.diff(stamps_ns), 1
        else:
            dts, first = np.diff(stamps_ns, prepend=np.int64(self._prev_ns)), 0
        self._prev_ns = int(stamps_ns[-1])
        c, i = self._count, self._i
        order = list(range(i, c)) + list(range(i)) if c == self.intervals else list(range(c))
        old_dt = np.asarray([self._dt[j] for j in order], np.int64)
        old_on = np.asarray([self._on[j] for j in order], bool)
        on = np.abs(dts - self.period_ns) <= self.tolerance_ns
        all_on = np.concatenate([old_on, on])
        cum = np.concatenate([[0], np.cumsum(all_on)])
        pos = old_on.size + np.arange(1, on.size + 1)       # intervals so far, this one too
        count = np.minimum(pos, self.intervals)
        flags[first:] = (count >= self.min_intervals) & (2 * (cum[pos] - cum[pos - count])
                                                         < count)
        prev = np.concatenate([[self.mismatch], flags[:-1]])
        self.mismatches += int((flags & ~prev).sum())
        self.mismatch = bool(flags[-1])
        keep_dt = np.concatenate([old_dt, dts])[-self.intervals:].tolist()
        keep_on = all_on[-self.intervals:].tolist()
        k = len(keep_dt)
        pad = self.intervals - k
        self._dt, self._on = keep_dt + [0] * pad, keep_on + [False] * pad
        self._i, self._count = k % self.intervals, k
        self._on_count, self._dt_sum = sum(keep_on), sum(keep_dt)
        return flags


class SaturationCheck:
    """A saturated sensor: ``|fx|``, ``|fy|`` or ``|fz|`` above ``limit_n`` [N] (strictly).

    A saturated sample enters no state of the estimator (no low-pass, no window, no bias
    observer, no lateral low-pass, no pass-through low-pass): the values it would have fed
    are not forces. Because the window then joins the samples before and after the
    saturation, the ``hold`` samples after it (``window - 1`` for window and fused models, 0
    for the low-pass) are still reported ``saturated`` (their window still holds a splice);
    the low-pass, and so the fallback published meanwhile, is right from the first sample
    back. A reset (an empty window) ends the hold.

    :meth:`check` per sample and :meth:`check_many` for a chunk return ``CLEAN``,
    ``SATURATED`` or ``HELD`` (clean, but its window still holds the splice).
    :attr:`samples` counts saturated samples, :attr:`events` the transitions into saturation
    (log one line per event), :attr:`active` is True while the last sample was saturated.
    """

    CLEAN, SATURATED, HELD = 0, 1, 2

    def __init__(self, limit_n, hold):
        self.limit_n = float(limit_n)
        self.hold = int(hold)
        self.samples = self.events = 0
        self.active = False
        self._left = 0            # samples of the current hold still to come

    def reset(self):
        """The window was emptied: no splice left to hold."""
        self._left = 0

    @property
    def holding(self):
        """True while clean samples are still ``HELD`` after a saturation."""
        return self._left > 0

    def check(self, fx, fy, fz):
        """One accepted sample's forces [N]: ``CLEAN``, ``SATURATED`` or ``HELD``."""
        s = self.limit_n
        if abs(fz) > s or abs(fx) > s or abs(fy) > s:
            self.samples += 1
            if not self.active:
                self.events += 1
                self.active = True
            self._left = self.hold
            return self.SATURATED
        self.active = False
        if self._left:
            self._left -= 1
            return self.HELD
        return self.CLEAN

    def check_many(self, values):
        """:meth:`check` over ``values`` ``[shape=(n, 6)]``; int codes ``[shape=(n,)]``."""
        n = values.shape[0]
        sat = np.any(np.abs(values[:, :3]) > self.limit_n, axis=1)
        codes = sat.astype(np.int64)
        if n == 0:
            return codes
        prev = np.concatenate([[self.active], sat[:-1]])
        self.events += int((sat & ~prev).sum())
        self.samples += int(sat.sum())
        self.active = bool(sat[-1])
        clean = ~sat
        cum = np.cumsum(clean)                      # clean samples up to and including i
        last = np.maximum.accumulate(np.where(sat, np.arange(n), -1))
        since = np.where(last >= 0, cum - cum[np.maximum(last, 0)], cum)
        limit = np.where(last >= 0, self.hold, self._left)
        codes[clean & (since <= limit)] = self.HELD
        self._left = max(0, int(limit[-1]) - int(since[-1]))
        return codes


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
        [N], ``rate_n_per_s`` (the drift rate it carries the bias with) [N/s], ``scale`` (the
        MS law's re-fitted scale), ``zeros`` (air zeros so far), ``since_zero_s`` [s] and
        ``last_zero_stamp_ns`` (the input stamp the trusted zero was measured at: the middle
        of its air phase, or the tare; None before one) and the observer's ``state``."""
        obs = self.stream.observer
        if obs is None:
            return None
        since = stamp = None
        if obs.zero_measured_at is not None:
            since = (obs.samples - obs.zero_measured_at) / self.config.sample_rate_hz
            last = self.guard.last_stamp_ns
            stamp = None if last is None else last - int(round(since * NS_PER_S))
        return {'bias_n': self.bias_n, 'rate_n_per_s': obs.rate, 'scale': obs.scale,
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
                                         fy, stream.deviation_n, self.plausibility_n)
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
