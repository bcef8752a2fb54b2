"""The impedance controller's safety state machine: the ``impedance_controller`` node's logic.

Pure Python + numpy, no rclpy, no clock of its own: every time is an integer-nanosecond stamp
passed in (the robot state's header stamp; with ``watchdog_clock: wall`` also ``now_ns``, the
caller's monotonic clock, and each force's arrival time). The node only converts messages and
calls :class:`SafetyController`:

* :meth:`~SafetyController.on_force` for each force message (``force.z`` [N], its stamp),
* :meth:`~SafetyController.on_force_command`, :meth:`~SafetyController.on_target`,
  :meth:`~SafetyController.on_path` for the operator's inputs,
* :meth:`~SafetyController.step` for each robot state: it runs the control period(s) and
  returns the :class:`Command` to publish (the actuator force [N] of the x, y, z slides).

Modes (:attr:`SafetyController.mode`) and transitions, checked once per control period in this
order: path advance, force freshness, the row of the current mode, then the force limit::

    mode     law input (F, F_cmd)  event (checked each period)          -> mode   reason
    -------  --------------------  -----------------------------------  -------  -------------
    waiting  0, 0 (position only)  the force is fresh                   control  fresh force
    control  F, F_cmd              the force is not fresh               retract  watchdog
    control  F, F_cmd              F > force_limit_n                    retract  force limit
    retract  0, 0 (position only)  watchdog retract, force fresh again  hold     watchdog cleared
    retract  0, 0 (position only)  force-limit retract, force fresh     hold     force limit
                                   and F < 0.8 force_limit_n                     cleared
    hold     0, 0 (position only)  F > force_limit_n (the last force)   retract  force limit
    hold     0, 0 (position only)  on_target / on_path /                control  target / path /
                                   on_force_command                              force command

* Fresh: the last finite force's age is at most ``watchdog_timeout``. Age with ``watchdog_clock:
  stamps`` = the control period's stamp - the force's header stamp (so a stall of the whole
  host, which stops the robot's states too, is not a fault; a force stamped more than 1 s
  ahead of the robot counts as none: the clocks disagree); with ``wall`` = ``now_ns`` - the
  force's arrival. No force yet: never fresh. So the watchdog trips on the first period whose
  age exceeds the timeout: with states every ``period``, at most ``timeout + period`` after
  the last force's stamp (15 ms + 1 ms by default).
* Retract (on entering ``retract``): the position command becomes ``retract_distance`` above
  the z of the robot state at the trip (x, y kept); a path being followed is dropped.
* Hold: the retract height in position only; the watchdog does not trip in ``hold`` (there is
  no force feedback to lose), the force limit does. It never comes back down by itself.
* Two transitions can happen in one period: ``waiting -> control -> retract`` (the first fresh
  force is above the limit) and ``retract -> hold -> retract`` (a watchdog retract clears with
  a force above the limit).
* In every mode a target or path moves the position command; only in ``hold`` does it also
  change the mode.
* The path waits for an approaching tool: in ``control`` with a force command, while the
  carrier is more than ``approach_gap`` above the law's setpoint (z) and presses with less
  than half the command, the path does not advance (``approach_steps``). Held steps stop the
  carrier on its way down; without the wait the path went on along the stroke, and the tool
  touched down millimetres past the stroke's start (issue 21's busy PC). A wait longer than
  :data:`APPROACH_WARN_NS` is a WARN of :meth:`~SafetyController.health` (a carrier that
  cannot come down waits for ever; nothing else would say so).

Inputs refused (:class:`InputError`, counted in :attr:`~SafetyController.nonfinite`, state
unchanged): a non-finite force, force command, target, path point, state position or
velocity. A force command is clamped to ``[0, force_limit_n]`` (counted in ``clamped``). A path
before the first robot state is refused (there is no position command to start from); a
target before it is replaced by the first state's position.

Robot states: the first one resets the law at its position and makes it the position command.
Then ``n = round((stamp - last stamp) / period)`` periods have passed: ``n = 0`` (a repeated
or older stamp) -> no command, counted in ``out_of_order_states``; ``2 <= n <= watchdog_timeout
/ period`` -> the ``n - 1`` missed periods run first, on positions interpolated between the two
states and at their own stamps (``missed_states``), so the derivative filter and the DOB see
one period per update; longer -> the law restarts at the new position with the command kept
(``state_gaps``). Either way one :class:`Command` per state, stamped with its stamp.
"""

