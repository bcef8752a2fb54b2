"""impedance_controller node: the simulator's impedance controller + DOB as an rclpy node.

``ros2 run grinding_force_estimator impedance_controller --ros-args --params-file
config/impedance_controller.yaml``

The control law is :class:`grinding_force_estimator.control.ImpedanceController`, the very code
the simulator's scenarios use. One control step runs on each robot-state message (the
simulator publishes ``carrier/state`` at 1 kHz, so the loop is paced by the robot, never by a
jittery rclpy timer); no state -> no command.

Topics (relative names):

* sub ``ft_sensor/wrench_filtered`` (``force_source:=estimate``, the estimator's output) or
  ``ft_sensor/wrench`` (``force_source:=raw``, low-passed at ``raw_lowpass_hz`` in the node:
  conventional control), geometry_msgs/WrenchStamped, SensorDataQoS; ``force.z`` [N].
* sub ``carrier/state`` sensor_msgs/JointState: joints x, y, z position [m], velocity [m/s].
* sub ``~/force_command`` std_msgs/Float64 [N] (clamped to [0, force_limit_n]).
* sub ``~/target`` geometry_msgs/PointStamped [m]: position command (x, y, z).
* sub ``~/path`` nav_msgs/Path: followed point by point at ``feed_rate`` [m/s] from the
  current position command (a new target or path replaces it).
* pub ``carrier/force_command`` geometry_msgs/WrenchStamped: force x, y, z = actuator force
  [N] of the x, y, z slides; header stamp = the state's stamp; reliable.
* pub ``/diagnostics``.

Safety:

* Force limit: force commands are clamped to ``force_limit_n``; a measured force above it
  latches a RETRACT until it falls below ``0.8 * force_limit_n``. The actuator force is
  clamped to ``actuator_limit_n`` by the controller.
* Watchdog: when the last finite force message is older than ``watchdog_timeout`` [s], the
  node stops pushing and retracts. Age (``watchdog_clock``): ``stamps`` (default) = the robot
  state's header stamp minus the force message's header stamp, i.e. measured in the robot's
  own control periods, so that a stall of the whole host (the robot's states stop too) is not
  a fault, while a dead or stalled estimator trips after ``watchdog_timeout`` of robot states;
  both streams must be stamped on one clock (the fake sensor: simulated time; a robot: ROS
  time). ``wall`` = time since the force message arrived (monotonic clock). On a trip the
  position command becomes ``retract_distance`` [m] above the z at the trip and the force
  feedback is switched off (force error 0).
* After a retract: when the force is fresh again (watchdog) or fell below
  ``0.8 * force_limit_n`` (force limit), the node HOLDs the retract height in position only
  (mode ``hold``, a WARN diagnostic): it never comes back down into the part by itself. A new
  target, path or force command ends the hold and force control resumes.
* Non-finite inputs are ignored and counted; a non-finite command is never published.
"""

import math
import struct
import sys
import time

import numpy as np

from grinding_force_estimator.cdr import (FZ_OFFSET, WrenchEncoder, decode_joint_state,
                                          wrench_header)
from grinding_force_estimator.control.path import PathFollower
from grinding_force_estimator.errors import InputError
from grinding_force_estimator.nodes._common import (RateMeter, declare, declare_thread_priority,
                                                    diagnostics_qos, drain,
                                                    publish_diagnostics, run_node, status)

NODE_NAME = 'impedance_controller'
_F64 = struct.Struct('<d')
#: Clocks of the watchdog's force age (parameter ``watchdog_clock``).
WATCHDOG_CLOCKS = ('stamps', 'wall')
_NEVER = 1 << 62


def _node_base():
    from rclpy.node import Node
    return Node


