"""impedance_controller node: pushes on a force command, watchdog retract, force limit."""

import math
import time

import numpy as np
import pytest

from conftest_ros import Collector, RosSession, node_log, start_node, stop_process

pytestmark = pytest.mark.ros


@pytest.fixture()
def session():
    s = RosSession('controller_test')
    yield s
    s.close()


def _setup(session, **params):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.parameter import Parameter
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from rclpy.qos import QoSProfile
    from grinding_force_estimator.nodes.impedance_controller import ImpedanceControllerNode
    base = {'watchdog_timeout': 0.05}
    base.update(params)
    node = ImpedanceControllerNode(context=session.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in base.items()])
    session.add_node(node)
    n = session.node
    pubs = {'state': n.create_publisher(JointState, 'carrier/state', QoSProfile(depth=100)),
            'force': n.create_publisher(WrenchStamped, 'ft_sensor/wrench_filtered',
                                        QoSProfile(depth=100)),
            'fcmd': n.create_publisher(Float64, 'impedance_controller/force_command', 10)}
    out = Collector(session, WrenchStamped, 'carrier/force_command')
    assert session.spin_until(lambda: all(p.get_subscription_count() > 0
                                          for p in pubs.values())
                              and out.sub.get_publisher_count() > 0, timeout=30)
    return node, pubs, out


def _step(session, pubs, k, z=0.0, force=None):
    from geometry_msgs.msg import WrenchStamped
    from sensor_msgs.msg import JointState
    st = JointState(name=['x', 'y', 'z'], position=[0.0, 0.0, z], velocity=[0.0] * 3)
    st.header.stamp.sec, st.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
    if force is not None:       # the sensor sample of the same instant (one clock)
        w = WrenchStamped()
        w.header.stamp = st.header.stamp
        w.wrench.force.z = force
        pubs['force'].publish(w)
    session.executor.spin_once(timeout_sec=0.0)
    pubs['state'].publish(st)
    for _ in range(3):
        session.executor.spin_once(timeout_sec=0.0)
    time.sleep(0.001)


def test_presses_on_force_command_then_watchdog_retracts(session):
    from std_msgs.msg import Float64
    node, pubs, out = _setup(session, watchdog_timeout=0.2)   # generous: shared CPU
    pubs['fcmd'].publish(Float64(data=5.0))
    session.spin_until(lambda: node.force_command == 5.0, timeout=10)
    assert node.force_command == 5.0
    for k in range(100):
        _step(session, pubs, k, force=0.0)
    session.spin_until(lambda: len(out) >= 90, timeout=10)
    pressing = out.take()
    assert len(pressing) >= 90 and node.mode == 'control'
    uz = np.array([m.wrench.force.z for m in pressing])
    assert np.isfinite(uz).all() and uz[-1] < 0        # z up: pressing = downward force
    # force messages stop: watchdog_timeout of robot states later the node retracts (upward
    # command), 0.5 s of states after that
    for k in range(100, 800):
        _step(session, pubs, k)
    k += 1
    session.spin_until(lambda: False, timeout=0.1)
    retract = out.take()
    assert node.mode == 'retract' and node.watchdog_trips >= 1
    assert node.position_command[2] == pytest.approx(0.005)
    assert retract[-1].wrench.force.z > 0
    assert all(math.isfinite(m.wrench.force.z) for m in retract)
    # force comes back: the node holds the retract height; a new target resumes control
    for j in range(20):
        _step(session, pubs, k + j, force=0.0)
    assert node.mode == 'hold' and node.position_command[2] == pytest.approx(0.005)
    from geometry_msgs.msg import PointStamped
    pub_t = session.node.create_publisher(PointStamped, 'impedance_controller/target', 10)
    assert session.spin_until(lambda: pub_t.get_subscription_count() > 0, timeout=10)
    pub_t.publish(PointStamped())
    assert session.spin_until(lambda: node.mode == 'control', timeout=10), node.mode
    assert node.position_command[2] == 0.0


@pytest.mark.parametrize('clock', ['stamps', 'wall'])
def test_host_stall_trips_only_the_wall_clock_watchdog(session, clock):
    """Nothing arrives for 0.2 s (the whole host stalled: no states, no force), then both
    resume on continuous stamps, the robot's state first: in robot-state stamps that force is
    one period old, so ``stamps`` rides through; ``wall`` sees a 0.2 s old force, retracts."""
    node, pubs, out = _setup(session, watchdog_timeout=0.05, watchdog_clock=clock)
    for k in range(30):
        _step(session, pubs, k, force=0.0)
    assert node.mode == 'control'
    time.sleep(0.2)
    _step(session, pubs, 30)                     # the robot's state comes first
    for k in range(31, 40):
        _step(session, pubs, k, force=0.0)
    if clock == 'stamps':
        assert node.watchdog_trips == 0 and node.mode == 'control'
    else:
        assert node.watchdog_trips >= 1


