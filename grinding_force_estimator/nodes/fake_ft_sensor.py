"""fake_ft_sensor node: the MuJoCo grinder in real time at 1 kHz, as a robot + F/T sensor.

``ros2 run grinding_force_estimator fake_ft_sensor --ros-args --params-file
config/fake_ft_sensor.yaml``

A dedicated thread steps :class:`~grinding_force_estimator.sim.physics.GrindingSim` at 1 kHz
paced by the wall clock (``time.sleep`` until each 1 ms deadline; a 1 ms rclpy timer is too
jittery). A late loop runs the missed steps back to back (counted as late steps) and gives up
catching up after ``max_catch_up`` [s] behind (the skipped wall time is counted; simulated time
and stamps stay continuous). Stamps are simulated time.

Topics (relative names; all reliable, depth ``publish_depth`` except the command):

* pub ``ft_sensor/wrench`` geometry_msgs/WrenchStamped, frame ``ft_sensor``: the wrist sensor
  with the error model (:class:`~grinding_force_estimator.sim.sensor.FTSensorModel`) and the
  injected offset; pressing = +force.z.
* pub ``worktable/wrench`` geometry_msgs/WrenchStamped, frame ``worktable``: the reference.
* pub ``carrier/state`` sensor_msgs/JointState: joints x, y, z position [m], velocity [m/s],
  effort = the actuator force [N] applied over the step that led to this state (the command,
  or the drive's hold when the command was late; the controller's DOB integrates it).
* pub ``~/spindle_hz`` std_msgs/Float64 [Hz] (``publish_spindle:=true``).
* sub ``carrier/force_command`` geometry_msgs/WrenchStamped: force x, y, z = actuator force
  [N] of the slides, header stamp = the state it answers. A command stamped more than
  ``max_command_delay`` before the current state (simulated time: the loop delay) is not
  applied: the drive's own 1 kHz position hold takes over, in the simulation thread, until a
  command arrives in time (:class:`~grinding_force_estimator.control.drive.DriveHold`; a
  robot's drive keeps its servo in charge when its command stream is late). Before the
  first command the brakes hold the carrier (``hold_until_command``).
* srv ``~/tare`` std_srvs/Trigger: zero the wrist sensor now (like ATI netft ``bias``).
* pub ``/diagnostics``: real-time factor, late steps, skipped time, command age, loop delay,
  drive holds and held steps.

The wrist is tared automatically at ``tare_at_s`` of simulated time (in air).
"""

import math
import sys
import threading
import time

import numpy as np

from grinding_force_estimator.control.drive import DriveHold
from grinding_force_estimator.io.cdr import (JointStateEncoder, WrenchEncoder, encode_float64,
                                          wrench_header, wrench_values)
from grinding_force_estimator.errors import GfeError, InputError
from grinding_force_estimator import settings as S
from grinding_force_estimator.nodes._common import (declare_settings, diagnostics_qos,
                                                    publish_diagnostics, run_node,
                                                    set_thread_priority, status)
from grinding_force_estimator.nodes.settings import FakeSensorSettings

#: GIL switch interval of this process [s] (see :func:`main`).
SWITCH_INTERVAL_S = 2e-4
NODE_NAME = 'fake_ft_sensor'
PERIOD_NS = 1_000_000


def _node_base():
    from rclpy.node import Node
    return Node


