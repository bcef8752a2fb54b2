"""Closed loop over DDS: fake_ft_sensor -> force_estimator -> impedance_controller -> back.

The three console-script modules run as subprocesses with the shipped parameter files
(config/*.yaml), like ``ros2 launch grinding_force_estimator grinding.launch.py``; this
process commands a force and checks the reference force under the workpiece settles on it.
"""

import time

import numpy as np
import pytest

from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.nodes.conversions import stamp_to_ns
from grinding_force_estimator.demo import THREAD_PRIORITY as PRIO

from conftest_ros import REPO, Collector, RosSession, node_log, start_node, stop_process
from grinding_force_estimator.estimator.model_file import save_model

pytestmark = [pytest.mark.ros, pytest.mark.slow]

FORCE_N = 3.0
SHIPPED = REPO / 'models' / 'cnn_ms.npz'


def _diag_values(diag, prefix):
    """The latest key-values of the status whose name starts with ``prefix`` (or None)."""
    for arr in reversed(diag.messages):
        for st in arr.status:
            if st.name.startswith(prefix):
                return {kv.key: kv.value for kv in st.values}, st
    return None


class _Loop:
    """The real node processes of one test (each with its config/*.yaml and extra ``-p``
    overrides) and this process's session with the force-command and target publishers."""

    def __init__(self, tmp_path):
        self.tmp_path, self.procs, self.s = tmp_path, {}, None

    def start(self, node, *overrides):
        args = ['--params-file', str(REPO / 'config' / f'{node}.yaml')]
        for o in overrides:
            args += ['-p', o]
        self.procs[node] = start_node(f'grinding_force_estimator.nodes.{node}', args,
                                      log_path=self.tmp_path / f'{node}.log')
        return self.procs[node]

    def session(self, name):
        from geometry_msgs.msg import PointStamped
        from rclpy.qos import QoSProfile
        from std_msgs.msg import Float64
        self.s = RosSession(name)
        self.pub_f = self.s.node.create_publisher(
            Float64, 'impedance_controller/force_command', QoSProfile(depth=10))
        self.pub_t = self.s.node.create_publisher(
            PointStamped, 'impedance_controller/target', QoSProfile(depth=10))
        return self.s

    def matched(self):
        return self.pub_f.get_subscription_count() > 0 and self.pub_t.get_subscription_count() > 0

    def logs(self):
        return '\n'.join(f'--- {k}\n{node_log(p)[-3000:]}' for k, p in self.procs.items())

    def close(self):
        """Close the session, stop every node; their exit codes by node name."""
        if self.s is not None:
            self.s.close()
        return {k: stop_process(p) for k, p in self.procs.items()}


def _lift_and_tare(s, pub_t, ref, logs):
    """Lift the tool 2 mm (carrier at x = y = 0) and tare the wrist there, in the air, as an
    operator would before grinding; returns the PointStamped target for the next move."""
    from geometry_msgs.msg import PointStamped
    from std_srvs.srv import Trigger
    target = PointStamped()
    target.point.z = 0.002
    pub_t.publish(target)
    n0 = len(ref)
    assert s.spin_until(lambda: len(ref) > n0 + 800, timeout=30), logs()
    tare = s.node.create_client(Trigger, 'fake_ft_sensor/tare')
    assert tare.wait_for_service(timeout_sec=10)
    fut = tare.call_async(Trigger.Request())
    assert s.spin_until(fut.done, timeout=10) and fut.result().success
    return target


