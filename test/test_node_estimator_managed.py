"""force_estimator_managed: the lifecycle node's transitions over DDS, driven through its
lifecycle services (lifecycle_msgs ChangeState / GetState) as ``ros2 lifecycle set`` does.

configure loads the model (a bad file fails the transition and leaves the node unconfigured),
activate publishes, deactivate stops, cleanup frees the topics and the model."""

import time

import numpy as np
import pytest

from conftest_ros import Collector, RosSession, node_log, start_node, stop_process

pytestmark = pytest.mark.ros

MODULE = 'grinding_force_estimator.nodes.force_estimator_managed'
OUT = '/ft_sensor/wrench_filtered'


class Lifecycle:
    """The node's lifecycle services, called from ``session``."""

    def __init__(self, session, node='force_estimator'):
        from lifecycle_msgs.srv import ChangeState, GetState
        self.session = session
        self.change = session.node.create_client(ChangeState, f'{node}/change_state')
        self.get = session.node.create_client(GetState, f'{node}/get_state')

    def wait(self, timeout=90):
        return self.get.wait_for_service(timeout_sec=timeout)

    def _call(self, client, request):
        fut = client.call_async(request)
        assert self.session.spin_until(fut.done, timeout=30)
        return fut.result()

    def state(self):
        from lifecycle_msgs.srv import GetState
        return self._call(self.get, GetState.Request()).current_state.label

    def transition(self, transition_id):
        from lifecycle_msgs.msg import Transition
        from lifecycle_msgs.srv import ChangeState
        return self._call(self.change, ChangeState.Request(
            transition=Transition(id=transition_id))).success


def _publish(session, pub, start, n):
    from grinding_force_estimator.io.cdr import encode_wrench
    k = np.arange(start, start + n)
    for i in k.tolist():
        fz = 10.0 + 1.5 * np.sin(2 * np.pi * 115.0 * i / 1000.0)
        pub.publish(encode_wrench(1_000_000_000 + i * 1_000_000, 'ft_sensor',
                                  [0.0, 0.0, fz, 0.0, 0.0, 0.0]))
        if i % 25 == 24:
            for _ in range(5):
                session.executor.spin_once(timeout_sec=0.0)
    return start + n


