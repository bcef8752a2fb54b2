"""force_estimator over DDS: self-diagnosis (~/validity, fallback), ~/tare, ~/bias, bursts, input
rate mismatch, saturation and parameter refusal via the SetParameters service."""

import math

import numpy as np
import pytest

from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.pipeline import EstimatorPipeline
from grinding_force_estimator.evaluation.replay import estimate_series
from grinding_force_estimator.estimator.model_file import save_model
from grinding_force_estimator.estimator.runtime import make_fused

from conftest_ros import Collector, RosSession

pytestmark = pytest.mark.ros

SPINDLE_RANGE = [100.0, 130.0]      # [Hz] the "training" range in the test models' metadata


@pytest.fixture(scope='module')
def model_files(tmp_path_factory):
    d = tmp_path_factory.mktemp('models')
    ms = build_estimator('cnn_ms', seed=0)
    # untrained networks: the plausibility check (tested in test_pipeline.py) is kept out of
    # the way with a bound no signal here reaches
    training = {'spindle_hz_range': SPINDLE_RANGE, 'plausibility_n': 1e6}
    return {'cnn_ms': save_model(d / 'ms.npz', ms, training=training),
            'fused': save_model(d / 'fused.npz', make_fused(ms), training=training)}


@pytest.fixture()
def session():
    s = RosSession('policy_test')
    yield s
    s.close()


class Rig:
    """The node in the session's executor + a reliable publisher and collectors."""

    def __init__(self, session, model_file, **params):
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped
        from rclpy.parameter import Parameter
        from rclpy.qos import QoSProfile
        from std_msgs.msg import Float64
        from grinding_force_estimator.nodes.force_estimator import ForceEstimatorNode
        # max_silence 10 s: the node runs in this (big, late-in-the-suite) pytest process,
        # whose own pauses between two published batches reached the 0.25 s default in a
        # full run and reset the window mid-test (the silence itself: test_node_estimator.py)
        base = {'model_path': str(model_file), 'input_reliability': 'reliable',
                'input_depth': 5000, 'output_depth': 5000, 'diagnostics_period': 0.2,
                'max_silence': 10.0}
        base.update(params)
        self.session = session
        self.node = ForceEstimatorNode(context=session.context, parameter_overrides=[
            Parameter(k, value=v) for k, v in base.items()])
        session.add_node(self.node)
        self.out = Collector(session, WrenchStamped, 'ft_sensor/wrench_filtered', raw=True)
        self.valid = Collector(session, DiagnosticArray, 'force_estimator/validity', raw=True)
        self.bias = Collector(session, Float64, 'force_estimator/bias')
        self.diag = Collector(session, DiagnosticArray, '/diagnostics')
        self.pub = session.node.create_publisher(WrenchStamped, 'ft_sensor/wrench',
                                                 QoSProfile(depth=5000))
        assert session.spin_until(lambda: self.pub.get_subscription_count() > 0
                                  and self.out.sub.get_publisher_count() > 0
                                  and self.valid.sub.get_publisher_count() > 0, timeout=30)

    def publish(self, stamps, values, spin_every=None):
        """Raw CDR messages; ``spin_every=None``: a burst (no spinning while publishing)."""
        from grinding_force_estimator.io.cdr import encode_wrench
        for i, (s, v) in enumerate(zip(stamps.tolist(), values.tolist())):
            self.pub.publish(encode_wrench(s, 'ft_sensor', v))
            if spin_every and i % spin_every == spin_every - 1:
                for _ in range(5):
                    self.session.executor.spin_once(timeout_sec=0.0)

    def wait_outputs(self, n, timeout=60):
        assert self.session.spin_until(lambda: len(self.out) >= n and len(self.valid) >= n,
                                       timeout=timeout), (len(self.out), len(self.valid), n)

    def validity(self):
        """The ~/validity messages so far: ``(stamp_ns, frame_id, level, reason, status name,
        hardware_id)`` each (deserialised by rclpy, not by the package's code)."""
        out = []
        for arr in self.valid.take():
            (st,) = arr.status
            out.append((arr.header.stamp.sec * 1_000_000_000 + arr.header.stamp.nanosec,
                        arr.header.frame_id, st.level, st.message, st.name, st.hardware_id))
        return out

    def flags(self):
        """Whether each ~/validity so far says the output is the estimate (level OK)."""
        from diagnostic_msgs.msg import DiagnosticStatus
        return [v[2] == DiagnosticStatus.OK for v in self.validity()]

    def statuses(self):
        for arr in self.diag.messages:
            for st in arr.status:
                yield {v.key: v.value for v in st.values}, st


