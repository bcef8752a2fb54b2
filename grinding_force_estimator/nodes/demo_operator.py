"""The demo's operator (``gfe demo`` over DDS): this process's rclpy node, in a private context
on the run's domain with localhost discovery, that records every message of the loop (raw CDR)
and sends the scenario (target, force command, path); and the decoding of its recording onto
the simulator's 1 kHz stamps (:func:`decode`). Used by :mod:`grinding_force_estimator.nodes.
demo_run`.

This process's environment is not changed: the domain id goes to ``rclpy.init``; the
discovery range (and the RMW implementation where none is set), which rclpy takes only from
the environment, are set only while the context initialises (:func:`_scoped_environ`).
"""

import contextlib
import os
import threading
import time

import numpy as np

from grinding_force_estimator.errors import SimulationError

MS = 1_000_000
#: The discovery range of the demo's processes: this host only.
DISCOVERY_RANGE = 'LOCALHOST'
#: The RMW implementation of the demo's processes where ``$RMW_IMPLEMENTATION`` is unset.
RMW_DEFAULT = 'rmw_fastrtps_cpp'


@contextlib.contextmanager
def _scoped_environ(**values):
    """The environment variables ``values`` set while the block runs, restored afterwards (rcl
    reads the discovery range once, in ``rcl_init``, and rclpy has no parameter for it; the
    RMW implementation is chosen at the process's first use of rmw)."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class Operator:
    """This process's rclpy node (private context on ``domain_id``, localhost discovery):
    records everything, sends the scenario. ``executor``: 'events' (the C++ events executor)
    or anything else for rclpy's single-threaded one; default ``$GFE_DEMO_EXECUTOR`` or
    'events'."""

    def __init__(self, domain_id, executor=None):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped, WrenchStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        self.rclpy = rclpy
        self.context = rclpy.Context()
        self.domain_id = int(domain_id)
        with _scoped_environ(ROS_AUTOMATIC_DISCOVERY_RANGE=DISCOVERY_RANGE,
                             RMW_IMPLEMENTATION=os.environ.get('RMW_IMPLEMENTATION',
                                                               RMW_DEFAULT)):
            rclpy.init(context=self.context, domain_id=self.domain_id)
        self.node = rclpy.create_node('gfe_demo', context=self.context)
        if executor is None:
            executor = os.environ.get('GFE_DEMO_EXECUTOR', 'events')
        try:    # C++ events executor: several times less CPU per 1 kHz message
            if executor != 'events':
                raise ImportError
            from rclpy.experimental import EventsExecutor
            self.executor = EventsExecutor(context=self.context)
        except ImportError:
            from rclpy.executors import SingleThreadedExecutor
            self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=20000)
        self.raw = {}
        self._lock = threading.Lock()
        topics = {'wrist': ('/ft_sensor/wrench', WrenchStamped),
                  'reference': ('/worktable/wrench', WrenchStamped),
                  'filtered': ('/ft_sensor/wrench_filtered', WrenchStamped),
                  'command': ('/carrier/force_command', WrenchStamped),
                  'state': ('/carrier/state', JointState),
                  'spindle': ('/fake_ft_sensor/spindle_hz', Float64)}
        self.types = {k: v[1] for k, v in topics.items()}
        for key, (topic, mtype) in topics.items():
            self.raw[key] = []
            self.node.create_subscription(mtype, topic, self._make_cb(key), qos, raw=True)
        self.diagnostics = []
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      QoSProfile(depth=100))
        self.recording = True
        self.pub_target = self.node.create_publisher(PointStamped,
                                                     '/impedance_controller/target', 10)
        self.pub_path = self.node.create_publisher(PathMsg, '/impedance_controller/path', 10)
        self.pub_force = self.node.create_publisher(Float64,
                                                    '/impedance_controller/force_command', 10)
        self._msg = {'PointStamped': PointStamped, 'Path': PathMsg, 'Float64': Float64}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def controller_commands(self):
        """How many commands of the controller were recorded."""
        return len(self.raw['command'])

    def _make_cb(self, key):
        store = self.raw[key]
        clock = time.monotonic_ns

        def cb(msg):
            if self.recording:
                store.append((msg, clock()))
        return cb

    def _on_diag(self, msg):
        t = time.monotonic_ns()
        for st in msg.status:
            self.diagnostics.append((t, st.name, {kv.key: kv.value for kv in st.values}))

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:       # noqa: BLE001 - context shut down while spinning
                if self._stop.is_set() or not self.context.ok():
                    break
                raise

    def latest_state(self):
        """``(stamp_ns, position (3,))`` of the last received robot state, or None."""
        from rclpy.serialization import deserialize_message
        store = self.raw['state']
        if not store:
            return None
        m = deserialize_message(store[-1][0], self.types['state'])
        return (m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec,
                np.array(m.position[0:3]))

    def wait_for(self, predicate, timeout, what, children=None):
        deadline = time.monotonic() + timeout
        while not predicate():
            if children is not None:
                children.check_alive()
            if time.monotonic() > deadline:
                raise SimulationError(f'timed out after {timeout:g} s waiting for {what}')
            time.sleep(0.02)

    def send_target(self, xyz):
        msg = self._msg['PointStamped']()
        msg.header.frame_id = 'world'
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in xyz)
        self.pub_target.publish(msg)

    def send_force(self, f):
        msg = self._msg['Float64']()
        msg.data = float(f)
        self.pub_force.publish(msg)

    def send_path(self, points):
        from geometry_msgs.msg import PoseStamped
        msg = self._msg['Path']()
        msg.header.frame_id = 'world'
        for p in points:
            ps = PoseStamped()
            ps.header.frame_id = 'world'
            ps.pose.position.x, ps.pose.position.y, ps.pose.position.z = (float(v) for v in p)
            ps.pose.orientation.w = 1.0
            msg.poses.append(ps)
        self.pub_path.publish(msg)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.context)


def decode(op, t_from_ns, t_to_ns):
    """The recording as aligned 1 kHz arrays on the state stamps within [t_from, t_to]."""
    from rclpy.serialization import deserialize_message
    from grinding_force_estimator.io import bags
    out = {}
    lost = {}
    for key in ('wrist', 'reference', 'filtered', 'command'):
        items = op.raw[key]
        if not items:
            out[key] = None
            continue
        raws = [r for r, _ in items]
        log = np.array([t for _, t in items], np.int64)
        s = bags.decode_payloads(raws, log, key, 'recording')
        out[key] = s
    st = op.raw['state']
    n = len(st)
    stamps = np.empty(n, np.int64)
    pos = np.empty((n, 3))
    recv = np.array([t for _, t in st], np.int64)
    for i, (raw, _) in enumerate(st):
        m = deserialize_message(raw, op.types['state'])
        stamps[i] = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        pos[i] = m.position[0:3]
    sp = op.raw['spindle']
    sp_val = np.array([deserialize_message(r, op.types['spindle']).data for r, _ in sp])
    sp_recv = np.array([t for _, t in sp], np.int64)
    # Float64 has no stamp: the simulator publishes state then spindle in the same step; find
    # the index shift that pairs each spindle message with the state received just before it
    best, shift = None, 0
    for d in range(-20, 21):
        a0, b0 = max(0, -d), max(0, d)
        m_ = min(sp_recv.size - a0, recv.size - b0)
        if m_ < 100:
            continue
        dt = np.abs(sp_recv[a0:a0 + m_] - recv[b0:b0 + m_])
        score = float(np.median(dt))
        if best is None or score < best:
            best, shift = score, d
    spin_on_state = np.full(n, np.nan)
    a0, b0 = max(0, -shift), max(0, shift)
    m_ = min(sp_recv.size - a0, n - b0)
    spin_on_state[b0:b0 + m_] = sp_val[a0:a0 + m_]
    sel = (stamps >= t_from_ns) & (stamps <= t_to_ns)
    grid = np.arange(t_from_ns, t_to_ns + 1, MS, dtype=np.int64)
    lost['state'] = int(grid.size - np.unique(stamps[sel]).size)

    def on_grid(series, key):
        vals = np.full((grid.size, 6), np.nan)
        if series is None:
            lost[key] = int(grid.size)
            return vals
        idx = (series.stamps_ns - t_from_ns) // MS
        ok = (idx >= 0) & (idx < grid.size) & ((series.stamps_ns - t_from_ns) % MS == 0)
        vals[idx[ok]] = series.values[ok]
        lost[key] = int(grid.size - np.unique(idx[ok]).size)
        return vals

    res = {k: on_grid(out[k], k) for k in ('wrist', 'reference', 'filtered', 'command')}
    gp = np.full((grid.size, 3), np.nan)
    gs = np.full(grid.size, np.nan)
    idx = (stamps - t_from_ns) // MS
    ok = sel & ((stamps - t_from_ns) % MS == 0)
    gp[idx[ok]] = pos[ok]
    gs[idx[ok]] = spin_on_state[ok]
    lost['spindle'] = int(np.isnan(gs).sum())
    # real-time factor over the window: simulated time / wall time between the state messages
    rw = recv[sel]
    rtf = float((stamps[sel][-1] - stamps[sel][0]) / (rw[-1] - rw[0])) if rw.size > 1 else None
    return grid, res, gp, gs, lost, rtf, out


def fill(a):
    """Forward-fill NaN rows (a lost sample takes the previous one; lost first samples take
    the first one received) [same shape]. All rows NaN: returned as they are."""
    a = a.copy()
    bad = np.isnan(a) if a.ndim == 1 else np.isnan(a).any(axis=1)
    if not bad.any() or bad.all():
        return a
    idx = np.where(~bad, np.arange(bad.size), int(np.argmax(~bad)))
    np.maximum.accumulate(idx, out=idx)
    a[bad] = a[idx[bad]]
    return a
