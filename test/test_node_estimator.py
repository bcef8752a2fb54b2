"""force_estimator node: start-up errors, non-finite input, diagnostics, parameters."""

import math

import numpy as np
import pytest

from grinding_force_estimator.estimator import model_file as model_file_module

from conftest_ros import Collector, RosSession, node_log, start_node, stop_process

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('args,message', [
    (['-p', 'model_path:={tmp}/missing.pt'], 'missing.pt\' does not exist'),
    (['-p', 'model_path:={model}', '-p', 'warmup:=sometimes'], "warmup='sometimes'"),
    (['-p', 'model_path:={model}', '-p', 'decimation:=0'], 'decimation out of range'),
])
def test_bad_start_up_exits_non_zero_with_reason(tmp_path, untrained_model_file, args, message):
    args = [a.format(tmp=tmp_path, model=untrained_model_file) for a in args]
    proc = start_node('grinding_force_estimator.nodes.force_estimator', args,
                      log_path=tmp_path / 'log')
    try:
        code = proc.wait(timeout=90)
    finally:
        stop_process(proc)
    log = node_log(proc)
    assert code == 1, log
    assert 'cannot start' in log and message in log, log


@pytest.fixture()
def session():
    s = RosSession('estimator_test')
    yield s
    s.close()


def _node(session, untrained_model_file, **params):
    from rclpy.parameter import Parameter
    from grinding_force_estimator.nodes.force_estimator import ForceEstimatorNode
    # max_silence 10 s: pauses of this pytest process between batches must not reset the
    # window (the silence itself is tested below with max_silence 1 s)
    base = {'model_path': str(untrained_model_file), 'input_reliability': 'reliable',
            'input_depth': 5000, 'output_depth': 5000, 'diagnostics_period': 0.2,
            'max_silence': 10.0}
    base.update(params)
    node = ForceEstimatorNode(context=session.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in base.items()])
    session.add_node(node)
    return node


def _publish(session, pub, stamps, values, frame='ft_sensor'):
    from grinding_force_estimator.nodes.conversions import ns_to_stamp
    from geometry_msgs.msg import WrenchStamped
    for i, (s, v) in enumerate(zip(stamps.tolist(), values.tolist())):
        msg = WrenchStamped()
        ns_to_stamp(s, msg.header.stamp)
        msg.header.frame_id = frame
        f, t = msg.wrench.force, msg.wrench.torque
        f.x, f.y, f.z, t.x, t.y, t.z = v
        pub.publish(msg)
        if i % 25 == 24:
            for _ in range(5):
                session.executor.spin_once(timeout_sec=0.0)


def test_stream_silence_with_continuous_stamps_warms_up_again(session, untrained_model_file):
    """The stream stops for longer than max_silence (wall clock) and comes back with stamps
    that continue where they stopped (a paused simulator): no stamp gap, but the buffer is
    stale: the node resets, warms up again and counts it on /diagnostics."""
    import time
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    node = _node(session, untrained_model_file, max_silence=1.0)
    pub = session.node.create_publisher(WrenchStamped, 'ft_sensor/wrench',
                                        QoSProfile(depth=5000))
    assert session.spin_until(lambda: pub.get_subscription_count() > 0, timeout=30)
    stamps = np.arange(1200, dtype=np.int64) * 1_000_000 + 1
    values = np.zeros((1200, 6))
    values[:, 2] = 5.0
    _publish(session, pub, stamps[:600], values[:600])
    assert session.spin_until(lambda: node.pipeline.guard.accepted >= 600, timeout=30)
    assert node.pipeline.ready and node.pipeline.silences == 0
    time.sleep(1.5)
    _publish(session, pub, stamps[600:601], values[600:601])
    assert session.spin_until(lambda: node.pipeline.guard.accepted >= 601, timeout=30)
    assert node.pipeline.silences == 1 and not node.pipeline.ready
    assert node.pipeline.guard.gaps == 0        # the stamps alone saw nothing
    _publish(session, pub, stamps[601:], values[601:])
    assert session.spin_until(lambda: node.pipeline.ready, timeout=30)
    assert node.pipeline.silences == 1
    _, _, kv = node.diagnostics_values()
    assert kv['silences (wall-clock gaps)'] == 1


