"""The demo over DDS (``gfe demo``): the three nodes as child processes, the run's sequence
through the operator node (:mod:`grinding_force_estimator.nodes.demo_operator`), the loop
statistics from the nodes' diagnostics, and CPU/steal accounting.

Per run three node processes talk over DDS on a private ``ROS_DOMAIN_ID`` (localhost only):
``fake_ft_sensor`` (MuJoCo grinder + F/T error model in real time) -> ``force_estimator`` ->
``impedance_controller`` -> back to the simulator. This process is the operator: an rclpy node
in a private context (its domain id passed to ``rclpy.init``) that records every message (raw
CDR, decoded afterwards), lifts the tool (the wrist sensor tared itself at 0.2 s, held in the
air by the simulator's brakes), sets the force command and sends the letter as one
``nav_msgs/Path``; afterwards it stops the nodes. The child processes get their environment
explicitly; this process's environment is not changed (the discovery range, which rclpy takes
only from the environment, is set only while the operator's context initialises).

:class:`RosRunner` is the runner of :func:`grinding_force_estimator.demo.session.run_demo`;
the scenario, the analysis and the outputs are the pure :mod:`grinding_force_estimator.demo`.
"""

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from grinding_force_estimator.demo.config import COMMAND_TIMEOUT_S, FEEDBACKS, \
    LOCKSTEP_TIMEOUT_S, TARE_AT_S, THREAD_PRIORITY, RunData
from grinding_force_estimator.errors import ConfigError, SimulationError
from grinding_force_estimator.progress import to_stderr
from grinding_force_estimator.nodes.demo_operator import DISCOVERY_RANGE, MS, RMW_DEFAULT, \
    Operator, decode, fill


#: The controller's held-step age in the demo [s]: this VM's hypervisor stalls a vCPU for
#: ~100 ms at times (``host_steal_s``), so the node default (10 ms) would hold the step at
#: every stall and the path would stutter; 50 ms still keeps a stale force out of the law.
MAX_INPUT_AGE_S = 0.05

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
    """The node processes' environment: this one's, on ``domain_id``, localhost discovery."""
    env = os.environ.copy()
    env['ROS_DOMAIN_ID'] = str(domain_id)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = DISCOVERY_RANGE
    env.setdefault('RMW_IMPLEMENTATION', RMW_DEFAULT)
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


