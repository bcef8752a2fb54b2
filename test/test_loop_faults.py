"""Faults in the loop, real nodes over DDS: the estimator process dies or stalls.

Only what needs real processes is here: the controller's logic (watchdog timing in stamps,
retract, hold, force limit, refused non-finite inputs) is tested without DDS in
test_safety.py, and the node's wiring in test_node_controller.py.

Set-up (all real processes except the robot): this process plays the robot and the wrist
sensor at 1 kHz from one thread (``ft_sensor/wrench`` force.z = 1 N and ``carrier/state`` at a
fixed position, stamped with the send time); the real ``force_estimator`` (an ``lpf`` model
file: its estimate is the 5 Hz low-pass of the input, so the numbers are known) feeds the real
``impedance_controller`` (config/impedance_controller.yaml: watchdog 15 ms in robot-state
stamps). The force command is 5 N, so while in force control the impedance law's z term is
``kf (f - F) = -0.4 N`` and, with the robot not moving, the disturbance observer integrates
it: the z command steps DOWN every period. In the retract there is no force term and
``kp dz = +0.75 N``: the z command steps UP. The first upward step after the estimator stops
is the retract.

Both streams are stamped with their send time (CLOCK_MONOTONIC): the estimator copies the
wrench header, the controller stamps each command with the state's stamp. Reaction time =
stamp of the first retract command - stamp of the last estimate, i.e. from the send time of
the last sample that got an estimate to the send time of the robot state that the controller
answered with the retract (independent of this process's own receive lag).
"""

import gc
import math
import os
import signal
import threading
import time

import numpy as np
import pytest

from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.nodes.conversions import stamp_to_ns

from conftest_ros import REPO, RosSession, node_log, start_node, stop_process
from grinding_force_estimator.estimator.model_file import save_model

pytestmark = pytest.mark.ros

WATCHDOG_S = 0.015
#: The issue's target for the reaction [s]. The watchdog ages the force in robot-state stamps,
#: so the reaction (measured in the same stamps) is the timeout plus at most one state period,
#: whatever the scheduling of the nodes; only a pause of the robot itself (the thread of this
#: big pytest process) delays the first stale state, and the bound grows by that pause (the
#: rule is checked exactly, in the robot's stamps). The measured values go to the log and docs.
TARGET_S = 0.02
#: What a burst of states (the robot thread catching up after a pause) may add to the
#: reaction: the controller answers the newest state of a burst [s].
BURST_S = 0.01


class Robot:
    """1 kHz ``carrier/state`` + ``ft_sensor/wrench`` from a thread; records everything."""

    def __init__(self, session):
        from geometry_msgs.msg import WrenchStamped
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        n = session.node
        self.pub_state = n.create_publisher(JointState, 'carrier/state', QoSProfile(depth=100))
        self.pub_wrench = n.create_publisher(WrenchStamped, 'ft_sensor/wrench',
                                             QoSProfile(depth=100))
        self.state = JointState(name=['x', 'y', 'z'], position=[0.0, 0.0, 0.0],
                                velocity=[0.0] * 3)
        self.wrench = WrenchStamped()
        self.wrench.header.frame_id = 'ft_sensor'
        self.force_z = 1.0
        self.send_wrench = True
        self.sent = 0
        self.stamps = []            # every state's stamp [ns], in send order
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self):
        self._thread.start()

    def stop(self):
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self):
        period = 1_000_000
        t0 = time.monotonic_ns()
        k = 0
        while not self._stop.is_set():
            due = t0 + k * period
            delay = due - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
            now = time.monotonic_ns()
            if self.send_wrench:
                w = self.wrench
                w.header.stamp.sec, w.header.stamp.nanosec = divmod(now, 1_000_000_000)
                w.wrench.force.z = self.force_z
                self.pub_wrench.publish(w)
            st = self.state
            st.header.stamp.sec, st.header.stamp.nanosec = divmod(now, 1_000_000_000)
            self.pub_state.publish(st)
            self.stamps.append(now)
            self.sent += 1
            k += 1
            if time.monotonic_ns() - due > 100 * period:      # far behind: do not burst
                t0, k = time.monotonic_ns(), 0


