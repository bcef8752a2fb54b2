"""ControllerConfig: every parameter of the ``impedance_controller`` node, once (pure Python).

Each field is a :func:`grinding_force_estimator.settings.setting`: its ROS parameter's default,
range or choices, description and read-only flag, like every other settings dataclass of the
package; the node declares its parameters from these fields
(:func:`grinding_force_estimator.nodes._common.declare_settings`) and builds the config from the
values it got, and ``config/impedance_controller.yaml`` is generated from them
(:mod:`grinding_force_estimator.nodes.settings`). The gains' defaults are
:class:`~grinding_force_estimator.control.impedance.ImpedanceGains`' (one place).

Not here: ``thread_priority``, a setting of the node
(:class:`grinding_force_estimator.nodes.settings.ControllerNodeSettings`).
"""

import functools
from dataclasses import dataclass

from grinding_force_estimator import settings
from grinding_force_estimator.control.impedance import ImpedanceGains
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.settings import setting

#: Where the force feedback comes from (parameter ``force_source``).
FORCE_SOURCES = ('estimate', 'raw')
#: Clocks of the watchdog's force age (parameter ``watchdog_clock``).
WATCHDOG_CLOCKS = ('stamps', 'wall')

_GAINS = ImpedanceGains()
_AXES_UNITS = {'kp': 'N/m', 'kd': 'N s/m', 'kf': 'N/N', 'inertia': 'kg'}


#: The settings field helper with the controller's defaults: read-only unless said otherwise,
#: no ``gfe`` option.
_param = functools.partial(setting, read_only=True, cli=False)


def _gain(name):
    return _param(getattr(_GAINS, name),
                  f'Impedance gain {name} for x, y, z [{_AXES_UNITS[name]}]', length=3)