def test_non_finite_dropped_counted_and_reported(session, untrained_model_file):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    from grinding_force_estimator.evaluation.replay import estimate_series
    node = _node(session, untrained_model_file)
    out = Collector(session, WrenchStamped, 'ft_sensor/wrench_filtered')
    diag = Collector(session, DiagnosticArray, '/diagnostics')
    pub = session.node.create_publisher(WrenchStamped, 'ft_sensor/wrench',
                                        QoSProfile(depth=5000))
    assert session.spin_until(lambda: pub.get_subscription_count() > 0
                              and out.sub.get_publisher_count() > 0, timeout=30)
    n = 700
    stamps = 1_000_000_000 + np.arange(n, dtype=np.int64) * 1_000_000
    values = np.zeros((n, 6))
    values[:, 2] = 10 + np.sin(np.arange(n) * 0.9)
    values[100, 2] = math.nan
    values[150, 3] = math.inf
    stamps[200] = stamps[199]            # repeated stamp
    _publish(session, pub, stamps, values)
    assert session.spin_until(lambda: len(out) >= n - 3, timeout=60)
    msgs = out.take()
    assert len(msgs) == n - 3
    got = np.array([m.wrench.force.z for m in msgs])
    assert np.isfinite(got).all()
    assert all(math.isfinite(m.wrench.torque.x) for m in msgs)
    _, expect, _ = estimate_series(node.estimator, stamps, values, config=node.pipeline.config)
    np.testing.assert_allclose(got, expect[:, 2], atol=1e-9)
    assert node.pipeline.ready and node.pipeline.guard.nonfinite == 2

    def reported():
        for arr in diag.messages:
            for st in arr.status:
                kv = {v.key: v.value for v in st.values}
                if kv.get('samples in') == str(n):
                    return kv, st
        return None
    assert session.spin_until(lambda: reported() is not None, timeout=30)
    kv, st = reported()
    assert kv['non-finite inputs'] == '2' and kv['out-of-order inputs (dropped)'] == '1'
    assert kv['model'] == 'cnn_ms' and kv['warmed up'] == 'True'
    assert float(kv['compute p99 [us]']) > 0 and 'compute p50 [us]' in kv
    assert 'input rate [Hz]' in kv and 'output rate [Hz]' in kv


def test_default_model_path_and_run_time_parameters(session, untrained_model_file, monkeypatch):
    from rclpy.parameter import Parameter
    monkeypatch.setattr(model_file_module, 'shipped_model_path', lambda: untrained_model_file)
    node = _node(session, untrained_model_file, model_path='', warmup='none')
    assert node.model_path == str(untrained_model_file) and node.pipeline.config.warmup == 'none'
    ok = node.set_parameters([Parameter('decimation', value=4),
                              Parameter('passthrough', value='raw')])
    assert all(r.successful for r in ok)
    assert node.pipeline.config.decimation == 4 and node.pipeline.config.passthrough == 'raw'
    bad = node.set_parameters([Parameter('warmup', value='maybe')])
    assert not bad[0].successful and 'maybe' in bad[0].reason
    assert node.pipeline.config.warmup == 'none'
    ro = node.set_parameters([Parameter('model_path', value='/x.pt')])
    assert not ro[0].successful and node.get_parameter('model_path').value == ''
    desc = node.describe_parameters(['sample_rate_hz', 'decimation'])
    assert desc[0].read_only and desc[0].floating_point_range[0].from_value == 1.0
    assert desc[1].integer_range[0].to_value == 1000 and desc[1].description


