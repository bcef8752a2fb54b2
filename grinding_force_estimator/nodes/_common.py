"""Shared rclpy helpers of the nodes: parameters from settings dataclasses, diagnostics, the
compute-time recorder, scheduling, the executor and the Jazzy entry point.

rclpy is imported inside the functions, so that importing this module stays cheap. The
nodes' logic is pure (:mod:`estimator.pipeline`, ``control``); this is glue.
"""

import functools
import time

import numpy as np

from grinding_force_estimator import settings as S
from grinding_force_estimator.errors import ConfigError, GfeError, ModelFileError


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
def _descriptor(spec):
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
    d = ParameterDescriptor(description=S.describe(spec), read_only=spec.read_only)
    if spec.kind is float and spec.low is not None and spec.high is not None:
        d.floating_point_range = [FloatingPointRange(
            from_value=float(spec.low), to_value=float(spec.high), step=0.0)]
    elif spec.kind is int and spec.low is not None and spec.high is not None:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high),
                                        step=1)]
    if spec.choices:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    return d


def _as_double(param):
    """``param`` (an rclpy Parameter) with an integer value, or an integer array, as the double
    or double array of the same value; any other parameter unchanged."""
    from rclpy.parameter import Parameter
    t = param.type_
    if t == Parameter.Type.INTEGER:
        return Parameter(param.name, value=float(param.value))
    if t == Parameter.Type.INTEGER_ARRAY:
        return Parameter(param.name, value=[float(v) for v in param.value])
    return param


def declare_settings(node, cls, apply=None):
    """Declare one parameter per node setting of the settings dataclass ``cls`` (default,
    description, range, choices, read-only flag from its fields) and return ``cls`` built from
    their values. Raises :class:`ConfigError` naming a bad value (the node then stops with a
    FATAL message).

    Double (and double-array) parameters also accept integers, at start-up (``-p
    saturation_n:=50``, ``kp: [700, 700, 150]`` in a YAML file) and at run time (``ros2 param
    set ... saturation_n 50``): the value is stored as a double, so ``ros2 param get``
    shows the type the parameter is declared with (read-only ones too). Run-time changes are
    checked against the fields on set (:func:`settings_callback`) and handed to ``apply(name,
    value)`` (when given) after rclpy accepted the whole change (:func:`settings_applier`).
    """
    doubles = {name for name, _, spec in S.specs(cls) if spec.node and spec.kind in (float,
                                                                                   tuple)}
    # rclpy takes a declared parameter's value from the overrides (command line, YAML files,
    # parameter_overrides); an integer there would make a double parameter's declaration fail
    # ("expected DOUBLE got INTEGER"), so it becomes a double before the declaration
    overrides = getattr(node, '_parameter_overrides', None)
    if isinstance(overrides, dict):
        for name in doubles & set(overrides):
            overrides[name] = _as_double(overrides[name])
    values = {}
    for name, default, spec in S.specs(cls):
        if not spec.node:
            continue
        if spec.kind is tuple:
            default = list(default)
        values[name] = node.declare_parameter(name, default, _descriptor(spec)).value
    known = getattr(node, '_gfe_double_parameters', None)
    if known is None:
        known = node._gfe_double_parameters = set()

        def as_double(params):       # ros2 param set NAME 50 on a double parameter
            return [_as_double(p) if p.name in known else p for p in params]
        node.add_pre_set_parameters_callback(as_double)
    known |= doubles
    node.add_on_set_parameters_callback(settings_callback((cls,)))
    if apply is not None:
        node.add_post_set_parameters_callback(settings_applier(node, (cls,), apply))
    return cls(**values)


def _fields(classes):
    return {name: spec for cls in classes for name, _, spec in S.specs(cls) if spec.node}


def settings_callback(classes):
    """An on-set-parameters callback for the settings of ``classes``: every changed value is
    checked against its field (:func:`grinding_force_estimator.settings.check`); a refusal
    names the value. Nothing is applied here: rclpy may still refuse the change (another
    callback, another value of the same batch), so values are applied only once the whole
    change is accepted (:func:`settings_applier`). Parameters of other classes pass
    untouched."""
    from rcl_interfaces.msg import SetParametersResult
    fields = _fields(classes)

    def callback(params):
        try:
            for prm in params:
                spec = fields.get(prm.name)
                if spec is not None:
                    S.check(prm.name, prm.value, spec)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)
    return callback


def settings_applier(node, classes, apply):
    """A post-set-parameters callback (rclpy calls it after it accepted and stored the whole
    change, as ros2/demos' ``set_parameters_callback`` example does): ``apply(name, value)``
    for each parameter of ``classes`` in the change, ``value`` checked and coerced as on set
    (an integer for a double taken as the double). An error here cannot refuse the change
    any more: it is logged."""
    fields = _fields(classes)

    def callback(params):
        for prm in params:
            spec = fields.get(prm.name)
            if spec is None:
                continue
            try:
                apply(prm.name, S.check(prm.name, prm.value, spec))
            except GfeError as exc:
                node.get_logger().error(f'parameter {prm.name}={prm.value!r} accepted but '
                                        f'not applied: {exc}')
    return callback


def until_shutdown(method):
    """Decorate a node's callback method so that Ctrl-C / SIGTERM arriving while it runs end
    the node quietly, as they do between callbacks. Either the signal's KeyboardInterrupt is
    raised inside the callback, or rclpy's handler has shut the context down under it and a
    publish raises "publisher's context is invalid"; the executor logged both as FATAL on an
    otherwise clean stop (measured: 3 of 6 Ctrl-C under 1 kHz input). A KeyboardInterrupt shuts
    the node's context down (the spin loop then ends); any other error while the context is
    valid propagates."""
    @functools.wraps(method)
    def callback(self, *args):
        try:
            return method(self, *args)
        except KeyboardInterrupt:
            try:
                self.context.try_shutdown()
            except Exception:
                # rclpy's signal handler shut the context down between try_shutdown's check
                # and its call ("rcl_shutdown already called": 1 CI run in ~10): stopped
                if self.context.ok():
                    raise
        except Exception as exc:
            if self.context.ok() and not _is_shutdown_error(exc):
                raise
    return callback


def _is_shutdown_error(exc):
    """True for the errors a stop racing a callback raises while ``context.ok()`` can still
    say True: rclpy's SIGINT handler shuts the rcl context down from C, and a log line going to
    ``/rosout`` in that window raises "Failed to publish log message to rosout: publisher's
    context is invalid" (1 CI run: the executor logged it as FATAL)."""
    return 'context is invalid' in str(exc)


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
