"""The closed-loop demo: grind the letter "A" in simulation at 1 kHz over DDS (``gfe demo``).

Per run three node processes talk over DDS on a private ``ROS_DOMAIN_ID`` (localhost only):
``fake_ft_sensor`` (MuJoCo grinder + F/T error model in real time) -> ``force_estimator`` ->
``impedance_controller`` -> back to the simulator. This process is the operator: an rclpy node
in a private context that records every message (raw CDR, decoded afterwards), lifts the tool
(the wrist sensor tared itself at 0.2 s, held in the air by the simulator's brakes), sets the
force command and sends the letter as one ``nav_msgs/Path``; afterwards it stops the nodes and
analyses the recording. Free-running by default (``DemoConfig.lockstep``: the simulator waits
for each command, not real time).

Four runs (see docs/demo.md): force feedback from the conventional signal (wrist force
low-passed at 5 Hz in the controller, ``force_source:=raw``) and from the estimator
(``force_source:=estimate``), each without and with a wrist offset error present from the
start (the fake sensor's ``offset_n``). Per run: the contact force (reference sensor under the
workpiece) against the command over the contact phase (the strokes, less ``settle_s`` after
each touch-down), the feedback signal against the reference, the ground depth by Preston's law
(:mod:`grinding_force_estimator.preston`), the real-time factor and the late steps.

The estimator in the loop is by default the *fused* estimator built from the shipped CNN+MS
network (5 Hz low-pass of the wrist force minus a bias learned from the drift-free MS estimate,
:mod:`grinding_force_estimator.fusion`); ``estimator='ms'`` feeds the CNN+MS estimate itself
back. The MS estimate lags the force by the spindle's mechanical time constant (0.18 s, physics)
plus the 512 ms window: with the paper's gains that loop oscillates (measured; docs/demo.md).

:func:`run_offline` runs the same scenario in this process without ROS (GrindingSim +
ImpedanceController + the node's EstimatorPipeline), for tests and for cross-checking the
ROS loop. Progress goes to stderr.
"""

import dataclasses
import json
import math
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from grinding_force_estimator import letter, preston
from grinding_force_estimator.errors import ConfigError, GfeError, ModelFileError, \
    SimulationError

MS = 1_000_000
#: The simulator zeroes a command older than this [s] (a drive disabling). Its node default is
#: 50 ms; this VM stalls one vCPU for ~100 ms now and then (hypervisor steal, /proc/stat), and
#: a 50 ms timeout then dropped the carrier's gravity compensation mid-contact (measured: 12 N
#: spikes at a 3 N command, x commands of +-25 N); holding the last command for 0.2 s rides
#: through (same run: maximum 3.2 N). The controller's own watchdog is unaffected (15 ms).
COMMAND_TIMEOUT_S = 0.2
#: SCHED_FIFO priorities of the loop's threads (the nodes' ``thread_priority``), as a robot PC
#: runs its control chain (ros2_control: 50): on two shared cores a normal-priority thread is
#: woken late whenever another process has the CPU, and a thread preempted while holding the
#: GIL stalls its process's other thread too. The operator (recording) stays normal. Where
#: SCHED_FIFO is not permitted, the nodes warn and run normally (the late steps then show it).
THREAD_PRIORITY = {'fake_ft_sensor': 50, 'impedance_controller': 48, 'force_estimator': 46}
# lockstep: simulated time stands still while the simulator waits for a command, so a wall-clock
# stall there is harmless; the wall-clock timeouts only measure host stalls and are relaxed
LOCKSTEP_TIMEOUT_S = 0.5
# the wrist sensor's own tare: automatic, at 0.2 s simulated time, with the carrier held in the
# air by the simulator's brakes (hold_until_command), before the estimator and controller start
TARE_AT_S = 0.2
# contact gate of the fused estimator: above the MS network's largest in-air estimate plus this
AIR_GATE_MARGIN_N = 0.6
FEEDBACKS = ('conventional', 'estimated')
ESTIMATORS = ('fused', 'ms')
NODES = ('impedance_controller', 'force_estimator', 'fake_ft_sensor')


def _progress(msg):
    print(msg, file=sys.stderr, flush=True)


@dataclass(frozen=True)
class DemoConfig:
    """The scenario of every run. Lengths [m], speeds [m/s], forces [N], times [s].

    ``height_m``/``width_m``/``crossbar_frac``: the letter (:func:`letter.letter_a`);
    ``strokes``: how many of its 3 strokes to grind (tests: 1); ``feed_m_per_s``: path speed
    (grinding and air moves); ``lift_m``: air height above the surface; ``force_command_n``:
    the constant force command; ``offset_n``: the wrist offset of the offset runs;
    ``settle_s``: left out of the contact phase after each stroke's start; ``tail_s``: recorded
    after the path's end; ``estimator``: 'fused' | 'ms'; ``seed``: simulator and sensor seed
    (the same in every run); ``watchdog_timeout_s``: the controller's force watchdog (force
    information older than this in robot-state stamps -> retract). 0.2 s, not the node's
    15 ms default: on this VM one vCPU at a time is stalled for ~100 ms by the hypervisor
    (``host_steal_s`` in the summary), so the estimator on it falls 100 ms behind the robot
    on the other; with 15 ms that tripped 15 times in one run, and each trip drops the path;
    ``lockstep``: the simulator waits for each command (not real time; for overloaded hosts).
    """

    height_m: float = 0.03
    width_m: float = 0.02
    crossbar_frac: float = 0.4
    strokes: int = 3
    feed_m_per_s: float = 0.005
    lift_m: float = 0.005
    force_command_n: float = 3.0
    offset_n: float = 2.0
    settle_s: float = 0.5
    tail_s: float = 0.3
    estimator: str = 'fused'
    seed: int = 0
    watchdog_timeout_s: float = 0.2
    lockstep: bool = False
    preston_params: preston.PrestonParams = field(default_factory=preston.PrestonParams)

    def __post_init__(self):
        for name in ('height_m', 'width_m', 'feed_m_per_s', 'lift_m', 'force_command_n',
                     'settle_s', 'tail_s', 'offset_n', 'watchdog_timeout_s'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f'DemoConfig.{name}={v!r}: must be a finite number')
        for name in ('height_m', 'width_m', 'feed_m_per_s', 'lift_m', 'force_command_n',
                     'watchdog_timeout_s'):
            if getattr(self, name) <= 0:
                raise ConfigError(f'DemoConfig.{name}={getattr(self, name)!r}: must be > 0')
        if not 0.0005 <= self.feed_m_per_s <= 0.05:
            raise ConfigError(f'DemoConfig.feed_m_per_s={self.feed_m_per_s!r}: must be in '
                              '[0.0005, 0.05] m/s')
        if not isinstance(self.strokes, int) or not 1 <= self.strokes <= 3:
            raise ConfigError(f'DemoConfig.strokes={self.strokes!r}: must be 1, 2 or 3')
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f'DemoConfig.estimator={self.estimator!r}: expected one of '
                              f'{ESTIMATORS}')
        if not isinstance(self.lockstep, bool):
            raise ConfigError(f'DemoConfig.lockstep={self.lockstep!r}: must be a bool')
        if self.settle_s < 0 or self.tail_s < 0:
            raise ConfigError(f'DemoConfig settle_s={self.settle_s!r}, tail_s={self.tail_s!r}: '
                              'must be >= 0')

    def path(self):
        """The :class:`letter.ToolPath` of the scenario."""
        strokes = letter.letter_a(self.height_m, self.width_m, self.crossbar_frac)
        return letter.tool_path(strokes[:self.strokes], lift_m=self.lift_m)

    def path_duration_s(self):
        return self.path().length_m() / self.feed_m_per_s

    def to_dict(self):
        d = dataclasses.asdict(self)
        d['preston_params'] = self.preston_params.to_dict()
        return d


