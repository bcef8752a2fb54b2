"""The shipped parameter files under any namespace and node name, and where the nodes say they
are, with real node processes over DDS.

Each node is started as an integrator would: its ``config/<node>.yaml`` copied and edited
(integers written for doubles, as people do), ``--params-file`` plus ``-r __ns:=...`` and/or
``-r __node:=...`` and a topic remap. The edited values must be the node's (read back through
its parameter service) and take effect; integers for doubles are stored as doubles, at
start-up and at run time. The estimator's start-up log and /diagnostics name the resolved
topics and the fully qualified node name; its status ``hardware_id`` is the sensor's frame_id.
"""

import re

import numpy as np
import pytest

from conftest_ros import REPO, Collector, RosSession, node_log, start_node, stop_process

pytestmark = pytest.mark.ros


def _edited_params(tmp_path, node, edits):
    """config/<node>.yaml with ``edits`` ({name: YAML text of the value}) replaced in the text,
    as an integrator edits the file; returns its path."""
    text = (REPO / 'config' / f'{node}.yaml').read_text()
    for name, value in edits.items():
        text, n = re.subn(rf'^(    {name}): .*$', rf'\1: {value}', text, flags=re.M)
        assert n == 1, name
    path = tmp_path / f'{node}.yaml'
    path.write_text(text)
    return path


class Params:
    """The parameter services of the node ``fqn`` (rcl_interfaces Get/SetParameters)."""

    def __init__(self, session, fqn):
        from rcl_interfaces.srv import GetParameters, SetParameters
        self.session = session
        self.get_cli = session.node.create_client(GetParameters, f'{fqn}/get_parameters')
        self.set_cli = session.node.create_client(SetParameters, f'{fqn}/set_parameters')

    def _call(self, cli, req):
        assert cli.wait_for_service(timeout_sec=90)
        fut = cli.call_async(req)
        assert self.session.spin_until(fut.done, timeout=30)
        return fut.result()

    def get(self, *names):
        """``{name: rclpy Parameter}`` as the node holds them."""
        from rcl_interfaces.srv import GetParameters
        from rclpy.parameter import Parameter, parameter_value_to_python
        res = self._call(self.get_cli, GetParameters.Request(names=list(names)))
        return {n: Parameter(n, Parameter.Type(v.type), parameter_value_to_python(v))
                for n, v in zip(names, res.values)}

    def set(self, **values):
        """Set each (a Python int stays an integer on the wire); the results' reasons."""
        from rcl_interfaces.srv import SetParameters
        from rclpy.parameter import Parameter
        req = SetParameters.Request(parameters=[Parameter(k, value=v).to_parameter_msg()
                                                for k, v in values.items()])
        return [(r.successful, r.reason) for r in self._call(self.set_cli, req).results]


@pytest.fixture()
def session():
    s = RosSession('namespace_test')
    yield s
    s.close()


def _double(p, value):
    from rclpy.parameter import Parameter
    assert p.type_ == Parameter.Type.DOUBLE and p.value == value, (p.name, p.type_, p.value)


@pytest.mark.parametrize('names, fqn, topic_in, topic_out', [
    (['-r', '__ns:=/cell1', '-r', 'ft_sensor/wrench:=/robot/ft'], '/cell1/force_estimator',
     '/robot/ft', '/cell1/ft_sensor/wrench_filtered'),
    (['-r', '__node:=fe_left'], '/fe_left', '/ft_sensor/wrench', '/ft_sensor/wrench_filtered'),
], ids=['namespace+remap', 'node-name'])
def test_estimator_params_file_names_and_diagnostics(tmp_path, session, names, fqn, topic_in,
                                                     topic_out):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    from grinding_force_estimator.io.cdr import encode_wrench
    params = _edited_params(tmp_path, 'force_estimator', {
        'decimation': '4', 'saturation_n': '50', 'input_reliability': 'reliable',
        'input_depth': '2000', 'diagnostics_period': '0.2', 'max_silence': '10'})
    proc = start_node('grinding_force_estimator.nodes.force_estimator',
                      ['--params-file', str(params)] + names, log_path=tmp_path / 'log')
    try:
        p = Params(session, fqn).get('decimation', 'saturation_n', 'max_silence',
                                     'input_reliability')
        assert p['decimation'].value == 4 and p['input_reliability'].value == 'reliable'
        _double(p['saturation_n'], 50.0)
        _double(p['max_silence'], 10.0)         # read-only, an integer in the file
        assert Params(session, fqn).set(saturation_n=70)[0][0]
        _double(Params(session, fqn).get('saturation_n')['saturation_n'], 70.0)

        out = Collector(session, WrenchStamped, topic_out, raw=True)
        validity = Collector(session, DiagnosticArray, f'{fqn}/validity')
        diag = Collector(session, DiagnosticArray, '/diagnostics')
        pub = session.node.create_publisher(WrenchStamped, topic_in, QoSProfile(depth=2000))
        assert session.spin_until(lambda: pub.get_subscription_count() > 0
                                  and out.sub.get_publisher_count() > 0, timeout=30)
        n = 400
        for i in range(n):
            fz = 5.0 + np.sin(2 * np.pi * 115.0 * i / 1000.0)
            pub.publish(encode_wrench(1_000_000_000 + i * 1_000_000, 'wrist_ft',
                                      [0.0, 0.0, fz, 0.0, 0.0, 0.0]))
            if i % 25 == 24:
                for _ in range(5):
                    session.executor.spin_once(timeout_sec=0.0)
        # decimation 4 applied: every 4th sample published, the first one included
        assert session.spin_until(lambda: len(out) >= n // 4 and len(validity) >= n // 4,
                                  timeout=30), (len(out), len(validity))
        session.spin_until(lambda: False, timeout=0.5)
        assert len(out) == n // 4
        arr = validity.take()[0]
        assert (arr.header.frame_id, arr.status[0].name, arr.status[0].hardware_id) == (
            'wrist_ft', f'{fqn}: estimate validity', 'wrist_ft')

        def status():
            for a in diag.messages:
                for st in a.status:
                    kv = {v.key: v.value for v in st.values}
                    if kv.get('samples in') == str(n):
                        return st, kv
        assert session.spin_until(lambda: status() is not None, timeout=30)
        st, kv = status()
        assert st.name == f'{fqn}: force estimation' and st.hardware_id == 'wrist_ft'
        assert (kv['node'], kv['input topic'], kv['output topic'], kv['validity topic'],
                kv['sensor frame']) == (fqn, topic_in, topic_out, f'{fqn}/validity',
                                        'wrist_ft')
    finally:
        code = stop_process(proc)
    log = node_log(proc)
    assert code == 0, log
    assert f'{fqn}: model ' in log and f'{topic_in} -> {topic_out}, validity on ' \
        f'{fqn}/validity' in log, log


