"""impedance_controller node: the simulator's impedance controller + DOB as an rclpy node.

``ros2 run grinding_force_estimator impedance_controller --ros-args --params-file
config/impedance_controller.yaml``

A thin adapter: the node converts messages (raw CDR for the 1 kHz force and state streams),
declares its parameters from :class:`~grinding_force_estimator.control.config.ControllerConfig`
and hands everything to :class:`~grinding_force_estimator.control.safety.SafetyController`,
the pure state machine that holds the node's logic: the impedance law
(:class:`~grinding_force_estimator.control.ImpedanceController`, the very code the simulator's
scenarios use), the force watchdog, retract, hold, force limit, path following and the refusal
of non-finite inputs; its docstring has the table of modes and transitions. One control step
runs on each robot-state message (the simulator publishes ``carrier/state`` at 1 kHz, so the
loop is paced by the robot, never by a jittery rclpy timer); no state -> no command.

Topics (relative names):

* sub ``ft_sensor/wrench_filtered`` (``force_source:=estimate``, the estimator's output) or
  ``ft_sensor/wrench`` (``force_source:=raw``, low-passed at ``raw_lowpass_hz`` in the node:
  conventional control), geometry_msgs/WrenchStamped, SensorDataQoS; ``force.z`` [N].
* sub ``carrier/state`` sensor_msgs/JointState: joints x, y, z position [m], velocity [m/s];
  effort [N], when the robot reports it, is the actuator force it applied (the DOB integrates
  that instead of the last command: no wind-up against a drive that held on late commands).
* sub ``~/force_command`` std_msgs/Float64 [N] (clamped to [0, force_limit_n]).
* sub ``~/target`` geometry_msgs/PointStamped [m]: position command (x, y, z).
* sub ``~/path`` nav_msgs/Path: followed point by point at ``feed_rate`` [m/s] from the
  current position command (a new target or path replaces it).
* pub ``carrier/force_command`` geometry_msgs/WrenchStamped: force x, y, z = actuator force
  [N] of the x, y, z slides; header stamp = the state's stamp; reliable.
* pub ``/diagnostics``.

Safety (details in :mod:`grinding_force_estimator.control.safety`): modes ``waiting``,
``control``, ``retract`` (reason ``watchdog`` or ``force limit``) and ``hold``. A force older than
``watchdog_timeout`` (``watchdog_clock``: ``stamps`` = robot state stamp - force stamp, both on
one clock, so a stall of the whole host is not a fault; ``wall`` = time since it arrived, the
node's monotonic clock) or above ``force_limit_n`` -> stop pushing and retract
``retract_distance`` above the z at the trip; when that clears (fresh force again; below 80 %
of the limit) the node holds the retract height in position only until a new target, path or
force command. Force commands are clamped to ``[0, force_limit_n]``; the actuator force to
``actuator_limit_n``. Non-finite inputs are ignored and counted; a non-finite command is never
published. Each transition is logged (retract ERROR, cleared WARN, resume INFO).

Late inputs (a busy host): a step whose force is older than ``max_input_age`` is held (the
carrier kept where it is, the path paused, no force feedback, nothing integrates the stale
force); robot states lost while the node was late are one law update over their periods
(no wind-up); a backlog of queued states is skipped to the newest. More than
``max_late_fraction`` of the periods in ``late_window`` late -> retract (reason ``late
steps``); a carrier faster than ``velocity_limit`` or farther than ``max_position_error`` from
its command -> retract; the position command moves at most ``max_speed`` and stays in the
workspace box. The diagnostics count held steps, late periods and each trip, and say what a
waiting node waits for.
"""

import dataclasses
import struct
import sys
import time

from grinding_force_estimator.io.cdr import (FZ_OFFSET, WrenchEncoder, decode_joint_state,
                                          wrench_header)
from grinding_force_estimator.control.config import WATCHDOG_CLOCKS, ControllerConfig
from grinding_force_estimator.control.path import PathFollower
from grinding_force_estimator.control.safety import NEVER_NS, SafetyController
from grinding_force_estimator.errors import InputError
from grinding_force_estimator.nodes._common import (RateMeter, declare_settings,
                                                    diagnostics_qos, drain,
                                                    publish_diagnostics, run_node, status)
