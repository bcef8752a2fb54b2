"""A raw subscription served by a thread of its own: a wait set, no executor.

The estimator's 1 kHz input costs one executor wake-up per message otherwise (the
EventsExecutor's callback dispatch, ~100-200 us CPU per message on a loaded 2-core host: more
than the pipeline step). :class:`InputLoop` instead waits on an rcl wait set holding just the
subscription and a stop guard condition, takes every message already queued (raw CDR,
``take_message(..., raw=True)``) and hands each to ``on_raw(bytes)`` in order, under
``lock``. The node's executor keeps the timers, services and parameters; it never sees this
subscription (the subscription is not registered with the node, so no executor takes from
it), so the two threads never race for a message.

The thread can run under ``SCHED_FIFO`` (``priority``) and on one CPU (``cpu``); neither is
required: refused, the loop logs why and runs at normal scheduling.

This uses rclpy's C extension (``rclpy.impl.implementation_singleton``) the way rclpy's own
``wait_for_message`` does: ``WaitSet``, ``GuardCondition``, ``Subscription``.
"""

import os
import threading
import traceback

from grinding_force_estimator.nodes._common import set_thread_priority

#: Wait timeout [ns]: the stop flag is also checked this often (the guard wakes it at once).
_WAIT_NS = 100_000_000
#: Most messages handled per wake-up before the lock is released for the executor thread.
BATCH = 100


def set_thread_cpu(cpu):
    """Pin the calling thread to CPU ``cpu`` (-1: leave it alone). Returns ``None`` on success,
    else the reason it was not possible (the caller logs it and runs unpinned)."""
    if cpu < 0:
        return None
    if not hasattr(os, 'sched_setaffinity'):
        return 'CPU affinity is not available on this platform'
    try:
        os.sched_setaffinity(0, {int(cpu)})
    except OSError as exc:
        return (f'CPU {cpu} not permitted ({exc.strerror}); allowed: '
                f'{sorted(os.sched_getaffinity(0))}')
    return None


def _set_os_thread_name(name):
    """Name the calling thread for ``ps -L`` / ``top -H`` / ``chrt -p`` (Linux, the first 15
    bytes; elsewhere nothing)."""
    try:
        import ctypes
        ctypes.CDLL(None).prctl(15, name.encode()[:15], 0, 0, 0)     # PR_SET_NAME
    except (OSError, AttributeError):
        pass


class InputLoop:
    """``node``'s subscription of ``msg_type`` on ``topic`` (resolved by rcl: namespace and
    remapping apply) with ``qos`` (an rclpy ``QoSProfile``), served by a thread that calls
    ``on_raw(raw_bytes)`` per message under ``lock``.

    :meth:`stop` ends the thread (it returns after the message under way) and destroys the
    subscription: after it, ``on_raw`` is never called again. ``topic_name`` is the resolved
    name; :meth:`get_publisher_count` as rclpy's.
    """

    def __init__(self, node, msg_type, topic, qos, on_raw, lock, priority=0, cpu=-1,
                 name='gfe_input'):
        from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
        from rclpy.type_support import check_is_valid_msg_type
        check_is_valid_msg_type(msg_type)
        context = node.context
        with node.handle:
            self._sub = _rclpy.Subscription(node.handle, msg_type, topic,
                                            qos.get_c_qos_profile())
        self._guard = _rclpy.GuardCondition(context.handle)
        self._wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, context.handle)
        self._msg_type, self._on_raw, self._lock = msg_type, on_raw, lock
        self._context, self._logger = context, node.get_logger()
        self._priority, self._cpu = priority, cpu
        self.topic_name = self._sub.get_topic_name()
        self.errors = 0
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def get_publisher_count(self):
        return self._sub.get_publisher_count()

    def _run(self):
        _set_os_thread_name(self._thread.name)
        for refused in (set_thread_priority(self._priority), set_thread_cpu(self._cpu)):
            if refused:
                self._logger.warn(f'input thread: {refused}')
        ws, sub, guard, lock = self._wait_set, self._sub, self._guard, self._lock
        take, msg_type, on_raw = sub.take_message, self._msg_type, self._on_raw
        while not self._stopping:
            try:
                ws.clear_entities()
                ws.add_subscription(sub)
                ws.add_guard_condition(guard)
                ws.wait(_WAIT_NS)
                if self._stopping:
                    break
                with lock:
                    for _ in range(BATCH):
                        info = take(msg_type, True)
                        if info is None:
                            break
                        on_raw(info[0])
            except Exception:
                if self._stopping or not self._context.ok():
                    break       # shut down under us (Ctrl-C, SIGTERM): a clean stop
                self.errors += 1
                if self.errors <= 10:
                    self._logger.error(f'input thread: {traceback.format_exc()}')

    def stop(self):
        """End the thread and destroy the subscription (idempotent; call from another
        thread)."""
        if self._sub is None:
            return
        self._stopping = True
        try:
            self._guard.trigger_guard_condition()
        except Exception:       # the context is already shut down: the timeout wakes it
            pass
        if self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        for handle in (self._sub, self._guard, self._wait_set):
            handle.destroy_when_not_in_use()
        self._sub = None
