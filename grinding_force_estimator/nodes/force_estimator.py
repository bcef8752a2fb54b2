"""force_estimator node: wrist wrench in, drift-free contact-force estimate out.

``ros2 run grinding_force_estimator force_estimator --ros-args --params-file
config/force_estimator.yaml``

Topics (relative names, so ``-r`` remapping and namespaces work):

* sub ``ft_sensor/wrench`` geometry_msgs/WrenchStamped, SensorDataQoS (best effort, accepts
  reliable and best-effort publishers; ``input_reliability:=reliable`` for lossless replay).
* pub ``ft_sensor/wrench_filtered`` geometry_msgs/WrenchStamped, reliable, depth
  ``output_depth``: the input header unchanged, ``force.z`` replaced by the estimate [N],
  the other five axes passed through (``passthrough:=raw``) or low-passed (``lowpass``).
* pub ``/diagnostics`` diagnostic_msgs/DiagnosticArray every ``diagnostics_period`` s.

* pub ``~/valid`` std_msgs/Bool with each output; ``~/bias`` std_msgs/Float64 at 10 Hz;
  srv ``~/tare`` std_srvs/Trigger (see docs/ros.md).

Per sample the callback gets the raw CDR bytes (``raw=True``), decodes them with
:mod:`grinding_force_estimator.io.cdr`, runs :meth:`EstimatorPipeline.step` (input guard, ring
buffer of 512 samples via ``EstimatorStream``, self-diagnosis, fallback, warm-up, decimation)
and publishes the received bytes with ``force.z`` replaced: no message objects, no logging.
"""

import struct
import sys
import time

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.io import topics
from grinding_force_estimator.io.cdr import (FZ_OFFSET, encode_bool, encode_float64,
                                             patch_wrench, wrench_header, wrench_values)
from grinding_force_estimator.nodes._common import (ComputeTimer, RateMeter, declare_settings,
                                                    diagnostics_qos, publish_diagnostics,
                                                    run_node, status)
from grinding_force_estimator.nodes.settings import EstimatorNodeSettings
from grinding_force_estimator.pipeline import EstimatorPipeline, PipelineConfig

NODE_NAME = 'force_estimator'
_F64 = struct.Struct('<d')
_VALID, _INVALID = encode_bool(True), encode_bool(False)
_DRAIN = 100          # most queued messages taken per executor wake-up
TOPIC_IN = topics.relative(topics.WRIST)
TOPIC_OUT = topics.relative(topics.FILTERED)


def _node_base():
    from rclpy.node import Node
    return Node


