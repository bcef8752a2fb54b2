"""impedance_controller node: a thin adapter around SafetyController (test_safety.py has the
logic: modes, watchdog timing, retract, hold, force limit).

Without DDS traffic (the node's callbacks are called with the CDR bytes and messages the
executor would hand them; deterministic, so no reruns): its parameters are ControllerConfig's,
every command it publishes is the state machine's for the same inputs, refused inputs are
counted, each transition is logged. Over DDS (``ros``): the topics reach the state machine and
the commands come back stamped with their state. A bad gain exits 1 with the reason.
"""

import math
import random
import types

import numpy as np
import pytest

from conftest_ros import RosSession, node_log, start_node, stop_process
from grinding_force_estimator.io.cdr import decode_wrench, encode_joint_state, encode_wrench
from grinding_force_estimator import settings
from grinding_force_estimator.control.config import ControllerConfig
from grinding_force_estimator.control.safety import CONTROL, HOLD, RETRACT, SafetyController
from grinding_force_estimator.errors import InputError

MS = 1_000_000
T0 = 3_000 * MS


class _Node:
    """An ImpedanceControllerNode in a private context, not spun: its callbacks are called
    directly; ``published`` collects the CDR of each command; ``clock`` is its monotonic clock
    [ns] (the node module's ``time`` replaced)."""

    def __init__(self, monkeypatch, **params):
        import rclpy
        from rclpy.parameter import Parameter
        from grinding_force_estimator.nodes import impedance_controller as mod
        self.clock = 40_000 * MS
        monkeypatch.setattr(mod, 'time', types.SimpleNamespace(monotonic_ns=lambda: self.clock))
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = mod.ImpedanceControllerNode(context=self.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in params.items()])
        self.published = []
        self.node._pub.publish = self.published.append

    def close(self):
        import rclpy
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def force(self, fz, stamp_ns, frame='ft_sensor'):
        self.node._on_force(encode_wrench(stamp_ns, frame, [0.0, 0.0, fz, 0.0, 0.0, 0.0]))

    def state(self, stamp_ns, xyz, vel=(0.0, 0.0, 0.0), order='xyz'):
        """A JointState with the joints in ``order`` (a missing letter: joint left out)."""
        idx = ['xyz'.index(c) for c in order]
        self.node._on_state(encode_joint_state(stamp_ns, '', list(order),
                                               [xyz[i] for i in idx], [vel[i] for i in idx]))

    def force_command(self, v):
        from std_msgs.msg import Float64
        self.node._on_force_command(Float64(data=v))

    def target(self, xyz):
        from geometry_msgs.msg import PointStamped
        m = PointStamped()
        m.point.x, m.point.y, m.point.z = xyz
        self.node._on_target(m)

    def path(self, points):
        from geometry_msgs.msg import PoseStamped
        from nav_msgs.msg import Path
        m = Path()
        for p in points:
            q = PoseStamped()
            q.pose.position.x, q.pose.position.y, q.pose.position.z = p
            m.poses.append(q)
        self.node._on_path(m)

    def commands(self):
        return [decode_wrench(b) for b in self.published]


@pytest.fixture()
def make_node(monkeypatch):
    made = []

    def make(**params):
        made.append(_Node(monkeypatch, **params))
        return made[-1]
    yield make
    for n in made:
        n.close()


def test_parameters_are_declared_from_the_controller_config(make_node):
    from rcl_interfaces.msg import ParameterType
    node = make_node().node
    for name, default, spec in settings.specs(ControllerConfig):
        value = node.get_parameter(name).value
        assert (list(value) if spec.kind is tuple else value) == \
            (list(default) if spec.kind is tuple else default), name
        d = node.describe_parameter(name)
        assert (d.description, d.read_only) == (settings.describe(spec), spec.read_only), name
        if spec.kind is tuple:
            assert d.type == ParameterType.PARAMETER_DOUBLE_ARRAY, name
        if spec.low is None:
            assert not d.floating_point_range, name
        else:
            r = d.floating_point_range[0]
            assert (r.from_value, r.to_value) == (spec.low, spec.high), name
        if spec.choices:
            assert d.additional_constraints == 'one of: ' + ', '.join(spec.choices)
    d = node.describe_parameter('thread_priority')
    assert d.read_only and node.get_parameter('thread_priority').value == 0
    assert node.config == ControllerConfig() and node.safety.config is node.config