class FakeFTSensorNode(_node_base()):
    """See the module docstring."""

    def __init__(self, node_name=NODE_NAME, **kwargs):
        super().__init__(node_name, **kwargs)
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile, qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger
        from grinding_force_estimator.sim.physics import (GrinderParams, GrindingSim,
                                                          randomise_params)
        from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams

        self.settings = declare_settings(self, FakeSensorSettings,
                                         apply=self._set_parameter)
        self.executor_priority = self.settings.thread_priority
        # a plain dict: the 1 kHz loop reads it every step, run-time changes replace entries
        p = S.to_dict(self.settings)
        self.params = p
        rng = np.random.default_rng(p['seed'])
        grinder = GrinderParams()
        if p['randomise']:
            grinder = randomise_params(grinder, rng)
        sensor = None
        if p['sensor_errors']:
            sensor = FTSensorModel(SensorParams(drift_rate_n_per_s=p['drift_rate_n_per_s'],
                                                tare_weight_n=p['tare_weight_n'],
                                                randomise=p['randomise']), seed=p['seed'])
        self.sim = GrindingSim(grinder, seed=p['seed'], sensor=sensor)
        self._hold = self.sim.hold_force()
        self._tare_k = int(round(p['tare_at_s'] * 1000)) if p['tare_at_s'] >= 0.016 else None
        self._tare_request = False

        qos = QoSProfile(depth=p['publish_depth'])
        self._pub_wrist = self.create_publisher(WrenchStamped, 'ft_sensor/wrench', qos)
        self._pub_ref = self.create_publisher(WrenchStamped, 'worktable/wrench', qos)
        self._pub_state = self.create_publisher(JointState, 'carrier/state', qos)
        self._pub_spin = self.create_publisher(Float64, '~/spindle_hz', qos) \
            if p['publish_spindle'] else None
        self.create_subscription(WrenchStamped, 'carrier/force_command', self._on_command,
                                 qos_profile_sensor_data, raw=True)
        self.create_service(Trigger, '~/tare', self._on_tare)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               diagnostics_qos())
        self.create_timer(p['diagnostics_period'], self._on_diagnostics)
        # raw CDR templates: publishing bytes skips rclpy's message conversion (1 kHz x 4)
        self._encoders = (WrenchEncoder('ft_sensor'), WrenchEncoder('worktable'),
                          JointStateEncoder('', ('x', 'y', 'z'), 3, 3, 3))
        self._command = np.zeros(3)
        self._command_t = None
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._command_stamp_ns = -1
        self._drive = DriveHold(int(round(p['max_command_delay'] * 1e9)))
        self._position = None
        self.lockstep_timeouts = 0
        self.steps = self.late_steps = self.commands = self.bad_commands = 0
        self.skipped_s = 0.0
        self._lag_ms = []     # loop delay per command: now - the stamp of its state [ms]
        self.error = None
        self._diag_last = (time.monotonic(), 0)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name='grinding_sim', daemon=True)
        self._thread.start()
        self.get_logger().info(
            f'simulating the grinder at 1 kHz (seed {p["seed"]}, sensor errors '
            f'{p["sensor_errors"]}, offset {p["offset_n"]} N at {p["offset_at_s"]} s)')

    def _set_parameter(self, name, value):
        """A run-time parameter change (checked): ``offset_n``, ``offset_at_s`` and
        ``command_timeout`` (the lockstep wait) take effect from the next simulation step."""
        self.params = dict(self.params, **{name: value})

    # ----- callbacks (executor thread)
    def _on_command(self, raw):
        """Raw CDR WrenchStamped (``raw=True``): force x, y, z = slide forces [N]."""
        try:
            stamp_ns, _, off = wrench_header(raw)
        except InputError:
            self.bad_commands += 1
            return
        fx, fy, fz = wrench_values(raw, off)[:3]
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)):
            self.bad_commands += 1
            return
        u = np.array([fx, fy, fz])
        lag = self.sim.stamp_ns - stamp_ns
        with self._lock:
            self._command = u
            self._command_t = time.monotonic()
            self._command_stamp_ns = stamp_ns
            self._cond.notify()
        self.commands += 1
        if 0 <= lag < 10_000_000_000:     # stamped with a state of this simulator
            self._lag_ms.append(lag / 1e6)

    def _on_tare(self, request, response):
        self._tare_request = True
        response.success = True
        response.message = 'wrist sensor tared at the next step'
        return response

    # ----- the 1 kHz loop (its own thread)
    def _loop(self):
        refused = set_thread_priority(self.params['thread_priority'])
        if refused:
            self.get_logger().warn(f'simulation thread at normal priority: {refused}')
        period = PERIOD_NS
        max_behind = int(self.params['max_catch_up'] * 1e9)
        next_t = time.monotonic_ns() + period
        try:
            while not self._stop.is_set():
                now = time.monotonic_ns()
                if now < next_t:
                    time.sleep((next_t - now) / 1e9)
                    continue
                behind = now - next_t
                if behind > max_behind:
                    self.skipped_s += behind / 1e9
                    next_t = now
                elif behind > period:
                    self.late_steps += 1
                stamp_ns = self._step()
                next_t += period
                if self.params['lockstep'] and self._command_t is not None:
                    self._wait_for_command(stamp_ns)
        except GfeError as exc:     # SimulationError, InputError: stop, report
            self.error = f'{type(exc).__name__}: {exc}'
            self.get_logger().error(f'simulation stopped: {self.error}')
        except Exception as exc:    # publishing after the context shut down (Ctrl-C/SIGTERM)
            if self.context.ok() and not self._stop.is_set():
                self.error = f'{type(exc).__name__}: {exc}'
                self.get_logger().error(f'simulation loop failed: {self.error}')

    def _wait_for_command(self, stamp_ns):
        """Lockstep: block until the command for the state ``stamp_ns`` [ns] arrived."""
        deadline = time.monotonic() + self.params['command_timeout']
        with self._cond:
            while self._command_stamp_ns < stamp_ns and not self._stop.is_set():
                left = deadline - time.monotonic()
                if left <= 0:
                    self.lockstep_timeouts += 1
                    return
                self._cond.wait(left)

    def _step(self):
        sim = self.sim
        k = sim.stamp_ns // PERIOD_NS
        if k >= 16 and ((self._tare_k is not None and k == self._tare_k)
                        or self._tare_request):
            self._tare_request = False
            sim.tare()
        with self._lock:
            u = self._command
            t_cmd = self._command_t
            stamp_cmd = self._command_stamp_ns
        if t_cmd is None:
            # brakes: the carrier is held against gravity until a first command arrives
            # (else it drops onto the table and the automatic tare zeroes a contact force)
            u = self._hold if self.params['hold_until_command'] else np.zeros(3)
        else:       # a command too late for this step: the drive's own hold
            u = self._drive.apply(sim.stamp_ns, self._position, u, stamp_cmd)
        s = sim.step(u)
        self._position = s.position
        self.steps += 1
        wrist = s.wrist
        p = self.params
        if p['offset_n'] and s.stamp_ns >= p['offset_at_s'] * 1e9:
            wrist = wrist.copy()
            wrist[2] += p['offset_n']
        ew, er, es = self._encoders
        st = s.stamp_ns
        v = wrist
        self._pub_wrist.publish(ew.encode(st, float(v[0]), float(v[1]), float(v[2]),
                                          float(v[3]), float(v[4]), float(v[5])))
        v = s.reference
        self._pub_ref.publish(er.encode(st, float(v[0]), float(v[1]), float(v[2]),
                                        float(v[3]), float(v[4]), float(v[5])))
        self._pub_state.publish(es.encode(st, s.position.tolist(), s.velocity.tolist(),
                                          (float(u[0]), float(u[1]), float(u[2]))))
        if self._pub_spin is not None:
            self._pub_spin.publish(encode_float64(float(s.spindle_hz)))
        return s.stamp_ns

    # ----- diagnostics
    def _on_diagnostics(self):
        t_last, steps_last = self._diag_last
        now = time.monotonic()
        steps = self.steps
        rtf = (steps - steps_last) * 1e-3 / (now - t_last) if now > t_last else float('nan')
        self._diag_last = (now, steps)
        age = float('inf') if self._command_t is None else now - self._command_t
        lags, self._lag_ms = self._lag_ms, []
        lag50, lag_max = (float(np.median(lags)), float(max(lags))) if lags else (math.nan,) * 2
        values = {'real-time factor': rtf, 'loop delay p50 [ms]': lag50,
                  'loop delay max [ms]': lag_max, 'simulated time [s]': self.sim.stamp_ns / 1e9,
                  'steps': steps, 'late steps': self.late_steps,
                  'skipped wall time [s]': self.skipped_s, 'commands': self.commands,
                  'bad commands': self.bad_commands, 'command age [s]': age,
                  'lockstep': self.params['lockstep'],
                  'lockstep timeouts': self.lockstep_timeouts,
                  'drive holds (late commands)': self._drive.holds,
                  'drive held steps': self._drive.held_steps,
                  'error': self.error or ''}
        if self.error:
            level, message = 'ERROR', f'simulation stopped: {self.error}'
        elif not math.isfinite(rtf) or rtf < 0.9:
            level, message = 'WARN', f'behind real time (factor {rtf:.2f})'
        else:
            level, message = 'OK', 'simulating in real time'
        publish_diagnostics(self, self._diag_pub, [status(
            f'{self.get_name()}: grinding simulator', 'fake_ft_sensor', level, message,
            values)])

    def destroy_node(self):
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5)
        return super().destroy_node()


def main(args=None):
    """Console script ``fake_ft_sensor``; returns the exit code."""
    # The 1 kHz loop thread and the executor thread share the GIL; CPython hands it over only
    # every switch interval (default 5 ms), i.e. five simulator steps late. 0.2 ms keeps a
    # step's wake-up within its period.
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    return run_node(FakeFTSensorNode, args=args, name=NODE_NAME)


if __name__ == '__main__':
    sys.exit(main())