def test_transitions_load_publish_stop_and_free(tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import WrenchStamped
    from lifecycle_msgs.msg import Transition
    from rclpy.qos import QoSProfile
    proc = start_node(MODULE, ['-p', 'input_reliability:=reliable', '-p', 'input_depth:=2000',
                               '-p', 'max_silence:=10.0', '-p', 'diagnostics_period:=0.2'],
                      log_path=tmp_path / 'log')
    s = RosSession('managed_test')
    try:
        lc = Lifecycle(s)
        assert lc.wait(), node_log(proc)
        out = Collector(s, WrenchStamped, OUT, raw=True)
        validity = Collector(s, DiagnosticArray, 'force_estimator/validity', raw=True)
        diag = Collector(s, DiagnosticArray, '/diagnostics')
        pub = s.node.create_publisher(WrenchStamped, 'ft_sensor/wrench', QoSProfile(depth=2000))

        # unconfigured: nothing loaded, no topic of the node
        assert lc.state() == 'unconfigured'
        s.spin_until(lambda: False, timeout=1.0)
        assert s.node.count_publishers(OUT) == 0 and pub.get_subscription_count() == 0
        assert 'fused' not in node_log(proc)

        # configure: the model loaded (the shipped fused one), outputs created, no input
        assert lc.transition(Transition.TRANSITION_CONFIGURE)
        assert lc.state() == 'inactive'
        assert s.spin_until(lambda: out.sub.get_publisher_count() == 1, timeout=10)
        assert "configured, model 'fused' (fused)" in node_log(proc), node_log(proc)
        assert s.spin_until(lambda: any(st.message.startswith('inactive') for arr in
                                        diag.messages for st in arr.status), timeout=10)
        k = _publish(s, pub, 0, 200)
        s.spin_until(lambda: False, timeout=1.0)
        assert len(out) == 0 and pub.get_subscription_count() == 0

        # activate: subscribed, every sample estimated and published with its validity
        assert lc.transition(Transition.TRANSITION_ACTIVATE)
        assert lc.state() == 'active'
        assert s.spin_until(lambda: pub.get_subscription_count() == 1, timeout=10)
        # matched here is not yet matched there: samples sent before the node's new reader
        # knows this writer are not delivered to it (seen: 143 of 600 after no wait, 75 of
        # 600 after a fixed 1 s in a loaded CI run); probe one sample at a time until the
        # node answers one, then count from a clean slate
        probe_end = time.monotonic() + 30.0
        while not len(out) and time.monotonic() < probe_end:
            k = _publish(s, pub, k, 1)
            s.spin_until(lambda: len(out) > 0, timeout=0.1)
        assert len(out), node_log(proc)
        s.spin_until(lambda: False, timeout=0.5)
        out.take_raw()
        validity.take_raw()
        k0 = k
        k = _publish(s, pub, k, 600)
        assert s.spin_until(lambda: len(out) >= 600 and len(validity) >= 600, timeout=60), \
            (len(out), len(validity))
        from grinding_force_estimator.io.cdr import decode_wrench
        stamps = [decode_wrench(b)[0] for b in out.take_raw()]
        assert stamps == [1_000_000_000 + i * 1_000_000 for i in range(k0, k)]

        # deactivate: unsubscribed, nothing published
        assert lc.transition(Transition.TRANSITION_DEACTIVATE)
        assert lc.state() == 'inactive'
        assert s.spin_until(lambda: pub.get_subscription_count() == 0, timeout=10)
        validity.take_raw()
        k = _publish(s, pub, k, 200)
        s.spin_until(lambda: False, timeout=1.0)
        assert len(out) == 0 and len(validity) == 0

        # cleanup: the outputs, the tare service and the timers are gone
        assert lc.transition(Transition.TRANSITION_CLEANUP)
        assert lc.state() == 'unconfigured'
        assert s.spin_until(lambda: out.sub.get_publisher_count() == 0, timeout=10)
        assert s.spin_until(lambda: '/force_estimator/tare' not in dict(
            s.node.get_service_names_and_types()), timeout=10)
        n_diag = len(diag)
        s.spin_until(lambda: False, timeout=1.0)
        assert len(diag) <= n_diag + 1       # at most one already under way

        # configure again works; shutdown from inactive finalizes
        assert lc.transition(Transition.TRANSITION_CONFIGURE)
        assert lc.transition(Transition.TRANSITION_INACTIVE_SHUTDOWN)
        assert lc.state() == 'finalized'
        assert s.spin_until(lambda: out.sub.get_publisher_count() == 0, timeout=10)
    finally:
        s.close()
        code = stop_process(proc)
    assert code == 0, node_log(proc)
    assert 'cleaned up' in node_log(proc)


def _bad_model_node(tmp_path, session_name):
    """A managed node whose ``model_path`` is not a model file, its session and lifecycle
    client (already answering): ``(proc, session, lifecycle, path)``."""
    bad = tmp_path / 'bad.npz'
    bad.write_bytes(b'not a model')
    proc = start_node(MODULE, ['-p', f'model_path:={bad}'], log_path=tmp_path / 'log')
    s = RosSession(session_name)
    lc = Lifecycle(s)
    if not lc.wait():
        s.close()
        stop_process(proc)
        pytest.fail(f'no lifecycle services: {node_log(proc)}')
    return proc, s, lc, bad


def _wait_for_log(proc, text, timeout=10.0):
    deadline = time.monotonic() + timeout
    while text not in node_log(proc) and time.monotonic() < deadline:
        time.sleep(0.1)


def test_configure_fails_with_the_reason_on_a_bad_model_file(tmp_path):
    from lifecycle_msgs.msg import Transition
    proc, s, lc, bad = _bad_model_node(tmp_path, 'managed_bad')
    try:
        assert not lc.transition(Transition.TRANSITION_CONFIGURE)
        assert lc.state() == 'unconfigured'
        _wait_for_log(proc, 'configure failed')
        assert 'configure failed: ModelFileError' in node_log(proc), node_log(proc)
        assert str(bad) in node_log(proc)
        assert proc.poll() is None
    finally:
        s.close()
        code = stop_process(proc)
    assert code == 0, node_log(proc)


def test_deactivate_while_the_sensor_streams_stops_cleanly(tmp_path):
    """Deactivate (and activate again) three times while a publisher streams at ~1 kHz: the
    node stays alive, logs no traceback, publishes nothing while inactive and again once
    active. (Before: an executor callback for a message already taken read the destroyed
    subscription, ``AttributeError: 'NoneType' object has no attribute 'handle'``, and the
    process died, 2 of 3 tries.)"""
    import threading
    from geometry_msgs.msg import WrenchStamped
    from lifecycle_msgs.msg import Transition
    from rclpy.qos import QoSProfile
    from grinding_force_estimator.io.cdr import encode_wrench
    proc = start_node(MODULE, ['-p', 'input_reliability:=reliable', '-p', 'input_depth:=2000',
                               '-p', 'max_silence:=10.0'], log_path=tmp_path / 'log')
    s = RosSession('managed_stream')
    stop = threading.Event()
    try:
        lc = Lifecycle(s)
        assert lc.wait(), node_log(proc)
        out = Collector(s, WrenchStamped, OUT, raw=True)
        pub = s.node.create_publisher(WrenchStamped, 'ft_sensor/wrench', QoSProfile(depth=2000))
        assert lc.transition(Transition.TRANSITION_CONFIGURE)

        def stream():
            i = 0
            while not stop.is_set():
                pub.publish(encode_wrench(1_000_000_000 + i * 1_000_000, 'ft_sensor',
                                          [0.0, 0.0, 10.0 + (i % 7) * 0.1, 0.0, 0.0, 0.0]))
                i += 1
                time.sleep(0.001)
        publisher = threading.Thread(target=stream, daemon=True)
        publisher.start()
        s.spin_in_background()
        for _ in range(3):
            assert lc.transition(Transition.TRANSITION_ACTIVATE)
            n0 = len(out)
            deadline = time.monotonic() + 30
            while len(out) < n0 + 300 and time.monotonic() < deadline:
                time.sleep(0.05)
            assert len(out) >= n0 + 300, (len(out), node_log(proc))
            assert lc.transition(Transition.TRANSITION_DEACTIVATE)
            assert lc.state() == 'inactive' and proc.poll() is None, node_log(proc)
            time.sleep(0.3)
            n1 = len(out)
            time.sleep(0.5)
            assert len(out) == n1       # nothing published while inactive
        assert proc.poll() is None, node_log(proc)
    finally:
        stop.set()
        s.close()
        code = stop_process(proc)
    log = node_log(proc)
    assert code == 0, log
    assert 'Traceback' not in log and 'Error' not in log, log


def test_an_invalid_transition_is_refused_and_the_node_lives(tmp_path):
    """activate after a failed configure (state unconfigured): refused with the reason, the
    node keeps running and can still be configured. (Before: rclpy's state machine raised
    RCLError in the service callback and the process ended.)"""
    from lifecycle_msgs.msg import Transition
    proc, s, lc, _ = _bad_model_node(tmp_path, 'managed_invalid')
    try:
        assert not lc.transition(Transition.TRANSITION_CONFIGURE)
        assert not lc.transition(Transition.TRANSITION_ACTIVATE)
        assert not lc.transition(Transition.TRANSITION_DEACTIVATE)
        assert lc.state() == 'unconfigured' and proc.poll() is None, node_log(proc)
        _wait_for_log(proc, 'refused')
        assert "transition id 3 refused: not available in state 'unconfigured'" in \
            node_log(proc), node_log(proc)
        assert not lc.transition(Transition.TRANSITION_CONFIGURE)     # still answers
        assert proc.poll() is None
    finally:
        s.close()
        code = stop_process(proc)
    log = node_log(proc)
    assert code == 0, log
    assert 'RCLError' not in log and 'Traceback' not in log, log