def test_controller_params_file_under_a_namespace_and_node_name(tmp_path, session):
    from rclpy.parameter import Parameter
    params = _edited_params(tmp_path, 'impedance_controller', {
        'force_limit_n': '12', 'kp': '[700, 700, 100]', 'feed_rate': '0.01'})
    fqn = '/cell1/ctrl_left'
    proc = start_node('grinding_force_estimator.nodes.impedance_controller',
                      ['--params-file', str(params), '-r', '__ns:=/cell1', '-r',
                       '__node:=ctrl_left'], log_path=tmp_path / 'log')
    try:
        srv = Params(session, fqn)
        p = srv.get('force_limit_n', 'kp', 'feed_rate')
        _double(p['force_limit_n'], 12.0)
        assert p['kp'].type_ == Parameter.Type.DOUBLE_ARRAY and list(p['kp'].value) == [
            700.0, 700.0, 100.0]
        _double(p['feed_rate'], 0.01)
        assert srv.set(feed_rate=1) == [(True, '')]          # an integer at run time
        _double(srv.get('feed_rate')['feed_rate'], 1.0)
        (ok, why), = srv.set(feed_rate='fast')
        assert not ok and 'Wrong parameter type' in why
        # the force topic the controller reads, resolved under the namespace
        assert session.spin_until(lambda: session.node.count_subscribers(
            '/cell1/ft_sensor/wrench_filtered') == 1, timeout=30)
    finally:
        code = stop_process(proc)
    log = node_log(proc)
    assert code == 0 and 'force from /cell1/ft_sensor/wrench_filtered' in log, log
    assert 'force limit 12.0 N' in log and 'kp=(700.0, 700.0, 100.0)' in log, log


def test_fake_sensor_params_file_under_a_namespace_and_node_name(tmp_path, session):
    params = _edited_params(tmp_path, 'fake_ft_sensor', {
        'offset_n': '2', 'publish_spindle': 'false', 'tare_at_s': '1'})
    fqn = '/cell1/sim_left'
    proc = start_node('grinding_force_estimator.nodes.fake_ft_sensor',
                      ['--params-file', str(params), '-r', '__ns:=/cell1', '-r',
                       '__node:=sim_left'], log_path=tmp_path / 'log')
    try:
        srv = Params(session, fqn)
        p = srv.get('offset_n', 'publish_spindle', 'tare_at_s')
        _double(p['offset_n'], 2.0)
        _double(p['tare_at_s'], 1.0)
        assert p['publish_spindle'].value is False
        assert srv.set(command_timeout=1, offset_n=-3) == [(True, '')] * 2
        q = srv.get('command_timeout', 'offset_n')
        _double(q['command_timeout'], 1.0)
        _double(q['offset_n'], -3.0)
        # publish_spindle false applied: the wrist is published, ~/spindle_hz is not
        assert session.spin_until(lambda: session.node.count_publishers(
            '/cell1/ft_sensor/wrench') == 1, timeout=30)
        assert session.node.count_publishers(f'{fqn}/spindle_hz') == 0
    finally:
        code = stop_process(proc)
    log = node_log(proc)
    assert code == 0 and 'offset 2.0 N' in log, log