class Recorder:
    """(receive time [ns], message) of every message on ``topic``."""

    def __init__(self, session, msg_type, topic):
        from rclpy.qos import QoSProfile
        self.items = []
        self._lock = threading.Lock()
        self.msg_type = msg_type
        self.sub = session.node.create_subscription(msg_type, topic, self._cb,
                                                    QoSProfile(depth=10000), raw=True)

    def _cb(self, raw):
        t = time.monotonic_ns()
        with self._lock:
            self.items.append((t, raw))

    def __len__(self):
        return len(self.items)

    def since(self, t_ns):
        from rclpy.serialization import deserialize_message
        with self._lock:
            items = [(t, r) for t, r in self.items if t >= t_ns]
        return [(t, deserialize_message(r, self.msg_type)) for t, r in items]

    def last_time(self):
        with self._lock:
            return self.items[-1][0] if self.items else None


@pytest.fixture()
def loop(tmp_path):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    from std_msgs.msg import Float64
    model = save_model(tmp_path / 'lpf.npz', build_estimator('lpf'))
    procs = {}
    procs['controller'] = start_node(
        'grinding_force_estimator.nodes.impedance_controller',
        ['--params-file', str(REPO / 'config' / 'impedance_controller.yaml'),
         '-p', 'diagnostics_period:=0.5',
         # this test is the watchdog's: the late-step retract and the held step
         # (test_safety_late.py) would otherwise answer first to the pauses of the big pytest
         # process that plays the robot
         '-p', 'max_late_fraction:=1.0', '-p', f'max_input_age:={WATCHDOG_S}'],
        log_path=tmp_path / 'controller.log')
    starts = []

    def start_estimator():
        starts.append(start_node(
            'grinding_force_estimator.nodes.force_estimator',
            ['--params-file', str(REPO / 'config' / 'force_estimator.yaml'),
             '-p', f'model_path:={model}', '-p', 'diagnostics_period:=0.5'],
            log_path=tmp_path / f'estimator{len(starts)}.log'))
        procs['estimator'] = starts[-1]
        return starts[-1]
    start_estimator()
    s = RosSession('loop_faults_test')
    robot = None
    try:
        cmds = Recorder(s, WrenchStamped, 'carrier/force_command')
        est = Recorder(s, WrenchStamped, 'ft_sensor/wrench_filtered')
        fcmd = s.node.create_publisher(Float64, 'impedance_controller/force_command',
                                       QoSProfile(depth=10))
        from geometry_msgs.msg import PointStamped
        target = s.node.create_publisher(PointStamped, 'impedance_controller/target',
                                         QoSProfile(depth=10))
        robot = Robot(s)
        s.spin_in_background()

        def logs():
            return '\n'.join(f'--- {k}\n{node_log(p)[-3000:]}' for k, p in procs.items())
        assert s.spin_until(lambda: robot.pub_state.get_subscription_count() > 0
                            and robot.pub_wrench.get_subscription_count() > 0
                            and fcmd.get_subscription_count() > 0
                            and cmds.sub.get_publisher_count() > 0
                            and est.sub.get_publisher_count() > 0, timeout=90), logs()
        fcmd.publish(Float64(data=5.0))
        # the robot lives in this (late in the suite, big) pytest process: its cyclic GC of
        # every test's leftovers would pause the robot's 1 kHz states for tens of ms
        gc.collect()
        gc.freeze()
        robot.start()
        assert s.spin_until(lambda: len(est) > 300 and len(cmds) > 300, timeout=30), logs()
        yield {'session': s, 'robot': robot, 'cmds': cmds, 'est': est, 'procs': procs,
               'logs': logs, 'fcmd': fcmd, 'target': target, 'start_estimator': start_estimator}
    finally:
        gc.unfreeze()
        if robot is not None:
            robot.stop()
        s.close()
        for p in [procs['controller'], *starts]:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
            stop_process(p)


def _stamp(m):
    return stamp_to_ns(m.header.stamp)


def _z_steps(items):
    t = np.array([_stamp(i[1]) for i in items], dtype=np.int64)
    uz = np.array([i[1].wrench.force.z for i in items])
    return t, uz