# Free-running (lockstep False) with raw CDR on every 1 kHz path, on the loaded shared 2-core
# host: real-time factor ~0.8, ~2400 late steps in 15 s, loop delay p50 1 ms / max 13 ms, 66 %
# of the steps got their own command, and in 1 of 2 runs the simulator went unstable; so the
# suite runs lockstep only. `pytest -k free_running` after adding False here to re-measure.
@pytest.mark.parametrize('lockstep', [True], ids=['lockstep'])
def test_closed_loop_presses_the_commanded_force(tmp_path, lockstep):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Float64
    # The plumbing of the loop is under test here, so the controller feeds back the raw wrist
    # force (low-passed in the node) while the estimator runs in the loop on the shipped model
    # (or an untrained one). A pure CNN+MS estimate is not a stable feedback signal with the
    # paper's gains (it lags by the spindle's 0.18 s and the 512 ms window: docs/demo.md);
    # estimate feedback is exercised by gfe demo with the fused estimator.
    model = SHIPPED if SHIPPED.is_file() else \
        save_model(tmp_path / 'm.npz', build_estimator('cnn_ms', seed=0))
    t_start = time.monotonic()
    loop = _Loop(tmp_path)
    logs = loop.logs
    try:
        # controller and estimator first: the simulator's carrier drops onto the table while
        # nobody commands it, and it tares the wrist at 0.2 s of simulated time (in the air)
        loop.start('impedance_controller', 'force_source:=raw', 'diagnostics_period:=0.5',
                   'watchdog_timeout:=1.0')    # wall clock; lockstep on a loaded host is slow
        loop.start('force_estimator', f'model_path:={model}', 'diagnostics_period:=0.5')
        s = loop.session('closed_loop_test')
        ref = Collector(s, WrenchStamped, 'worktable/wrench', raw=True)
        cmds = Collector(s, WrenchStamped, 'carrier/force_command', raw=True)
        filt = s.node.create_subscription(WrenchStamped, 'ft_sensor/wrench_filtered',
                                          lambda m: None, QoSProfile(depth=1))
        diag = Collector(s, DiagnosticArray, '/diagnostics')
        s.spin_in_background()
        assert s.spin_until(lambda: loop.matched() and filt.get_publisher_count() > 0,
                            timeout=60), logs()
        loop.start('fake_ft_sensor', 'diagnostics_period:=0.5',
                   f'lockstep:={str(lockstep).lower()}')
        assert s.spin_until(lambda: len(cmds) > 200, timeout=60), (len(cmds), logs())
        pub_f, pub_t = loop.pub_f, loop.pub_t
        target = _lift_and_tare(s, pub_t, ref, logs)
        n0 = len(ref)
        assert s.spin_until(lambda: len(ref) > n0 + 200, timeout=20), logs()
        target.point.z = 0.0        # the table surface with the force command: F -> F_cmd
        pub_t.publish(target)
        pub_f.publish(Float64(data=FORCE_N))
        n0 = len(ref)
        assert s.spin_until(lambda: len(ref) > n0 + 3000, timeout=30), (len(ref) - n0, logs())
        t_cmd_end = time.monotonic()
        assert s.spin_until(lambda: _diag_values(diag, 'fake_ft_sensor') is not None, 10)
        assert s.spin_until(lambda: False, timeout=0.6) is False
        for p in loop.procs.values():
            assert p.poll() is None, logs()
    finally:
        codes = loop.close()
    r = ref.take()
    stamps = np.array([stamp_to_ns(m.header.stamp) for m in r])
    fz = np.array([m.wrench.force.z for m in r])
    c = cmds.take()
    assert all(code == 0 for code in codes.values()), (codes, logs())
    # every simulated 1 ms step arrived (reliable) and the loop closed on (nearly) each one:
    # the controller runs at 1 kHz of simulated time
    assert np.all(np.diff(stamps) == 1_000_000), np.unique(np.diff(stamps))
    cs = {stamp_to_ns(m.header.stamp) for m in c}
    tail = stamps[-2000:]
    per_step = np.isin(tail, list(cs)).mean()
    kv, _ = _diag_values(diag, 'fake_ft_sensor')
    rtf = float(kv['real-time factor'])
    # lockstep: one command per simulated step; free-running: states lost on a loaded host
    # get no command of their own (the controller catches up on the next one)
    assert per_step > (0.95 if lockstep else 0.5), per_step
    # contact made, the reference force settles near the command (last second)
    last = fz[-1000:]
    assert last.min() > 0.5, ('no contact', np.round(fz[::250], 2).tolist())
    assert abs(last.mean() - FORCE_N) < 0.5, last.mean()
    assert kv['lockstep'] == str(lockstep) and int(kv['steps']) > 3000
    if lockstep:
        assert 0.02 < rtf < 1.3, kv      # lockstep: below 1 when the shared host is loaded
    else:       # free-running in real time (raw CDR on the 1 kHz paths)
        assert 0.8 < rtf < 1.3, kv
    ctrl, _ = _diag_values(diag, 'impedance_controller')
    assert ctrl['mode'] == 'control', ctrl
    print(f'closed loop (lockstep {lockstep}): reference {last.mean():.2f} N (cmd {FORCE_N}), '
          f'commands per step {per_step:.3f}, real-time factor {rtf}, late steps '
          f"{kv['late steps']}, skipped {kv['skipped wall time [s]']} s, loop delay p50 "
          f"{kv['loop delay p50 [ms]']} max {kv['loop delay max [ms]']} ms, "
          f'wall {t_cmd_end - t_start:.1f} s')


