"""Shared node helpers: the input guard, the estimation pipeline, parameters, diagnostics.

The first half of this module is pure Python (no rclpy import) so that the offline replay
(:mod:`grinding_force_estimator.replay`) runs exactly the same input policy as the node:

* :class:`InputGuard` - the bad-input policy per wrench sample (see its docstring).
* :class:`EstimatorPipeline` - guard + :class:`~grinding_force_estimator.models.EstimatorStream`
  + warm-up + pass-through + decimation, one sample at a time; the node's callback is a thin
  shell around :meth:`EstimatorPipeline.step`.

The second half wraps rclpy (imported inside the functions): parameter declaration with
descriptors, a diagnostics status builder, a compute-time recorder and the Jazzy entry point.
"""

import math
import time

import numpy as np

from grinding_force_estimator.errors import ConfigError, GfeError, ModelFileError
from grinding_force_estimator.models import LowPassFilter

WARMUP_MODES = ('lowpass', 'none')
PASSTHROUGH_MODES = ('raw', 'lowpass')
INVALID_OUTPUT_MODES = ('fallback', 'estimate', 'none')
#: Why an output is not the model's estimate: diagnosis.REASONS plus the input checks.
REASONS = ('ok', 'warming_up', 'spindle_out_of_range', 'no_contact', 'lateral_motion',
           'saturated', 'rate_mismatch')


