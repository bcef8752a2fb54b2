"""Helpers for the DDS tests (imported by test modules; test/conftest.py has set
ROS_DOMAIN_ID and localhost discovery before anything imports rclpy).

* :func:`start_node` / :func:`stop_process` - a node as a subprocess, always cleaned up
  (SIGTERM, then SIGKILL), its output in a log file that failures print.
* :class:`RosSession` - a private rclpy Context + node + single-threaded executor in the test
  process, spun by :meth:`spin_until` or on a background thread.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PYTHON = sys.executable


def start_node(module, ros_args=(), log_path=None, env=None, argv=None):
    """Start ``python -m module --ros-args ...`` (or ``argv``); returns the Popen.

    stdout and stderr go to ``log_path`` (a file, so a full pipe never blocks the node).
    """
    cmd = list(argv) if argv is not None else [PYTHON, '-m', module]
    if ros_args:
        cmd += ['--ros-args', *ros_args]
    log = open(log_path, 'wb') if log_path else subprocess.DEVNULL
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                            env=env if env is not None else os.environ.copy(),
                            cwd=str(REPO), start_new_session=True)
    proc.log_path = log_path
    if log_path:
        log.close()
    return proc


def node_log(proc):
    """The subprocess's output so far (str)."""
    path = getattr(proc, 'log_path', None)
    return Path(path).read_text(errors='replace') if path and Path(path).exists() else ''


def stop_process(proc, timeout=15.0):
    """SIGTERM (a clean rclpy shutdown), then SIGKILL; returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait(timeout=10)
    return proc.returncode


class RosSession:
    """A private rclpy context with one helper node and a single-threaded executor."""

    def __init__(self, name='gfe_test'):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = None
        self._stop = threading.Event()

    def add_node(self, node):
        self.executor.add_node(node)

    def spin_until(self, predicate, timeout=30.0, step=0.01):
        """Spin until ``predicate()`` is true; returns its final value."""
        deadline = time.monotonic() + timeout
        while not predicate() and time.monotonic() < deadline:
            if self._thread is None:
                self.executor.spin_once(timeout_sec=step)
            else:
                time.sleep(step)
        return predicate()

    def spin_in_background(self):
        def loop():
            while not self._stop.is_set():
                self.executor.spin_once(timeout_sec=0.01)
        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()

    def close(self):
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=5)
            self._thread = None
        for node in list(self.executor.get_nodes()):
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        self.rclpy.try_shutdown(context=self.context)


class Collector:
    """Subscribes ``topic`` (reliable, large depth) and keeps every message.

    ``raw=True`` keeps the serialised bytes in the callback (cheap at kHz rates) and
    deserialises in :meth:`take`.
    """

    def __init__(self, session, msg_type, topic, depth=10000, best_effort=False, raw=False):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        qos = QoSProfile(depth=depth)
        if best_effort:
            qos.reliability = ReliabilityPolicy.BEST_EFFORT
        self.messages = []
        self._lock = threading.Lock()
        self.msg_type = msg_type
        self.sub = session.node.create_subscription(msg_type, topic, self._cb, qos, raw=raw)

    def _cb(self, msg):
        with self._lock:
            self.messages.append(msg)

    def take(self):
        with self._lock:
            out, self.messages = self.messages, []
        if out and isinstance(out[0], bytes):     # raw=True: deserialise now, not in the cb
            from rclpy.serialization import deserialize_message
            out = [deserialize_message(b, self.msg_type) for b in out]
        return out

    def take_raw(self):
        """The messages kept so far as received (bytes with ``raw=True``); resets the list."""
        with self._lock:
            out, self.messages = self.messages, []
        return out

    def __len__(self):
        return len(self.messages)