def _watchdog_events(loop, since_wall):
    """[(wall time [s], 'trip' | 'clear')] of the controller's watchdog log lines since
    ``since_wall`` (its log stamps are wall-clock, ROS time)."""
    events = []
    for line in node_log(loop['procs']['controller']).splitlines():
        kind = ('trip' if 'watchdog: stop pushing' in line else
                'clear' if 'watchdog cleared: holding the retract height' in line else None)
        if kind is not None:
            t = float(line.split('[')[2].split(']')[0])
            if t >= since_wall:
                events.append((t, kind))
    return events


def _clean_force_control(loop):
    """Re-target z = 0 until 0.3 s of clean force control (z stepping down): a spontaneous
    watchdog trip (a >15 ms hiccup of this shared machine) leaves the position command 5 mm
    up. Returns the number of re-targets."""
    s, cmds = loop['session'], loop['cmds']
    from geometry_msgs.msg import PointStamped
    for attempt in range(8):
        loop['target'].publish(PointStamped())
        s.spin_until(lambda: False, timeout=0.4)
        now = time.monotonic_ns()
        recent = [i for i in cmds.since(now - 1_000_000_000)
                  if _stamp(i[1]) > now - 300_000_000]
        if len(recent) > 100 and (np.diff(_z_steps(recent)[1]) < 0).all():
            return attempt
    return attempt


def _recover(loop, fault):
    """Undo a fault whose measurement a spontaneous trip spoiled: the stopped estimator goes
    on, a killed one is started again; waits for its estimates."""
    s, est = loop['session'], loop['est']
    if fault == signal.SIGSTOP:
        os.kill(loop['procs']['estimator'].pid, signal.SIGCONT)
        t0 = time.monotonic_ns()
        assert s.spin_until(lambda: len(est.since(t0)) > 300, timeout=60), loop['logs']()
        return
    # a killed one is started again; on this shared host a fresh process has now and then
    # not been discovered within a minute (its estimator log shows it warming up, nothing
    # arrives here): the start is retried once, the estimates are still required
    for attempt in range(2):
        loop['start_estimator']()
        t0 = time.monotonic_ns()
        if s.spin_until(lambda: len(est.since(t0)) > 300, timeout=30):
            return
        loop['procs']['estimator'].kill()
        loop['procs']['estimator'].wait(timeout=10)
    raise AssertionError(f'the restarted estimator gave no estimates twice\n{loop["logs"]()}')