def runs_for(config):
    """The four run specs ``[{'name', 'feedback', 'offset_n'}, ...]``."""
    out = []
    for off in (0.0, config.offset_n):
        for fb in FEEDBACKS:
            tag = 'no_offset' if off == 0 else f'offset_{off:g}N'
            out.append({'name': f'{fb}_{tag}', 'feedback': fb, 'offset_n': float(off)})
    return out


@dataclass
class RunData:
    """One run's recording at 1 kHz on the simulator's stamps (n samples).

    stamps_ns int64 (n,) [ns]; wrist, reference (n, 6) [N, Nm] (pressing = +force.z);
    estimate (n,) [N] the force_estimator's output (NaN where none); feedback (n,) [N] the force
    the controller fed back; position (n, 3) [m]; spindle_hz (n,) [Hz]; path_start_ns: stamp at
    which the controller started the path; stats: loop statistics (real-time factor, late steps,
    lost messages, ...); command (n, 3) [N] actuator force commands (NaN where none).
    """

    stamps_ns: np.ndarray
    wrist: np.ndarray
    reference: np.ndarray
    estimate: np.ndarray
    feedback: np.ndarray
    position: np.ndarray
    spindle_hz: np.ndarray
    path_start_ns: int
    stats: dict
    command: np.ndarray = None


# ----- model ------------------------------------------------------------------------------
def prepare_model(config, model_path=None, work_dir=None):
    """The model file the force_estimator node loads, and a description.

    ``model_path`` (default: the shipped ``models/cnn_ms.pt``) must be a CNN+MS model (or a
    fused one). ``estimator='fused'`` wraps it in the fused estimator and writes that to
    ``work_dir``. A missing shipped model raises ModelFileError naming the path and the fix.
    """
    from grinding_force_estimator.models import load_model, make_fused, shipped_model_path
    path = Path(model_path) if model_path else Path(shipped_model_path())
    if not path.is_file():
        raise ModelFileError(
            f'model file {str(path)!r} does not exist. The demo needs a trained CNN+MS model: '
            'wait for the shipped models/cnn_ms.pt, or train one (gfe simulate --dataset data1 '
            '--out DIR; gfe train --data DIR --model cnn_ms --out FILE) and pass --model FILE')
    est = load_model(path)
    if est.kind not in ('cnn_ms', 'fused'):
        raise ModelFileError(f'model {str(path)!r} is a {est.kind!r} model; the demo needs '
                             'cnn_ms (or fused)')
    if config.estimator == 'ms':
        if est.kind == 'fused':
            raise ModelFileError(f'estimator=ms needs a cnn_ms model, {str(path)!r} is fused')
        return path, est, {'model_path': str(path), 'estimator': 'ms', 'kind': est.kind}
    air = air_level(est, config)
    if est.kind == 'cnn_ms':
        base = make_fused(est).fusion
        # contact gate above the network's in-air level. The shipped network is trained with
        # in-air windows (it reads ~0 N there), so the observer also learns in the air, from
        # the spindle's free-running frequency (make_fused takes that from the model file).
        # No operator ~/tare: the offset is one the wrist's own tare does not remove, and
        # nobody tares the conventional loop either (docs/demo.md)
        threshold = max(base.contact_threshold_n, air['level_n'] + AIR_GATE_MARGIN_N)
        est = make_fused(est, dataclasses.replace(base, contact_threshold_n=threshold))
        work_dir = Path(work_dir or tempfile.mkdtemp(prefix='gfe_demo_'))
        out = est.save(work_dir / 'fused_demo.pt')
    else:
        out = path
    return Path(out), est, {'model_path': str(path), 'estimator': 'fused', 'kind': 'fused',
                            'fusion': est.fusion.to_dict(), 'air_estimate': air}


def air_level(est, config=None):
    """The MS network's in-air level for the contact gate [N]: ``{'level_n', 'source', ...}``.

    ``meta['training']['air_level_n']`` of the model when the trainer recorded it, else the
    largest MS estimate of :func:`air_estimate` (in-process simulation: the scenario's own
    moves, lifted clear of the workpiece).
    """
    meta = (getattr(est, 'meta', None) or {}).get('training') or {}
    v = meta.get('air_level_n') if isinstance(meta, dict) else None
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return {'level_n': float(v), 'source': "model meta['training']['air_level_n']"}
    air = air_estimate(est, config or DemoConfig())
    return dict(air, level_n=air['max_n'],
                source='in-process simulation of the path 6 mm above the workpiece, maximum')


def air_estimate(est, config, clear_m=0.006, seed=12345):
    """The MS network's estimate with the tool in the air (spindle running, wrist sensor with
    its errors, tared at 1 s) while it makes the scenario's moves ``clear_m`` above the
    workpiece (lifts and descents included: the MS network reacts to them):
    ``{'mean_n', 'p99_n', 'max_n'}`` [N] over the path.

    Measured along the path, not with the tool held still: a network trained on contact
    windows only read 1.2 N mean / 1.8 N p99 in the air held still, moving up to 4 N
    (docs/demo.md); the shipped one, trained with in-air windows, 0.02 N mean, 0.48 N max.
    """
    from grinding_force_estimator.control import ImpedanceController
    from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim
    from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams
    sim = GrindingSim(GrinderParams(), seed=seed,
                      sensor=FTSensorModel(SensorParams(randomise=False), seed=seed))
    ctrl = ImpedanceController()
    path = config.path()
    up = np.array([0.0, 0.0, clear_m])
    u = sim.hold_force()
    s = sim.step(u)
    ctrl.reset(s.position, u)
    n_lift = 1200
    cmds = letter.sample_path(path.points[0] + up, path.points[1:] + up, config.feed_m_per_s)
    n = n_lift + cmds.shape[0]
    w = np.empty(n)
    for k in range(n):
        if k == 1000:
            sim.tare()
        p_cmd = path.points[0] + up if k < n_lift else cmds[k - n_lift]
        s = sim.step(u)
        u = ctrl.update(s.position, 0.0, p_cmd, 0.0)
        w[k] = s.wrist[2]
        if s.reference[2] > 0.01:
            raise SimulationError('air_estimate: the tool touched the workpiece')
    sig = w[1000:]
    ms = np.asarray(est.ms_signal(sig) if est.kind == 'fused' else est.estimate_signal(sig))
    ms = ms[-(n - n_lift):]                 # the path (after the warm-up of the window)
    ms = ms[np.isfinite(ms)]
    return {'mean_n': float(ms.mean()), 'p99_n': float(np.percentile(ms, 99)),
            'max_n': float(ms.max())}


