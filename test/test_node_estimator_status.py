"""force_estimator node: what it says about itself (the log on a rate mismatch, the
/diagnostics level under slow compute) and how a parameter batch is applied."""

import numpy as np
import pytest


from conftest_ros import Collector, RosSession, node_log, start_node, stop_process

pytestmark = pytest.mark.ros


@pytest.fixture()
def session():
    s = RosSession('status_test')
    yield s
    s.close()


def _node(session, untrained_model_file, cls=None, **params):
    from rclpy.parameter import Parameter
    from grinding_force_estimator.nodes.force_estimator import ForceEstimatorNode
    base = {'model_path': str(untrained_model_file), 'input_reliability': 'reliable',
            'input_depth': 5000, 'diagnostics_period': 60.0, 'max_silence': 10.0}
    base.update(params)
    node = (cls or ForceEstimatorNode)(context=session.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in base.items()])
    session.add_node(node)
    return node


def test_log_says_the_rate_mismatch_and_that_the_output_is_the_fallback(tmp_path,
                                                                        untrained_model_file):
    """A 100 Hz stream into the 1 kHz model: the log says the rate and that the fallback is
    published, never 'publishing estimates'. (Before: validity said rate_mismatch and
    /diagnostics ERROR, but the log only 'estimator ready: publishing estimates'.)"""
    from geometry_msgs.msg import WrenchStamped
    from rclpy.qos import QoSProfile
    from grinding_force_estimator.io.cdr import encode_wrench
    proc = start_node('grinding_force_estimator.nodes.force_estimator',
                      ['-p', f'model_path:={untrained_model_file}',
                       '-p', 'input_reliability:=reliable',
                       '-p', 'input_depth:=2000', '-p', 'max_silence:=10.0'],
                      log_path=tmp_path / 'log')
    s = RosSession('rate_log_test')
    try:
        out = Collector(s, WrenchStamped, 'ft_sensor/wrench_filtered', raw=True)
        pub = s.node.create_publisher(WrenchStamped, 'ft_sensor/wrench', QoSProfile(depth=2000))
        assert s.spin_until(lambda: pub.get_subscription_count() > 0
                            and out.sub.get_publisher_count() > 0, timeout=90), node_log(proc)
        s.spin_until(lambda: False, timeout=0.5)
        for i in range(800):            # 100 Hz stamps
            pub.publish(encode_wrench(10 ** 9 + i * 10_000_000, 'ft_sensor',
                                      [0.0, 0.0, 5.0 + 0.1 * np.sin(i), 0.0, 0.0, 0.0]))
            if i % 25 == 24:
                for _ in range(5):
                    s.executor.spin_once(timeout_sec=0.0)
        assert s.spin_until(lambda: len(out) >= 800, timeout=60), len(out)
        assert s.spin_until(lambda: 'estimator ready' in node_log(proc), timeout=10)
    finally:
        s.close()
        code = stop_process(proc)
    log = node_log(proc)
    assert code == 0, log
    assert "input rate 100 Hz (from stamps) is not the model's 1000 Hz: publishing the " \
        'fallback (low-passed force.z), not estimates (validity rate_mismatch)' in log, log
    assert 'publishing estimates' not in log, log
    assert 'estimator ready, but input rate 100 Hz' in log, log


def _period(node, compute_us, n=1000):
    """One diagnostics period whose callbacks took ``compute_us`` each; its level and
    message."""
    for _ in range(n):
        node._timer.add(int(compute_us * 1000))
    level, message, values = node.diagnostics_values()
    return level, message, values['compute slow']


def test_slow_compute_without_loss_warns_with_hysteresis_and_loss_is_an_error(session,
                                                                             untrained_model_file):
    """compute p99 above the 1 ms period with nothing lost: WARN (before: ERROR, flapping
    with OK on a busy PC as p99 hovered around 1 ms); it stays raised while p99 is near the
    period and clears after 5 periods well below it; samples lost while slow: ERROR."""
    node = _node(session, untrained_model_file)
    levels = [_period(node, us) for us in (1092, 950, 1050, 900, 300, 300, 300, 300)]
    assert [lv for lv, _, _ in levels] == ['WARN'] * 8
    assert [slow for _, _, slow in levels] == [True] * 8
    assert 'compute p99 1092 us above the sample period 1000 us' in levels[0][1]
    level, message, slow = _period(node, 300)        # the 5th period in a row below 0.8 ms
    assert not slow and 'compute p99' not in message and level == 'WARN'   # (no input)
    level, message, slow = _period(node, 1500)
    assert (level, slow) == ('WARN', True)
    node.pipeline.guard.missing += 7                 # samples lost in the stamps meanwhile
    level, message, slow = _period(node, 1500)
    assert level == 'ERROR' and 'samples lost, the node is too slow' in message, message
    assert '7 samples missing' in message
    level, message, slow = _period(node, 1500)       # nothing lost since: back to WARN
    assert level == 'WARN' and slow


def test_a_parameter_batch_refused_anywhere_changes_nothing(session, untrained_model_file):
    """set_parameters_atomically with one value refused (here by a later on-set callback, as
    a subclass or rclpy's own may add): no value of the batch reaches the pipeline. (Before:
    the pipeline's callback applied its values while checking, so the first ones stayed
    applied while the node answered 'failed'.) A batch that is accepted is applied whole."""
    from rcl_interfaces.msg import SetParametersResult
    from rclpy.parameter import Parameter
    from grinding_force_estimator.nodes.force_estimator import ForceEstimatorNode

    class Guarded(ForceEstimatorNode):
        def _declare(self):
            def refuse(params):
                bad = [p.name for p in params if p.name == 'saturation_n' and p.value == 123.0]
                return SetParametersResult(successful=not bad, reason='123 N is not allowed')
            self.add_on_set_parameters_callback(refuse)
            super()._declare()

    node = _node(session, untrained_model_file, cls=Guarded)
    before = node.pipeline.config
    r = node.set_parameters_atomically([
        Parameter('invalid_output', value='none'), Parameter('decimation', value=2),
        Parameter('saturation_n', value=123.0)])
    assert not r.successful and '123 N' in r.reason
    assert node.pipeline.config == before
    assert node.get_parameter('invalid_output').value == 'fallback'
    # one bad choice in a batch: refused by the node's own check, nothing applied
    r = node.set_parameters_atomically([Parameter('decimation', value=5),
                                        Parameter('warmup', value='sometimes')])
    assert not r.successful and "warmup='sometimes'" in r.reason
    assert node.pipeline.config == before
    r = node.set_parameters_atomically([
        Parameter('invalid_output', value='none'), Parameter('decimation', value=2),
        Parameter('saturation_n', value=60)])      # an integer for a double
    assert r.successful
    c = node.pipeline.config
    assert (c.invalid_output, c.decimation, c.saturation_n) == ('none', 2, 60.0)