# ----- pure Python: the input policy ------------------------------------------------------
class InputGuard:
    """Per-sample input policy of the estimator (pure Python, shared by node and replay).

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


def _finite6(v):
    return (math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])
            and math.isfinite(v[3]) and math.isfinite(v[4]) and math.isfinite(v[5]))


class EstimatorPipeline:
    """What the force_estimator node does with each wrench sample (pure Python).

    :meth:`step` takes ``stamp_ns`` [ns], ``frame_id`` and ``values`` ``[shape=(6,)]``
    (fx, fy, fz [N], tx, ty, tz [N m]) and returns the output ``force.z`` [N] to publish, or
    None when nothing is published for this sample (dropped, warming up with
    ``warmup='none'``, or thinned out by ``decimation``). With ``passthrough='lowpass'``
    :attr:`others` then holds the low-passed (fx, fy, tx, ty, tz); with ``'raw'`` the caller
    passes its input through.

    * ``warmup='lowpass'``: until the estimator's buffer is full (``warmup_samples`` after a
      start or reset) the output is the first-order low-pass (``lowpass_cutoff_hz``, seeded
      with the first sample after a reset) of the wrist ``force.z``; ``'none'``: no output.
    * ``decimation=k``: every k-th output after a (re)start is published, the first one
      included. Every sample still goes through the estimator so that the output never
      depends on the decimation phase.
    * Self-diagnosis (:class:`~grinding_force_estimator.diagnosis.ValidityMonitor` with the
      model's training ranges) plus ``saturated`` (|fx|, |fy| or |fz| > ``saturation_n`` [N])
      and ``rate_mismatch`` (fewer than half of the last ``round(sample_rate_hz)`` stamp
      intervals within ``rate_tolerance`` of the period): :attr:`reason` (one of
      :data:`REASONS`) and :attr:`valid` after each step. Not valid -> ``invalid_output``:
      ``'fallback'`` = :meth:`fallback` (low-passed force.z minus the learned bias for fused
      models, minus :attr:`tare_offset_n` for others), ``'estimate'`` = the estimate anyway
      (the fallback at a wrong rate), ``'none'`` = None. ``warming_up`` follows ``warmup``.
    * :meth:`tare` zeroes the fallback at the current reading (fused: sets the bias).
    """

    def __init__(self, estimator, sample_rate_hz=1000.0, warmup='lowpass', passthrough='raw',
                 decimation=1, max_gap_s=0.05, lowpass_cutoff_hz=5.0, invalid_output='fallback',
                 saturation_n=math.inf, rate_tolerance=0.25):
        from grinding_force_estimator.diagnosis import ValidityConfig, ValidityMonitor
        validate_choice('warmup', warmup, WARMUP_MODES)
        validate_choice('invalid_output', invalid_output, INVALID_OUTPUT_MODES)
        if not (saturation_n > 0):
            raise ConfigError(f'saturation_n={saturation_n!r} N: must be > 0')
        if not (0 < rate_tolerance < 1):
            raise ConfigError(f'rate_tolerance={rate_tolerance!r}: must be in (0, 1)')
        validate_choice('passthrough', passthrough, PASSTHROUGH_MODES)
        if not (isinstance(decimation, int) and decimation >= 1):
            raise ConfigError(f'decimation={decimation!r}: must be an integer >= 1')
        model_rate = float(estimator.feature_config.sample_rate_hz)
        if not (math.isfinite(sample_rate_hz) and sample_rate_hz > 0):
            raise ConfigError(f'sample_rate_hz={sample_rate_hz!r}: must be a number > 0')
        if abs(sample_rate_hz - model_rate) > 1e-6 * model_rate:
            raise ConfigError(f'sample_rate_hz={sample_rate_hz!r} does not match the model '
                              f'{estimator.name!r}, which was built for {model_rate} Hz')
        if not (math.isfinite(max_gap_s) and max_gap_s > 0):
            raise ConfigError(f'max_gap={max_gap_s!r} s: must be a number > 0')
        self.estimator = estimator
        self.sample_rate_hz = float(sample_rate_hz)
        self.warmup = warmup
        self.passthrough = passthrough
        self.decimation = decimation
        self.lowpass_cutoff_hz = float(lowpass_cutoff_hz)
        self.guard = InputGuard(int(round(max_gap_s * 1e9)), int(round(1e9 / sample_rate_hz)))
        self.stream = estimator.stream()
        self._lpf_z = LowPassFilter(lowpass_cutoff_hz, sample_rate_hz)
        self._lpf_others = [LowPassFilter(lowpass_cutoff_hz, sample_rate_hz) for _ in range(5)]
        self.others = [0.0] * 5
        self.ready = False
        self._count = 0          # outputs since the last (re)start, for decimation
        self.outputs = 0
        self.invalid_output = invalid_output
        self.saturation_n = float(saturation_n)
        self.fused = estimator.kind == 'fused'
        self.monitor = ValidityMonitor(
            ValidityConfig.from_training(estimator.meta.get('training')),
            estimator.feature_config, lowpass_cutoff_hz, sample_rate_hz)
        self.tare_offset_n = 0.0    # subtracted from the fallback low-pass (non-fused models)
        self.reason = 'warming_up'
        self.valid = False
        self.saturated = 0          # samples with |force| > saturation_n
        self.invalid = 0            # outputs that were not the model's estimate (after warm-up)
        # input rate from stamps: the last `round(fs)` intervals (1 s at the nominal rate);
        # a mismatch when fewer than half of them are within rate_tolerance of the period
        self._period_ns = int(round(1e9 / sample_rate_hz))
        self._tol_ns = int(rate_tolerance * self._period_ns)
        self._ring_n = max(10, int(round(sample_rate_hz)))
        self._min_intervals = max(5, self._ring_n // 20)
        self.rate_mismatch = False
        self.rate_mismatches = 0    # transitions into a mismatch
        self._rate_reset()

    def _rate_reset(self):
        self._dt = [0] * self._ring_n
        self._on = [False] * self._ring_n
        self._ri = self._rn = self._on_count = self._dt_sum = 0
        self._prev_ns = None

    @property
    def stamp_rate_hz(self):
        """Input rate [Hz] from the stamps of the last (up to 1 s of) samples; NaN if unknown."""
        return self._rn * 1e9 / self._dt_sum if self._dt_sum > 0 else math.nan

    def _rate_update(self, stamp_ns):
        prev = self._prev_ns
        self._prev_ns = stamp_ns
        if prev is None:
            return
        dt = stamp_ns - prev
        on = abs(dt - self._period_ns) <= self._tol_ns
        i = self._ri
        if self._rn == self._ring_n:
            self._dt_sum -= self._dt[i]
            self._on_count -= self._on[i]
        else:
            self._rn += 1
        self._dt[i], self._on[i] = dt, on
        self._dt_sum += dt
        self._on_count += on
        self._ri = (i + 1) % self._ring_n
        mismatch = self._rn >= self._min_intervals and 2 * self._on_count < self._rn
        if mismatch and not self.rate_mismatch:
            self.rate_mismatches += 1
        self.rate_mismatch = mismatch

    def fallback(self):
        """The safe output [N]: low-passed force.z minus the learned bias (fused models) or
        minus the tare offset (others); None before the first sample."""
        y = self._lpf_z.y
        if y is None:
            return None
        if self.fused:
            return y - self.stream.observer.bias
        return y - self.tare_offset_n

    @property
    def bias_n(self):
        """The learned bias [N] (fused models) or the fallback's tare offset (others)."""
        return self.stream.observer.bias if self.fused else self.tare_offset_n

    def tare(self):
        """Make the current low-passed reading mean zero force (call it in the air).

        Fused models: the observer's bias := the current low-passed force.z (its sigma kept);
        others: the fallback low-pass is offset to zero. Returns the new bias [N]; raises
        :class:`ConfigError` before the first sample.
        """
        if self._lpf_z.y is None:
            raise ConfigError('tare: no input sample yet')
        if self.fused:
            obs = self.stream.observer
            lp = self.stream._lpf.y if self.stream._lpf.y is not None else self._lpf_z.y
            obs.reset(lp, obs.sigma_n)
            return obs.bias
        self.tare_offset_n = self._lpf_z.y
        return self.tare_offset_n

    def reset(self):
        """Forget every sample: warm up again from the next one (bias and tare are kept)."""
        self.stream.reset()
        self.monitor.reset()
        self._rate_reset()
        self._lpf_z.reset()
        for f in self._lpf_others:
            f.reset()
        self.ready = False
        self._count = 0

    def set_passthrough(self, mode):
        """Change the pass-through mode at run time (the low-passes restart)."""
        validate_choice('passthrough', mode, PASSTHROUGH_MODES)
        for f in self._lpf_others:
            f.reset()
        self.passthrough = mode

    def step(self, stamp_ns, frame_id, values):
        """One sample in; the ``force.z`` [N] to publish or None (see the class docstring).

        Afterwards :attr:`reason` says why the output is (``'ok'``) or is not the model's
        estimate, :attr:`valid` is ``reason == 'ok'``.
        """
        action = self.guard.check(stamp_ns, frame_id, _finite6(values))
        if action >= InputGuard.NONFINITE:
            return None
        if action == InputGuard.RESET:
            self.reset()
        self._rate_update(stamp_ns)
        fz = values[2]
        estimate = self.stream.push(fz)
        self._lpf_z.update(fz)
        full = estimate is not None and self.stream.window_full
        reason = self.monitor.update(estimate if full else None, self.stream.last_features,
                                     values[0], values[1])
        s = self.saturation_n
        if abs(fz) > s or abs(values[0]) > s or abs(values[1]) > s:
            self.saturated += 1
            reason = 'saturated'
        if self.rate_mismatch:
            reason = 'rate_mismatch'
        self.reason = reason
        self.valid = reason == 'ok'
        if full:
            self.ready = True
        if self.valid:
            out = estimate
        else:
            fb = self.fallback()
            if reason == 'warming_up':
                out = fb if self.warmup == 'lowpass' else None
            else:
                self.invalid += 1
                mode = self.invalid_output
                if mode == 'fallback' or (mode == 'estimate' and reason == 'rate_mismatch'):
                    out = fb        # an estimate at the wrong input rate is never published
                elif mode == 'estimate':
                    out = estimate
                else:
                    out = None
        if self.passthrough == 'lowpass':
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
        if k % self.decimation:
            return None
        self.outputs += 1
        return out


def validate_choice(name, value, choices):
    """Raise :class:`ConfigError` unless ``value`` is one of ``choices``."""
    if value not in choices:
        raise ConfigError(f'{name}={value!r}: expected one of {choices}')


def drain(sub, callback, limit=100):
    """Call ``callback(raw)`` for up to ``limit`` messages already queued on the raw
    subscription ``sub`` (taken directly, in order): after a callback, a backlog then costs
    one executor wake-up instead of one per message. Returns the number taken."""
    handle, msg_type = sub.handle, sub.msg_type
    for i in range(limit):
        with handle:
            info = handle.take_message(msg_type, True)
        if info is None:
            return i
        callback(info[0])
    return limit


class ComputeTimer:
    """Per-callback compute times in a preallocated buffer; percentiles per report period."""

    def __init__(self, size=8192):
        self._buf = np.zeros(size, dtype=np.int64)
        self._n = 0

    def add(self, ns):
        """Record one compute time [ns] (no allocation)."""
        n = self._n
        if n < self._buf.size:
            self._buf[n] = ns
        self._n = n + 1

    def take(self):
        """``(count, p50_us, p99_us, max_us)`` since the last call; resets the period."""
        n = min(self._n, self._buf.size)
        count = self._n
        self._n = 0
        if n == 0:
            return count, float('nan'), float('nan'), float('nan')
        v = self._buf[:n]
        p50, p99 = np.percentile(v, (50, 99))
        return count, float(p50) / 1e3, float(p99) / 1e3, float(v.max()) / 1e3


# ----- rclpy helpers ------------------------------------------------------------------------
def declare(node, name, default, description, read_only=False, int_range=None,
            float_range=None, choices=None):
    """Declare one parameter with a :class:`ParameterDescriptor`; return its value.

    ``int_range``/``float_range``: ``(low, high)`` enforced by rclpy (an override outside
    raises at declaration); ``choices`` are listed in ``additional_constraints`` and checked
    here (:class:`ConfigError`).
    """
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    kwargs = {'description': description, 'read_only': read_only}
    if int_range is not None:
        kwargs['integer_range'] = [IntegerRange(from_value=int_range[0],
                                                to_value=int_range[1], step=1)]
    if float_range is not None:
        kwargs['floating_point_range'] = [FloatingPointRange(
            from_value=float(float_range[0]), to_value=float(float_range[1]), step=0.0)]
    if choices is not None:
        kwargs['additional_constraints'] = 'one of: ' + ', '.join(choices)
    value = node.declare_parameter(name, default, ParameterDescriptor(**kwargs)).value
    if choices is not None:
        validate_choice(name, value, choices)
    return value


def status(name, hardware_id, level, message, values):
    """A ``diagnostic_msgs/DiagnosticStatus``; ``level`` 'OK' | 'WARN' | 'ERROR'."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    levels = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
              'ERROR': DiagnosticStatus.ERROR}
    st = DiagnosticStatus(name=name, hardware_id=hardware_id, level=levels[level],
                          message=message)
    st.values = [KeyValue(key=k, value=_fmt(v)) for k, v in values.items()]
    return st


def _fmt(v):
    if isinstance(v, float):
        return 'nan' if v != v else f'{v:.6g}'
    return str(v)


def publish_diagnostics(node, publisher, statuses):
    """Publish ``statuses`` as one ``diagnostic_msgs/DiagnosticArray`` stamped now."""
    from diagnostic_msgs.msg import DiagnosticArray
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    arr.status = list(statuses)
    publisher.publish(arr)


def diagnostics_qos():
    """QoS of ``/diagnostics`` (reliable, depth 10, like diagnostic_updater)."""
    from rclpy.qos import QoSProfile
    return QoSProfile(depth=10)


class RateMeter:
    """Counts events; :meth:`take` returns the rate [Hz] over the wall time since last take."""

    def __init__(self):
        self.count = 0
        self._last_count = 0
        self._last_t = time.monotonic()

    def take(self):
        now = time.monotonic()
        dt = now - self._last_t
        rate = (self.count - self._last_count) / dt if dt > 0 else float('nan')
        self._last_count, self._last_t = self.count, now
        return rate


def set_thread_priority(priority):
    """Run the calling thread under ``SCHED_FIFO`` at ``priority`` (1-99; 0: leave it alone).

    Like ros2_control's controller manager (``thread_priority``, default 50): a 1 kHz loop on
    a busy host is otherwise woken late whenever the other processes' threads have the CPU.
    Returns ``None`` on success (or for 0), else the reason it was not permitted (no
    CAP_SYS_NICE / rtprio limit, not Linux): the caller logs it and runs at normal priority.
    """
    import os
    if priority == 0:
        return None
    if not hasattr(os, 'sched_setscheduler'):
        return 'SCHED_FIFO is not available on this platform'
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(priority)))
    except OSError as exc:
        return (f'SCHED_FIFO priority {priority} not permitted ({exc.strerror}); give the '
                'user an rtprio limit (/etc/security/limits.conf) or CAP_SYS_NICE')
    return None


def declare_thread_priority(node, what='the executor thread'):
    """Declare the read-only ``thread_priority`` parameter (``SCHED_FIFO`` of ``what``,
    0-99, default 0 = normal scheduling) and return it; :func:`run_node` applies it to the
    executor thread through ``node.executor_priority``."""
    value = declare(node, 'thread_priority', 0, f'SCHED_FIFO priority of {what} (0: normal '
                    'scheduling); not permitted -> a warning and normal scheduling',
                    read_only=True, int_range=(0, 99))
    node.executor_priority = value
    return value


EXECUTORS = ('events', 'single_threaded')


def make_executor(context=None):
    """The executor named by the environment variable ``GFE_EXECUTOR`` (default ``events``).

    ``events``: rclpy's ``EventsExecutor`` (``rclpy.experimental``), one callback per ready
    event, without rebuilding a wait set per wake-up: measured 98 us CPU per 1 kHz raw
    message against 317 us for ``single_threaded`` (``SingleThreadedExecutor``, the
    ``rclpy.spin`` default), which is what lets the four demo processes keep real time on two
    cores. ``single_threaded`` stays available as the fallback.
    """
    import os
    name = os.environ.get('GFE_EXECUTOR', 'events')
    validate_choice('GFE_EXECUTOR', name, EXECUTORS)
    if name == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor(context=context)
    from rclpy.executors import SingleThreadedExecutor
    return SingleThreadedExecutor(context=context)


def run_node(make_node, args=None, name='node'):
    """The Jazzy entry point around ``make_node()``; returns the process exit code.

    The executor thread runs under ``SCHED_FIFO`` at the node's ``executor_priority``
    attribute (its ``thread_priority`` parameter; 0 or absent: normal scheduling).

    Start-up errors (a bad parameter, a missing or corrupt model file) are logged as FATAL
    with the reason and give exit code 1; Ctrl-C / SIGTERM end the spin cleanly (code 0).
    """
    import gc

    import rclpy
    from rclpy.exceptions import ParameterException
    from rclpy.executors import ExternalShutdownException
    rclpy.init(args=args)
    try:
        node = make_node()
    except (GfeError, ModelFileError, ParameterException) as exc:
        rclpy.logging.get_logger(name).fatal(
            f'cannot start: {type(exc).__name__}: {exc}')
        rclpy.try_shutdown()
        return 1
    except (KeyboardInterrupt, ExternalShutdownException):
        rclpy.try_shutdown()
        return 0
    except Exception:
        if not rclpy.ok():      # SIGINT/SIGTERM during start-up invalidated the context
            return 0
        raise
    # Start-up (rclpy, numpy, torch for the model file) leaves ~180,000 objects that the
    # cyclic GC would traverse on every older-generation collection: measured 166 ms for one
    # full collection in the estimator, i.e. 166 missed 1 kHz samples. Freezing them moves them
    # out of the GC's reach (collections then take microseconds); per-message garbage is freed
    # by reference counting as before.
    gc.collect()
    gc.freeze()
    try:
        priority = getattr(node, 'executor_priority', 0)
        refused = set_thread_priority(priority)
        if refused:
            node.get_logger().warn(f'executor thread at normal priority: {refused}')
        executor = make_executor(node.context)
        executor.add_node(node)
        # spin_once in a loop, not executor.spin(): EventsExecutor.spin() of this rclpy
        # delivered no messages at all (measured: 0 of 600, spin_once: 600 of 600)
        while node.context.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # SIGTERM shuts the context down while a callback may still publish: rclpy then
        # raises RCLError ('publisher's context is invalid'); that is a clean stop too
        if rclpy.ok(context=node.context):
            raise
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