def test_node_log_says_warming_up_and_ready(tmp_path, untrained_model_file):
    """The console script logs warm-up once and ready once, then exits 0 on SIGTERM."""
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    proc = start_node('grinding_force_estimator.nodes.force_estimator',
                      ['-p', f'model_path:={untrained_model_file}',
                       '-p', 'input_reliability:=reliable',
                       '-p', 'input_depth:=2000'], log_path=tmp_path / 'log')
    s = RosSession('log_test')
    try:
        out = Collector(s, WrenchStamped, 'ft_sensor/wrench_filtered')
        pub = s.node.create_publisher(WrenchStamped, 'ft_sensor/wrench', QoSProfile(depth=2000))
        assert s.spin_until(lambda: pub.get_subscription_count() > 0, timeout=90), \
            node_log(proc)
        stamps = np.arange(600, dtype=np.int64) * 1_000_000 + 1
        values = np.zeros((600, 6))
        values[:, 2] = 5.0
        _publish(s, pub, stamps, values)
        assert s.spin_until(lambda: len(out) >= 600, timeout=60)
    finally:
        s.close()
        code = stop_process(proc)
    log = node_log(proc)
    assert code == 0, log
    assert log.count('warming up') == 1 and log.count('estimator ready') == 1, log


def test_integers_for_doubles_are_stored_as_doubles_also_when_read_only(session,
                                                                        untrained_model_file):
    """``-p sample_rate_hz:=1000 -p max_gap:=1 -p saturation_n:=50`` (rclpy gives integers):
    every one is declared and stored as a double, the read-only ones too (``ros2 param get``
    and ``describe`` show DOUBLE), and the pipeline gets the values."""
    from rcl_interfaces.msg import ParameterType
    from rclpy.parameter import Parameter
    node = _node(session, untrained_model_file, sample_rate_hz=1000, max_gap=1, saturation_n=50)
    for name, value in (('sample_rate_hz', 1000.0), ('max_gap', 1.0), ('saturation_n', 50.0)):
        p = node.get_parameter(name)
        assert (p.type_, p.value) == (Parameter.Type.DOUBLE, value), name
        assert node.describe_parameter(name).type == ParameterType.PARAMETER_DOUBLE, name
    c = node.pipeline.config
    assert (c.sample_rate_hz, c.max_gap, c.saturation_n) == (1000.0, 1.0, 50.0)


def test_ctrl_c_under_traffic_exits_cleanly_without_a_fatal_line(tmp_path, untrained_model_file):
    """SIGINT while the node works off a backlog of input: exit code 0 and no 'Exception in
    ... callback' FATAL line. (Before: a callback publishing while the signal shut the context
    down was logged by the executor as FATAL, in 3 of 6 tries with 1 kHz input.) Three
    tries."""
    import signal
    import time
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    from grinding_force_estimator.io.cdr import encode_wrench
    burst = [encode_wrench(10 ** 9 + i * 10 ** 6, 'ft', [0.0, 0.0, 3.0, 0.0, 0.0, 0.0])
             for i in range(4000)]
    for attempt in range(3):
        proc = start_node('grinding_force_estimator.nodes.force_estimator',
                          ['-p', f'model_path:={untrained_model_file}', '-p',
                           'input_reliability:=reliable', '-p', 'input_depth:=5000'],
                          log_path=tmp_path / f'log{attempt}')
        s = RosSession('sigint_test')
        try:
            pub = s.node.create_publisher(WrenchStamped, 'ft_sensor/wrench',
                                          QoSProfile(depth=5000))
            assert s.spin_until(lambda: pub.get_subscription_count() > 0, timeout=90), \
                node_log(proc)
            s.spin_until(lambda: False, timeout=0.5)
            for raw in burst:           # a backlog: the node is busy publishing for seconds
                pub.publish(raw)
            time.sleep(0.3 + 0.2 * attempt)
            proc.send_signal(signal.SIGINT)
            code = proc.wait(timeout=30)
        finally:
            s.close()
            stop_process(proc)
        log = node_log(proc)
        assert code == 0, log
        assert 'Exception in' not in log and 'FATAL' not in log, log
