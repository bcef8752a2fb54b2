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
* pub ``~/bias`` std_msgs/Float64 at 10 Hz; srv ``~/tare`` std_srvs/Trigger (see docs/ros.md).

Per sample the callback gets the raw CDR bytes (``raw=True``), decodes them with
:mod:`grinding_force_estimator.io.cdr`, runs :meth:`EstimatorPipeline.step` (input guard, ring
buffer of 512 samples via ``EstimatorStream``, self-diagnosis, fallback, warm-up, decimation)
and publishes the received bytes with ``force.z`` replaced, and the validity as the received
header plus a prepared status: no message objects, no logging.

:class:`EstimatorParts` holds all of it; :class:`ForceEstimatorNode` starts it at once (the
default), :mod:`grinding_force_estimator.nodes.force_estimator_managed` as a lifecycle node.
"""

import struct
import sys
import time

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.io import topics
from grinding_force_estimator.io.cdr import (FZ_OFFSET, encode_float64, patch_wrench,
                                             wrench_header, wrench_values)
from grinding_force_estimator.nodes._common import (ComputeTimer, RateMeter, declare_settings,
                                                    diagnostics_qos, publish_diagnostics,
                                                    run_node, status, until_shutdown)
from grinding_force_estimator.nodes.settings import EstimatorNodeSettings
from grinding_force_estimator.estimator.pipeline import REASONS, EstimatorPipeline, PipelineConfig

NODE_NAME = 'force_estimator'
_F64 = struct.Struct('<d')
_DRAIN = 100          # most queued messages taken per executor wake-up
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
        self.executor_priority = self.node_settings.thread_priority
        self._entities = []

    def _set_parameter(self, name, value):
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
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               diagnostics_qos())
        # (destroy function, entity): what _release() frees
        self._entities = [
            (destroy, self._pub), (destroy, self._validity_pub), (destroy, self._bias_pub),
            (self.destroy_publisher, self._diag_pub),
            (self.destroy_timer, self.create_timer(0.1, self._on_bias_timer)),
            (self.destroy_service, self.create_service(Trigger, '~/tare', self._on_tare)),
            (self.destroy_timer, self.create_timer(ns.diagnostics_period,
                                                   self._on_diagnostics))]
        self._timer = ComputeTimer()
        self._step_timer = ComputeTimer()
        self._in_rate = RateMeter()
        self._out_rate = RateMeter()
        self._ready_logged = None
        self._frame_bytes, self._frame_id = None, ''
        self._validity_bodies = validity_bodies(f'{self.fqn}: estimate validity', '')
        self._header_end = _EMPTY_HEADER_END
        self.malformed = 0
        self._last_saturated = self._last_nonfinite = 0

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
        self._sub = self.create_subscription(WrenchStamped, TOPIC_IN, self._on_wrench, in_qos,
                                             raw=True)

    def _log_started(self):
        e, p = self.estimator, self.params
        self.get_logger().info(
            f'{self.fqn}: model {e.name!r} ({e.kind}) from {self.model_path}; '
            f'{self._input_topic()} -> {self._pub.topic_name}, validity on '
            f'{self._validity_pub.topic_name}; warming up ({e.warmup_samples} samples, '
            f'warmup={p["warmup"]})')

    def _unsubscribe(self):
        if self._sub is not None:
            self.destroy_subscription(self._sub)
            self._sub = None

    def _release(self):
        self._unsubscribe()
        for destroy, entity in self._entities:
            destroy(entity)
        self._entities = []
        self.pipeline = self.estimator = None

    # -- per message: keep short
    @until_shutdown
    def _on_wrench(self, raw):
        """Raw CDR in (``raw=True``), raw CDR out: no message objects on the 1 kHz path.

        Then takes what queued up meanwhile (up to ``_DRAIN`` messages) straight from the
        subscription: a backlog (a burst, a CPU-starved moment) costs one executor wake-up
        instead of one per message, so it is worked off faster. Order is unchanged.
        """
        self._on_raw(raw)
        sub = self._sub
        handle, msg_type = sub.handle, sub.msg_type
        for _ in range(_DRAIN):
            with handle:
                info = handle.take_message(msg_type, True)
            if info is None:
                break
            self._on_raw(info[0])

    def _on_raw(self, raw):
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
            if pipe.config.passthrough == 'lowpass':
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
        self._timer.add(time.perf_counter_ns() - t0)

    def _new_frame(self, frame):
        self._frame_bytes, self._frame_id = frame, frame.decode(errors='replace')
        self._header_end = (16 + len(frame) + 1 + 3) // 4 * 4
        self._validity_bodies = validity_bodies(f'{self.fqn}: estimate validity',
                                                self._frame_id)

    def _log_ready(self, ready):
        # Runs only on a warm-up <-> ready transition, not per message.
        self._ready_logged = ready
        if ready:
            self.get_logger().info('estimator ready: publishing estimates')
        elif self.pipeline.guard.accepted > 1:
            g = self.pipeline.guard
            self.get_logger().warn(
                f'input reset (gaps {g.gaps}, jumps back {g.jumps_back}, frame changes '
                f'{g.frame_changes}, silences {self.pipeline.silences}): warming up again')

    # -- diagnostics
    def diagnostics_values(self):
        """The /diagnostics key-values and level; also resets the per-period statistics."""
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
        level, message = 'OK', 'estimating'
        problems = []
        if n == 0:
            level, message = 'WARN', f'no input on {self._input_topic()}'
        else:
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
            if problems:
                level, message = 'WARN', '; '.join(problems)
            if p99 > period_us:     # the other problems stay in the message
                level = 'ERROR'
                message = '; '.join([f'compute p99 {p99:.0f} us exceeds the sample period '
                                     f'{period_us:.0f} us'] + problems)
        if pipe.rate_mismatch:     # stays until the rate is back, input or not
            level = 'ERROR'
            what = 'nothing' if pipe.config.invalid_output == 'none' else 'the fallback'
            message = (f'input rate {pipe.stamp_rate_hz:.0f} Hz (from stamps) is '
                       f"not the model's {fs:.0f} Hz: publishing {what}; " + message)
        self._last_nonfinite = g.nonfinite
        self._last_saturated = pipe.saturated
        return level, message, values

    @until_shutdown
    def _on_bias_timer(self):
        self._bias_pub.publish(encode_float64(float(self.pipeline.bias_n)))

    @until_shutdown
    def _on_tare(self, request, response):
        try:
            bias = self.pipeline.tare(time.perf_counter_ns())
        except InputError as exc:
            response.success, response.message = False, str(exc)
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
