"""ControllerConfig: every parameter of the ``impedance_controller`` node, once (pure Python).

Each field carries its ROS parameter's default, its range or choices, its description and its
read-only flag in ``dataclasses.field(metadata=...)``; the node declares its parameters from
these fields (:func:`parameter_specs`) and builds the config from the values it got, and
``config/impedance_controller.yaml`` is checked against them in the tests. The gains' defaults
are :class:`~grinding_force_estimator.control.impedance.ImpedanceGains`' (one place).

Not here: ``thread_priority``, which every node declares through the shared
``nodes._common.declare_thread_priority``.
"""

import math
from dataclasses import dataclass, field, fields
from typing import NamedTuple

from grinding_force_estimator.control.impedance import ImpedanceGains
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.filters import LowPassFilter

#: Where the force feedback comes from (parameter ``force_source``).
FORCE_SOURCES = ('estimate', 'raw')
#: Clocks of the watchdog's force age (parameter ``watchdog_clock``).
WATCHDOG_CLOCKS = ('stamps', 'wall')

_GAINS = ImpedanceGains()
_AXES_UNITS = {'kp': 'N/m', 'kd': 'N s/m', 'kf': 'N/N', 'inertia': 'kg'}


#: rclpy accepts a value this close (relative) to a range's edge; so does the config.
RANGE_REL_TOL = 1e-6


def _in_range(value, lo, hi):
    return lo <= value <= hi or math.isclose(value, lo, rel_tol=RANGE_REL_TOL) \
        or math.isclose(value, hi, rel_tol=RANGE_REL_TOL)


def _param(default, description, float_range=None, choices=None, read_only=True):
    return field(default=default, metadata={
        'description': description, 'float_range': float_range, 'choices': choices,
        'read_only': read_only})


def _gain(name):
    return _param(getattr(_GAINS, name),
                  f'Impedance gain {name} for x, y, z [{_AXES_UNITS[name]}]')


@dataclass(frozen=True)
class ControllerConfig:
    """The ``impedance_controller`` node's parameters (names, units and defaults of the node).

    Times are in seconds here because they are ROS parameters; the state machine converts them
    to integer nanoseconds (:attr:`period_ns`, :attr:`watchdog_timeout_ns`). Refuses a value
    outside its range (edges with rclpy's tolerance, :data:`RANGE_REL_TOL`) or choices, and
    gains that :class:`ImpedanceGains` refuses, with a :class:`ConfigError` that names the
    parameter and the value.
    """

    force_source: str = _param(
        'estimate', 'estimate = ft_sensor/wrench_filtered (the estimator), raw = '
        'ft_sensor/wrench low-passed in the node', choices=FORCE_SOURCES)
    raw_lowpass_hz: float = _param(5.0, 'Low-pass of the raw force (force_source raw) [Hz]',
                                   float_range=(0.1, 400.0))
    kp: tuple = _gain('kp')
    kd: tuple = _gain('kd')
    kf: tuple = _gain('kf')
    inertia: tuple = _gain('inertia')
    derivative_cutoff_hz: float = _param(_GAINS.derivative_cutoff_hz, 'Velocity filter [Hz]',
                                         float_range=(0.1, 400.0))
    dob_cutoff_hz: float = _param(_GAINS.dob_cutoff_hz, 'Disturbance observer bandwidth [Hz]',
                                  float_range=(0.1, 400.0))
    period: float = _param(_GAINS.period_s, 'Control period = robot state period [s]',
                           float_range=(1e-4, 0.1))
    actuator_limit_n: float = _param(_GAINS.force_limit_n,
                                     'Clamp on |actuator force| per axis [N]',
                                     float_range=(0.1, 5000.0))
    force_limit_n: float = _param(30.0, 'Largest pressing force: commands are clamped to it, '
                                  'a measured force above it retracts [N]',
                                  float_range=(0.1, 1000.0))
    watchdog_timeout: float = _param(0.015, 'Force information older than this -> retract '
                                     '[s]', float_range=(0.001, 10.0))
    watchdog_clock: str = _param(
        'stamps', 'Age of the force: stamps = robot state stamp - force stamp (one clock), '
        'wall = time since it arrived', choices=WATCHDOG_CLOCKS)
    retract_distance: float = _param(0.005, 'Retract target above the z at the trip [m]',
                                     float_range=(0.0, 0.5))
    feed_rate: float = _param(0.005, 'Speed along ~/path [m/s]', float_range=(1e-6, 1.0),
                              read_only=False)
    force_command: float = _param(0.0, 'Initial force command [N]', float_range=(0.0, 1000.0))
    diagnostics_period: float = _param(1.0, 'Period of /diagnostics [s]',
                                       float_range=(0.05, 60.0))

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            meta = f.metadata
            if meta['choices'] is not None:
                if value not in meta['choices']:
                    raise ConfigError(f'{f.name}={value!r}: expected one of {meta["choices"]}')
            elif meta['float_range'] is not None:
                lo, hi = meta['float_range']
                if isinstance(value, bool) or not isinstance(value, (int, float)) \
                        or not math.isfinite(value) or not _in_range(value, lo, hi):
                    raise ConfigError(f'{f.name}={value!r}: must be a finite number in '
                                      f'[{lo:g}, {hi:g}]')
                object.__setattr__(self, f.name, float(value))
        gains = self.gains()     # validates kp, kd, kf, inertia and the cutoffs against period
        for name in _AXES_UNITS:
            object.__setattr__(self, name, getattr(gains, name))
        if self.force_source == 'raw':      # the node only builds this filter for raw force
            LowPassFilter(self.raw_lowpass_hz, 1.0 / self.period)

    def gains(self) -> ImpedanceGains:
        """The impedance law's gains (``period`` -> ``period_s``, ``actuator_limit_n`` ->
        ``force_limit_n``)."""
        return ImpedanceGains(kp=self.kp, kd=self.kd, kf=self.kf, inertia=self.inertia,
                              derivative_cutoff_hz=self.derivative_cutoff_hz,
                              dob_cutoff_hz=self.dob_cutoff_hz, period_s=self.period,
                              force_limit_n=self.actuator_limit_n)

    @property
    def period_ns(self) -> int:
        """The control period [ns]."""
        return int(round(self.period * 1e9))

    @property
    def watchdog_timeout_ns(self) -> int:
        """The watchdog's timeout [ns]."""
        return int(round(self.watchdog_timeout * 1e9))

    @property
    def max_catch_up_periods(self) -> int:
        """Most control periods one robot state may catch up (``watchdog_timeout / period``,
        at least 1); a longer gap restarts the law's filters instead."""
        return max(1, int(self.watchdog_timeout / self.period))


class ParameterSpec(NamedTuple):
    """One ROS parameter as the node declares it (``default`` a list for a tuple field)."""

    name: str
    default: object
    description: str
    read_only: bool
    float_range: tuple
    choices: tuple


def parameter_specs(config_type=ControllerConfig):
    """The ROS parameters of ``config_type``'s fields, in field order."""
    out = []
    for f in fields(config_type):
        default = list(f.default) if isinstance(f.default, tuple) else f.default
        m = f.metadata
        out.append(ParameterSpec(f.name, default, m['description'], m['read_only'],
                                 m['float_range'], m['choices']))
    return out