def test_overrides_reach_the_config(make_node):
    n = make_node(watchdog_clock='wall', feed_rate=0.02, kp=[1.0, 2.0, 3.0],
                  force_source='raw', force_limit_n=12.0)
    c = n.node.config
    assert (c.watchdog_clock, c.feed_rate, c.kp, c.force_source, c.force_limit_n) == \
        ('wall', 0.02, (1.0, 2.0, 3.0), 'raw', 12.0)
    assert n.node._force_sub.topic_name == '/ft_sensor/wrench'
    assert make_node().node._force_sub.topic_name == '/ft_sensor/wrench_filtered'


def test_integers_are_taken_for_doubles_at_start_up_and_at_run_time(make_node):
    """``-p watchdog_timeout:=1`` or ``kp: [700, 700, 150]`` in a YAML file (rclpy gives
    integers) start the node with doubles; ``ros2 param set ... feed_rate 1`` too, and the state
    machine follows the new feed rate; a wrong type or range is refused with the reason."""
    from rclpy.parameter import Parameter
    n = make_node(watchdog_timeout=1, kp=[700, 700, 150], period=0.001)
    node = n.node
    for name in ('watchdog_timeout', 'kp'):
        p = node.get_parameter(name)
        assert p.type_ in (Parameter.Type.DOUBLE, Parameter.Type.DOUBLE_ARRAY), (name, p.type_)
    assert node.config.watchdog_timeout == 1.0 and node.config.kp == (700.0, 700.0, 150.0)
    r = node.set_parameters([Parameter('feed_rate', value=1)])[0]
    assert r.successful, r.reason
    assert node.get_parameter('feed_rate').type_ == Parameter.Type.DOUBLE
    assert node.config.feed_rate == 1.0 and node.safety.config.feed_rate == 1.0
    refused = node.set_parameters([Parameter('feed_rate', value='fast'),
                                   Parameter('feed_rate', value=2.0),
                                   Parameter('force_limit_n', value=10.0)])
    assert ['Wrong parameter type' in refused[0].reason, 'out of range' in refused[1].reason,
            'read-only' in refused[2].reason] == [True] * 3, [r.reason for r in refused]
    assert node.safety.config.feed_rate == 1.0


def _events(seed, n=1500):
    """A seeded mix of everything the node gets: forces (NaN, stale, above the limit, some
    big-endian), states (lost, gaps, repeated, NaN, a joint missing, joints reordered), force
    commands, targets and paths (some non-finite). Each event is a tuple."""
    rng = random.Random(seed)
    out = [('target', (0.001, 0.0, 0.002)), ('path', [(0.0, 0.0, 0.0)]), ('fcmd', 5.0)]
    k, clock, z, fz, force_on = 0, 0, 0.0, 2.0, True
    for _ in range(n):
        k += 1
        clock += MS + rng.choice([0, 0, 300_000, -300_000])
        if rng.random() < 0.005:
            force_on = not force_on
        if rng.random() < 0.004:
            fz = rng.choice([2.0, 5.0, 23.9, 24.0, 31.0, -1.0])
        if force_on and rng.random() < 0.95:
            v = fz + rng.gauss(0, 0.3) if rng.random() > 0.01 else rng.choice([math.nan,
                                                                              math.inf])
            age = rng.choice([0, 0, 0, 3 * MS])
            out.append(('force', v, T0 + k * MS - age, clock, rng.random() < 0.005))
        r = rng.random()
        if r < 0.003:
            out.append(('fcmd', rng.choice([3.0, -2.0, 50.0, math.nan, 8.0])))
        elif r < 0.006:
            out.append(('target', (rng.gauss(0, 1e-3), rng.gauss(0, 1e-3),
                                   rng.choice([0.0, -0.001, math.nan]))))
        elif r < 0.008:
            pts = [(rng.gauss(0, 1e-3), 0.0, -0.0005) for _ in range(rng.randint(0, 3))]
            out.append(('path', pts + ([(math.nan, 0.0, 0.0)] if rng.random() < 0.2 else [])))
        r = rng.random()
        if r < 0.02:
            continue                                 # a lost state
        if r < 0.023:
            k += rng.randint(16, 40)                 # a gap longer than the watchdog
        stamp = T0 + k * MS - (MS if rng.random() < 0.005 else 0)
        z += rng.gauss(0, 2e-6)
        xyz, vel, order = [0.0, 0.0, z], [0.0, 0.0, 0.0], 'xyz'
        q = rng.random()
        if q < 0.004:
            xyz[0] = math.nan
        elif q < 0.008:
            vel[1] = math.inf
        elif q < 0.01:
            order = 'xy'
        elif q < 0.05:
            order = 'zxy'
        out.append(('state', stamp, xyz, vel, order, clock))
    return out


