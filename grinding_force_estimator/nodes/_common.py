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
    """

    def __init__(self, estimator, sample_rate_hz=1000.0, warmup='lowpass', passthrough='raw',
                 decimation=1, max_gap_s=0.05, lowpass_cutoff_hz=5.0):
        validate_choice('warmup', warmup, WARMUP_MODES)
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

    def reset(self):
        """Forget every sample: warm up again from the next one."""
        self.stream.reset()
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
        """One sample in; the ``force.z`` [N] to publish or None (see the class docstring)."""
        action = self.guard.check(stamp_ns, frame_id, _finite6(values))
        if action >= InputGuard.NONFINITE:
            return None
        if action == InputGuard.RESET:
            self.reset()
        fz = values[2]
        estimate = self.stream.push(fz)
        if estimate is None:
            if self.warmup == 'none':
                out = None
            else:
                out = self._lpf_z.update(fz)
        else:
            self.ready = True
            out = estimate
        if self.passthrough == 'lowpass':
            o, lp = self.others, self._lpf_others
            o[0] = lp[0].update(values[0])
            o[1] = lp[1].update(values[1])
            o[2] = lp[2].update(values[3])
            o[3] = lp[3].update(values[4])
            o[4] = lp[4].update(values[5])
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


def run_node(make_node, args=None, name='node'):
    """The Jazzy entry point around ``make_node()``; returns the process exit code.

    Start-up errors (a bad parameter, a missing or corrupt model file) are logged as FATAL
    with the reason and give exit code 1; Ctrl-C / SIGTERM end the spin cleanly (code 0).
    """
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
    try:
        rclpy.spin(node)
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