class ForceEstimatorNode(_node_base()):
    """The estimator as an rclpy node (see the module docstring)."""

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import (QoSProfile, ReliabilityPolicy, qos_profile_sensor_data)
        from diagnostic_msgs.msg import DiagnosticArray
        from std_msgs.msg import Bool, Float64
        from std_srvs.srv import Trigger
        from grinding_force_estimator import settings as S
        from grinding_force_estimator.model_file import load_model, shipped_model_path

        self.node_settings = ns = declare_settings(self, EstimatorNodeSettings)
        config = declare_settings(self, PipelineConfig,
                                  apply=lambda name, value: self.pipeline.set(name, value))
        self.executor_priority = ns.thread_priority
        p = dict(S.to_dict(ns), **S.to_dict(config))
        self.params = p

        path = ns.model_path or str(shipped_model_path())
        self.estimator = load_model(path)       # ModelFileError stops the node
        self.model_path = path
        self.pipeline = EstimatorPipeline(self.estimator, config)

        in_qos = QoSProfile(depth=p['input_depth'])
        in_qos.reliability = qos_profile_sensor_data.reliability
        in_qos.durability = qos_profile_sensor_data.durability
        if p['input_reliability'] == 'reliable':
            in_qos.reliability = ReliabilityPolicy.RELIABLE
        self._pub = self.create_publisher(WrenchStamped, TOPIC_OUT,
                                          QoSProfile(depth=p['output_depth']))
        self._sub = self.create_subscription(WrenchStamped, TOPIC_IN, self._on_wrench, in_qos,
                                             raw=True)
        self._valid_pub = self.create_publisher(Bool, '~/valid',
                                                QoSProfile(depth=p['output_depth']))
        self._bias_pub = self.create_publisher(Float64, '~/bias', QoSProfile(depth=10))
        self.create_timer(0.1, self._on_bias_timer)
        self.create_service(Trigger, '~/tare', self._on_tare)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               diagnostics_qos())
        self._timer = ComputeTimer()
        self._in_rate = RateMeter()
        self._out_rate = RateMeter()
        self._ready_logged = None
        self._frame_bytes, self._frame_id = None, None
        self.malformed = 0
        self._last_saturated = 0
        self._diag_timer = self.create_timer(p['diagnostics_period'], self._on_diagnostics)
        self.get_logger().info(
            f'model {self.estimator.name!r} ({self.estimator.kind}) from {path}; '
            f'{TOPIC_IN} -> {TOPIC_OUT}; warming up '
            f'({self.estimator.warmup_samples} samples, warmup={p["warmup"]})')

    # -- per message: keep short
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
        if frame != self._frame_bytes:          # decode the frame_id once per change
            self._frame_bytes, self._frame_id = frame, frame.decode(errors='replace')
        values = wrench_values(raw, off)
        pipe = self.pipeline
        out = pipe.step(stamp_ns, self._frame_id, values, t0)
        if out is not None:
            if pipe.config.passthrough == 'lowpass':
                o = pipe.others
                buf = bytearray(raw)
                patch_wrench(buf, off, (o[0], o[1], out, o[2], o[3], o[4]))
                self._pub.publish(bytes(buf))
            else:   # the input bytes with force.z replaced
                self._pub.publish(raw[:off + FZ_OFFSET] + _F64.pack(out)
                                  + raw[off + FZ_OFFSET + 8:])
            self._valid_pub.publish(_VALID if pipe.valid else _INVALID)
            self._out_rate.count += 1
        if pipe.ready is not self._ready_logged:
            self._log_ready(pipe.ready)
        self._timer.add(time.perf_counter_ns() - t0)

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
        g = self.pipeline.guard
        in_rate = self._in_rate.take()
        out_rate = self._out_rate.take()
        n, p50, p99, mx = self._timer.take()
        period_us = 1e6 / self.pipeline.config.sample_rate_hz
        values = {
            'model': self.estimator.name, 'model kind': self.estimator.kind,
            'model path': self.model_path, 'warmed up': self.pipeline.ready,
            'input rate [Hz]': in_rate, 'output rate [Hz]': out_rate,
            'compute p50 [us]': p50, 'compute p99 [us]': p99, 'compute max [us]': mx,
            'samples in': self._in_rate.count, 'samples out': self._out_rate.count,
            'non-finite inputs': g.nonfinite, 'malformed inputs': self.malformed,
            'out-of-order inputs (dropped)': g.out_of_order,
            'missing samples (stamp gaps)': g.missing, 'resets': g.resets, 'gaps': g.gaps,
            'jumps back': g.jumps_back, 'frame changes': g.frame_changes,
            'silences (wall-clock gaps)': self.pipeline.silences,
            'valid': self.pipeline.valid, 'reason': self.pipeline.reason,
            'dominant frequency [Hz]': self.pipeline.monitor.frequency_hz,
            'invalid outputs': self.pipeline.invalid,
            'invalid_output': self.pipeline.config.invalid_output,
            'saturated inputs': self.pipeline.saturated,
            'input rate from stamps [Hz]': self.pipeline.stamp_rate_hz,
            'rate mismatch': self.pipeline.rate_mismatch,
            'bias [N]': self.pipeline.bias_n,
        }
        level, message = 'OK', 'estimating'
        problems = []
        if n == 0:
            level, message = 'WARN', f'no input on {self._sub.topic_name}'
        else:
            if not self.pipeline.ready:
                problems.append('warming up')
            fs = self.pipeline.config.sample_rate_hz
            if abs(in_rate - fs) > 0.2 * fs:
                problems.append(f'input rate {in_rate:.0f} Hz, expected '
                                f'{self.pipeline.config.sample_rate_hz:.0f} Hz')
            if g.nonfinite != getattr(self, '_last_nonfinite', 0):
                problems.append('non-finite input')
            if self.pipeline.saturated != self._last_saturated:
                problems.append(f'saturated input (|force| > '
                                f'{self.pipeline.config.saturation_n} N)')
            if self.pipeline.ready and not self.pipeline.valid:
                problems.append(f'estimate invalid: {self.pipeline.reason}')
            if problems:
                level, message = 'WARN', '; '.join(problems)
            if p99 > period_us:     # the other problems stay in the message
                level = 'ERROR'
                message = '; '.join([f'compute p99 {p99:.0f} us exceeds the sample period '
                                     f'{period_us:.0f} us'] + problems)
        if self.pipeline.rate_mismatch:     # stays until the rate is back, input or not
            level = 'ERROR'
            what = 'nothing' if self.pipeline.config.invalid_output == 'none' else 'the fallback'
            message = (f'input rate {self.pipeline.stamp_rate_hz:.0f} Hz (from stamps) is '
                       f"not the model's {self.pipeline.config.sample_rate_hz:.0f} Hz: "
                       f'publishing {what}; ' + message)
        self._last_nonfinite = g.nonfinite
        self._last_saturated = self.pipeline.saturated
        return level, message, values

    def _on_bias_timer(self):
        self._bias_pub.publish(encode_float64(float(self.pipeline.bias_n)))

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

    def _on_diagnostics(self):
        level, message, values = self.diagnostics_values()
        publish_diagnostics(self, self._diag_pub, [status(
            f'{self.get_name()}: force estimation', self.estimator.name, level, message,
            values)])


def main(args=None):
    """Console script ``force_estimator``; returns the exit code (1 on a start-up error)."""
    return run_node(ForceEstimatorNode, args=args, name=NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
