"""fake_ft_sensor node: the simulator in real time, its topics, offset injection, commands."""

import time

import numpy as np
import pytest

from conftest_ros import Collector, RosSession, node_log, start_node, stop_process

pytestmark = pytest.mark.ros


def test_fake_sensor_publishes_1khz_and_follows_commands(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from grinding_force_estimator.io.cdr import decode_float64, encode_wrench
    proc = start_node('grinding_force_estimator.nodes.fake_ft_sensor', [
        '-p', 'offset_n:=50.0', '-p', 'offset_at_s:=1.0', '-p', 'diagnostics_period:=0.5',
        '-p', 'sensor_errors:=false', '-p', 'command_timeout:=1.0',
        '-p', 'publish_depth:=5000',
        # open-loop commands stamped 0: applied whatever their stamp (the drive's own hold of
        # late commands: test_safety_delay.py)
        '-p', 'max_command_delay:=10.0'],
        log_path=tmp_path / 'log')
    s = RosSession('fake_sensor_test')
    try:
        wrist = Collector(s, WrenchStamped, 'ft_sensor/wrench', raw=True)
        ref = Collector(s, WrenchStamped, 'worktable/wrench', raw=True)
        state = Collector(s, JointState, 'carrier/state', raw=True)
        diag = Collector(s, DiagnosticArray, '/diagnostics')
        spin = Collector(s, Float64, 'fake_ft_sensor/spindle_hz', raw=True)
        cmd = s.node.create_publisher(WrenchStamped, 'carrier/force_command',
                                      QoSProfile(depth=10))
        s.spin_in_background()
        assert s.spin_until(lambda: len(wrist) > 0, timeout=90), node_log(proc)
        assert s.spin_until(lambda: cmd.get_subscription_count() > 0, timeout=30)
        # lift the carrier: +z actuator force a little above the weight of z slide + tool
        # (0.8 kg: 7.85 N), briefly, then as much below it as long, then just below the weight
        # (any velocity left decays): the simulator refuses to leave its 0.5 m workspace, and
        # the last command stays applied (9.5 N held reached the top in 1.5 s of a loaded run
        # while the test waited for the diagnostics)
        def push(fz, seconds):
            m = WrenchStamped()
            m.wrench.force.z = fz
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                cmd.publish(m)
                time.sleep(0.01)

        def push_up(seconds):
            push(8.15, seconds)

        def bad_commands():
            counts = [int(kv.value) for a in diag.messages for st in a.status
                      for kv in st.values if kv.key == 'bad commands']
            return counts[-1] if counts else 0
        # good commands first: this side sees the match before the node's reader does, and
        # the reader drops what comes before (all 5 big-endian commands were lost that way)
        push_up(0.3)
        # a big-endian command (raw bytes): refused and counted, never applied
        for _ in range(5):      # best-effort input: one may be lost on a loaded host
            cmd.publish(b'\x00\x00\x00\x00'
                        + encode_wrench(0, 'carrier', [0, 0, 500, 0, 0, 0])[4:])
            time.sleep(0.02)
        push_up(0.1)
        push(7.55, 0.5)             # brake (the up pushes took about 0.5 s)
        push(7.8, 0.05)             # and sink slowly
        assert s.spin_until(lambda: bad_commands() >= 1, timeout=10), node_log(proc)
        assert s.spin_until(lambda: any(st.message.startswith(('simulating', 'behind'))
                                        for a in diag.messages for st in a.status), 30)
        n_sent = len(wrist)
        s.spin_until(lambda: len(wrist) > n_sent + 200, timeout=10)
    finally:
        s.close()
        code = stop_process(proc)
    assert code == 0, node_log(proc)
    assert 'simulation stopped' not in node_log(proc), node_log(proc)
    w, r, js = wrist.take(), ref.take(), state.take()
    spindle = [decode_float64(b) for b in spin.take_raw()]
    assert len(spindle) > 500 and np.isfinite(spindle).all()
    assert len(w) > 500 and len(r) > 500 and len(js) > 500, (len(w), len(r), len(js))
    stamps = np.array([m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in w])
    assert np.all(np.diff(stamps) == 1_000_000)          # simulated time, 1 ms, no loss
    assert {m.header.frame_id for m in w} == {'ft_sensor'}
    assert {m.header.frame_id for m in r} == {'worktable'}
    assert list(js[0].name) == ['x', 'y', 'z'] and len(js[0].position) == 3
    fz = np.array([m.wrench.force.z for m in w])
    before, after = fz[stamps < 0.95e9], fz[stamps > 1.05e9]
    if before.size and after.size:      # the offset appears at 1.0 s of simulated time
        assert after.mean() - before.mean() > 30.0
    z = np.array([m.position[2] for m in js])
    assert z.max() - z[0] > 1e-3, 'the carrier did not follow the upward command'
    values = {kv.key: kv.value for a in diag.messages for st in a.status for kv in st.values}
    assert 'real-time factor' in values and 'late steps' in values
    assert 1 <= int(values['bad commands']) <= 5, values