import collections
import math
from typing import NamedTuple

import numpy as np

from grinding_force_estimator.control.config import ControllerConfig
from grinding_force_estimator.control.impedance import HoldLaw, ImpedanceController
from grinding_force_estimator.control.path import PathFollower, as_points
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.filters import LowPassFilter

NS_PER_S = 1_000_000_000

WAITING, CONTROL, RETRACT, HOLD = 'waiting', 'control', 'retract', 'hold'
#: Every mode of :class:`SafetyController`.
MODES = (WAITING, CONTROL, RETRACT, HOLD)
#: Why a retract started (:attr:`SafetyController.retract_reason`).
WATCHDOG, FORCE_LIMIT = 'watchdog', 'force limit'
LATE_STEPS, VELOCITY_LIMIT, POSITION_ERROR = 'late steps', 'velocity limit', 'position error'
#: Every retract reason.
REASONS = (WATCHDOG, FORCE_LIMIT, LATE_STEPS, VELOCITY_LIMIT, POSITION_ERROR)
#: A force-limit retract clears below this fraction of ``force_limit_n``.
LIMIT_CLEAR_FRACTION = 0.8
#: The force age [ns] when there is no usable force (none yet, or stamped far ahead).
NEVER_NS = 1 << 62
#: A force stamped more than this [ns] ahead of the robot's state counts as none.
AHEAD_NS = 1_000_000_000
#: The path waiting this long [ns] for an approaching tool is a WARN in the diagnostics (a
#: descent at the feed rate takes about 1 s; a carrier that cannot come down waits forever).
APPROACH_WARN_NS = 2_000_000_000


def _check_stamp(name, value):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(f'{name} must be an integer number of nanoseconds, got {value!r}')


class Transition(NamedTuple):
    """One mode change: ``stamp_ns`` of the control period (for an input event: of the last
    robot state, None before the first), ``old`` and ``new`` mode, ``reason`` (see the table
    in the module docstring), and the ``level`` ('debug' | 'info' | 'warn' | 'error') and
    ``message`` the node logs it with."""

    stamp_ns: object
    old: str
    new: str
    reason: str
    level: str
    message: str


class Command(NamedTuple):
    """The answer to one robot state: ``stamp_ns`` = the state's stamp [ns]; ``force`` = the
    actuator force [N] (3,) of the x, y, z slides, finite and within ``actuator_limit_n`` (None
    if the law gave a non-finite value: nothing to publish); ``mode`` after the step; the
    ``transitions`` of the step (usually none)."""

    stamp_ns: int
    force: object
    mode: str
    transitions: tuple