def _reaction(loop, fault, tries=6):
    """Apply ``fault`` to the estimator process; returns (reaction [s], commands after, how
    late the robot sent the first stale state [s]).

    A measurement counts only if the controller's own log shows the fault's trip alone: no
    watchdog event in the 0.3 s of clean force control before the fault, exactly one trip
    after it and no clear before the fault is undone. The robot of this test runs in the big
    pytest process, whose pauses trip the watchdog now and then (the estimates then arrive
    late, and clear it): such a try is undone and repeated, up to ``tries`` times; the tries
    and the spoiled ones go to the output."""
    s, est, cmds = loop['session'], loop['est'], loop['cmds']
    spoiled = []
    for attempt in range(tries):
        retargets = _clean_force_control(loop)
        t_fault, t_fault_wall = time.monotonic_ns(), time.time()
        os.kill(loop['procs']['estimator'].pid, fault)
        s.spin_until(lambda: False, timeout=1.5)
        events = _watchdog_events(loop, t_fault_wall - 0.3)
        before = [e for e in events if e[0] < t_fault_wall]
        after = [e for e in events if e[0] >= t_fault_wall]
        if not before and [k for _, k in after] == ['trip']:
            break
        spoiled.append((retargets, events))
        _recover(loop, fault)
    print(f'{fault.name}: measured on try {attempt + 1}; spoiled tries (re-targets, watchdog '
          f'events): {spoiled}')
    assert len(spoiled) < tries, ('every try had a spontaneous watchdog trip', spoiled,
                                  loop['logs']())
    t_last_est = max(_stamp(m) for _, m in est.since(t_fault - 500_000_000))
    items = [i for i in cmds.since(t_fault - 1_000_000_000) if _stamp(i[1]) >= t_fault
             - 300_000_000]
    t, uz = _z_steps(items)
    du = np.diff(uz)
    before = t[1:] <= t_last_est
    assert before.sum() > 50 and (du[before] < 0).mean() > 0.8, \
        ('not in force control before the fault', du[before][-20:], loop['logs']())
    after = np.flatnonzero((~before) & (du > 0))
    assert after.size, ('no retract after the fault', uz[-20:], loop['logs']())
    first = after[0] + 1
    reaction = (t[first] - t_last_est) / 1e9
    # from then on the controller holds the retract: every later step goes up, or is clamped,
    # until the robot's states pause for longer than the timeout (a pause of this process):
    # the position law then restarts at the state (a state gap, module docstring of
    # control/safety.py) and its command steps back
    states = np.array(loop['robot'].stamps, dtype=np.int64)
    gaps = states[1:][(np.diff(states) > WATCHDOG_S * 1e9) & (states[1:] > t[first])]
    held = t[1:] < (gaps[0] if gaps.size else np.iinfo(np.int64).max)
    bad = np.flatnonzero((du[first:] <= -1e-9) & held[first:])
    assert not bad.size, ('the retract did not hold', [(int(t[first + k + 1] - t[first]),
                          float(du[first + k])) for k in bad[:10]], du[first:first + 10])
    # the watchdog's rule, exact in the robot's stamps: no state more than the timeout after
    # the last force is answered with force control (the command before the retract answers a
    # state at most the timeout after the newest estimate); when the controller works off a
    # burst of states it answers the newest, so the retract may answer a later one
    assert t[first - 1] - t_last_est <= WATCHDOG_S * 1e9 + 100_000, \
        ('force control answered a stale state', (t[first - 1] - t_last_est) / 1e9)
    stale = int(np.searchsorted(states, t_last_est + int(WATCHDOG_S * 1e9), side='right'))
    robot_late = (states[stale] - t_last_est) / 1e9 - WATCHDOG_S - 0.001
    print(f'{fault.name}: first stale state {robot_late * 1e3:.1f} ms later than one period '
          f'past the timeout (a pause of the robot thread); the retract answered the state '
          f'{(t[first] - states[stale]) / 1e6:.1f} ms after it')
    return reaction, items[first:], max(robot_late, 0.0)


def test_estimator_sigkill_watchdog_retracts(loop):
    reaction, after, robot_late = _reaction(loop, signal.SIGKILL)
    print(f'SIGKILL: watchdog reaction {reaction * 1e3:.1f} ms (timeout {WATCHDOG_S * 1e3} ms)')
    # lower bound: the last estimates may still be in flight when the controller last heard
    # one, so the reaction measured from stamps can be shorter than the timeout itself
    assert 0.0 < reaction <= TARGET_S + robot_late + BURST_S, (reaction, robot_late)
    assert all(math.isfinite(m.wrench.force.z) for _, m in after)


def test_estimator_sigstop_watchdog_retracts_then_resumes(loop):
    s, cmds = loop['session'], loop['cmds']
    proc = loop['procs']['estimator']
    reaction, _, robot_late = _reaction(loop, signal.SIGSTOP)
    print(f'SIGSTOP: watchdog reaction {reaction * 1e3:.1f} ms (timeout {WATCHDOG_S * 1e3} ms)')
    # lower bound: the last estimates may still be in flight when the controller last heard
    # one, so the reaction measured from stamps can be shorter than the timeout itself
    assert 0.0 < reaction <= TARGET_S + robot_late + BURST_S, (reaction, robot_late)
    t_cont, t_cont_wall = time.monotonic_ns(), time.time()
    os.kill(proc.pid, signal.SIGCONT)
    s.spin_until(lambda: False, timeout=2.0)
    # estimates come back and the controller leaves the retract (its log, wall-clock stamps)
    # for a hold at the retract height until a new target, path or force (docs/ros.md)
    assert any(_stamp(m) > t_cont for _, m in loop['est'].since(t_cont)), loop['logs']()
    cleared = [t for t, kind in _watchdog_events(loop, t_cont_wall) if kind == 'clear']
    assert cleared, node_log(loop['procs']['controller'])[-2000:]
    t, uz = _z_steps(cmds.since(t_cont))
    assert np.isfinite(uz).all() and t.size > 500