def run_ros(config, feedback, offset_n, model_file, out_dir, name, progress=to_stderr,
            domain_id=None, timeout_s=60.0, on_operator=None, drift_n_per_s=0.0):
    """One run over DDS with the three nodes as subprocesses. Returns :class:`RunData`.

    The nodes' logs go to ``out_dir/logs/<name>_<node>.log``. Every child process is stopped
    (SIGTERM, then SIGKILL) before this returns or raises, also on KeyboardInterrupt.
    ``domain_id``: default a random one in 1..101. ``on_operator(op)`` is called with the
    operator as soon as it exists (:class:`RosRunner` keeps it for post-mortem debugging).
    """
    if feedback not in FEEDBACKS:
        raise ConfigError(f'feedback={feedback!r}: expected one of {FEEDBACKS}')
    domain_id = domain_id if domain_id is not None else random.SystemRandom().randint(1, 101)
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
        op = Operator(domain_id)
        if on_operator is not None:
            on_operator(op)
        # the simulator first: its brakes hold the carrier in the air until the controller's
        # first command (hold_until_command); free-running unless config.lockstep
        children.start('fake_ft_sensor', {
            'seed': config.seed, 'randomise': False, 'sensor_errors': True,
            'offset_n': float(offset_n), 'offset_at_s': 0.0, 'tare_at_s': TARE_AT_S,
            'drift_rate_n_per_s': float(drift_n_per_s),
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
            'watchdog_timeout': watchdog, 'max_input_age': min(watchdog, MAX_INPUT_AGE_S),
            'diagnostics_period': 0.5,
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
    grid, res, gp, gs, lost, rtf, series = decode(op, t_path, t_end)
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
    for key, stat in (('held steps (stale force)', 'controller_held_steps'),
                      ('late periods', 'controller_late_periods'),
                      ('path waits (tool approaching)', 'controller_approach_steps'),
                      ('skipped queued states', 'controller_skipped_states')):
        v = _diag_values(op, 'impedance_controller', key, t_diag)
        stats[stat] = int(v[-1][1] - v[0][1]) if len(v) >= 2 else None
    trips = {}
    for key in ('late-step trips', 'velocity trips', 'position error trips'):
        v = _diag_values(op, 'impedance_controller', key)
        trips[key] = int(v[-1][1]) if v else None
    stats['controller_trips'] = trips
    reasons = [kv.get('last retract reason', '') for t, name, kv in op.diagnostics
               if name.startswith('impedance_controller') and t >= t_diag]
    # the safety layer's reaction during the path ('' = none): the grind stopped cleanly
    stats['controller_retract'] = next((r for r in reversed(reasons) if r), '')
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
    wrist = fill(res['wrist'])
    estimate = res['filtered'][:, 2]
    if feedback == 'conventional':
        # the controller's own 5 Hz low-pass of the raw wrist force, recomputed (same filter)
        from grinding_force_estimator.estimator.filters import LowPassFilter
        s = series['wrist']
        before = s.stamps_ns < t_path
        lp = LowPassFilter(5.0, 1000.0)
        seed_vals = s.values[before, 2]
        y = lp.filter(np.concatenate([seed_vals, wrist[:, 2]]))
        fbk = y[seed_vals.size:]
    else:
        fbk = estimate
    data = RunData(stamps_ns=grid, wrist=wrist, reference=fill(res['reference']),
                   estimate=estimate, feedback=fbk, position=fill(gp),
                   spindle_hz=fill(gs), path_start_ns=int(t_path), stats=stats,
                   command=res['command'][:, 0:3], series=series)
    return data


class BusyLoops:
    """``n`` busy-loop processes (``yes > /dev/null``, normal priority, each in its own
    session) for the duration of a ``with`` block: the "busy PC" of ``gfe demo --busy N``.
    Stopped by their PIDs (SIGTERM, then SIGKILL) on exit, also on errors."""

    def __init__(self, n):
        if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= 64:
            raise ConfigError(f'busy={n!r}: must be an integer 0..64 (busy-loop processes)')
        self.n = n
        self.procs = []

    def __enter__(self):
        for _ in range(self.n):
            self.procs.append(subprocess.Popen(['yes'], stdout=subprocess.DEVNULL,
                                               stderr=subprocess.DEVNULL,
                                               start_new_session=True))
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            if p.poll() is None:
                p.terminate()
        for p in self.procs:
            try:
                p.wait(timeout=5)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=5)
        self.procs = []
        return False


class RosRunner:
    """Runs each of the demo's runs over DDS with :func:`run_ros` (``gfe demo``).

    ``domain_id`` (default: a random one per run) and ``timeout_s`` go to :func:`run_ros`;
    ``busy``: busy-loop processes running beside each run (:class:`BusyLoops`, 0: none);
    ``last_operator`` is the operator of the latest run, kept for post-mortem debugging of a
    failed run (closed; its recording and diagnostics stay readable).
    """

    mode = 'ros'

    def __init__(self, domain_id=None, timeout_s=60.0, busy=0):
        BusyLoops(busy)             # checks the number
        self.domain_id = domain_id
        self.timeout_s = timeout_s
        self.busy = busy
        self.last_operator = None

    def _keep(self, op):
        self.last_operator = op

    def run(self, config, spec, model_file, out_dir, progress):
        """One run of ``spec`` (``demo.config.runs_for``): :class:`RunData`."""
        busy = spec.get('busy', self.busy)
        with BusyLoops(busy):
            data = run_ros(config, spec['feedback'], spec['offset_n'], model_file, out_dir,
                           spec['name'], progress=progress, domain_id=self.domain_id,
                           timeout_s=self.timeout_s, on_operator=self._keep,
                           drift_n_per_s=spec.get('drift_n_per_s', 0.0))
        data.stats['busy_loops'] = busy
        return data

    def label(self, config):
        """The summary's ``mode``: 'ros' or 'ros lockstep'."""
        return self.mode + (' lockstep' if config.lockstep else '')

    def notes(self, config):
        """Notes the summary leads with (lockstep: the run is not real time; busy loops)."""
        out = []
        if self.busy:
            out.append(f'BUSY: {self.busy} busy-loop process(es) (yes > /dev/null, normal '
                       'priority) ran beside every run but the idle references (*_idle)')
        if not config.lockstep:
            return out
        return out + ['LOCKSTEP: the simulator waited for the command of each state, so the loop '
                'delay is one step whatever the host load, and the run is NOT real time '
                '(real-time factor and late steps as measured)']