class SafetyController:
    """The impedance law (:class:`ImpedanceController`) behind the safety state machine of the
    module docstring. ``config``: a :class:`ControllerConfig`.

    State (read-only for callers): ``mode``, ``retract_reason`` ('' unless retracting),
    ``force`` (the last finite force [N], low-passed with ``force_source: raw``; None before
    the first), ``force_stamp_ns``, ``force_command`` [N], ``position_command`` [m] (3,) (None
    before the first state), ``follower`` (the path being followed or None), ``stamp_ns`` (of
    the last robot state), ``law``. Counters: ``nonfinite``, ``clamped``, ``watchdog_trips``,
    ``limit_trips``, ``missed_states``, ``state_gaps``, ``out_of_order_states``, ``held_steps``,
    ``approach_steps`` (periods the path waited for an approaching tool).
    """

    def __init__(self, config: ControllerConfig = ControllerConfig()):
        if not isinstance(config, ControllerConfig):
            raise ConfigError(f'config must be a ControllerConfig, got {type(config).__name__}')
        self.config = config
        self.law = ImpedanceController(config.gains())
        self.hold_law = HoldLaw(config.gains(), config.hold_bandwidth)
        self._on_hold_law = True        # waiting, retract, hold: the delay-tolerant law
        self._raw_lpf = LowPassFilter(config.raw_lowpass_hz, 1.0 / config.period) \
            if config.force_source == 'raw' else None
        self._wall = config.watchdog_clock == 'wall'
        self._timeout_ns = config.watchdog_timeout_ns
        self._period_ns = config.period_ns
        self._period_s = config.period
        self._max_steps = config.max_catch_up_periods
        self._limit = config.force_limit_n
        self._clear_below = LIMIT_CLEAR_FRACTION * config.force_limit_n
        self._max_age_ns = config.max_input_age_ns
        self._gap_periods = max(1, int(round(config.max_input_age / config.period)))
        self._window_ns = int(round(config.late_window * 1e9))
        self._window_periods = max(1, int(round(config.late_window / config.period)))
        self._late = collections.deque()        # (stamp_ns, late periods) in the window
        self._late_sum = 0
        self._step_m = config.max_speed * config.period     # command travel per period [m]
        self._low = np.array(config.workspace_low)
        self._high = np.array(config.workspace_high)
        self.mode = WAITING
        self.retract_reason = ''
        self.last_retract_reason = ''
        self.setpoint = None
        self.hold_position = None
        self.force = None
        self.force_stamp_ns = None
        self._force_arrival_ns = None
        self.force_command = min(config.force_command, config.force_limit_n)
        self.position_command = None
        self.follower = None
        self.stamp_ns = None
        self._p_last = None
        self._last_u = None
        self._transitions = []
        self.nonfinite = self.clamped = self.watchdog_trips = self.limit_trips = 0
        self.missed_states = self.state_gaps = self.out_of_order_states = 0
        self.held_steps = self.late_periods = self.late_trips = self.approach_steps = 0
        self.velocity_trips = self.position_error_trips = 0
        self._fast_since_ns = None         # the stamp the speed first exceeded the limit
        self._approach_since_ns = None     # the stamp the path began to wait for the tool
        self._approach_gap_m = 0.0         # how far above its setpoint the carrier was [m]

    # ----- inputs between robot states
    def on_force(self, force_n, stamp_ns, arrival_ns=None):
        """A force message: ``force_n`` = pressing force [N], ``stamp_ns`` its header stamp,
        ``arrival_ns`` its arrival on the caller's monotonic clock [ns] (needed with
        ``watchdog_clock: wall``). Returns the force kept [N] (low-passed for ``raw``)."""
        _check_stamp('force stamp_ns', stamp_ns)
        if not math.isfinite(force_n):
            self.nonfinite += 1
            raise InputError(f'ignored non-finite force {force_n!r}')
        if self._wall and arrival_ns is None:
            raise InputError('on_force needs arrival_ns with watchdog_clock wall')
        if self._raw_lpf is not None:
            force_n = self._raw_lpf.update(force_n)
        self.force = force_n
        self.force_stamp_ns = stamp_ns
        self._force_arrival_ns = arrival_ns
        return force_n

    def on_force_command(self, force_n):
        """A new force command [N], clamped to ``[0, force_limit_n]``; ends a ``hold``.
        Returns the :class:`Transition` or None."""
        if isinstance(force_n, bool) or not isinstance(force_n, (int, float)):
            raise InputError(f'force command must be a number [N], got {force_n!r}')
        if not math.isfinite(force_n):
            self.nonfinite += 1
            raise InputError(f'ignored non-finite force command {force_n!r}')
        c = min(max(force_n, 0.0), self._limit)
        if c != force_n:
            self.clamped += 1
        self.force_command = c
        return self._end_hold('force command')

    def on_target(self, point):
        """A new position command ``point`` (3,) [m]; drops the path; ends a ``hold``.
        Returns the :class:`Transition` or None."""
        p = np.array(point, dtype=float)
        if p.shape != (3,):
            raise InputError(f'target must be 3 numbers (x, y, z) [m], got {point!r}')
        if not np.isfinite(p).all():
            self.nonfinite += 1
            raise InputError(f'ignored non-finite target {p.tolist()}')
        self.follower = None
        self.position_command = self._clip(p)
        return self._end_hold('target')

    def on_path(self, points):
        """A path ``[shape=(n, 3)]`` [m], followed from the current position command at
        ``feed_rate``, one step per control period; ends a ``hold``. Returns the
        :class:`Transition` or None."""
        pts = as_points(points)
        if not np.isfinite(pts).all():
            self.nonfinite += 1
            raise InputError('ignored a path with non-finite points')
        if self.position_command is None:
            raise InputError('path ignored: no robot state yet')
        self.follower = PathFollower(self.position_command, pts,
                                     min(self.config.feed_rate, self.config.max_speed))
        return self._end_hold('path')

    def _clip(self, p):
        """``p`` (3,) [m] within the workspace (counted in ``clamped`` when it was not)."""
        q = np.minimum(np.maximum(p, self._low), self._high)
        if not np.array_equal(q, p):
            self.clamped += 1
        return q

    # ----- one robot state
    def step(self, stamp_ns, position, velocity=(), now_ns=None, applied=None):
        """A robot state: ``stamp_ns`` its header stamp [ns], ``position`` (3,) [m] of the x, y,
        z slides, ``velocity`` (only checked finite) [m/s], ``now_ns`` the caller's monotonic
        clock [ns] (needed with ``watchdog_clock: wall``), ``applied`` the actuator force [N]
        (3,) the robot reports it applied over the last period, if it does (the state's
        effort; see :meth:`ImpedanceController.update`). Runs the control period(s) and
        returns the :class:`Command`, or None for a repeated or older stamp."""
        _check_stamp('stamp_ns', stamp_ns)
        pos = np.array(position, dtype=float)
        if pos.shape != (3,):
            raise InputError(f'position must be 3 numbers (x, y, z) [m], got {position!r}')
        if not (math.isfinite(pos[0]) and math.isfinite(pos[1]) and math.isfinite(pos[2])
                and all(math.isfinite(v) for v in velocity)):
            self.nonfinite += 1
            raise InputError(f'robot state is not finite: position {pos}, velocity '
                             f'{list(velocity)}')
        if self._wall and now_ns is None:
            raise InputError('step needs now_ns with watchdog_clock wall')
        if self.stamp_ns is None:
            self.hold_law.reset(pos)
            self._on_hold_law = True
            self.position_command = self._clip(pos)
            self.setpoint = self.position_command.copy()
            periods = 1
        else:
            dt = stamp_ns - self.stamp_ns
            if dt <= 0:
                self.out_of_order_states += 1
                return None
            periods = max(1, (dt + self._period_ns // 2) // self._period_ns)
        self._transitions = []
        self.stamp_ns = stamp_ns
        if periods > self._gap_periods:     # the robot ran on the last command that long
            self._count_late(stamp_ns, periods - 1)
        if periods > self._max_steps:
            self.state_gaps += 1
            if self._on_hold_law:
                self.hold_law.reset(pos, self.hold_law.u_ff)
            else:
                self.law.reset(pos, self._last_u)
            periods = 1
        elif periods > 1:
            self.missed_states += periods - 1
        u = self._period(stamp_ns, pos, periods, now_ns, applied)
        return Command(stamp_ns, u, self.mode, tuple(self._transitions))

    def _count_late(self, stamp_ns, periods):
        """``periods`` control periods were late at ``stamp_ns``; drops what left the window."""
        late = self._late
        late.append((stamp_ns, periods))
        self._late_sum += periods
        self.late_periods += periods
        while late and late[0][0] <= stamp_ns - self._window_ns:
            self._late_sum -= late.popleft()[1]

    @property
    def late_fraction(self):
        """Late (held or missed) control periods in the last ``late_window`` as a fraction of
        the window's periods (at most 1), as of the last robot state."""
        if self.stamp_ns is not None:
            late = self._late
            while late and late[0][0] <= self.stamp_ns - self._window_ns:
                self._late_sum -= late.popleft()[1]
        return min(1.0, self._late_sum / self._window_periods)

    def _period(self, stamp_ns, pos, periods, now_ns, applied=None):
        """One control update at ``pos`` [m] spanning ``periods`` control periods; returns the
        actuator force [N] (3,) or None."""
        age = self._age_ns(stamp_ns, now_ns)
        fresh = age <= self._timeout_ns
        mode = self.mode
        if mode == RETRACT:
            reason = self.retract_reason
            if reason == FORCE_LIMIT:
                if self.force is not None and self.force < self._clear_below and fresh:
                    self._end_retract(stamp_ns)
            elif fresh and (reason != LATE_STEPS
                            or self.late_fraction <= 0.5 * self.config.max_late_fraction):
                self._end_retract(stamp_ns)
        elif mode == CONTROL and not fresh:
            self._start_retract(stamp_ns, pos, WATCHDOG)
            self.watchdog_trips += 1
        elif mode == WAITING and fresh:
            self._change(stamp_ns, CONTROL, 'fresh force', 'debug',
                         'force and robot state: force control')
        if self.mode in (CONTROL, HOLD) and self.force > self._limit:
            self._start_retract(stamp_ns, pos, FORCE_LIMIT)
            self.limit_trips += 1
        held = self.mode == CONTROL and age > self._max_age_ns
        approaching = not held and self.follower is not None and self._approaching(pos)
        if not approaching:
            self._approach_since_ns = None
        if held:
            # a stale force: keep the carrier where it is, pause the path, no force feedback
            # (nothing integrates the old force error, the contact force stays as it is)
            if self.hold_position is None:
                self.hold_position = pos.copy()
            self.held_steps += 1
            self._count_late(stamp_ns, periods)
        else:
            self.hold_position = None
            if approaching:
                self.approach_steps += 1
                if self._approach_since_ns is None:
                    self._approach_since_ns = stamp_ns
                self._approach_gap_m = float(pos[2] - self.setpoint[2])
            elif self.follower is not None:
                self.position_command = self._clip(self.follower.advance(
                    self._period_s * periods))
            self._slew(periods)
        if self.mode == CONTROL:
            self._check_motion(stamp_ns, pos)
        if self.mode == CONTROL:
            if self._on_hold_law:     # from the hold law: the DOB continues its last command
                self.law.reset(pos, self._last_u)
                self._on_hold_law = False
            if held:
                u = self.law.update(pos, 0.0, self.hold_position, 0.0, periods, applied)
            else:
                u = self.law.update(pos, self.force, self.setpoint, self.force_command,
                                    periods, applied)
        else:       # waiting / retract / hold: position only, the delay-tolerant law
            if not self._on_hold_law:     # stop pushing: the weight, no contact force
                self.hold_law.reset(pos)
                self._on_hold_law = True
            u = self.hold_law.update(pos, self.setpoint, periods)
        if not (math.isfinite(u[0]) and math.isfinite(u[1]) and math.isfinite(u[2])):
            self.nonfinite += 1         # the law never gives this; never publish it
            return None
        self._last_u = u
        return u

    def _approaching(self, pos):
        """The path waits for the tool: force control with a force command, the carrier at
        ``pos`` more than ``approach_gap`` above the setpoint (z) and pressing with less than
        half the command. A descent that held steps slowed down (each one stops the carrier)
        would otherwise touch down millimetres along the stroke."""
        gap = self.config.approach_gap
        return (gap > 0 and self.mode == CONTROL and self.force_command > 0
                and pos[2] - self.setpoint[2] > gap and self.force < 0.5 * self.force_command)

    def _slew(self, periods):
        """Move the law's setpoint toward the position command, at most ``max_speed``."""
        d = self.position_command - self.setpoint
        step = self._step_m * periods
        dist = float(np.sqrt(d @ d))
        self.setpoint = self.position_command.copy() if dist <= step \
            else self.setpoint + d * (step / dist)

    def _check_motion(self, stamp_ns, pos):
        """Force control: too many late periods while pressing (force command > 0), too
        fast, or too far from the setpoint -> retract."""
        c = self.config
        if self.force_command > 0 and self.late_fraction > c.max_late_fraction:   # grinding
            self.late_trips += 1
            self._start_retract(stamp_ns, pos, LATE_STEPS,
                                f'{self._late_sum} of the last {self._window_periods} control '
                                f'periods late (inputs older than {c.max_input_age:g} s)')
            return
        v = self.law.velocity
        speed = max(abs(v[0]), abs(v[1]), abs(v[2]))
        if speed <= c.velocity_limit:
            self._fast_since_ns = None
        elif self._fast_since_ns is None:
            self._fast_since_ns = stamp_ns
        if self._fast_since_ns is not None and \
                stamp_ns - self._fast_since_ns >= c.velocity_limit_time * NS_PER_S:
            self._fast_since_ns = None
            self.velocity_trips += 1
            self._start_retract(stamp_ns, pos, VELOCITY_LIMIT,
                                f'carrier at {speed:.3f} m/s > {c.velocity_limit:g} m/s')
            return
        ref = self.hold_position if self.hold_position is not None else self.setpoint
        err = float(np.max(np.abs(pos - ref)))
        if err > c.max_position_error:
            self.position_error_trips += 1
            self._start_retract(stamp_ns, pos, POSITION_ERROR,
                                f'carrier {err * 1000:.1f} mm from its command > '
                                f'{c.max_position_error * 1000:g} mm')

    def _age_ns(self, stamp_ns, now_ns):
        if self.force_stamp_ns is None:
            return NEVER_NS
        if self._wall:
            return now_ns - self._force_arrival_ns
        age = stamp_ns - self.force_stamp_ns
        return age if age > -AHEAD_NS else NEVER_NS

    def force_age_ns(self, now_ns=None):
        """Age [ns] of the last finite force as the watchdog judges it at the last robot state
        (``wall``, or before the first state: ``now_ns`` - its arrival); :data:`NEVER_NS` if
        there is none (or none usable)."""
        if self.force_stamp_ns is None:
            return NEVER_NS
        if self._wall or self.stamp_ns is None:
            if now_ns is None or self._force_arrival_ns is None:
                return NEVER_NS
            return now_ns - self._force_arrival_ns
        return self._age_ns(self.stamp_ns, now_ns)

    # ----- transitions
    def _change(self, stamp_ns, new, reason, level, message):
        t = Transition(stamp_ns, self.mode, new, reason, level, message)
        self.mode = new
        self._transitions.append(t)
        return t

    def _start_retract(self, stamp_ns, pos, reason, why=''):
        self._fast_since_ns = None
        self.retract_reason = self.last_retract_reason = reason
        self.follower = None
        self.hold_position = None
        self.position_command = self._clip(np.array([pos[0], pos[1],
                                                     pos[2] + self.config.retract_distance]))
        self.setpoint = np.array(pos, dtype=float)     # from where the carrier is, slewed
        why = f' ({why})' if why else ''
        self._change(stamp_ns, RETRACT, reason, 'error', f'{reason}{why}: stop pushing, '
                     f'retracting to z={self.position_command[2]:.4f} m')

    def _end_retract(self, stamp_ns):
        reason = self.retract_reason
        self.retract_reason = ''
        self._change(stamp_ns, HOLD, f'{reason} cleared', 'warn', f'{reason} cleared: holding '
                     'the retract height until a new target, path or force command')

    def _end_hold(self, what):
        if self.mode != HOLD:
            return None
        t = Transition(self.stamp_ns, HOLD, CONTROL, what, 'info',
                       f'new {what}: force control resumes')
        self.mode = CONTROL
        return t

    def health(self, now_ns=None):
        """``(level, message)`` of the diagnostics: 'OK' | 'WARN' | 'ERROR'. ``now_ns``: the
        caller's monotonic clock [ns] (the force's age before the first robot state and with
        ``watchdog_clock: wall``). Waiting says what is missing: the robot state, the force,
        or a fresh force (how old the force is against the robot state)."""
        if self.mode == RETRACT:
            return 'ERROR', f'retracting: {self.retract_reason}'
        if self.mode == WAITING:
            return 'WARN', self._waiting_for(now_ns)
        if self.mode == HOLD:
            return 'WARN', (f'holding after a retract ({self.last_retract_reason}): send a '
                            'target, path or force')
        if self.hold_position is not None:
            return 'WARN', (f'force control, step held: the force is older than '
                            f'max_input_age {self.config.max_input_age:g} s')
        since = self._approach_since_ns
        if since is not None and self.stamp_ns - since >= APPROACH_WARN_NS:
            return 'WARN', (f'force control, the path has waited '
                            f'{(self.stamp_ns - since) / 1e9:.1f} s for the tool: the carrier '
                            f'is {self._approach_gap_m * 1000:.1f} mm above its setpoint, '
                            f'pressing {self.force:.2f} N (approach_gap '
                            f'{self.config.approach_gap * 1000:g} mm)')
        return 'OK', 'force control'

    def _waiting_for(self, now_ns):
        if self.force_stamp_ns is None and self.stamp_ns is None:
            return 'waiting for force and robot state'
        if self.stamp_ns is None:
            return 'waiting for the robot state (force arriving)'
        if self.force_stamp_ns is None:
            return 'waiting for the force (robot state arriving)'
        clock = self.config.watchdog_clock
        if not self._wall and self.force_stamp_ns - self.stamp_ns >= AHEAD_NS:
            return (f'waiting for a usable force: its stamp is '
                    f'{(self.force_stamp_ns - self.stamp_ns) / 1e9:.3f} s ahead of the robot '
                    'state (the two clocks disagree?)')
        age = self.force_age_ns(now_ns)
        if age == NEVER_NS:
            return 'waiting for a fresh force (its age is unknown)'
        what = 'older than the robot state' if clock == 'stamps' else 'since it arrived'
        return (f'waiting for a fresh force: force and robot state arrive, but the force is '
                f'{age / 1e9:.3f} s {what} (> watchdog_timeout {self.config.watchdog_timeout:g}'
                f' s, watchdog_clock {clock})')
