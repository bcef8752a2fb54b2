"""force_estimator node: wrist wrench in, drift-free contact-force estimate out.

``ros2 run grinding_force_estimator force_estimator --ros-args --params-file
config/force_estimator.yaml``

Topics (relative names, so ``-r`` remapping and namespaces work; the start-up log and the
diagnostics name them as resolved):

* sub ``ft_sensor/wrench`` geometry_msgs/WrenchStamped, SensorDataQoS (best effort, accepts
  reliable and best-effort publishers; ``input_reliability:=reliable`` for lossless replay).
* pub ``ft_sensor/wrench_filtered`` geometry_msgs/WrenchStamped, reliable, depth
  ``output_depth``: the input header unchanged, ``force.z`` replaced by the estimate [N],
  the other five axes passed through (``passthrough:=raw``) or low-passed (``lowpass``).
* pub ``~/validity`` diagnostic_msgs/DiagnosticArray, reliable, depth ``output_depth``, one per
  output: the input's header (stamp and frame_id, so it matches its wrench by stamp) and one
  status: level OK when the output is the model's estimate, WARN otherwise, ``message`` the
  reason (:data:`~estimator.pipeline.REASONS`: ``ok``, ``warming_up``, ...),
  ``name`` ``<node>: estimate validity``, ``hardware_id`` the input's frame_id.
* pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray every ``diagnostics_period`` s, one
  status named ``<fully qualified node name>: force estimation``, ``hardware_id`` the sensor
  (the input's frame_id).
* pub ``~/calibration`` diagnostic_msgs/DiagnosticArray at 10 Hz (fused models): the learned
  bias, drift rate, the MS law's scale, the air zeros and the time of the last one.
* pub ``~/bias`` std_msgs/Float64 at 10 Hz; srv ``~/tare`` std_srvs/Trigger (refused while the
  estimate says contact) and ``~/tare_force`` (the same without that rule; see docs/ros.md).

The input is served by a thread of its own (:class:`~grinding_force_estimator.nodes.input_loop.
InputLoop`: an rcl wait set, no executor; ``thread_priority`` and ``input_cpu`` apply to it), the
executor keeps the timers, services and parameters. Per sample it gets the raw CDR bytes,
decodes them with :mod:`grinding_force_estimator.io.cdr`, runs :meth:`EstimatorPipeline.step`
(input guard, ring buffer of 512 samples via ``EstimatorStream``, self-diagnosis, fallback,
warm-up, decimation) and publishes the received bytes with ``force.z`` replaced, and the
validity as the received header plus a prepared status: no message objects, no logging
(except on a change of state: ready, reset, rate mismatch).

:class:`EstimatorParts` holds all of it; :class:`ForceEstimatorNode` starts it at once (the
default), :mod:`grinding_force_estimator.nodes.force_estimator_managed` as a lifecycle node.
"""

import struct
import sys
import threading
import time

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.io import topics
from grinding_force_estimator.io.cdr import (FZ_OFFSET, encode_float64, patch_wrench,
                                             wrench_header, wrench_values)
from grinding_force_estimator.nodes._common import (ComputeTimer, RateMeter, declare_settings,
                                                    diagnostics_qos, publish_diagnostics,
                                                    run_node, status, until_shutdown)
from grinding_force_estimator.nodes.input_loop import InputLoop
from grinding_force_estimator.nodes.settings import EstimatorNodeSettings
from grinding_force_estimator.estimator.pipeline import REASONS, EstimatorPipeline, PipelineConfig

NODE_NAME = 'force_estimator'
_F64 = struct.Struct('<d')
#: Compute p99 above the sample period raises the "slow" warning at once; it is cleared only
#: after this many diagnostics periods in a row with p99 below _SLOW_CLEAR x the period
#: (hysteresis: a busy host's p99 hovering around the period must not flap the status).
_SLOW_CLEAR_PERIODS = 5
_SLOW_CLEAR = 0.8
TOPIC_IN = topics.relative(topics.WRIST)
TOPIC_OUT = topics.relative(topics.FILTERED)
TOPIC_VALIDITY = '~/validity'
#: Byte offset of a DiagnosticArray's status sequence after a header with an empty frame_id
#: (4 encapsulation + 8 stamp + 4 length + 1 NUL, aligned to 4).
_EMPTY_HEADER_END = 20