@pytest.mark.parametrize('params', [{}, {'watchdog_clock': 'wall'}, {'force_source': 'raw'},
                                    {'watchdog_timeout': 0.005, 'force_limit_n': 24.0}],
                         ids=['default', 'wall', 'raw', 'short-watchdog'])
def test_node_publishes_the_state_machines_commands(make_node, params):
    """The node fed through its callbacks and a SafetyController fed the values themselves
    give the same commands, bit for bit, with the same stamps, modes and counters."""
    n = make_node(**params)
    ref = SafetyController(ControllerConfig(**params))
    want, modes, malformed = [], set(), 0

    def refuse(f, *a):
        try:
            return f(*a)
        except InputError:
            return None
    for e in _events(seed=len(params)):
        if e[0] == 'force':
            _, v, stamp, clock, big_endian = e
            n.clock = clock
            if big_endian:
                raw = encode_wrench(stamp, 'ft_sensor', [0.0, 0.0, v, 0.0, 0.0, 0.0])
                n.node._on_force(b'\x00\x00\x00\x00' + raw[4:])
                malformed += 1
                continue
            n.force(v, stamp)
            refuse(ref.on_force, v, stamp, clock)
        elif e[0] == 'state':
            _, stamp, xyz, vel, order, clock = e
            n.clock = clock
            n.state(stamp, xyz, vel, order)
            pos = xyz if order != 'xy' else [xyz[0], xyz[1], math.nan]
            cmd = refuse(ref.step, stamp, pos, vel if order != 'xy' else vel[:2], clock)
            if cmd is not None:
                want.append((cmd.stamp_ns, tuple(cmd.force)))
            modes.add(ref.mode)
        else:
            f = {'fcmd': ref.on_force_command, 'target': ref.on_target,
                 'path': ref.on_path}[e[0]]
            getattr(n, {'fcmd': 'force_command', 'target': 'target', 'path': 'path'}[e[0]])(e[1])
            refuse(f, e[1])
    got = [(stamp, fx[:3]) for stamp, frame, fx in n.commands()]
    assert len(got) == len(want) > 1000
    assert got == want
    assert all(frame == 'carrier' for _, frame, _ in n.commands())
    s = n.node.safety
    assert {CONTROL, RETRACT, HOLD} <= modes                      # the sequence saw them all
    for name in ('mode', 'force', 'force_command', 'nonfinite', 'clamped', 'watchdog_trips',
                 'limit_trips', 'missed_states', 'state_gaps', 'out_of_order_states'):
        assert getattr(s, name) == getattr(ref, name), name
    assert s.watchdog_trips > 0 and s.state_gaps > 0 and s.nonfinite > 0
    assert n.node.malformed == malformed and n.node.commands == len(want)