# ----- analysis (pure numpy) --------------------------------------------------------------
def contact_mask(data, config, path=None):
    """Boolean (n,) mask of the contact phase: the strokes' time windows from the path's
    start, less ``settle_s`` after each stroke's start."""
    path = path or config.path()
    t = (data.stamps_ns - data.path_start_ns) * 1e-9
    mask = np.zeros(t.shape, dtype=bool)
    for t0, t1 in path.stroke_windows_s(config.feed_m_per_s):
        mask |= (t >= t0 + config.settle_s) & (t <= t1)
    return mask


def _err_stats(e, prefix=''):
    if e.size == 0:
        return {f'{prefix}rmse_n': None, f'{prefix}mean_error_n': None,
                f'{prefix}max_error_n': None}
    return {f'{prefix}rmse_n': float(np.sqrt(np.mean(e ** 2))),
            f'{prefix}mean_error_n': float(np.mean(e)),
            f'{prefix}max_error_n': float(np.max(np.abs(e)))}


def analyse(data, config, extent_m=None):
    """Metrics of one run and its depth map: ``(metrics dict, preston.DepthMap)``.

    Force errors over the contact phase [N]: ``rmse_n``/``mean_error_n``/``max_error_n`` of the
    reference force minus the force command (what was ground), ``feedback_*`` of the fed-back
    force minus the reference (what the controller believed). The depth map stamps the
    reference force from the path's start to the end of the recording.
    """
    path = config.path()
    mask = contact_mask(data, config, path)
    ref = data.reference[:, 2]
    m = {'contact_samples': int(mask.sum())}
    m.update(_err_stats(ref[mask] - config.force_command_n))
    fb = data.feedback[mask]
    ok = np.isfinite(fb)
    m.update(_err_stats(fb[ok] - ref[mask][ok], 'feedback_'))
    m['mean_force_n'] = float(ref[mask].mean()) if mask.any() else None
    sel = data.stamps_ns >= data.path_start_ns
    if extent_m is None:
        xs = np.concatenate([s[:, 0] for s in path.strokes])
        ys = np.concatenate([s[:, 1] for s in path.strokes])
        extent_m = (xs.min(), xs.max(), ys.min(), ys.max())
    dmap = preston.depth_map(data.position[sel, 0:2], ref[sel], data.spindle_hz[sel],
                             extent_m=extent_m, params=config.preston_params)
    d = preston.depth_stats(dmap, path.strokes)
    m.update({f'depth_{k}': v for k, v in d.items()})
    m['mean_spindle_hz'] = float(data.spindle_hz[mask].mean()) if mask.any() else None
    m.update(data.stats)
    for k, v in list(m.items()):
        if isinstance(v, float) and not math.isfinite(v):
            m[k] = None
    return m, dmap


# ----- the in-process reference loop (no ROS) --------------------------------------------
def run_offline(config, feedback, offset_n, estimator, progress=None):
    """The same scenario without ROS: :class:`GrindingSim` + :class:`ImpedanceController` +
    the node's :class:`EstimatorPipeline` in one loop, no latency. Returns :class:`RunData`.

    ``estimator``: the loaded Estimator (as prepared by :func:`prepare_model`).
    """
    from grinding_force_estimator.control import ImpedanceController, ImpedanceGains
    from grinding_force_estimator.models import LowPassFilter
    from grinding_force_estimator.nodes._common import EstimatorPipeline
    from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim
    from grinding_force_estimator.sim.sensor import FTSensorModel, SensorParams

    if feedback not in FEEDBACKS:
        raise ConfigError(f'feedback={feedback!r}: expected one of {FEEDBACKS}')
    sensor = FTSensorModel(SensorParams(randomise=False), seed=config.seed)
    sim = GrindingSim(GrinderParams(), seed=config.seed, sensor=sensor)
    ctrl = ImpedanceController(ImpedanceGains())
    pipe = EstimatorPipeline(estimator)
    lpf = LowPassFilter(5.0, 1000.0)
    path = config.path()
    u = sim.hold_force()
    s = sim.step(u)
    ctrl.reset(s.position, u)
    p_start = s.position.copy()
    lift_cmd = path.points[0].copy()
    # held still at the start height until the sensor's tare at 0.2 s (as the node's brakes and
    # tare_at_s), then the estimator starts (in the ROS loop seconds later) and the tool lifts
    # for 1.5 s
    n_lift, k_tare = 1700, 200
    commands = letter.sample_path(lift_cmd, path.points[1:], config.feed_m_per_s)
    n_path = commands.shape[0] + int(round(config.tail_s * 1000))
    n = n_lift + n_path
    stamps = np.empty(n, np.int64)
    wrist = np.empty((n, 6))
    ref = np.empty((n, 6))
    est = np.empty(n)
    fbk = np.empty(n)
    pos = np.empty((n, 3))
    spin = np.empty(n)
    f_cmd = 0.0
    for k in range(n):
        if k == k_tare:
            sim.tare()
        if k < n_lift:
            p_cmd = p_start if k <= k_tare else lift_cmd
        else:
            j = min(k - n_lift, commands.shape[0] - 1)
            p_cmd = commands[j]
            f_cmd = config.force_command_n
        s = sim.step(u)
        w = s.wrist.copy()
        w[2] += offset_n
        e = pipe.step(s.stamp_ns, 'ft_sensor', tuple(w)) if k > k_tare else None
        lp = lpf.update(w[2])
        f = lp if feedback == 'conventional' or e is None else e
        u = ctrl.update(s.position, f, p_cmd, f_cmd)
        stamps[k], wrist[k], ref[k], pos[k], spin[k] = (s.stamp_ns, w, s.reference, s.position,
                                                        s.spindle_hz)
        est[k] = np.nan if e is None else e
        fbk[k] = f
        if progress is not None and k % 5000 == 4999:
            progress((k + 1) / 1000, n / 1000)
    return RunData(stamps_ns=stamps, wrist=wrist, reference=ref, estimate=est, feedback=fbk,
                   position=pos, spindle_hz=spin, path_start_ns=int(stamps[n_lift - 1]),
                   stats={'real_time_factor': None, 'late_steps_fraction': 0.0,
                          'mode': 'offline'})


# ----- the ROS loop ---------------------------------------------------------------------
def _cpu_s(pid):
    """CPU time (user + system) of process ``pid`` from /proc/<pid>/stat [s], None if gone."""
    try:
        with open(f'/proc/{pid}/stat', 'rb') as f:
            fields = f.read().rsplit(b')', 1)[1].split()
    except OSError:
        return None
    # after the ')' closing comm: field 3 (state) is index 0, utime (14) index 11, stime 12
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _child_env(domain_id):
    env = os.environ.copy()
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env['PYTHONUNBUFFERED'] = '1'
    return env