def validity_bodies(status_name, hardware_id):
    """``{reason: bytes}``: the CDR of a DiagnosticArray after its header, one status (level
    OK for ``'ok'``, else WARN; ``message`` the reason), for every reason of the pipeline.

    Serialised once by rclpy; a message is then the input's header bytes, padded to 4, plus
    one of these (every field after the header is at most 4-aligned, so the body does not
    depend on the header's length).
    """
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.serialization import serialize_message
    out = {}
    for reason in REASONS:
        arr = DiagnosticArray()
        arr.status = [DiagnosticStatus(
            level=DiagnosticStatus.OK if reason == 'ok' else DiagnosticStatus.WARN,
            name=status_name, message=reason, hardware_id=hardware_id)]
        out[reason] = bytes(serialize_message(arr))[_EMPTY_HEADER_END:]
    return out


def _node_base():
    from rclpy.node import Node
    return Node



def calibration_values(cal):
    """The key-values of :meth:`EstimatorPipeline.calibration` (``{}`` for None): on
    ``~/calibration`` and in ``/diagnostics``."""
    if cal is None:
        return {}
    return {'learned bias [N]': cal['bias_n'], 'drift rate [N/s]': cal['rate_n_per_s'],
            'drift rate uncertainty [N/s]': cal['rate_sigma_n_per_s'],
            'law scale': cal['scale'], 'air zeros': cal['zeros'],
            'since last zero [s]': cal['since_zero_s'],
            'last zero stamp [ns]': cal['last_zero_stamp_ns'], 'calibration state': cal['state']}