def test_refused_inputs_are_counted_and_reported(make_node):
    n = make_node(force_limit_n=10.0)
    v = n.node.diagnostic_values()
    assert list(v) == ['mode', 'retract reason', 'force [N]', 'force command [N]',
                       'force age [s]', 'state rate [Hz]', 'force rate [Hz]', 'commands',
                       'watchdog trips', 'force limit trips', 'non-finite inputs',
                       'malformed inputs', 'clamped force commands',
                       'missed states (caught up)', 'state gaps (filters restarted)',
                       'out-of-order states', 'skipped queued states',
                       'held steps (stale force)', 'path waits (tool approaching)',
                       'late periods', 'late fraction (window)',
                       'late-step trips', 'velocity trips', 'position error trips',
                       'last retract reason']
    assert v['mode'] == 'waiting' and math.isnan(v['force [N]'])
    assert v['force age [s]'] == math.inf
    good = encode_wrench(T0, 'ft_sensor', [0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    n.node._on_force(b'\x00\x00\x00\x00' + good[4:])             # big-endian: malformed
    n.node._on_state(encode_joint_state(T0, '', ['x', 'y', 'z'], [0.0] * 3, [0.0] * 3)[:30])
    n.force(math.nan, T0)
    n.force_command(math.nan)
    n.force_command(50.0)                                         # clamped to 10 N
    n.target((0.0, math.inf, 0.0))
    n.path([(0.0, 0.0, 0.0)])                                     # no state yet: ignored
    n.state(T0, (0.0, 0.0, math.nan))
    n.state(T0, (0.0, 0.0, 0.0), order='xz')                      # no y joint
    assert n.published == []
    n.force(2.0, T0)
    n.state(T0, (0.0, 0.0, 0.001), order='zyx')
    (stamp, frame, fx), = n.commands()
    assert stamp == T0 and frame == 'carrier' and np.isfinite(fx).all() and fx[3:] == (0,) * 3
    v = n.node.diagnostic_values()
    assert (v['malformed inputs'], v['non-finite inputs'], v['clamped force commands']) == \
        (2, 5, 1)
    assert (v['mode'], v['force [N]'], v['force command [N]'], v['commands']) == \
        ('control', 2.0, 10.0, 1)
    assert v['force age [s]'] == 0.0
    assert n.node.safety.position_command.tolist() == [0.0, 0.0, 0.001]   # joints by name
    assert n.node.safety.health() == ('OK', 'force control')


def test_each_transition_and_refusal_is_logged(make_node, capfd):
    """One line per transition at its level (rclpy refuses two severities from one call
    site, so this also proves the node logs each level from its own line)."""
    n = make_node()
    n.force_command(math.nan)
    n.force_command(-1.0)
    k = 0
    for k in range(5):
        n.force(2.0, T0 + k * MS)
        n.state(T0 + k * MS, (0.0, 0.0, 0.0))
    for k in range(5, 25):
        n.state(T0 + k * MS, (0.0, 0.0, 0.0))
    n.force(2.0, T0 + 25 * MS)
    n.state(T0 + 25 * MS, (0.0, 0.0, 0.0))
    assert n.node.safety.mode == HOLD
    n.target((0.0, 0.0, 0.0))
    n.force(40.0, T0 + 26 * MS)
    n.state(T0 + 26 * MS, (0.0, 0.0, 0.0))
    n.path([(0.0, 0.0, math.nan)])
    err = capfd.readouterr().err
    for level, text in (('WARN', 'ignored non-finite force command nan'),
                        ('WARN', 'force command -1.0 N clamped to 0.0 N (0..force_limit_n=30.0)'),
                        ('ERROR', 'watchdog: stop pushing, retracting to z=0.0050 m'),
                        ('WARN', 'watchdog cleared: holding the retract height until a new '
                                 'target, path or force command'),
                        ('INFO', 'new target: force control resumes'),
                        ('ERROR', 'force limit: stop pushing, retracting to z=0.0050 m'),
                        ('WARN', 'ignored a path with non-finite points')):
        assert any(f'[{level}]' in line and line.endswith(text) for line in err.splitlines()), \
            (level, text, err)


@pytest.mark.ros
def test_topics_reach_the_state_machine_over_dds():
    """The node spun by an executor: raw CDR force and state, the operator's force command,
    target and path over their topics; the commands come back stamped with the state."""
    from geometry_msgs.msg import PointStamped, PoseStamped, WrenchStamped
    from nav_msgs.msg import Path
    from rclpy.qos import QoSProfile
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64
    from conftest_ros import Collector
    from grinding_force_estimator.nodes.impedance_controller import ImpedanceControllerNode
    session = RosSession('controller_test')
    try:
        node = ImpedanceControllerNode(context=session.context)
        session.add_node(node)
        s = node.safety
        n = session.node
        pubs = {'state': n.create_publisher(JointState, 'carrier/state', QoSProfile(depth=100)),
                'force': n.create_publisher(WrenchStamped, 'ft_sensor/wrench_filtered',
                                            QoSProfile(depth=100)),
                'fcmd': n.create_publisher(Float64, 'impedance_controller/force_command', 10),
                'target': n.create_publisher(PointStamped, 'impedance_controller/target', 10),
                'path': n.create_publisher(Path, 'impedance_controller/path', 10)}
        out = Collector(session, WrenchStamped, 'carrier/force_command')
        assert session.spin_until(lambda: all(p.get_subscription_count() > 0
                                              for p in pubs.values())
                                  and out.sub.get_publisher_count() > 0, timeout=30)
        pubs['fcmd'].publish(Float64(data=4.0))
        assert session.spin_until(lambda: s.force_command == 4.0, timeout=10)
        stamps = [5_000_000_000 + k * MS for k in range(20)]
        for t in stamps:
            pubs['force'].publish(encode_wrench(t, 'ft_sensor', [0.0, 0.0, 1.5, 0.0, 0.0, 0.0]))
            pubs['state'].publish(encode_joint_state(t, '', ['z', 'x', 'y'], [0.001, 0.0, 0.0],
                                                     [0.0] * 3))
            assert session.spin_until(lambda: s.stamp_ns == t, timeout=10)
        assert session.spin_until(lambda: len(out.messages) >= 20, timeout=10)
        cmds = [decode_wrench(serialize_message(m)) for m in out.take()]
        assert [c[0] for c in cmds] == stamps and all(c[1] == 'carrier' for c in cmds)
        assert s.force == 1.5 and s.mode == CONTROL and node.commands == 20
        assert s.position_command.tolist() == [0.0, 0.0, 0.001]      # joints found by name
        target = PointStamped()
        target.point.x = 0.002
        pubs['target'].publish(target)
        assert session.spin_until(lambda: s.position_command[0] == 0.002, timeout=10)
        path = Path(poses=[PoseStamped()])
        pubs['path'].publish(path)
        assert session.spin_until(lambda: s.follower is not None, timeout=10)
    finally:
        session.close()


def test_bad_gains_exit_non_zero(tmp_path):
    proc = start_node('grinding_force_estimator.nodes.impedance_controller',
                      ['-p', 'kf:=[0.0, 0.0, 0.0]'], log_path=tmp_path / 'log')
    try:
        code = proc.wait(timeout=60)
    finally:
        stop_process(proc)
    assert code == 1 and 'kf[2] must be > 0' in node_log(proc), node_log(proc)


@pytest.mark.ros
def test_diagnostics_say_what_a_waiting_controller_waits_for_over_dds():
    """Issue 21 item 7: force and robot state both arrive over DDS, but the force is stamped
    2 s before the states (another clock): the controller stays waiting (the force is not
    fresh) and its /diagnostics say so, with the age; they said 'waiting for force and robot
    state' before. Then a fresh force: force control, status OK."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from geometry_msgs.msg import WrenchStamped
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState
    from conftest_ros import Collector
    from grinding_force_estimator.nodes.impedance_controller import ImpedanceControllerNode
    session = RosSession('controller_waiting_test')
    try:
        node = ImpedanceControllerNode(context=session.context, parameter_overrides=[
            Parameter('diagnostics_period', value=0.1)])
        session.add_node(node)
        n = session.node
        pub_state = n.create_publisher(JointState, 'carrier/state', QoSProfile(depth=100))
        pub_force = n.create_publisher(WrenchStamped, 'ft_sensor/wrench_filtered',
                                       QoSProfile(depth=100))
        diag = Collector(session, DiagnosticArray, '/diagnostics')
        assert session.spin_until(lambda: pub_state.get_subscription_count() > 0
                                  and pub_force.get_subscription_count() > 0
                                  and diag.sub.get_publisher_count() > 0, timeout=30)

        def status_after(force_offset_ns, k0):
            for k in range(k0, k0 + 300):
                t = T0 + k * MS
                pub_force.publish(encode_wrench(t - force_offset_ns, 'ft_sensor',
                                                [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]))
                pub_state.publish(encode_joint_state(t, '', ['x', 'y', 'z'], [0.0] * 3,
                                                     [0.0] * 3))
                session.executor.spin_once(timeout_sec=0)
            stamp = T0 + (k0 + 299) * MS
            assert session.spin_until(lambda: node.safety.stamp_ns == stamp, timeout=10)
            diag.take()
            assert session.spin_until(lambda: len(diag.messages) > 0, timeout=10)
            (st,) = [s for arr in diag.take() for s in arr.status
                     if s.name.startswith('impedance_controller')]
            return st, {kv.key: kv.value for kv in st.values}

        st, kv = status_after(2_000 * MS, 0)
        assert kv['mode'] == 'waiting' and float(kv['state rate [Hz]']) > 0
        assert float(kv['force rate [Hz]']) > 0 and float(kv['force age [s]']) == 2.0
        assert st.level == DiagnosticStatus.WARN and st.message == (
            'waiting for a fresh force: force and robot state arrive, but the force is 2.000 s '
            'older than the robot state (> watchdog_timeout 0.015 s, watchdog_clock stamps)')
        st, kv = status_after(0, 300)
        assert kv['mode'] == 'control' and st.level == DiagnosticStatus.OK
        assert st.message == 'force control'
    finally:
        session.close()


def test_the_state_effort_reaches_the_dob_in_joint_order(make_node):
    """The drive's effort in a JointState (joints in any order) is what the node's DOB
    integrates: the same commands as a SafetyController told ``applied`` in x, y, z order,
    and not those of one told nothing (the effort is a drive hold's weight, not the
    commands)."""
    n = make_node()
    told, blind = SafetyController(ControllerConfig()), SafetyController(ControllerConfig())
    n.force_command(3.0)
    told.on_force_command(3.0)
    blind.on_force_command(3.0)
    want, other = [], []
    effort = {'x': 0.0, 'y': 0.0, 'z': 7.85}
    for k in range(300):
        stamp = T0 + k * MS
        n.clock = 40_000 * MS + k * MS
        n.force(0.5, stamp)
        told.on_force(0.5, stamp, n.clock)
        blind.on_force(0.5, stamp, n.clock)
        n.node._on_state(encode_joint_state(stamp, '', ['z', 'x', 'y'], [0.0] * 3, [0.0] * 3,
                                            [effort[c] for c in 'zxy']))
        want.append(tuple(told.step(stamp, [0.0] * 3, [0.0] * 3, n.clock,
                                    [effort[c] for c in 'xyz']).force))
        other.append(tuple(blind.step(stamp, [0.0] * 3, [0.0] * 3, n.clock).force))
    got = [fx[:3] for _, _, fx in n.commands()]
    assert told.mode == CONTROL and got == want
    assert abs(got[-1][2] - other[-1][2]) > 1.0