class _Children:
    """Node subprocesses, each in its own session; :meth:`stop` = SIGTERM, then SIGKILL."""

    def __init__(self):
        self.procs = {}

    def start(self, name, params, env, log_path):
        cmd = [sys.executable, '-m', f'grinding_force_estimator.nodes.{name}', '--ros-args']
        # the nodes' executor: GFE_EXECUTOR in the environment (nodes/_common.make_executor,
        # default the events executor)
        for k, v in params.items():
            cmd += ['-p', f'{k}:={v}']
        log = open(log_path, 'wb')
        try:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env,
                                    start_new_session=True)
        finally:
            log.close()
        proc.log_path = Path(log_path)
        self.procs[name] = proc
        return proc

    def check_alive(self):
        for name, p in self.procs.items():
            if p.poll() is not None:
                tail = p.log_path.read_text(errors='replace')[-2000:]
                raise SimulationError(f'node {name} exited with code {p.returncode}:\n{tail}')

    def stop(self, names=None, timeout=10.0):
        names = list(self.procs) if names is None else names
        procs = [self.procs[n] for n in names if n in self.procs]
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + timeout
        for p in procs:
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=10)
        for n in names:
            self.procs.pop(n, None)


class _Operator:
    """This process's rclpy node (private context): records everything, sends the scenario."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PointStamped, WrenchStamped
        from nav_msgs.msg import Path as PathMsg
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from std_srvs.srv import Trigger
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node('gfe_demo', context=self.context)
        try:    # C++ events executor: several times less CPU per 1 kHz message
            if os.environ.get('GFE_DEMO_EXECUTOR', 'events') != 'events':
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
        self.tare = self.node.create_client(Trigger, '/fake_ft_sensor/tare')
        self._msg = {'PointStamped': PointStamped, 'Path': PathMsg, 'Float64': Float64,
                     'Trigger': Trigger}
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

    def call_tare(self, timeout=5.0):
        if not self.tare.wait_for_service(timeout_sec=timeout):
            raise SimulationError('service /fake_ft_sensor/tare not available')
        fut = self.tare.call_async(self._msg['Trigger'].Request())
        deadline = time.monotonic() + timeout
        while not fut.done():
            if time.monotonic() > deadline:
                raise SimulationError('service /fake_ft_sensor/tare did not answer')
            time.sleep(0.01)
        if not fut.result().success:
            raise SimulationError(f'tare failed: {fut.result().message}')

    def close(self):
        self._stop.set()
        self._thread.join(timeout=5)
        try:
            self.executor.shutdown()
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.context)


def _decode(op, t_from_ns, t_to_ns):
    """The recording as aligned 1 kHz arrays on the state stamps within [t_from, t_to]."""
    from rclpy.serialization import deserialize_message
    from grinding_force_estimator import bags
    out = {}
    lost = {}
    for key in ('wrist', 'reference', 'filtered', 'command'):
        items = op.raw[key]
        if not items:
            out[key] = None
            continue
        raws = [r for r, _ in items]
        log = np.array([t for _, t in items], np.int64)
        s = bags._decode_wrenches(raws, log, key, 'recording')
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


def _fill(a):
    """Forward-fill NaN rows (a lost sample takes the previous one) [same shape]."""
    a = a.copy()
    bad = np.isnan(a) if a.ndim == 1 else np.isnan(a).any(axis=1)
    if not bad.any():
        return a
    idx = np.where(~bad, np.arange(bad.size), 0)
    np.maximum.accumulate(idx, out=idx)
    a[bad] = a[idx[bad]]
    return a


def _cpu_all(children):
    """CPU seconds of each node process and of this (operator) process, and the wall time."""
    out = {n: _cpu_s(p.pid) for n, p in children.procs.items()}
    t = os.times()
    out['operator'] = t.user + t.system
    out['wall'] = time.monotonic()
    out['steal'] = _steal_s()
    return out


def _steal_s():
    """CPU time the hypervisor took from this VM's vCPUs so far [s] (``/proc/stat`` steal,
    summed over the vCPUs), or None where it is not available."""
    try:
        with open('/proc/stat') as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf('SC_CLK_TCK')
    except (OSError, IndexError, ValueError):
        return None


def _loop_report(op, cpu0, children):
    """One line on the loop so far (for a failed run): the simulator's last diagnostics and
    CPU per process since ``cpu0`` (:func:`_cpu_all`)."""
    cpu1 = _cpu_all(children)
    wall = cpu1['wall'] - cpu0['wall']
    cpu = ', '.join(f'{k} {(cpu1[k] - cpu0[k]) / wall:.2f}' for k in cpu0
                    if k not in ('wall', 'steal') and cpu0[k] is not None
                    and cpu1.get(k) is not None)
    keys = ('real-time factor', 'late steps', 'skipped wall time [s]', 'loop delay p50 [ms]',
            'loop delay max [ms]')
    last, rtfs = {}, []
    for _, name, kv in op.diagnostics:
        if name.startswith('fake_ft_sensor'):
            rtfs.append(kv.get('real-time factor', '?')[:4])
            if not kv.get('error'):
                last = kv
    sim = ', '.join(f'{k} {last[k]}' for k in keys if k in last)
    sim += f'; real-time factor per 0.5 s: {" ".join(rtfs[-30:])}'
    return (f'loop so far: {sim}; CPU [cores] {cpu}; load average '
            f'{os.getloadavg()[0]:.2f}')


def _diag_values(op, name_prefix, key, since_ns=None):
    vals = []
    for t, name, kv in op.diagnostics:
        if name.startswith(name_prefix) and key in kv and (since_ns is None or t >= since_ns):
            try:
                vals.append((t, float(kv[key])))
            except ValueError:
                pass
    return vals


def run_ros(config, feedback, offset_n, model_file, out_dir, name, progress=_progress,
            domain_id=None, timeout_s=60.0):
    """One run over DDS with the three nodes as subprocesses. Returns :class:`RunData`.

    The nodes' logs go to ``out_dir/logs/<name>_<node>.log``. Every child process is stopped
    (SIGTERM, then SIGKILL) before this returns or raises, also on KeyboardInterrupt.
    """
    if feedback not in FEEDBACKS:
        raise ConfigError(f'feedback={feedback!r}: expected one of {FEEDBACKS}')
    domain_id = domain_id if domain_id is not None else random.SystemRandom().randint(1, 101)
    os.environ['ROS_DOMAIN_ID'] = str(domain_id)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env = _child_env(domain_id)
    logs = Path(out_dir) / 'logs'
    logs.mkdir(parents=True, exist_ok=True)
    path = config.path()
    watchdog, timeout_cmd = config.watchdog_timeout_s, COMMAND_TIMEOUT_S
    if config.lockstep:
        watchdog = max(watchdog, LOCKSTEP_TIMEOUT_S)
        timeout_cmd = LOCKSTEP_TIMEOUT_S
    children = _Children()
    op = None
    t_wall0 = time.monotonic()
    try:
        op = _Operator()
        globals()['_LAST_OPERATOR'] = op      # for post-mortem debugging of a failed run
        # the simulator first: its brakes hold the carrier in the air until the controller's
        # first command (hold_until_command); free-running unless config.lockstep
        children.start('fake_ft_sensor', {
            'seed': config.seed, 'randomise': False, 'sensor_errors': True,
            'offset_n': float(offset_n), 'offset_at_s': 0.0, 'tare_at_s': TARE_AT_S,
            'hold_until_command': True, 'lockstep': bool(config.lockstep),
            'command_timeout': timeout_cmd,
            'publish_depth': 1000, 'diagnostics_period': 0.5,
            'thread_priority': THREAD_PRIORITY['fake_ft_sensor']},
            env, logs / f'{name}_fake_ft_sensor.log')
        # the estimator at the same time (its start-up, mostly importing torch, takes seconds)
        children.start('force_estimator', {'model_path': str(model_file),
                                           'invalid_output': 'fallback',
                                           'diagnostics_period': 0.5, 'input_depth': 1000,
                                           'thread_priority': THREAD_PRIORITY['force_estimator']},
                       env, logs / f'{name}_force_estimator.log')
        op.wait_for(lambda: len(op.raw['state']) > 100, timeout_s, 'the simulator', children)
        op.wait_for(lambda: len(op.raw['filtered']) > 50, timeout_s, 'the estimator output',
                    children)
        children.start('impedance_controller', {
            'force_source': 'raw' if feedback == 'conventional' else 'estimate',
            'feed_rate': config.feed_m_per_s, 'force_command': 0.0,
            'watchdog_timeout': watchdog, 'diagnostics_period': 0.5,
            'thread_priority': THREAD_PRIORITY['impedance_controller']},
            env, logs / f'{name}_impedance_controller.log')
        op.wait_for(lambda: op.controller_commands() > 50, timeout_s,
                    'the loop to run', children)
        op.wait_for(lambda: op.pub_target.get_subscription_count() > 0
                    and op.pub_path.get_subscription_count() > 0
                    and op.pub_force.get_subscription_count() > 0, 10.0,
                    'the controller\'s inputs', children)
        progress(f'[{name}] loop running after {time.monotonic() - t_wall0:.1f} s; lifting '
                 'the tool')
        start = path.points[0]
        op.send_target(start)
        op.wait_for(lambda: op.latest_state() is not None
                    and op.latest_state()[1][2] > start[2] - 0.0005, 15.0, 'the tool to lift',
                    children)
        t_air = op.latest_state()[0]
        op.wait_for(lambda: op.latest_state()[0] > t_air + 300 * MS, 10.0, 'the lift',
                    children)
        op.send_force(config.force_command_n)
        time.sleep(0.005)
        t_path = op.latest_state()[0]
        t_diag = time.monotonic_ns()
        cpu0 = _cpu_all(children)
        op.send_path(path.points[1:])
        t_end = t_path + int(round((path.length_m() / config.feed_m_per_s + config.tail_s)
                                   * 1e9))
        total = (t_end - t_path) * 1e-9
        last_report = time.monotonic()
        progress(f'[{name}] grinding: path of {path.length_m() * 1000:.0f} mm at '
                 f'{config.feed_m_per_s * 1000:g} mm/s ({total:.1f} s)')
        last_stamp, last_change = None, time.monotonic()
        while True:
            children.check_alive()
            st = op.latest_state()
            if st[0] != last_stamp:
                last_stamp, last_change = st[0], time.monotonic()
            elif time.monotonic() - last_change > 3.0:
                log = children.procs['fake_ft_sensor'].log_path.read_text(errors='replace')
                raise SimulationError(f'run {name}: the simulator stopped publishing at '
                                      f'{(st[0] - t_path) * 1e-9:.1f} s of the path:\n'
                                      f'{log[-1500:]}\n{_loop_report(op, cpu0, children)}')
            if st[0] >= t_end:
                break
            if time.monotonic() - last_report > 5.0:
                last_report = time.monotonic()
                progress(f'[{name}]   {(st[0] - t_path) * 1e-9:5.1f} / {total:.1f} s, '
                         f'z {st[1][2] * 1000:+.2f} mm')
            # free-running: real time or bust; lockstep: as slow as the host (stalls are
            # caught above), up to a real-time factor of 0.05
            if time.monotonic() - t_wall0 > timeout_s + (20 if config.lockstep else 3) * total:
                raise SimulationError(f'run {name} did not finish in time (simulated '
                                      f'{(st[0] - t_path) * 1e-9:.1f} of {total:.1f} s)')
            time.sleep(0.05)
        cpu1 = _cpu_all(children)
        time.sleep(0.6)                  # let the last diagnostics and messages arrive
        op.recording = False
        t_stop_wall = time.monotonic_ns()
    finally:
        children.stop()
        if op is not None:
            op.close()
    # loop statistics from the simulator's diagnostics during the path
    steps = _diag_values(op, 'fake_ft_sensor', 'steps', t_diag)
    late = _diag_values(op, 'fake_ft_sensor', 'late steps', t_diag)
    skipped = _diag_values(op, 'fake_ft_sensor', 'skipped wall time [s]', t_diag)
    rtf_diag = [v for t, v in _diag_values(op, 'fake_ft_sensor', 'real-time factor', t_diag)
                if t <= t_stop_wall]
    trips = _diag_values(op, 'impedance_controller', 'watchdog trips')
    limit = _diag_values(op, 'impedance_controller', 'force limit trips')
    grid, res, gp, gs, lost, rtf, series = _decode(op, t_path, t_end)
    stats = {'real_time_factor': rtf, 'mode': 'ros', 'domain_id': int(domain_id),
             'lost_samples': lost, 'run_wall_time_s': time.monotonic() - t_wall0}
    if len(steps) >= 2 and len(late) >= 2:
        d_steps = steps[-1][1] - steps[0][1]
        stats['late_steps'] = int(late[-1][1] - late[0][1])
        stats['late_steps_fraction'] = stats['late_steps'] / d_steps if d_steps > 0 else None
        stats['skipped_wall_s'] = skipped[-1][1] - skipped[0][1] if skipped else None
    else:
        stats['late_steps'] = stats['late_steps_fraction'] = None
    stats['real_time_factor_min_diag'] = min(rtf_diag) if rtf_diag else None
    stats['watchdog_trips'] = int(trips[-1][1]) if trips else None
    stats['force_limit_trips'] = int(limit[-1][1]) if limit else None
    stats['commands_per_step'] = float(np.isfinite(res['command'][:, 2]).mean())
    missed = _diag_values(op, 'impedance_controller', 'missed states (caught up)', t_diag)
    gaps = _diag_values(op, 'impedance_controller', 'state gaps (filters restarted)', t_diag)
    stats['controller_missed_states'] = int(missed[-1][1] - missed[0][1]) if missed else None
    stats['controller_state_gaps'] = int(gaps[-1][1] - gaps[0][1]) if gaps else None
    delay = [v for _, v in _diag_values(op, 'fake_ft_sensor', 'loop delay max [ms]', t_diag)]
    stats['loop_delay_max_ms'] = max(delay) if delay else None
    delay = [v for _, v in _diag_values(op, 'fake_ft_sensor', 'loop delay p50 [ms]', t_diag)]
    stats['loop_delay_p50_ms'] = float(np.median(delay)) if delay else None
    inv = _diag_values(op, 'force_estimator', 'invalid outputs', t_diag)
    stats['estimator_invalid_outputs'] = int(inv[-1][1] - inv[0][1]) if len(inv) >= 2 else None
    lt = _diag_values(op, 'fake_ft_sensor', 'lockstep timeouts', t_diag)
    stats['lockstep'] = bool(config.lockstep)
    stats['watchdog_timeout_s'], stats['command_timeout_s'] = watchdog, timeout_cmd
    stats['lockstep_timeouts'] = int(lt[-1][1] - lt[0][1]) if lt else None
    # CPU per process during the path, as a fraction of one core (the bottleneck analysis)
    wall = (cpu1['wall'] - cpu0['wall'])
    stats['cpu_fraction'] = {k: (cpu1[k] - cpu0[k]) / wall for k in cpu0
                             if k not in ('wall', 'steal') and cpu0[k] is not None
                             and cpu1.get(k) is not None}
    # vCPU time the hypervisor took during the path [s] (summed over the vCPUs): the cause of
    # the ~100 ms stalls that no priority inside this VM can prevent
    stats['host_steal_s'] = (cpu1['steal'] - cpu0['steal']
                             if cpu0['steal'] is not None and cpu1['steal'] is not None
                             else None)
    wrist = _fill(res['wrist'])
    estimate = res['filtered'][:, 2]
    if feedback == 'conventional':
        # the controller's own 5 Hz low-pass of the raw wrist force, recomputed (same filter)
        from grinding_force_estimator.models import LowPassFilter
        s = series['wrist']
        before = s.stamps_ns < t_path
        lp = LowPassFilter(5.0, 1000.0)
        seed_vals = s.values[before, 2]
        y = lp.filter(np.concatenate([seed_vals, wrist[:, 2]]))
        fbk = y[seed_vals.size:]
    else:
        fbk = estimate
    data = RunData(stamps_ns=grid, wrist=wrist, reference=_fill(res['reference']),
                   estimate=estimate, feedback=fbk, position=_fill(gp),
                   spindle_hz=_fill(gs), path_start_ns=int(t_path), stats=stats,
                   command=res['command'][:, 0:3])
    data.series = series
    return data


# ----- outputs ----------------------------------------------------------------------------
def write_run_bag(path, data, metadata):
    """The run as a rosbag2 (mcap) directory: the recorded wrenches (with their receive
    times as log times) and the run's metadata; positions/spindle in ``<path>.npz``."""
    from grinding_force_estimator import bags
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    topics = {'wrist': bags.TOPIC_WRIST, 'reference': bags.TOPIC_REFERENCE,
              'filtered': bags.TOPIC_FILTERED, 'command': '/carrier/force_command'}
    series = {}
    raw = getattr(data, 'series', None)
    if raw:
        for key, topic in topics.items():
            if raw.get(key) is not None and len(raw[key]):
                s = raw[key]
                order = np.argsort(s.log_times_ns, kind='stable')
                series[topic] = bags.WrenchSeries(s.stamps_ns[order], s.values[order],
                                                  s.frame_id, log_ns=s.log_times_ns[order])
    else:
        series[bags.TOPIC_WRIST] = bags.WrenchSeries(data.stamps_ns, data.wrist,
                                                     bags.FRAME_WRIST)
        series[bags.TOPIC_REFERENCE] = bags.WrenchSeries(data.stamps_ns, data.reference,
                                                         bags.FRAME_REFERENCE)
    bags.write_bag(path, series, metadata=metadata, overwrite=True)
    npz = Path(str(path) + '.npz')
    tmp = npz.with_name(f'.{npz.stem}.tmp-{os.getpid()}.npz')
    np.savez_compressed(tmp, stamps_ns=data.stamps_ns, position=data.position,
                        spindle_hz=data.spindle_hz, feedback=data.feedback,
                        estimate=data.estimate, path_start_ns=data.path_start_ns)
    os.replace(tmp, npz)
    return path