from grinding_force_estimator.nodes.settings import ControllerNodeSettings

NODE_NAME = 'impedance_controller'
_F64 = struct.Struct('<d')
_NAN = float('nan')
__all__ = ['ImpedanceControllerNode', 'PathFollower', 'WATCHDOG_CLOCKS', 'main']


def _node_base():
    from rclpy.node import Node
    return Node


class ImpedanceControllerNode(_node_base()):
    """See the module docstring. ``self.safety`` is the :class:`SafetyController`."""

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped, WrenchStamped
        from nav_msgs.msg import Path
        from rclpy.qos import QoSProfile, qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        self.config = declare_settings(self, ControllerConfig, apply=self._set_parameter)
        self.executor_priority = declare_settings(self, ControllerNodeSettings).thread_priority
        self.safety = SafetyController(self.config)
        self.commands = self.malformed = self.skipped_states = 0
        self._state_names, self._state_idx = None, None
        self._out = WrenchEncoder('carrier')
        self._state_rate = RateMeter()
        self._force_rate = RateMeter()

        topic = 'ft_sensor/wrench_filtered' if self.config.force_source == 'estimate' \
            else 'ft_sensor/wrench'
        # each control step first takes the force messages already queued (drain), so that the
        # watchdog judges the newest force, not one that waits behind the state in the queue
        self._force_sub = self.create_subscription(WrenchStamped, topic, self._on_force,
                                                   qos_profile_sensor_data, raw=True)
        self._state_sub = self.create_subscription(JointState, 'carrier/state',
                                                   self._on_state, qos_profile_sensor_data,
                                                   raw=True)
        self.create_subscription(Float64, '~/force_command', self._on_force_command, 10)
        self.create_subscription(PointStamped, '~/target', self._on_target, 10)
        self.create_subscription(Path, '~/path', self._on_path, 10)
        self._pub = self.create_publisher(WrenchStamped, 'carrier/force_command',
                                          QoSProfile(depth=100))
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               diagnostics_qos())
        self.create_timer(self.config.diagnostics_period, self._on_diagnostics)
        g = self.config
        self.get_logger().info(
            f'force from {self._force_sub.topic_name}; control step on each carrier/state; '
            f'gains kp={g.kp} kd={g.kd} kf={g.kf}; '
            f'watchdog {g.watchdog_timeout} s, force limit {g.force_limit_n} N')

    def _set_parameter(self, name, value):
        """A run-time parameter change (already checked): ``feed_rate``, the only one, is read
        by the state machine when a path arrives."""
        self.config = dataclasses.replace(self.config, **{name: value})
        self.safety.config = self.config

    # ----- inputs
    def _on_force(self, raw):
        """Raw CDR WrenchStamped (``raw=True``): only force.z [N] is read."""
        try:
            stamp_ns, _, off = wrench_header(raw)
        except InputError:
            self.malformed += 1
            return
        try:
            self.safety.on_force(_F64.unpack_from(raw, off + FZ_OFFSET)[0], stamp_ns,
                                 time.monotonic_ns())
        except InputError:
            return                  # non-finite: refused and counted by the state machine
        self._force_rate.count += 1

    def _on_force_command(self, msg):
        v = msg.data
        try:
            transition = self.safety.on_force_command(v)
        except InputError as exc:
            self.get_logger().warn(str(exc))
            return
        c = self.safety.force_command
        if c != v:
            self.get_logger().warn(f'force command {v} N clamped to {c} N '
                                   f'(0..force_limit_n={self.config.force_limit_n})')
        self._log(transition)

    def _on_target(self, msg):
        try:
            self._log(self.safety.on_target((msg.point.x, msg.point.y, msg.point.z)))
        except InputError as exc:
            self.get_logger().warn(str(exc))

    def _on_path(self, msg):
        pts = [(q.pose.position.x, q.pose.position.y, q.pose.position.z) for q in msg.poses]
        try:
            self._log(self.safety.on_path(pts))
        except InputError as exc:
            self.get_logger().warn(str(exc))

    def _log(self, transition):
        """Log a state-machine transition at its level (one call site per level: rclpy
        refuses a second severity from one line)."""
        if transition is None:
            return
        level, message, logger = transition.level, transition.message, self.get_logger()
        if level == 'error':
            logger.error(message)
        elif level == 'warn':
            logger.warn(message)
        elif level == 'info':
            logger.info(message)
        else:
            logger.debug(message)

    # ----- control step, one per robot state message
    def _on_state(self, raw):
        """Raw CDR JointState (``raw=True``): one control step on the newest robot state.

        States queued behind this one (the node was late: descheduled, a stalled vCPU) are
        taken first and only the newest is controlled on (one law update spanning the missed
        periods), so that a backlog is not answered state by state with commands for robot
        states that are already past; they are counted as ``skipped_states``."""
        queued = []
        drain(self._state_sub, queued.append)
        if queued:
            self.skipped_states += len(queued)
            raw = queued[-1]
        self._state_rate.count += 1 + len(queued)
        drain(self._force_sub, self._on_force)
        try:
            stamp_ns, _, names, position, velocity, effort = decode_joint_state(raw)
        except InputError:
            self.malformed += 1
            return
        pos, vel = self._xyz(names, position, velocity)
        idx = self._state_idx           # effort: what the drive applied, when it says so
        applied = [effort[i] for i in idx if i is not None and i < len(effort)] \
            if effort else None
        try:
            cmd = self.safety.step(stamp_ns, pos, vel, time.monotonic_ns(), applied)
        except InputError:
            return                  # non-finite or missing joints: refused and counted
        if cmd is None:
            return                  # a repeated or older stamp
        for t in cmd.transitions:
            self._log(t)
        u = cmd.force
        if u is None:
            return
        self._pub.publish(self._out.encode(stamp_ns, float(u[0]), float(u[1]), float(u[2]),
                                           0.0, 0.0, 0.0))
        self.commands += 1

    def _xyz(self, names, position, velocity):
        """Joints x, y, z of a decoded JointState -> (position [m], velocities [m/s] of those
        present); a joint without a position reads NaN, which the state machine refuses. The
        name -> index map is cached per name tuple."""
        if names != self._state_names:
            index = {n: i for i, n in enumerate(names)}
            self._state_idx = tuple(index.get(n) for n in ('x', 'y', 'z'))
            self._state_names = names
        idx = self._state_idx
        n = len(position)
        pos = [position[i] if i is not None and i < n else _NAN for i in idx]
        vel = [velocity[i] for i in idx if i is not None and i < len(velocity)]
        return pos, vel

    def _on_diagnostics(self):
        level, message = self.safety.health(time.monotonic_ns())
        publish_diagnostics(self, self._diag_pub, [status(
            f'{self.get_name()}: impedance control', 'carrier', level, message,
            self.diagnostic_values())])

    def diagnostic_values(self):
        """The key-values of the node's diagnostics status (rates since the last call)."""
        s = self.safety
        age = s.force_age_ns(time.monotonic_ns())
        return {'mode': s.mode, 'retract reason': s.retract_reason,
                'force [N]': _NAN if s.force is None else s.force,
                'force command [N]': s.force_command,
                'force age [s]': float('inf') if age == NEVER_NS else age / 1e9,
                'state rate [Hz]': self._state_rate.take(),
                'force rate [Hz]': self._force_rate.take(), 'commands': self.commands,
                'watchdog trips': s.watchdog_trips, 'force limit trips': s.limit_trips,
                'non-finite inputs': s.nonfinite, 'malformed inputs': self.malformed,
                'clamped force commands': s.clamped,
                'missed states (caught up)': s.missed_states,
                'state gaps (filters restarted)': s.state_gaps,
                'out-of-order states': s.out_of_order_states,
                'skipped queued states': self.skipped_states,
                'held steps (stale force)': s.held_steps,
                'path waits (tool approaching)': s.approach_steps,
                'late periods': s.late_periods,
                'late fraction (window)': s.late_fraction,
                'late-step trips': s.late_trips, 'velocity trips': s.velocity_trips,
                'position error trips': s.position_error_trips,
                'last retract reason': s.last_retract_reason}


def main(args=None):
    """Console script ``impedance_controller``; returns the exit code."""
    return run_node(ImpedanceControllerNode, args=args, name=NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