def test_stamp_watchdog_trips_after_timeout_of_robot_states(session):
    """The force stops while the robot's states go on: the trip comes at the first state more
    than ``watchdog_timeout`` after the last force stamp, however fast the states arrive."""
    node, pubs, out = _setup(session, watchdog_timeout=0.01)
    for k in range(20):
        _step(session, pubs, k, force=0.0)
    assert node.mode == 'control'
    for k in range(20, 30):                      # 10 ms of states after the force at 19 ms
        _step(session, pubs, k)
    assert node.mode == 'control' and node.watchdog_trips == 0
    for k in range(30, 32):
        _step(session, pubs, k)
    assert node.mode == 'retract' and node.watchdog_trips == 1


def test_force_limit_and_bad_inputs(session):
    from std_msgs.msg import Float64
    node, pubs, out = _setup(session, force_limit_n=10.0, watchdog_timeout=2.0)
    pubs['fcmd'].publish(Float64(data=50.0))
    pubs['fcmd'].publish(Float64(data=math.nan))
    session.spin_until(lambda: node.clamped == 1 and node.nonfinite == 1, timeout=10)
    assert node.force_command == 10.0 and node.nonfinite == 1
    for k in range(30):
        _step(session, pubs, k, force=2.0)
    assert node.mode == 'control'
    _step(session, pubs, 30, force=math.inf)
    assert node.nonfinite == 2 and node.force == 2.0
    for k in range(31, 50):
        _step(session, pubs, k, force=12.0)      # above the limit: retract
    assert node.mode == 'retract' and node.retract_reason == 'force limit'
    assert node.limit_trips == 1
    retract_z = node.position_command[2]
    assert retract_z == pytest.approx(node.params['retract_distance'])
    for k in range(50, 70):
        _step(session, pubs, k, force=5.0)       # below 0.8 * limit: hold the retract height
    assert node.mode == 'hold' and node.retract_reason == ''
    assert node.position_command[2] == retract_z
    pubs['fcmd'].publish(Float64(data=8.0))      # a new force command: force control again
    assert session.spin_until(lambda: node.mode == 'control', timeout=10), node.mode
    session.spin_until(lambda: False, timeout=0.1)
    cmds = out.take()
    assert cmds and all(np.isfinite([m.wrench.force.x, m.wrench.force.y, m.wrench.force.z]).all()
                        and abs(m.wrench.force.z) <= 200.0 for m in cmds)


def test_raw_inputs_malformed_counted_and_command_stamped_with_state(session):
    from grinding_force_estimator.cdr import decode_wrench, encode_joint_state, encode_wrench
    node, pubs, out = _setup(session, watchdog_timeout=2.0)
    good = encode_wrench(0, 'ft_sensor', [0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    pubs['force'].publish(b'\x00\x00\x00\x00' + good[4:])     # big-endian: refused
    state = encode_joint_state(0, '', ['x', 'y', 'z'], [0.0] * 3, [0.0] * 3)
    pubs['state'].publish(state[:30])                          # truncated: refused
    assert session.spin_until(lambda: node.malformed == 2, timeout=10), node.malformed
    assert node.force is None and node.commands == 0
    stamps = [5_000_000_000 + k * 1_000_000 for k in range(20)]
    for s in stamps:
        pubs['force'].publish(encode_wrench(s, 'ft_sensor', [0.0, 0.0, 1.5, 0.0, 0.0, 0.0]))
        pubs['state'].publish(encode_joint_state(s, '', ['z', 'x', 'y'], [0.001, 0.0, 0.0],
                                                 [0.0] * 3))
        for _ in range(4):
            session.executor.spin_once(timeout_sec=0.0)
        time.sleep(0.001)
    assert session.spin_until(lambda: len(out) >= 20, timeout=10)
    from rclpy.serialization import serialize_message
    cmds = [decode_wrench(serialize_message(m)) for m in out.take()]
    assert [c[0] for c in cmds] == stamps and all(c[1] == 'carrier' for c in cmds)
    assert node.force == 1.5 and node.malformed == 2
    assert node.controller is not None and node.position_command[0] == 0.0
    assert node.position_command[2] == pytest.approx(0.001)    # joints found by name


def test_path_follower():
    from grinding_force_estimator.nodes.impedance_controller import PathFollower
    f = PathFollower([0, 0, 0], [[0.01, 0, 0], [0.01, 0.01, 0]], speed=0.01)
    p = f.advance(0.5)
    assert p == pytest.approx([0.005, 0, 0])
    p = f.advance(1.0)
    assert p == pytest.approx([0.01, 0.005, 0]) and not f.done
    p = f.advance(1.0)
    assert p == pytest.approx([0.01, 0.01, 0]) and f.done


def test_bad_gains_exit_non_zero(tmp_path):
    proc = start_node('grinding_force_estimator.nodes.impedance_controller',
                      ['-p', 'kf:=[0.0, 0.0, 0.0]'], log_path=tmp_path / 'log')
    try:
        code = proc.wait(timeout=60)
    finally:
        stop_process(proc)
    assert code == 1 and 'kf[2] must be > 0' in node_log(proc), node_log(proc)