def _signal(n, freq_hz, fz=10.0, t0_ns=1_000_000_000, period_ns=1_000_000, seed=0):
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    stamps = t0_ns + k.astype(np.int64) * period_ns
    v = rng.normal(0.0, 0.01, (n, 6))
    v[:, 2] += fz + 1.5 * np.sin(2 * np.pi * freq_hz * k * period_ns / 1e9)
    return stamps, v


@pytest.mark.parametrize('kind', ['cnn_ms', 'fused'])
def test_valid_flag_reason_and_fallback_follow_the_offline_pipeline(session, model_files, kind):
    """Spindle at 250 Hz, outside the trained 100-130 Hz: invalid -> the fallback, ~/validity
    WARN with the reason, reason + dominant frequency on /diagnostics; all equal to the offline
    pipeline. Each ~/validity carries the header of its input sample (stamp, frame_id)."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from grinding_force_estimator.io.cdr import decode_wrench
    rig = Rig(session, model_files[kind])
    n = 900
    stamps, values = _signal(n, 250.0)
    rig.publish(stamps, values, spin_every=25)
    rig.wait_outputs(n)
    got = np.array([decode_wrench(b)[2][2] for b in rig.out.take_raw()])
    validity = rig.validity()
    flags = [v[2] == DiagnosticStatus.OK for v in validity]
    assert len(got) == len(flags) == n
    assert [v[0] for v in validity] == stamps.tolist()
    assert {v[1:2] + v[4:] for v in validity} == {
        ('ft_sensor', '/force_estimator: estimate validity', 'ft_sensor')}
    config = rig.node.pipeline.config
    _, expect, _ = estimate_series(rig.node.estimator, stamps, values, config=config)
    np.testing.assert_array_equal(got, expect[:, 2])
    pipe = EstimatorPipeline(rig.node.estimator, config)
    reasons = []
    for s, v in zip(stamps.tolist(), values.tolist()):
        pipe.step(s, 'ft_sensor', v)
        reasons.append(pipe.reason)
    assert flags == [r == 'ok' for r in reasons]
    assert [v[3] for v in validity] == reasons
    w = reasons.index('spindle_out_of_range')
    assert 500 <= w <= 530, w
    assert set(reasons[w + 10:]) == {'spindle_out_of_range'} and not any(flags[w + 10:])
    # the fallback is the 5 Hz low-pass (minus the zero bias): smooth, near the 10 N contact
    fb = LowPassFilter(5.0, 1000.0).filter(values[:, 2])
    np.testing.assert_allclose(got[w + 10:], fb[w + 10:], atol=1e-9)
    assert session.spin_until(lambda: any(kv.get('samples in') == str(n)
                                          for kv, _ in rig.statuses()), timeout=30)
    kv = next(kv for kv, _ in rig.statuses() if kv.get('samples in') == str(n))
    assert kv['reason'] == 'spindle_out_of_range' and kv['valid'] == 'False'
    assert 230.0 < float(kv['dominant frequency [Hz]']) < 270.0, kv
    assert int(kv['invalid outputs']) == n - w


def test_in_range_spindle_is_valid_and_invalid_output_modes(session, model_files):
    """Fused model, spindle 115 Hz in range and 10 N: valid; then 250 Hz with
    invalid_output 'none' (nothing published) and 'estimate' (the estimate anyway)."""
    from rclpy.parameter import Parameter
    rig = Rig(session, model_files['fused'])
    w = 512         # the MS window: 'warming_up' until it is full
    n = 800
    stamps, values = _signal(n, 115.0)
    rig.publish(stamps, values, spin_every=25)
    rig.wait_outputs(n)
    flags = rig.flags()
    rig.out.take_raw()
    assert not any(flags[:w - 1]) and all(flags[w + 10:]), flags[w - 5:w + 20]
    assert rig.node.set_parameters([Parameter('invalid_output', value='none')])[0].successful
    s2, v2 = _signal(400, 250.0, t0_ns=int(stamps[-1]) + 1_000_000)
    rig.publish(s2, v2, spin_every=25)
    assert session.spin_until(lambda: rig.node.pipeline.guard.accepted == n + 400, 30)
    published = rig.node._out_rate.count - n
    rig.wait_outputs(published)
    # the new window still holds 115 Hz for a while: valid outputs until 250 Hz dominates
    ok_before = len(rig.out)
    assert 0 < ok_before < 400, (ok_before, rig.node.pipeline.silences, rig.node.pipeline.reason)
    assert all(rig.flags())
    assert rig.node.pipeline.reason == 'spindle_out_of_range'
    assert rig.node.set_parameters([Parameter('invalid_output', value='estimate')])[0].successful
    s3, v3 = _signal(100, 250.0, t0_ns=int(s2[-1]) + 1_000_000)
    rig.out.take_raw()
    rig.publish(s3, v3, spin_every=25)
    assert session.spin_until(lambda: len(rig.out) >= 100 and len(rig.valid) >= 100, 30)
    assert not any(rig.flags())


@pytest.mark.parametrize('kind', ['cnn_ms', 'fused'])
def test_tare_zeroes_the_fallback_and_bias_is_published(session, model_files, kind):
    """~/tare while the sensor streams: the fallback reads zero and ~/bias publishes the zero;
    ~/tare with no input, or after the stream stopped, is refused and says why."""
    import time
    from std_srvs.srv import Trigger
    from grinding_force_estimator.io.cdr import decode_wrench, encode_wrench
    rig = Rig(session, model_files[kind])
    tare = session.node.create_client(Trigger, 'force_estimator/tare')
    assert tare.wait_for_service(timeout_sec=10)
    fut = tare.call_async(Trigger.Request())
    assert session.spin_until(fut.done, timeout=10)
    assert not fut.result().success and 'no input' in fut.result().message
    stamps, values = _signal(4000, 250.0, fz=4.0)       # "in the air", reading 4 N
    rig.publish(stamps[:2000], values[:2000], spin_every=25)
    rig.wait_outputs(2000)
    i = 2000                        # keep the sensor streaming while the service is called
    # (the node works in its own thread: its newest sample must be recent when the request
    # is served, not the one of the batch above, which this process's executor was still
    # collecting the outputs of)
    while rig.node.pipeline.guard.accepted < 2020 and i < 3000:
        rig.pub.publish(encode_wrench(int(stamps[i]), 'ft_sensor', values[i].tolist()))
        session.executor.spin_once(timeout_sec=0.001)
        i += 1
    fut = tare.call_async(Trigger.Request())
    while not fut.done() and i < 3000:
        rig.pub.publish(encode_wrench(int(stamps[i]), 'ft_sensor', values[i].tolist()))
        session.executor.spin_once(timeout_sec=0.001)
        i += 1
    assert fut.done() and fut.result().success, fut.result()
    assert 'tared' in fut.result().message
    rig.out.take_raw()
    rig.publish(stamps[i:], values[i:], spin_every=25)
    rig.wait_outputs(4000 - i)
    after = np.array([decode_wrench(b)[2][2] for b in rig.out.take_raw()])
    assert np.abs(after[-500:]).max() < 0.1, after[-20:]     # 4 N reading -> ~0 N
    assert abs(rig.node.pipeline.bias_n - 4.0) < 0.1
    assert session.spin_until(lambda: any(abs(m.data - rig.node.pipeline.bias_n) < 1e-12
                                          for m in rig.bias.messages), timeout=5)
    assert session.spin_until(lambda: any(abs(float(kv['bias [N]']) - 4.0) < 0.1
                                          for kv, _ in rig.statuses()), timeout=5)
    time.sleep(0.3)                 # the stream has stopped: a tare now would be stale
    zero = rig.node.pipeline.bias_n
    fut = tare.call_async(Trigger.Request())
    assert session.spin_until(fut.done, timeout=10)
    assert not fut.result().success and 'the stream has stopped' in fut.result().message
    assert rig.node.pipeline.bias_n == zero


def test_burst_all_processed_in_order(session, model_files):
    """1500 messages published back to back (reliable input): every one processed, in order,
    equal to the offline replay."""
    from grinding_force_estimator.io.cdr import decode_wrench
    rig = Rig(session, model_files['cnn_ms'])
    n = 1500
    stamps, values = _signal(n, 115.0)
    rig.publish(stamps, values)         # a burst: no spinning while publishing
    rig.wait_outputs(n, timeout=90)
    msgs = [decode_wrench(b) for b in rig.out.take_raw()]
    assert [m[0] for m in msgs] == stamps.tolist()
    _, expect, _ = estimate_series(rig.node.estimator, stamps, values,
                                   config=rig.node.pipeline.config)
    np.testing.assert_array_equal([m[2][2] for m in msgs], expect[:, 2])
    assert rig.node.pipeline.guard.out_of_order == 0


@pytest.mark.parametrize('period_ns,mode', [(2_000_000, 'fallback'), (500_000, 'none')])
def test_input_rate_mismatch_fallback_or_nothing_and_error(session, model_files, period_ns,
                                                           mode):
    """500 Hz or 2 kHz stamps: the fallback (or nothing) and an ERROR until 1 kHz is back."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from grinding_force_estimator.io.cdr import decode_wrench
    rig = Rig(session, model_files['cnn_ms'], invalid_output=mode)
    s1, v1 = _signal(1200, 115.0, period_ns=period_ns)
    s2, v2 = _signal(1800, 115.0, t0_ns=int(s1[-1]) + 1_000_000)
    rig.publish(s1, v1, spin_every=25)
    assert session.spin_until(lambda: rig.node.pipeline.guard.accepted == 1200, 30)
    assert rig.node.pipeline.rate_mismatch
    assert abs(rig.node.pipeline.stamp_rate_hz - 1e9 / period_ns) < 0.05e9 / period_ns
    assert session.spin_until(lambda: any(
        st.level == DiagnosticStatus.ERROR and kv['rate mismatch'] == 'True'
        and 'input rate' in st.message for kv, st in rig.statuses()), timeout=10)
    rig.publish(s2, v2, spin_every=25)
    assert session.spin_until(lambda: rig.node.pipeline.guard.accepted == 3000, 60)
    assert not rig.node.pipeline.rate_mismatch
    stamps, values = np.concatenate([s1, s2]), np.concatenate([v1, v2])
    idx, expect, _ = estimate_series(rig.node.estimator, stamps, values,
                                     config=rig.node.pipeline.config)
    rig.wait_outputs(idx.size, timeout=30)
    msgs = [decode_wrench(b) for b in rig.out.take_raw()]
    assert [m[0] for m in msgs] == stamps[idx].tolist()
    np.testing.assert_array_equal([m[2][2] for m in msgs], expect[:, 2])
    flags = rig.flags()
    in_mismatch = np.isin(stamps[idx], s1[60:])
    assert not any(np.array(flags)[in_mismatch])
    if mode == 'none':      # nothing once the mismatch was detected (after ~50 intervals)
        assert np.isin(stamps[idx], s1).sum() <= 60
    else:                   # the fallback: every sample published
        assert idx.size == 3000
    diag0 = len(rig.diag.messages)
    assert session.spin_until(lambda: any(
        st.level != DiagnosticStatus.ERROR for arr in rig.diag.messages[diag0:]
        for st in arr.status), timeout=10)


