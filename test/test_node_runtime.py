"""nodes/_common runtime helpers: executor choice and SCHED_FIFO priorities."""

import errno
import os
import threading

import pytest

from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.nodes import _common


def test_unknown_executor_is_refused_naming_it(monkeypatch):
    monkeypatch.setenv('GFE_EXECUTOR', 'multi')
    with pytest.raises(ConfigError, match="GFE_EXECUTOR='multi'"):
        _common.make_executor()


def test_priority_zero_leaves_scheduling_alone(monkeypatch):
    calls = []
    monkeypatch.setattr(os, 'sched_setscheduler', lambda *a: calls.append(a), raising=False)
    assert _common.set_thread_priority(0) is None
    assert calls == []


def test_refused_priority_returns_the_reason_instead_of_raising(monkeypatch):
    def refuse(*args):
        raise PermissionError(errno.EPERM, 'Operation not permitted')
    monkeypatch.setattr(os, 'sched_setscheduler', refuse, raising=False)
    reason = _common.set_thread_priority(50)
    assert reason is not None and 'priority 50 not permitted' in reason
    assert 'rtprio' in reason


@pytest.mark.skipif(not hasattr(os, 'sched_setscheduler'), reason='Linux scheduling API')
def test_priority_applies_to_the_calling_thread_only():
    """Where permitted (root here), the thread that asks runs SCHED_FIFO, the others do not."""
    probe = {}

    def worker():
        probe['reason'] = _common.set_thread_priority(10)
        probe['policy'] = os.sched_getscheduler(0)
    t = threading.Thread(target=worker)
    t.start()
    t.join()
    if probe['reason'] is not None:
        pytest.skip(f'SCHED_FIFO not permitted here: {probe["reason"]}')
    assert probe['policy'] == os.SCHED_FIFO
    assert os.sched_getscheduler(0) != os.SCHED_FIFO     # this (main) thread unchanged


def test_cpu_pin_refused_returns_the_reason_instead_of_raising():
    from grinding_force_estimator.nodes.input_loop import set_thread_cpu
    assert set_thread_cpu(-1) is None
    reason = set_thread_cpu(1023)         # no such CPU here
    assert reason is not None and reason.startswith('CPU 1023 not permitted'), reason


@pytest.mark.ros
def test_estimator_input_runs_on_its_own_named_thread_pinned_by_input_cpu(tmp_path):
    """The node's input thread is an OS thread named gfe_input (ps -L, chrt -p), pinned to
    input_cpu; the calling thread is left unpinned."""
    from pathlib import Path
    from rclpy.parameter import Parameter
    from conftest_ros import RosSession
    from grinding_force_estimator.estimator.model_file import save_model
    from grinding_force_estimator.nodes.force_estimator import ForceEstimatorNode
    from grinding_force_estimator.training.network import build_estimator
    model = save_model(tmp_path / 'm.npz', build_estimator('cnn_ms', seed=0))
    before = os.sched_getaffinity(0)
    s = RosSession('cpu_test')
    try:
        node = ForceEstimatorNode(context=s.context, parameter_overrides=[
            Parameter('model_path', value=str(model)), Parameter('input_cpu', value=0)])
        s.add_node(node)
        tids = []
        for _ in range(100):
            tids = [int(t.name) for t in Path('/proc/self/task').iterdir()
                    if (t / 'comm').read_text().strip() == 'gfe_input']
            if tids and os.sched_getaffinity(tids[0]) == {0}:
                break
            threading.Event().wait(0.02)
        assert len(tids) == 1 and os.sched_getaffinity(tids[0]) == {0}
        assert os.sched_getaffinity(0) == before
        node._unsubscribe()
        assert not [t for t in Path('/proc/self/task').iterdir()
                    if (t / 'comm').read_text().strip() == 'gfe_input']
    finally:
        s.close()


class _Ctx:
    def __init__(self, ok):
        self._ok = ok

    def ok(self):
        return self._ok


class _Callbacks:
    def __init__(self, ok, exc):
        self.context, self._exc = _Ctx(ok), exc

    @_common.until_shutdown
    def tick(self):
        raise self._exc


def test_a_callback_losing_the_rosout_publisher_to_a_stop_ends_quietly():
    """The race of one CI run: the SIGINT handler invalidated the rcl context while
    ``context.ok()`` still said True and a log line failed to reach /rosout."""
    err = RuntimeError("Failed to publish log message to rosout: publisher's context is "
                       'invalid, at rcl/publisher.c:423')
    assert _Callbacks(True, err).tick() is None
    assert _Callbacks(False, ValueError('anything once stopped')).tick() is None


def test_a_callback_error_while_running_still_propagates():
    with pytest.raises(ValueError, match='a real bug'):
        _Callbacks(True, ValueError('a real bug')).tick()
