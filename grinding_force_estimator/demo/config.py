"""The demo's scenario: :class:`DemoConfig`, the four run specs, the recording of one run
(:class:`RunData`) and the loop's fixed settings (pure; no rclpy)."""

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from grinding_force_estimator.demo import letter, preston
from grinding_force_estimator.errors import ConfigError

#: The simulator's lockstep wait for a command [s] (its ``command_timeout``; free-running it is
#: unused: a late command is judged by its stamp, ``max_command_delay``, and the simulated
#: drive holds its position itself instead of applying it, control/drive.py). Before, a
#: command older than this in wall time was replaced by zero force, which dropped the
#: carrier's gravity compensation mid-contact after a ~100 ms hypervisor stall.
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
FEEDBACKS = ('conventional', 'estimated')
ESTIMATORS = ('fused', 'ms')




@dataclass(frozen=True)
class DemoConfig:
    """The scenario of every run. Lengths [m], speeds [m/s], forces [N], times [s].

    ``height_m``/``width_m``/``crossbar_frac``: the letter (:func:`letter.letter_a`);
    ``strokes``: how many of its 3 strokes to grind (tests: 1); ``feed_m_per_s``: path speed
    (grinding and air moves); ``lift_m``: air height above the surface; ``force_command_n``:
    the constant force command; ``offset_n``: the wrist offset of the offset runs;
    ``drift_n_per_s``: a linear drift of the wrist force.z in the drift runs (0: none);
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
    drift_n_per_s: float = 0.0
    settle_s: float = 0.5
    tail_s: float = 0.3
    estimator: str = 'fused'
    seed: int = 0
    watchdog_timeout_s: float = 0.2
    lockstep: bool = False
    preston_params: preston.PrestonParams = field(default_factory=preston.PrestonParams)

    def __post_init__(self):
        for name in ('height_m', 'width_m', 'feed_m_per_s', 'lift_m', 'force_command_n',
                     'settle_s', 'tail_s', 'offset_n', 'drift_n_per_s', 'watchdog_timeout_s'):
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


def sensor_error(spec):
    """Which sensor error a run spec has: 'clean', 'offset' or 'drift'."""
    if spec.get('drift_n_per_s'):
        return 'drift'
    return 'offset' if spec['offset_n'] else 'clean'


def runs_for(config):
    """The run specs ``[{'name', 'feedback', 'offset_n', 'drift_n_per_s'}, ...]``: each
    feedback without a sensor error and with the offset; with the drift too when
    ``drift_n_per_s`` is not 0."""
    errors = [(0.0, 0.0, 'no_offset'), (config.offset_n, 0.0, f'offset_{config.offset_n:g}N')]
    if config.drift_n_per_s:
        errors.append((0.0, config.drift_n_per_s, f'drift_{config.drift_n_per_s:g}Nps'))
    return [{'name': f'{fb}_{tag}', 'feedback': fb, 'offset_n': float(off),
             'drift_n_per_s': float(drift)}
            for off, drift, tag in errors for fb in FEEDBACKS]


def select_runs(config, only=None, repeat=1, busy=0):
    """The run specs of :func:`runs_for`, only those named in ``only`` (a sequence of names,
    None: all four), each ``repeat`` times (>= 1; names get ``_1``, ``_2``, ... when
    repeated). Unknown names raise :class:`ConfigError` listing the known ones.

    ``busy`` > 0 (busy-loop processes beside the runs): each selected run is preceded by its
    idle reference, ``<name>_idle`` with ``busy=0`` (no busy loops), so that the busy runs are
    judged against an idle run of the same session (:func:`analysis.check_targets`)."""
    specs = runs_for(config)
    names = [sp['name'] for sp in specs]
    if only is not None:
        bad = [n for n in only if n not in names]
        if bad or not only:
            raise ConfigError(f'runs {list(only)!r}: expected names among {names}')
        specs = [sp for sp in specs if sp['name'] in only]
    if isinstance(repeat, bool) or not isinstance(repeat, int) or repeat < 1:
        raise ConfigError(f'repeat={repeat!r}: must be an integer >= 1')
    if isinstance(busy, bool) or not isinstance(busy, int) or busy < 0:
        raise ConfigError(f'busy={busy!r}: must be an integer >= 0')
    out = []
    for sp in specs:
        if busy:
            out.append(dict(sp, name=f'{sp["name"]}_idle', busy=0))
        if repeat == 1:
            out.append(dict(sp, busy=busy) if busy else sp)
        else:
            out += [dict(sp, name=f'{sp["name"]}_{i + 1}', **({'busy': busy} if busy else {}))
                    for i in range(repeat)]
    return out


@dataclass
class RunData:
    """One run's recording at 1 kHz on the simulator's stamps (n samples).

    stamps_ns int64 (n,) [ns]; wrist, reference (n, 6) [N, Nm] (pressing = +force.z);
    estimate (n,) [N] the force_estimator's output (NaN where none); feedback (n,) [N] the force
    the controller fed back; position (n, 3) [m]; spindle_hz (n,) [Hz]; path_start_ns: stamp at
    which the controller started the path; stats: loop statistics (real-time factor, late steps,
    lost messages, ...); command (n, 3) [N] actuator force commands (NaN where none); series:
    the recorded wrench series by topic key as received (``bags.WrenchSeries`` with log
    times; over DDS only, else None).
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
    series: dict = None