def test_estimator_killed_mid_contact_the_real_loop_retracts_below_the_force_limit(tmp_path):
    """Fault injection in the real loop (MuJoCo simulator, estimator, controller over DDS):
    pressing 8 N through the estimator's output (an ``lpf`` model, so the feedback is the 5 Hz
    low-pass of the wrist force), the estimator is SIGKILLed. The controller's watchdog trips,
    it retracts, and the contact force under the workpiece (reference sensor) never exceeds
    the force limit (config: 30 N) nor, by more than 1 N, the force before the fault; 1 s later
    the tool is off the surface. Lockstep: the host's load cannot stall the physics.
    As in the demo the nodes run at SCHED_FIFO priorities (when permitted) and the watchdog is
    0.2 s: on a loaded VM the hypervisor stalls one vCPU, and so the estimator alone, for about
    0.1 s at a time (measured: 5 s of steal in a 20 s run beside a CPU hog), which tripped 15
    and 50 ms watchdogs before the fault. The reaction time at the 15 ms default is asserted
    in test_loop_faults.py."""
    import signal
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64
    model = save_model(tmp_path / 'lpf.npz', build_estimator('lpf'))
    loop = _Loop(tmp_path)
    logs = loop.logs
    try:
        loop.start('impedance_controller', 'force_source:=estimate', 'diagnostics_period:=0.2',
                   'watchdog_timeout:=0.2', f'thread_priority:={PRIO["impedance_controller"]}')
        estimator = loop.start('force_estimator', f'model_path:={model}',
                               f'thread_priority:={PRIO["force_estimator"]}')
        s = loop.session('loop_fault_sim_test')
        ref = Collector(s, WrenchStamped, 'worktable/wrench', raw=True)
        cmds = Collector(s, WrenchStamped, 'carrier/force_command')
        diag = Collector(s, DiagnosticArray, '/diagnostics')
        est = Collector(s, WrenchStamped, 'ft_sensor/wrench_filtered', raw=True)
        s.spin_in_background()
        assert s.spin_until(loop.matched, timeout=60), logs()
        loop.start('fake_ft_sensor', 'lockstep:=true', 'command_timeout:=0.5',
                   f'thread_priority:={PRIO["fake_ft_sensor"]}')
        assert s.spin_until(lambda: len(cmds) > 300, timeout=90), (len(cmds), logs())
        pub_f, pub_t = loop.pub_f, loop.pub_t
        target = _lift_and_tare(s, pub_t, ref, logs)
        target.point.z = 0.0        # the table surface with the force command: F -> F_cmd
        # Steady contact first. A scheduling stall of the estimator on a loaded CI host can trip
        # the watchdog before the fault (the controller then holds the retract height), so:
        # approach, and approach again after such a trip.
        before, trips = None, 0
        for _ in range(3):
            pub_t.publish(target)
            pub_f.publish(Float64(data=8.0))
            n0 = len(ref)
            assert s.spin_until(lambda: len(ref) > n0 + 2500, timeout=60), logs()
            before = np.array([m.wrench.force.z for m in ref.take()[-500:]])
            ctrl, _ = _diag_values(diag, 'impedance_controller') or ({}, None)
            if before.min() > 5.0 and int(ctrl.get('watchdog trips', 0)) == trips:
                break
            trips = int(ctrl.get('watchdog trips', 0))
        else:
            pytest.fail(f'no steady contact in 3 approaches: last 0.5 s '
                        f'{before[::50].round(2).tolist()} N, controller {ctrl}\n{logs()}')
        estimator.send_signal(signal.SIGKILL)
        estimator.wait(timeout=10)
        # The fault's instant in simulated time is the stamp of the last estimate. This process
        # may lag behind the FIFO-priority nodes (its queues hold a backlog), so the windows
        # after the fault are cut by stamps, not by message counts.
        seen = {'n': -1, 't': 0.0}

        def estimates_stopped():        # no new estimate for 1 s of wall clock
            if len(est) != seen['n']:
                seen['n'], seen['t'] = len(est), time.monotonic()
            return seen['n'] > 0 and time.monotonic() - seen['t'] > 1.0
        assert s.spin_until(estimates_stopped, timeout=60), logs()
        t_dead = stamp_to_ns(est.take()[-1].header.stamp)
        assert s.spin_until(lambda: ref.messages and stamp_to_ns(deserialize_message(
            ref.messages[-1], WrenchStamped).header.stamp) > t_dead + 1_500_000_000,
            timeout=60), logs()
        msgs = ref.take()
        t = np.array([stamp_to_ns(m.header.stamp) for m in msgs])
        after = np.array([m.wrench.force.z for m in msgs])[t > t_dead]
        t = t[t > t_dead]
        assert s.spin_until(lambda: (_diag_values(diag, 'impedance_controller') or [{}])[0]
                            .get('mode') == 'retract', timeout=10), logs()
        ctrl, _ = _diag_values(diag, 'impedance_controller')
        ctrl_log = node_log(loop.procs['impedance_controller'])[-2000:]
        u = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]
                      for m in cmds.take()])
    finally:
        loop.close()
    print(f'estimator killed at {before.mean():.2f} N: reference max {after.max():.2f} N after, '
          f'from 1 s after {after[t > t_dead + 1_000_000_000].mean():.3f} N; watchdog trips '
          f'{ctrl["watchdog trips"]} ({trips} before the fault)')
    assert int(ctrl['watchdog trips']) > trips and ctrl['retract reason'] == 'watchdog', ctrl
    assert after.max() <= min(30.0, before.max() + 1.0), after.max()
    last = after[t > t_dead + 1_000_000_000]        # from 1 s after the fault: off the surface
    assert last.size > 400 and np.abs(last).max() < 0.2, (
        'force every 0.1 s after the fault', after[::100].round(2).tolist(), ctrl, ctrl_log)
    assert np.isfinite(u).all()