class ImpedanceControllerNode(_node_base()):
    """See the module docstring."""

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped, WrenchStamped
        from nav_msgs.msg import Path
        from rclpy.qos import QoSProfile, qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from grinding_force_estimator.control import ImpedanceController, ImpedanceGains
        from grinding_force_estimator.models import LowPassFilter

        d = ImpedanceGains()
        p = {}
        p['force_source'] = declare(
            self, 'force_source', 'estimate', 'estimate = ft_sensor/wrench_filtered (the '
            'estimator), raw = ft_sensor/wrench low-passed in the node', read_only=True,
            choices=('estimate', 'raw'))
        p['raw_lowpass_hz'] = declare(self, 'raw_lowpass_hz', 5.0, 'Low-pass of the raw force '
                                      '(force_source raw) [Hz]', read_only=True,
                                      float_range=(0.1, 400.0))
        for name, unit in (('kp', 'N/m'), ('kd', 'N s/m'), ('kf', 'N/N'), ('inertia', 'kg')):
            p[name] = declare(self, name, list(getattr(d, name)),
                              f'Impedance gain {name} for x, y, z [{unit}]', read_only=True)
        p['derivative_cutoff_hz'] = declare(
            self, 'derivative_cutoff_hz', d.derivative_cutoff_hz, 'Velocity filter [Hz]',
            read_only=True, float_range=(0.1, 400.0))
        p['dob_cutoff_hz'] = declare(self, 'dob_cutoff_hz', d.dob_cutoff_hz,
                                     'Disturbance observer bandwidth [Hz]', read_only=True,
                                     float_range=(0.1, 400.0))
        p['period'] = declare(self, 'period', d.period_s, 'Control period = robot state '
                              'period [s]', read_only=True, float_range=(1e-4, 0.1))
        p['actuator_limit_n'] = declare(self, 'actuator_limit_n', d.force_limit_n,
                                        'Clamp on |actuator force| per axis [N]',
                                        read_only=True, float_range=(0.1, 5000.0))
        p['force_limit_n'] = declare(self, 'force_limit_n', 30.0, 'Largest pressing force: '
                                     'commands are clamped to it, a measured force above it '
                                     'retracts [N]', read_only=True,
                                     float_range=(0.1, 1000.0))
        p['watchdog_timeout'] = declare(self, 'watchdog_timeout', 0.015, 'Force information '
                                        'older than this -> retract [s]', read_only=True,
                                        float_range=(0.001, 10.0))
        p['watchdog_clock'] = declare(self, 'watchdog_clock', 'stamps', 'Age of the force: '
                                      'stamps = robot state stamp - force stamp (one clock), '
                                      'wall = time since it arrived', read_only=True,
                                      choices=WATCHDOG_CLOCKS)
        p['retract_distance'] = declare(self, 'retract_distance', 0.005, 'Retract target above '
                                        'the z at the trip [m]', read_only=True,
                                        float_range=(0.0, 0.5))
        p['feed_rate'] = declare(self, 'feed_rate', 0.005, 'Speed along ~/path [m/s]',
                                 float_range=(1e-6, 1.0))
        p['force_command'] = declare(self, 'force_command', 0.0, 'Initial force command [N]',
                                     read_only=True, float_range=(0.0, 1000.0))
        p['diagnostics_period'] = declare(self, 'diagnostics_period', 1.0, 'Period of '
                                          '/diagnostics [s]', read_only=True,
                                          float_range=(0.05, 60.0))
        p['thread_priority'] = declare_thread_priority(self)
        self.params = p
        self.gains = ImpedanceGains(kp=tuple(p['kp']), kd=tuple(p['kd']), kf=tuple(p['kf']),
                                    inertia=tuple(p['inertia']),
                                    derivative_cutoff_hz=p['derivative_cutoff_hz'],
                                    dob_cutoff_hz=p['dob_cutoff_hz'], period_s=p['period'],
                                    force_limit_n=p['actuator_limit_n'])
        self.controller = ImpedanceController(self.gains)
        self._raw_lpf = LowPassFilter(p['raw_lowpass_hz'], 1.0 / p['period']) \
            if p['force_source'] == 'raw' else None
        self.force_limit = p['force_limit_n']
        self.force_command = min(p['force_command'], self.force_limit)
        self.position_command = None
        self.follower = None
        self.force = None
        self._force_t = None          # monotonic time of the last finite force [s]
        self._force_ns = None         # header stamp of the last finite force [ns]
        self._step_ns = None          # stamp of the state of the current control step [ns]
        self._timeout_ns = int(round(p['watchdog_timeout'] * 1e9))
        self._wall_watchdog = p['watchdog_clock'] == 'wall'
        self.mode = 'waiting'         # waiting | control | retract | hold
        self.retract_reason = ''
        self.watchdog_trips = self.limit_trips = self.nonfinite = self.clamped = 0
        self.commands = 0
        self.missed_states = self.state_gaps = self.out_of_order_states = 0
        self._started = False
        self._state_ns = None
        self._p_last = None
        self._last_u = None
        self._period_ns = int(round(p['period'] * 1e9))
        # a gap longer than this (or the watchdog) restarts the filters instead of catching up
        self._max_steps = max(1, int(p['watchdog_timeout'] / p['period']))
        self._out = WrenchEncoder('carrier')
        self._state_names, self._state_idx = None, None
        self.malformed = 0
        self._state_rate = RateMeter()
        self._force_rate = RateMeter()

        topic = 'ft_sensor/wrench_filtered' if p['force_source'] == 'estimate' \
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
        self.create_timer(p['diagnostics_period'], self._on_diagnostics)
        self.get_logger().info(
            f'force from {self._force_sub.topic_name}; control step on each carrier/state; '
            f'gains kp={self.gains.kp} kd={self.gains.kd} kf={self.gains.kf}; '
            f'watchdog {p["watchdog_timeout"]} s, force limit {self.force_limit} N')

    # ----- inputs
    def _on_force(self, raw):
        """Raw CDR WrenchStamped (``raw=True``): only force.z [N] is read."""
        try:
            stamp_ns, _, off = wrench_header(raw)
        except InputError:
            self.malformed += 1
            return
        f = _F64.unpack_from(raw, off + FZ_OFFSET)[0]
        if not math.isfinite(f):
            self.nonfinite += 1
            return
        if self._raw_lpf is not None:
            f = self._raw_lpf.update(f)
        self.force = f
        self._force_t = time.monotonic()
        self._force_ns = stamp_ns
        self._force_rate.count += 1

    def _on_force_command(self, msg):
        v = msg.data
        if not math.isfinite(v):
            self.nonfinite += 1
            self.get_logger().warn(f'ignored non-finite force command {v!r}')
            return
        c = min(max(v, 0.0), self.force_limit)
        if c != v:
            self.clamped += 1
            self.get_logger().warn(f'force command {v} N clamped to {c} N '
                                   f'(0..force_limit_n={self.force_limit})')
        self.force_command = c
        self._end_hold('force command')

    def _on_target(self, msg):
        p = np.array([msg.point.x, msg.point.y, msg.point.z])
        if not np.isfinite(p).all():
            self.nonfinite += 1
            self.get_logger().warn(f'ignored non-finite target {p.tolist()}')
            return
        self.follower = None
        self.position_command = p
        self._end_hold('target')

    def _on_path(self, msg):
        pts = np.array([[q.pose.position.x, q.pose.position.y, q.pose.position.z]
                        for q in msg.poses]).reshape(-1, 3)
        if not np.isfinite(pts).all():
            self.nonfinite += 1
            self.get_logger().warn('ignored a path with non-finite points')
            return
        if self.position_command is None:
            self.get_logger().warn('path ignored: no robot state yet')
            return
        self.follower = PathFollower(self.position_command, pts, self.params['feed_rate'])
        self._end_hold('path')

    # ----- control step, one per robot state message
    def _on_state(self, raw):
        """Raw CDR JointState (``raw=True``): one control step (plus missed ones)."""
        self._state_rate.count += 1
        drain(self._force_sub, self._on_force)
        try:
            stamp_ns, _, names, position, velocity, _ = decode_joint_state(raw)
        except InputError:
            self.malformed += 1
            return
        try:
            pos = self._xyz(names, position, velocity)
        except InputError:
            self.nonfinite += 1
            return
        if not self._started:
            self.controller.reset(pos, self._last_u)
            self.position_command = pos.copy()
            self._started = True
            self._p_last = pos
            steps = 1
        else:
            steps = self._steps_since(stamp_ns)
            if steps == 0:          # repeated or older stamp: no new state
                self.out_of_order_states += 1
                return
        self._state_ns = stamp_ns
        if steps > self._max_steps:  # a long gap: restart the filters, holding the command
            self.state_gaps += 1
            self.controller.reset(pos, self._last_u)
            steps = 1
        elif steps > 1:
            # states lost on the way (best-effort input on a loaded host): run the missed
            # periods on positions interpolated between the last state and this one, so that
            # the derivative filter and the DOB keep seeing one period per update
            self.missed_states += steps - 1
            p0 = self._p_last
            for i in range(1, steps):
                self._step_ns = stamp_ns - (steps - i) * self._period_ns
                self._control_step(p0 + (pos - p0) * (i / steps), pos)
        self._p_last = pos
        self._step_ns = stamp_ns
        u = self._control_step(pos, pos)
        if u is None:
            return
        self._pub.publish(self._out.encode(stamp_ns, float(u[0]), float(u[1]), float(u[2]),
                                           0.0, 0.0, 0.0))
        self.commands += 1

    def _xyz(self, names, position, velocity):
        """Joints x, y, z of a decoded JointState -> position (3,) [m]; InputError if absent
        or non-finite (velocity too). The name -> index map is cached per name tuple."""
        if names != self._state_names:
            index = {n: i for i, n in enumerate(names)}
            idx = tuple(index.get(n) for n in ('x', 'y', 'z'))
            self._state_names, self._state_idx = names, idx
        idx = self._state_idx
        try:
            pos = np.array([position[idx[0]], position[idx[1]], position[idx[2]]])
        except (TypeError, IndexError):
            raise InputError(f'joint state has no position for joints x, y, z (joints: '
                             f'{list(names)})') from None
        vel = [velocity[i] for i in idx if i is not None and i < len(velocity)]
        if not (math.isfinite(pos[0]) and math.isfinite(pos[1]) and math.isfinite(pos[2])
                and all(math.isfinite(v) for v in vel)):
            raise InputError(f'joint state is not finite: position {pos}, velocity {vel}')
        return pos

    def _steps_since(self, stamp_ns):
        """Control periods [count] from the last state's stamp to ``stamp_ns`` (0: not newer)."""
        dt = stamp_ns - self._state_ns
        if dt <= 0:
            return 0
        return max(1, (dt + self._period_ns // 2) // self._period_ns)

    def _control_step(self, pos, pos_now):
        """One control period at ``pos`` [m]; the actuator force [N] (3,) or None."""
        if self.follower is not None:
            self.position_command = self.follower.advance(self.gains.period_s)
        fresh = self._force_age_ns() <= self._timeout_ns
        if self.mode == 'retract':
            if self.retract_reason == 'force limit' and self.force is not None and \
                    self.force < 0.8 * self.force_limit and fresh:
                self._end_retract()
            elif self.retract_reason == 'watchdog' and fresh:
                self._end_retract()
        elif self.mode == 'control' and not fresh:
            self._start_retract(pos_now, 'watchdog')
            self.watchdog_trips += 1
        elif self.mode == 'waiting' and fresh:
            self.mode = 'control'
        if self.mode in ('control', 'hold') and self.force > self.force_limit:
            self._start_retract(pos_now, 'force limit')
            self.limit_trips += 1
        if self.mode == 'control':
            u = self.controller.update(pos, self.force, self.position_command,
                                       self.force_command)
        else:   # waiting / retract / hold: position only, no force feedback
            u = self.controller.update(pos, 0.0, self.position_command, 0.0)
        if not np.isfinite(u).all():
            self.nonfinite += 1
            return None
        self._last_u = u
        return u

    def _force_age_ns(self):
        """Age [ns] of the last finite force (``watchdog_clock``); a huge value if none, or
        if its stamp is more than 1 s ahead of the robot's (the clocks disagree)."""
        if self._force_t is None:
            return _NEVER
        if self._wall_watchdog or self._step_ns is None:
            return int((time.monotonic() - self._force_t) * 1e9)
        age = self._step_ns - self._force_ns
        return age if age > -1_000_000_000 else _NEVER

    def _start_retract(self, pos, reason):
        self.mode = 'retract'
        self.retract_reason = reason
        self.follower = None
        self.position_command = np.array([pos[0], pos[1],
                                          pos[2] + self.params['retract_distance']])
        self.get_logger().error(f'{reason}: stop pushing, retracting to z='
                                f'{self.position_command[2]:.4f} m')

    def _end_retract(self):
        self.get_logger().warn(f'{self.retract_reason} cleared: holding the retract height '
                               'until a new target, path or force command')
        self.mode = 'hold'
        self.retract_reason = ''

    def _end_hold(self, what):
        if self.mode == 'hold':
            self.mode = 'control'
            self.get_logger().info(f'new {what}: force control resumes')

    def _on_diagnostics(self):
        age = self._force_age_ns()
        age = float('inf') if age == _NEVER else age / 1e9
        values = {'mode': self.mode, 'retract reason': self.retract_reason,
                  'force [N]': float('nan') if self.force is None else self.force,
                  'force command [N]': self.force_command,
                  'force age [s]': age, 'state rate [Hz]': self._state_rate.take(),
                  'force rate [Hz]': self._force_rate.take(), 'commands': self.commands,
                  'watchdog trips': self.watchdog_trips, 'force limit trips': self.limit_trips,
                  'non-finite inputs': self.nonfinite, 'malformed inputs': self.malformed,
                  'clamped force commands': self.clamped,
                  'missed states (caught up)': self.missed_states,
                  'state gaps (filters restarted)': self.state_gaps,
                  'out-of-order states': self.out_of_order_states}
        if self.mode == 'retract':
            level, message = 'ERROR', f'retracting: {self.retract_reason}'
        elif self.mode == 'waiting':
            level, message = 'WARN', 'waiting for force and robot state'
        elif self.mode == 'hold':
            level, message = 'WARN', 'holding after a retract: send a target, path or force'
        else:
            level, message = 'OK', 'force control'
        publish_diagnostics(self, self._diag_pub, [status(
            f'{self.get_name()}: impedance control', 'carrier', level, message, values)])


def main(args=None):
    """Console script ``impedance_controller``; returns the exit code."""
    return run_node(ImpedanceControllerNode, args=args, name=NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