class EstimatorParts:
    """The force_estimator node's parameters, model, pipeline, topics and callbacks, on an
    rclpy node (this is mixed into :class:`ForceEstimatorNode` and the managed node).

    ``_declare()`` in the constructor; ``_configure()`` loads the model and creates the
    publishers, service and timers (``lifecycle=True``: the outputs as lifecycle publishers);
    ``_subscribe()``/``_unsubscribe()`` start and stop the input; ``_release()`` destroys
    everything ``_configure()`` made.
    """

    pipeline = None
    estimator = None
    _sub = None

    def _declare(self):
        self.node_settings = declare_settings(self, EstimatorNodeSettings)
        declare_settings(self, PipelineConfig, apply=self._set_parameter)
        # thread_priority is the input thread's (InputLoop); the executor thread runs timers,
        # services and parameters at normal priority
        self.executor_priority = 0
        # the input thread's batch vs. the executor's parameter changes, tare, diagnostics
        self._lock = threading.Lock()
        self._entities = []

    def _set_parameter(self, name, value):
        with self._lock:
            if self.pipeline is not None:   # unconfigured: _configure() reads the parameters
                self.pipeline.set(name, value)

    def _configure(self, lifecycle=False):
        """Load the model (:class:`ModelFileError` when it cannot), build the pipeline from the
        current parameters and create the outputs, the tare service and the timers."""
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger
        from grinding_force_estimator import settings as S
        from grinding_force_estimator.estimator.model_file import load_model, shipped_model_path

        ns = self.node_settings
        config = PipelineConfig(**{name: self.get_parameter(name).value
                                   for name, _, spec in S.specs(PipelineConfig) if spec.node})
        path = ns.model_path or str(shipped_model_path())
        estimator = load_model(path)       # ModelFileError stops the node
        pipeline = EstimatorPipeline(estimator, config)
        self.estimator, self.model_path, self.pipeline = estimator, path, pipeline
        self.params = dict(S.to_dict(ns), **S.to_dict(config))
        self.fqn = self.get_fully_qualified_name()
        self._status_name = f'{self.fqn}: force estimation'

        out_qos = QoSProfile(depth=ns.output_depth)
        if lifecycle:       # publish only while active
            create, destroy = self.create_lifecycle_publisher, self.destroy_lifecycle_publisher
        else:
            create, destroy = self.create_publisher, self.destroy_publisher
        self._pub = create(WrenchStamped, TOPIC_OUT, out_qos)
        self._validity_pub = create(DiagnosticArray, TOPIC_VALIDITY, out_qos)
        self._bias_pub = create(Float64, '~/bias', QoSProfile(depth=10))
        self._calibration_pub = create(DiagnosticArray, '~/calibration', QoSProfile(depth=10))
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               diagnostics_qos())
        # (destroy function, entity): what _release() frees
        self._entities = [
            (destroy, self._pub), (destroy, self._validity_pub), (destroy, self._bias_pub),
            (destroy, self._calibration_pub),
            (self.destroy_publisher, self._diag_pub),
            (self.destroy_timer, self.create_timer(0.1, self._on_bias_timer)),
            (self.destroy_service, self.create_service(Trigger, '~/tare', self._on_tare)),
            (self.destroy_service, self.create_service(Trigger, '~/tare_force',
                                                       self._on_tare_force)),
            (self.destroy_timer, self.create_timer(ns.diagnostics_period,
                                                   self._on_diagnostics))]
        self._timer = ComputeTimer()
        self._step_timer = ComputeTimer()
        self._in_rate = RateMeter()
        self._out_rate = RateMeter()
        self._ready_logged = None
        self._mismatch_logged = False
        self._slow, self._fast_periods = False, 0
        self._last_missing = self._last_gaps = 0
        self._frame_bytes, self._frame_id = None, ''
        self._validity_bodies = validity_bodies(f'{self.fqn}: estimate validity', '')
        self._header_end = _EMPTY_HEADER_END
        self.malformed = 0
        self._last_saturated = self._last_nonfinite = 0
        self._saturation_events = 0

    def _input_topic(self):
        """The input topic as resolved (remapping, namespace): the subscription's name when
        subscribed, else the name it would get."""
        if self._sub is not None:
            return self._sub.topic_name
        return self.resolve_topic_name(TOPIC_IN)

    def _subscribe(self):
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        ns = self.node_settings
        in_qos = QoSProfile(depth=ns.input_depth)
        in_qos.reliability = qos_profile_sensor_data.reliability
        in_qos.durability = qos_profile_sensor_data.durability
        if ns.input_reliability == 'reliable':
            in_qos.reliability = ReliabilityPolicy.RELIABLE
        self._sub = InputLoop(self, WrenchStamped, TOPIC_IN, in_qos, self._on_raw, self._lock,
                              priority=ns.thread_priority, cpu=ns.input_cpu)

    def _log_started(self):
        e, p = self.estimator, self.params
        self.get_logger().info(
            f'{self.fqn}: model {e.name!r} ({e.kind}) from {self.model_path}; '
            f'{self._input_topic()} -> {self._pub.topic_name}, validity on '
            f'{self._validity_pub.topic_name}; warming up ({e.warmup_samples} samples, '
            f'warmup={p["warmup"]})')

    def _unsubscribe(self):
        """Stop the input thread (after the message under way) and destroy its subscription:
        no sample is handled after this returns."""
        sub, self._sub = self._sub, None
        if sub is not None:
            sub.stop()

    def _release(self):
        self._unsubscribe()
        for destroy, entity in self._entities:
            destroy(entity)
        self._entities = []
        self.pipeline = self.estimator = None

    def destroy_node(self):
        self._unsubscribe()          # the input thread first: it publishes
        return super().destroy_node()

    # -- per message (the input thread, under self._lock): keep short
    def _on_raw(self, raw):
        """Raw CDR in, raw CDR out: no message objects on the 1 kHz path."""
        t0 = time.perf_counter_ns()
        self._in_rate.count += 1
        try:
            stamp_ns, frame, off = wrench_header(raw)
        except InputError:
            self.malformed += 1
            return
        if frame != self._frame_bytes:          # once per change of the sensor
            self._new_frame(frame)
        values = wrench_values(raw, off)
        pipe = self.pipeline
        t1 = time.perf_counter_ns()
        out = pipe.step(stamp_ns, self._frame_id, values, t0)
        self._step_timer.add(time.perf_counter_ns() - t1)
        if out is not None:
            if pipe.others_held:    # low-passed, or held over a saturation
                o = pipe.others
                buf = bytearray(raw)
                patch_wrench(buf, off, (o[0], o[1], out, o[2], o[3], o[4]))
                self._pub.publish(bytes(buf))
            else:   # the input bytes with force.z replaced
                self._pub.publish(raw[:off + FZ_OFFSET] + _F64.pack(out)
                                  + raw[off + FZ_OFFSET + 8:])
            # the input's header (padding to 4 included) + the status of this reason
            self._validity_pub.publish(raw[:self._header_end]
                                       + self._validity_bodies[pipe.reason])
            self._out_rate.count += 1
        if pipe.ready is not self._ready_logged:
            self._log_ready(pipe.ready)
        if pipe.rate.mismatch is not self._mismatch_logged:
            self._log_rate(pipe.rate.mismatch)
        if pipe.saturation.events != self._saturation_events:
            self._log_saturation()
        self._timer.add(time.perf_counter_ns() - t0)

    def _new_frame(self, frame):
        self._frame_bytes, self._frame_id = frame, frame.decode(errors='replace')
        self._header_end = (16 + len(frame) + 1 + 3) // 4 * 4
        self._validity_bodies = validity_bodies(f'{self.fqn}: estimate validity',
                                                self._frame_id)

    def _fallback_text(self):
        pipe = self.pipeline
        what = 'nothing' if pipe.config.invalid_output == 'none' else \
            'the fallback (low-passed force.z)'
        return (f'input rate {pipe.stamp_rate_hz:.0f} Hz (from stamps) is not the model\'s '
                f'{pipe.config.sample_rate_hz:.0f} Hz: publishing {what}, not estimates '
                '(validity rate_mismatch)')

    def _log_rate(self, mismatch):
        # Runs only when the rate mismatch starts or ends, not per message.
        self._mismatch_logged = mismatch
        if mismatch:
            self.get_logger().warn(self._fallback_text() + ' until the rate is back')
        elif self.pipeline.ready:
            self.get_logger().info(
                f'input rate back at {self.pipeline.stamp_rate_hz:.0f} Hz: publishing '
                'estimates')

    def _log_saturation(self):
        # Runs once per saturation event, not per message.
        s = self.pipeline.saturation
        self._saturation_events = s.events
        self.get_logger().error(
            f'input saturated (|force x, y or z| > saturation_n {s.limit_n:g} N, event '
            f'{s.events}): publishing the last clean fallback, never beyond +-{s.limit_n:g} N; '
            f'validity saturated until {s.hold} clean samples after it')

    def _log_ready(self, ready):
        # Runs only on a warm-up <-> ready transition, not per message.
        self._ready_logged = ready
        if ready:
            if self.pipeline.rate_mismatch:
                self.get_logger().warn('estimator ready, but ' + self._fallback_text())
            else:
                self.get_logger().info('estimator ready: publishing estimates')
        elif self.pipeline.guard.accepted > 1:
            g = self.pipeline.guard
            self.get_logger().warn(
                f'input reset (gaps {g.gaps}, jumps back {g.jumps_back}, frame changes '
                f'{g.frame_changes}, silences {self.pipeline.silences}): warming up again')

    # -- diagnostics
    def diagnostics_values(self):
        """The /diagnostics key-values and level; also resets the per-period statistics.

        Levels: OK; WARN for warming up, an invalid estimate, a wrong input rate, non-finite or
        saturated input, samples missing in the stamps, and for compute p99 above the sample
        period (raised at once, cleared after ``_SLOW_CLEAR_PERIODS`` periods below
        ``_SLOW_CLEAR`` x the period: a busy host's p99 around the period does not flap);
        ERROR for samples lost (stamp gaps) while the compute is slow (the node fell behind)
        and for a rate mismatch (the output is not the model's estimate).
        """
        with self._lock:
            return self._diagnostics_values()

    def _diagnostics_values(self):
        pipe = self.pipeline
        g = pipe.guard
        in_rate = self._in_rate.take()
        out_rate = self._out_rate.take()
        n, p50, p99, mx = self._timer.take()
        _, step50, step99, _ = self._step_timer.take()
        fs = pipe.config.sample_rate_hz
        period_us = 1e6 / fs
        values = {
            'node': self.fqn, 'input topic': self._input_topic(),
            'output topic': self._pub.topic_name,
            'validity topic': self._validity_pub.topic_name, 'sensor frame': self._frame_id,
            'model': self.estimator.name, 'model kind': self.estimator.kind,
            'model path': self.model_path, 'warmed up': pipe.ready,
            'input rate [Hz]': in_rate, 'output rate [Hz]': out_rate,
            'compute p50 [us]': p50, 'compute p99 [us]': p99, 'compute max [us]': mx,
            'pipeline step p50 [us]': step50, 'pipeline step p99 [us]': step99,
            'samples in': self._in_rate.count, 'samples out': self._out_rate.count,
            'non-finite inputs': g.nonfinite, 'malformed inputs': self.malformed,
            'out-of-order inputs (dropped)': g.out_of_order,
            'missing samples (stamp gaps)': g.missing, 'resets': g.resets, 'gaps': g.gaps,
            'jumps back': g.jumps_back, 'frame changes': g.frame_changes,
            'silences (wall-clock gaps)': pipe.silences,
            'valid': pipe.valid, 'reason': pipe.reason,
            'dominant frequency [Hz]': pipe.monitor.frequency_hz,
            'invalid outputs': pipe.invalid,
            'invalid_output': pipe.config.invalid_output,
            'saturated inputs': pipe.saturated,
            'input rate from stamps [Hz]': pipe.stamp_rate_hz,
            'rate mismatch': pipe.rate_mismatch,
            'bias [N]': pipe.bias_n,
        }
        values.update(calibration_values(pipe.calibration()))
        values['input thread errors'] = self._sub.errors if self._sub is not None else 0
        level, message = 'OK', 'estimating'
        problems = []
        lost = g.missing - self._last_missing + g.gaps - self._last_gaps
        self._last_missing, self._last_gaps = g.missing, g.gaps
        if n == 0:
            level, message = 'WARN', f'no input on {self._input_topic()}'
        else:
            if p99 > period_us:
                self._slow, self._fast_periods = True, 0
            elif self._slow and p99 < _SLOW_CLEAR * period_us:
                self._fast_periods += 1
                if self._fast_periods >= _SLOW_CLEAR_PERIODS:
                    self._slow = False
            elif self._slow:
                self._fast_periods = 0
            values['compute slow'] = self._slow
            if not pipe.ready:
                problems.append('warming up')
            if abs(in_rate - fs) > 0.2 * fs:
                problems.append(f'input rate {in_rate:.0f} Hz, expected {fs:.0f} Hz')
            if g.nonfinite != self._last_nonfinite:
                problems.append('non-finite input')
            if pipe.saturated != self._last_saturated:
                problems.append(f'saturated input (|force| > {pipe.config.saturation_n} N)')
            if pipe.ready and not pipe.valid:
                problems.append(f'estimate invalid: {pipe.reason}')
            if lost:
                problems.append(f'{lost} samples missing (stamp gaps)')
            if self._slow:
                problems.insert(0, f'compute p99 {p99:.0f} us above the sample period '
                                f'{period_us:.0f} us')
            if problems:
                level, message = 'WARN', '; '.join(problems)
            if self._slow and lost:     # fell behind: samples lost
                level = 'ERROR'
                message = 'samples lost, the node is too slow: ' + message
        if pipe.rate_mismatch:     # stays until the rate is back, input or not
            level = 'ERROR'
            message = self._fallback_text() + '; ' + message
        self._last_nonfinite = g.nonfinite
        self._last_saturated = pipe.saturated
        return level, message, values

    @until_shutdown
    def _on_bias_timer(self):
        self._bias_pub.publish(encode_float64(float(self.pipeline.bias_n)))
        with self._lock:
            cal = self.pipeline.calibration()
        if cal is not None:         # fused models: what the estimator learned, and when
            publish_diagnostics(self, self._calibration_pub, [status(
                f'{self.fqn}: calibration', self._frame_id, 'OK', cal['state'],
                calibration_values(cal))])

    @until_shutdown
    def _on_tare(self, request, response):
        return self._tare(response, force=False)

    @until_shutdown
    def _on_tare_force(self, request, response):
        return self._tare(response, force=True)

    def _tare(self, response, force):
        try:
            with self._lock:
                bias = self.pipeline.tare(time.perf_counter_ns(), force=force)
        except InputError as exc:
            response.success, response.message = False, str(exc)
            self.get_logger().warn(f'~/tare{"_force" if force else ""}: {exc}')
            return response
        what = 'bias' if self.pipeline.fused else 'fallback low-pass offset'
        response.success = True
        response.message = f'tared: {what} {bias:.4f} N'
        self.get_logger().info(response.message)
        return response

    @until_shutdown
    def _on_diagnostics(self):
        level, message, values = self.diagnostics_values()
        publish_diagnostics(self, self._diag_pub, [status(
            self._status_name, self._frame_id, level, message, values)])


class ForceEstimatorNode(EstimatorParts, _node_base()):
    """The estimator as an rclpy node, estimating from the start (see the module docstring)."""

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        self._declare()
        self._configure()
        self._subscribe()
        self._log_started()


def main(args=None):
    """Console script ``force_estimator``; returns the exit code (1 on a start-up error)."""
    return run_node(ForceEstimatorNode, args=args, name=NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