@dataclass(frozen=True)
class ControllerConfig:
    """The ``impedance_controller`` node's parameters (names, units and defaults of the node).

    Times are in seconds here because they are ROS parameters; the state machine converts them
    to integer nanoseconds (:attr:`period_ns`, :attr:`watchdog_timeout_ns`). Refuses a value
    outside its range (edges with rclpy's tolerance, :data:`settings.RANGE_REL_TOL`) or
    choices, and gains that :class:`ImpedanceGains` refuses, with a :class:`ConfigError` that
    names the parameter and the value.
    """

    force_source: str = _param(
        'estimate', 'estimate = ft_sensor/wrench_filtered (the estimator), raw = '
        'ft_sensor/wrench low-passed in the node', choices=FORCE_SOURCES)
    raw_lowpass_hz: float = _param(5.0, 'Low-pass of the raw force (force_source raw) [Hz]',
                                   low=0.1, high=400.0)
    kp: tuple = _gain('kp')
    kd: tuple = _gain('kd')
    kf: tuple = _gain('kf')
    inertia: tuple = _gain('inertia')
    derivative_cutoff_hz: float = _param(_GAINS.derivative_cutoff_hz, 'Velocity filter [Hz]',
                                         low=0.1, high=400.0)
    dob_cutoff_hz: float = _param(_GAINS.dob_cutoff_hz, 'Disturbance observer bandwidth [Hz]',
                                  low=0.1, high=400.0)
    period: float = _param(_GAINS.period_s, 'Control period = robot state period [s]',
                           low=1e-4, high=0.1)
    actuator_limit_n: float = _param(_GAINS.actuator_limit_n,
                                     'Clamp on |actuator force| per axis [N]', low=0.1,
                                     high=5000.0)
    force_limit_n: float = _param(30.0, 'Largest pressing force: commands are clamped to it, '
                                  'a measured force above it retracts [N]', low=0.1,
                                  high=1000.0)
    watchdog_timeout: float = _param(0.015, 'Force information older than this -> retract '
                                     '[s]', low=0.001, high=10.0)
    watchdog_clock: str = _param(
        'stamps', 'Age of the force: stamps = robot state stamp - force stamp (one clock), '
        'wall = time since it arrived', choices=WATCHDOG_CLOCKS)
    max_input_age: float = _param(
        0.01, 'A control step whose force is older than this (watchdog_clock) is held: the '
        'carrier kept where it is, the path paused, no force feedback; a robot state more than '
        'this after the previous one (stamps) is late too [s]', low=0.001, high=10.0)
    late_window: float = _param(1.0, 'Window of the late-step check [s]', low=0.01, high=60.0)
    max_late_fraction: float = _param(
        0.25, 'More late (held or missed) control periods than this fraction of late_window '
        '-> retract', low=0.0, high=1.0)
    max_speed: float = _param(
        0.05, 'Largest speed of the position command: targets, paths and retracts are '
        'followed at most this fast [m/s]', low=1e-6, high=10.0)
    velocity_limit: float = _param(0.1, 'A carrier speed (any axis) above this in force '
                                   'control for velocity_limit_time -> retract [m/s]',
                                   low=1e-4, high=100.0)
    velocity_limit_time: float = _param(
        0.02, 'How long the speed must stay above velocity_limit: a touch-down or a burst of '
        'late states moves the filtered velocity for a few ms, a runaway for longer [s]',
        low=0.0, high=1.0)
    max_position_error: float = _param(
        0.02, 'A carrier farther than this (any axis) from its position command in force '
        'control -> retract [m]', low=1e-4, high=10.0)
    approach_gap: float = _param(
        0.0005, 'In force control with a force command > 0, the path waits while the carrier '
        'is more than this above its position command (z) and presses with less than half the '
        'command: a tool slowed on its way down (held steps on a busy PC) touches down where '
        'its stroke starts, not along it; 0 = the path never waits [m]', low=0.0, high=0.5)
    workspace_low: tuple = _param((-0.5, -0.5, -0.05), 'Position commands are clipped to '
                                  'workspace_low..workspace_high, x, y, z [m]', length=3)
    workspace_high: tuple = _param((0.5, 0.5, 0.5), 'Upper corner of the workspace, x, y, z '
                                   '[m]', length=3)
    hold_bandwidth: float = _param(
        6.0, 'Bandwidth of the delay-tolerant position law of waiting, retract and hold (PID '
        'on the nominal inertia with its weight fed forward, no disturbance observer) [rad/s]',
        low=0.5, high=100.0)
    retract_distance: float = _param(0.005, 'Retract target above the z at the trip [m]',
                                     low=0.0, high=0.5)
    feed_rate: float = _param(0.005, 'Speed along ~/path [m/s]', low=1e-6, high=1.0,
                              read_only=False)
    force_command: float = _param(0.0, 'Initial force command [N]', low=0.0, high=1000.0)
    diagnostics_period: float = _param(1.0, 'Period of /diagnostics [s]', low=0.05,
                                       high=60.0)

    def __post_init__(self):
        settings.validate(self)
        for lo, hi in zip(self.workspace_low, self.workspace_high):
            if not lo < hi:
                raise ConfigError(f'workspace_low={self.workspace_low!r} must be below '
                                  f'workspace_high={self.workspace_high!r} on every axis')
        self.gains()     # validates kp, kd, kf, inertia and the cutoffs against the period
        if self.force_source == 'raw':      # the node only builds this filter for raw force
            LowPassFilter(self.raw_lowpass_hz, 1.0 / self.period)

    def gains(self) -> ImpedanceGains:
        """The impedance law's gains (``period`` -> ``period_s``)."""
        return ImpedanceGains(kp=self.kp, kd=self.kd, kf=self.kf, inertia=self.inertia,
                              derivative_cutoff_hz=self.derivative_cutoff_hz,
                              dob_cutoff_hz=self.dob_cutoff_hz, period_s=self.period,
                              actuator_limit_n=self.actuator_limit_n)

    @property
    def period_ns(self) -> int:
        """The control period [ns]."""
        return int(round(self.period * 1e9))

    @property
    def watchdog_timeout_ns(self) -> int:
        """The watchdog's timeout [ns]."""
        return int(round(self.watchdog_timeout * 1e9))

    @property
    def max_input_age_ns(self) -> int:
        """The held-step bound [ns]."""
        return int(round(self.max_input_age * 1e9))

    @property
    def max_catch_up_periods(self) -> int:
        """Most control periods one robot state may catch up (``watchdog_timeout / period``,
        at least 1); a longer gap restarts the law's filters instead."""
        return max(1, int(self.watchdog_timeout / self.period))
