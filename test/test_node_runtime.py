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