def _atomic_text(path, text):
    path = Path(path)
    tmp = path.with_name(f'.{path.name}.tmp-{os.getpid()}')
    tmp.write_text(text)
    os.replace(tmp, path)


def check_targets(runs, config):
    """The demo's acceptance checks (docs/demo.md) as ``{name: {'value', 'limit', 'ok'}}``."""
    by = {(r['feedback'], r['offset_n'] != 0): r for r in runs}
    out = {}

    def ratio(a, b):
        if a is None or b is None or b == 0:
            return None
        return a / b
    if (('estimated', True) in by) and (('conventional', True) in by):
        v = ratio(by[('estimated', True)]['rmse_n'], by[('conventional', True)]['rmse_n'])
        out['offset_rmse_ratio'] = {'value': v, 'limit': '<= 0.35', 'ok': v is not None
                                    and v <= 0.35}
    if (('estimated', False) in by) and (('conventional', False) in by):
        v = ratio(by[('estimated', False)]['rmse_n'], by[('conventional', False)]['rmse_n'])
        out['no_offset_rmse_ratio'] = {'value': v, 'limit': '<= 1.5', 'ok': v is not None
                                       and v <= 1.5}
    for fb in FEEDBACKS:
        if (fb, True) in by and (fb, False) in by:
            v = ratio(by[(fb, True)]['depth_mean_um'], by[(fb, False)]['depth_mean_um'])
            out[f'{fb}_depth_ratio_offset_vs_none'] = {'value': v, 'limit': 'info',
                                                       'ok': None}
    rtfs = [r.get('real_time_factor') for r in runs]
    late = [r.get('late_steps_fraction') for r in runs]
    if all(v is not None for v in rtfs):
        out['real_time_factor_min'] = {'value': min(rtfs), 'limit': '>= 0.95',
                                       'ok': min(rtfs) >= 0.95}
    if all(v is not None for v in late):
        out['late_steps_fraction_max'] = {'value': max(late), 'limit': '< 0.01',
                                          'ok': max(late) < 0.01}
    return out