def test_saturated_input_is_invalid_fallback_and_warns(session, model_files):
    from diagnostic_msgs.msg import DiagnosticStatus
    from grinding_force_estimator.io.cdr import decode_wrench
    rig = Rig(session, model_files['fused'], saturation_n=50)    # an integer for a double
    n = 900
    stamps, values = _signal(n, 115.0)
    values[700:720, 2] = 80.0                 # sensor saturated for 20 ms
    rig.publish(stamps, values, spin_every=25)
    rig.wait_outputs(n)
    got = np.array([decode_wrench(b)[2][2] for b in rig.out.take_raw()])
    flags = np.array(rig.flags())
    assert not flags[700:720].any() and flags[650:700].all()
    _, expect, _ = estimate_series(rig.node.estimator, stamps, values,
                                   config=rig.node.pipeline.config)
    assert rig.node.pipeline.config.saturation_n == 50.0
    np.testing.assert_array_equal(got, expect[:, 2])
    assert rig.node.pipeline.saturated == 20
    assert session.spin_until(lambda: any(
        st.level >= DiagnosticStatus.WARN and 'saturated input' in st.message
        and kv['saturated inputs'] == '20' for kv, st in rig.statuses()), timeout=10), \
        [st.message for _, st in rig.statuses()]


def test_parameters_refused_with_reason_via_the_service(session, model_files):
    from rcl_interfaces.msg import Parameter as ParameterMsg
    from rcl_interfaces.msg import ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    rig = Rig(session, model_files['cnn_ms'])
    cli = session.node.create_client(SetParameters, 'force_estimator/set_parameters')
    assert cli.wait_for_service(timeout_sec=10)

    def p(name, **value):
        return ParameterMsg(name=name, value=ParameterValue(**value))
    INT, DBL, STR = (ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_DOUBLE,
                     ParameterType.PARAMETER_STRING)
    cases = [
        (p('decimation', type=INT, integer_value=0), 'out of range'),
        (p('decimation', type=STR, string_value='two'), 'Wrong parameter type'),
        (p('saturation_n', type=DBL, double_value=-5.0), 'out of range'),
        (p('saturation_n', type=STR, string_value='high'), 'Wrong parameter type'),
        (p('invalid_output', type=STR, string_value='maybe'), "invalid_output='maybe'"),
        (p('warmup', type=STR, string_value='sometimes'), "warmup='sometimes'"),
        (p('model_path', type=STR, string_value='/x.pt'), 'read-only'),
        (p('sample_rate_hz', type=DBL, double_value=2000.0), 'read-only'),
        (p('max_gap', type=DBL, double_value=1.0), 'read-only'),
    ]
    req = SetParameters.Request(parameters=[c[0] for c in cases]
                                + [p('decimation', type=INT, integer_value=3),
                                   p('saturation_n', type=INT, integer_value=200)])
    fut = cli.call_async(req)
    assert session.spin_until(fut.done, timeout=10)
    results = fut.result().results
    assert len(results) == len(cases) + 2
    for (prm, why), r in zip(cases, results):
        assert not r.successful and why in r.reason, (prm.name, r.reason)
    assert results[-2].successful and results[-1].successful
    c = rig.node.pipeline.config
    assert c.decimation == 3 and c.saturation_n == 200.0       # the integer taken as a double
    assert rig.node.get_parameter('saturation_n').value == 200.0
    assert c.invalid_output == 'fallback' and c.warmup == 'lowpass'
    assert rig.node.get_parameter('model_path').value == str(model_files['cnn_ms'])
    assert not math.isnan(c.sample_rate_hz) and c.sample_rate_hz == 1000.0