def _fmt(v, spec='.3f'):
    return '-' if v is None else format(v, spec)


def summary_table(runs):
    """The Markdown table of the runs (one line each)."""
    head = ('| run | feedback | offset [N] | RMSE [N] | mean err [N] | max err [N] | '
            'feedback RMSE [N] | mean depth [um] | depth std [um] | max depth [um] | RTF | '
            'late steps | watchdog trips | host steal [s] |')
    lines = [head, '|' + '---|' * 14]
    for r in runs:
        lines.append(
            f"| {r['name']} | {r['feedback']} | {r['offset_n']:g} | {_fmt(r['rmse_n'])} | "
            f"{_fmt(r['mean_error_n'], '+.3f')} | {_fmt(r['max_error_n'])} | "
            f"{_fmt(r['feedback_rmse_n'])} | {_fmt(r['depth_mean_um'], '.1f')} | "
            f"{_fmt(r['depth_std_um'], '.1f')} | {_fmt(r['depth_map_max_um'], '.1f')} | "
            f"{_fmt(r.get('real_time_factor'))} | "
            f"{_fmt(r.get('late_steps_fraction'), '.2%')} | "
            f"{_fmt(r.get('watchdog_trips'), 'd')} | {_fmt(r.get('host_steal_s'), '.2f')} |")
    return '\n'.join(lines)


def write_summary(out_dir, config, runs, targets, figures, extra):
    """``summary.json`` and ``summary.md`` in ``out_dir`` (atomic); returns both paths."""
    out_dir = Path(out_dir)
    doc = {'format': 'grinding_force_estimator.demo', 'version': 1,
           'config': config.to_dict(), 'runs': runs, 'targets': targets,
           'figures': figures}
    doc.update(extra)
    _atomic_text(out_dir / 'summary.json', json.dumps(doc, indent=2, sort_keys=False) + '\n')
    lines = ['# gfe demo: grinding the letter "A", conventional vs estimated force feedback',
             '',
             f"Letter {config.height_m * 1000:g} x {config.width_m * 1000:g} mm, "
             f"{config.strokes} stroke(s), feed {config.feed_m_per_s * 1000:g} mm/s, force "
             f"command {config.force_command_n:g} N, offset error {config.offset_n:g} N, "
             f"estimator '{config.estimator}', mode {extra.get('mode', '?')}. Errors over the "
             f"contact phase (strokes, {config.settle_s:g} s after each touch-down left out): "
             'reference force minus command; feedback RMSE: fed-back force minus reference. '
             'Depth along the stroke centre lines (2 mm at each end left out). See '
             'docs/demo.md.', '', summary_table(runs), '', '## Targets', '']
    for k, t in targets.items():
        ok = {True: 'yes', False: 'NO', None: '-'}[t['ok']]
        lines.append(f"- {k}: {_fmt(t['value'])} (target {t['limit']}): {ok}")
    lines += ['', '## Figures', ''] + [f'![{f}]({f})' for f in figures]
    if extra.get('notes'):
        lines += ['', '## Notes', ''] + [f'- {n}' for n in extra['notes']]
    _atomic_text(out_dir / 'summary.md', '\n'.join(lines) + '\n')
    return out_dir / 'summary.json', out_dir / 'summary.md'


# ----- figures ----------------------------------------------------------------------------
def _plt():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    plt.rcParams.update({'font.size': 9, 'axes.titlesize': 9, 'axes.labelsize': 9,
                         'legend.fontsize': 8, 'xtick.labelsize': 8, 'ytick.labelsize': 8})
    return plt


def _save(fig, path):
    import matplotlib.pyplot as plt
    path = Path(path)
    tmp = path.with_name(f'.{path.stem}.tmp-{os.getpid()}.png')
    fig.savefig(tmp, dpi=130, bbox_inches='tight')
    os.replace(tmp, path)
    plt.close(fig)
    return path.name


TITLES = {'conventional': 'conventional (wrist force, 5 Hz low-pass)',
          'estimated': 'estimated'}


def force_figure(path, config, datas, specs):
    """Reference force, fed-back force and the command against time, one panel per run."""
    plt = _plt()
    fig, axes = plt.subplots(len(datas), 1, figsize=(10, 2.1 * len(datas)), sharex=True,
                             squeeze=False)
    pth = config.path()
    for ax, d, sp in zip(axes[:, 0], datas, specs):
        t = (d.stamps_ns - d.path_start_ns) * 1e-9
        for i, (t0, t1) in enumerate(pth.stroke_windows_s(config.feed_m_per_s)):
            ax.axvspan(t0 + config.settle_s, t1, color='0.92', zorder=0,
                       label='contact phase' if i == 0 else None)
        ax.plot(t, d.wrist[:, 2], color='#c6dbef', lw=0.4, label='wrist sensor (raw)')
        ax.plot(t, d.reference[:, 2], color='black', lw=0.8, label='reference sensor')
        fb = 'fed back: ' + ('wrist 5 Hz low-pass' if sp['feedback'] == 'conventional'
                             else f"estimate ({config.estimator})")
        ax.plot(t, d.feedback, color='#d62728' if sp['feedback'] == 'conventional'
                else '#1f77b4', lw=1.0, label=fb)
        ax.axhline(config.force_command_n, color='#2ca02c', ls='--', lw=0.9,
                   label='force command')
        r = sp.get('metrics', {})
        ax.set_title(f"{TITLES[sp['feedback']]}, offset {sp['offset_n']:g} N: contact-force "
                     f"RMSE {_fmt(r.get('rmse_n'), '.2f')} N, mean error "
                     f"{_fmt(r.get('mean_error_n'), '+.2f')} N", loc='left')
        ax.set_ylabel('force.z [N]')
        ax.set_ylim(-1.0, max(7.0, config.force_command_n + config.offset_n + 2.5))
        ax.grid(alpha=0.3)
        ax.legend(loc='upper right', ncol=5, fontsize=7, framealpha=0.9)
    axes[-1, 0].set_xlabel('time since the start of the path [s]')
    return _save(fig, path)


def depth_figure(path, config, dmaps, specs):
    """The depth maps side by side with ONE shared colour scale."""
    plt = _plt()
    vmax = max(float(m.depth_m.max()) for m in dmaps) * 1e6
    fig, axes = plt.subplots(1, len(dmaps), figsize=(3.0 * len(dmaps) + 1.0, 4.4),
                             squeeze=False, layout='constrained')
    im = None
    for ax, m, sp in zip(axes[0], dmaps, specs):
        x0, x1, y0, y1 = m.extent_m
        im = ax.imshow(m.depth_m * 1e6, origin='lower', extent=(x0 * 1e3, x1 * 1e3, y0 * 1e3,
                                                                 y1 * 1e3),
                       cmap='magma_r', vmin=0.0, vmax=vmax, interpolation='bilinear')
        r = sp.get('metrics', {})
        ax.set_title(f"{sp['feedback']}, offset {sp['offset_n']:g} N\nmean depth "
                     f"{_fmt(r.get('depth_mean_um'), '.0f')} um, force RMSE "
                     f"{_fmt(r.get('rmse_n'), '.2f')} N")
        ax.set_xlabel('x [mm]')
        ax.set_ylabel('y [mm]')
    cb = fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85, pad=0.02)
    cb.set_label('ground depth [um] (Preston, shared scale)')
    return _save(fig, path)


def profile_figure(path, config, dmaps, specs):
    """Depth along the stroke centre lines for every run."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(10, 3.2))
    styles = {('conventional', False): ('#d62728', '-'), ('conventional', True): ('#d62728', ':'),
              ('estimated', False): ('#1f77b4', '-'), ('estimated', True): ('#1f77b4', ':')}
    strokes = config.path().strokes
    for m, sp in zip(dmaps, specs):
        s, d = preston.stroke_profile(m, strokes)
        c, ls = styles[(sp['feedback'], sp['offset_n'] != 0)]
        ax.plot(s * 1e3, d * 1e6, color=c, ls=ls, lw=1.2,
                label=f"{sp['feedback']}, offset {sp['offset_n']:g} N")
    base = 0.0
    for st in strokes[:-1]:
        base += float(np.linalg.norm(np.diff(st, axis=0), axis=1).sum())
        ax.axvline(base * 1e3, color='0.6', lw=0.8)
    ax.set_xlabel('arc length along the strokes (left leg | right leg | crossbar) [mm]')
    ax.set_ylabel('depth [um]')
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    return _save(fig, path)


# ----- the whole demo ---------------------------------------------------------------------
def run_demo(out_dir='results/demo', config=DemoConfig(), model_path=None, mode='ros',
             bags=True, progress=_progress, runs=None):
    """Run the four runs (or ``runs``), analyse, write figures, bags and the summary.

    ``mode``: 'ros' (the nodes over DDS) or 'offline' (in-process reference loop). Returns the
    summary dict (also written to ``out_dir/summary.json``).
    """
    if mode not in ('ros', 'offline'):
        raise ConfigError(f"mode={mode!r}: expected 'ros' or 'offline'")
    t0 = time.monotonic()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix='gfe_demo_'))
    try:
        model_file, est, model_info = prepare_model(config, model_path, work)
        progress(f'gfe demo: model {model_info["model_path"]} as the {model_info["estimator"]} '
                 f'estimator; mode {mode}; results in {out}')
        specs = runs if runs is not None else runs_for(config)
        pth = config.path()
        progress(f'gfe demo: letter A {config.height_m * 1e3:g} x {config.width_m * 1e3:g} mm, '
                 f'{config.strokes} stroke(s), {pth.grind_length_m() * 1e3:.0f} mm ground of '
                 f'{pth.length_m() * 1e3:.0f} mm path, {pth.length_m() / config.feed_m_per_s:.1f}'
                 f' s per run at {config.feed_m_per_s * 1e3:g} mm/s; {len(specs)} runs')
        xs = np.concatenate([s[:, 0] for s in pth.strokes])
        ys = np.concatenate([s[:, 1] for s in pth.strokes])
        extent = (xs.min(), xs.max(), ys.min(), ys.max())
        datas, dmaps, results = [], [], []
        for i, sp in enumerate(specs):
            progress(f'gfe demo: run {i + 1}/{len(specs)} {sp["name"]}: {sp["feedback"]} '
                     f'feedback, offset {sp["offset_n"]:g} N (load average '
                     f'{os.getloadavg()[0]:.2f})')
            load0 = os.getloadavg()[0]
            if mode == 'ros':
                data = run_ros(config, sp['feedback'], sp['offset_n'], model_file, out,
                               sp['name'], progress=progress)
            else:
                data = run_offline(config, sp['feedback'], sp['offset_n'],
                                   _load(model_file), progress=None)
            metrics, dmap = analyse(data, config, extent)
            res = {'name': sp['name'], 'feedback': sp['feedback'], 'offset_n': sp['offset_n']}
            res.update(metrics)
            res['load_average_1min'] = [load0, os.getloadavg()[0]]     # at start, at end
            sp = dict(sp, metrics=metrics)
            specs[i] = sp
            if bags:
                bag = write_run_bag(out / 'bags' / sp['name'], data,
                                    {'demo': config.to_dict(), 'run': res,
                                     'model': model_info})
                res['bag'] = str(Path(bag).relative_to(out))
            results.append(res)
            datas.append(data)
            dmaps.append(dmap)
            progress(f'gfe demo:   {sp["name"]}: contact-force RMSE {_fmt(res["rmse_n"])} N '
                     f'(mean {_fmt(res["mean_error_n"], "+.3f")} N), feedback RMSE '
                     f'{_fmt(res["feedback_rmse_n"])} N, mean depth '
                     f'{_fmt(res["depth_mean_um"], ".1f")} um, RTF '
                     f'{_fmt(res.get("real_time_factor"))}, late steps '
                     f'{_fmt(res.get("late_steps_fraction"), ".2%")}, host steal '
                     f'{_fmt(res.get("host_steal_s"), ".2f")} s, watchdog trips '
                     f'{res.get("watchdog_trips")}')
        figures = [force_figure(out / 'forces.png', config, datas, specs),
                   depth_figure(out / 'depth_maps.png', config, dmaps, specs),
                   profile_figure(out / 'depth_profiles.png', config, dmaps, specs)]
        targets = check_targets(results, config)
        notes = _notes(config)
        if mode == 'ros' and config.lockstep:
            notes.insert(0, 'LOCKSTEP: the simulator waited for the command of each state, so '
                            'the loop delay is one step whatever the host load, and the run is '
                            'NOT real time (real-time factor and late steps as measured)')
        if mode == 'offline':
            notes.insert(0, 'mode offline: the in-process reference loop (GrindingSim + '
                            'ImpedanceController + EstimatorPipeline, no ROS, no latency); '
                            'real-time factor and late steps do not apply')
        load = os.getloadavg()
        notes.append(f'host: {os.cpu_count()} cores, load average at the end '
                     f'{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1 / 5 / 15 min)')
        extra = {'mode': mode + (' lockstep' if mode == 'ros' and config.lockstep else ''),
                 'load_average_end': list(load), 'model': model_info,
                 'wall_time_s': time.monotonic() - t0,
                 'notes': notes}
        js, md = write_summary(out, config, results, targets, figures, extra)
        _gitignore(out)
        doc = json.loads(js.read_text())
        doc['paths'] = {'summary_json': str(js), 'summary_md': str(md),
                        'figures': [str(out / f) for f in figures]}
        return doc
    finally:
        import shutil
        shutil.rmtree(work, ignore_errors=True)


def _load(path):
    from grinding_force_estimator.models import load_model
    return load_model(path)


def _notes(config):
    return [
        'contact-force errors compare the reference sensor (under the workpiece) with the '
        'force command; feedback errors compare the fed-back signal with the reference.',
        'estimated feedback uses the ' + ('fused estimator (5 Hz low-pass of the wrist force '
                                          'minus a bias learned from the CNN+MS estimate)'
                                          if config.estimator == 'fused' else
                                          'CNN+MS estimate itself') + '.',
        'the gains are the paper\'s (control.ImpedanceGains defaults) in every run.',
    ]


def _gitignore(out):
    p = Path(out) / '.gitignore'
    if not p.exists():
        _atomic_text(p, '# bags, trajectories and node logs of gfe demo runs are not committed\n'
                        'bags/\nlogs/\n')
