"""Impedance control with a disturbance observer (DOB) for the grinding carrier, 1 ms.

Pure numpy, no rclpy: the simulator's scenarios, the ROS ``impedance_controller`` node (through
:class:`~grinding_force_estimator.control.safety.SafetyController`) and the closed-loop demo all
use :class:`ImpedanceController`.

Control law per axis i of the x, y, z slides (z up, SI units, ``T = period_s``)::

    v_f   = LPF_d((p - p_prev) / T), per axis                                  [m/s]
    f_imp = Kp (p_cmd - p) - Kd v_f + Kf (F - F_cmd)                           [N]
    u     = f_imp - d_hat      (clamped to +-actuator_limit_n)                    [N]

``F`` is the measured pressing force (positive = the tool presses on the part), ``F_cmd`` the
force command; Kf is non-zero on z only. The DOB estimates every force the nominal plant
``M_n dv/dt = u + d`` does not explain (contact force, gravity, friction, unbalance at low
frequency) with a first-order low-pass of bandwidth ``dob_cutoff_hz``, in the usual
pseudo-derivative form ``d_hat = M_n g v - LPF_g(u + M_n g v)``, and cancels it.

The two first-order low-passes: ``LPF_d`` (cutoff ``derivative_cutoff_hz``) is the package's one
:class:`~estimator.filters.LowPassFilter`, one per axis, seeded with zero velocity
(the carrier starts at rest). ``LPF_g`` is the same filter (pole ``exp(-g T)``, ``g = 2 pi
dob_cutoff_hz``) written as the update ``y += (1 - exp(-g T)) (x - y)`` on the (3,) vector: it
stays as it is, because ``a y + (1 - a) x`` rounds differently and would change the commands
(bit for bit) that the simulator's datasets and the reproduction were made with. Inside the DOB
bandwidth the carrier therefore behaves like the target impedance ``M_d a = f_imp`` with
``M_d = M_n = inertia``. Statically ``Kp (p_cmd - p) + Kf (F - F_cmd) = 0``: on z with
Kp/Kf = 150/0.1 = 1500 N/m one millimetre of position command is 1.5 N of force,
``F = F_cmd + 1.5 N/mm * (contact_z - p_cmd_z)``: a command 1 mm *below* the contact point
gives F_cmd + 1.5 N.

The paper's gains are 6-axis (x, y, z, rx, ry, rz); the carrier here has no rotation, so only
x, y, z are used. The unused rotational gains of the paper are Kp (1500, 1500, 1500) Nm/rad,
Kd (80, 80, 80) Nms/rad, Kf 0, inertia (0.18, 0.16, 0.04) kg m^2.
"""

import math
from dataclasses import dataclass

import numpy as np

from grinding_force_estimator import settings
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.settings import setting


#: The control period [s]: one robot state and one command per F/T sample (1 kHz).
CONTROL_PERIOD_S = 0.001


@dataclass(frozen=True)
class ImpedanceGains:
    """Impedance/DOB gains for the x, y, z slides (the paper's values).

    The DOB bandwidth (30 Hz) is above the contact loop's ~18 Hz, so contact and friction are
    rejected, and well below the 80-320 Hz unbalance vibration, which must stay in the F/T
    signal. The actuator limit (200 N) is above the hysteresis test's ~100 N hand pushes plus
    the tool weight, far above grinding forces of a few N.
    """

    kp: tuple = setting((700.0, 700.0, 150.0), 'Stiffness Kp for x, y, z [N/m]', low=0.0,
                        length=3)
    kd: tuple = setting((70.0, 70.0, 120.0), 'Damping Kd for x, y, z [N s/m]', low=0.0,
                        length=3)
    kf: tuple = setting((0.0, 0.0, 0.1), 'Force-feedback gain Kf for x, y, z [N/N] (z only '
                        'in the paper)', low=0.0, length=3)
    inertia: tuple = setting((1.58, 1.40, 0.80), 'Target and nominal mass M_d = M_n for x, y, '
                             'z [kg]', low=1e-6, length=3)
    derivative_cutoff_hz: float = setting(10.0, 'Cut-off of the filtered position derivative '
                                          '[Hz]', low=1e-3)
    dob_cutoff_hz: float = setting(30.0, 'Disturbance-observer bandwidth [Hz]', low=1e-3)
    period_s: float = setting(CONTROL_PERIOD_S, 'Control period [s]', low=1e-6)
    actuator_limit_n: float = setting(200.0, 'Clamp on |actuator force| per axis [N]',
                                      low=1e-3)

    def __post_init__(self):
        settings.validate(self)
        nyquist = 0.5 / self.period_s
        for name in ('derivative_cutoff_hz', 'dob_cutoff_hz'):
            if getattr(self, name) >= nyquist:
                raise ConfigError(f'ImpedanceGains.{name}={getattr(self, name)!r} must be below '
                                  f'the Nyquist frequency {nyquist:g} Hz of period_s='
                                  f'{self.period_s!r}')
        if self.kf[2] == 0.0:
            raise ConfigError(f'ImpedanceGains.kf={self.kf!r}: the z force gain kf[2] must be '
                              '> 0 (the force law divides Kp by Kf)')

    @property
    def newton_per_metre_z(self):
        """Static force law slope Kp_z / Kf_z [N/m] (1500 N/m = 1.5 N/mm by default)."""
        return self.kp[2] / self.kf[2]


#: The static force law of the default gains on z [N/mm]: a z command 1 mm above the contact
#: point presses 1.5 N less (Kp_z / Kf_z; the paper's datasets' force levels).
N_PER_MM = ImpedanceGains().newton_per_metre_z / 1000.0


class ImpedanceController:
    """Discrete impedance controller + DOB for the x, y, z slides, one call per period."""

    def __init__(self, gains: ImpedanceGains = ImpedanceGains()):
        if not isinstance(gains, ImpedanceGains):
            raise ConfigError(f'gains must be an ImpedanceGains, got {type(gains).__name__}')
        self.gains = gains
        t = gains.period_s
        self._kp = np.array(gains.kp)
        self._kd = np.array(gains.kd)
        self._kf = np.array(gains.kf)
        self._m = np.array(gains.inertia)
        self._lpf_v = [LowPassFilter(gains.derivative_cutoff_hz, 1.0 / t) for _ in range(3)]
        self._g = 2.0 * math.pi * gains.dob_cutoff_hz
        self._a_dob = 1.0 - math.exp(-self._g * t)
        self.reset(np.zeros(3))

    def reset(self, position, actuator_force=None) -> None:
        """Forget the history and start at ``position`` [m] (3,) at rest.

        ``actuator_force`` [N] (3,), optional: the force currently holding the carrier (e.g. its
        weight on z); seeds the DOB so that the first command continues it without a jump.
        """
        p = self._vec('position', position)
        u0 = np.zeros(3) if actuator_force is None else self._vec('actuator_force',
                                                                  actuator_force)
        self._p_prev = p.copy()
        for f in self._lpf_v:       # at rest: the velocity filter starts from 0 m/s
            f.reset()
            f.update(0.0)
        self._u_prev = u0.copy()
        self._lpf = u0.copy()           # LPF(u + M g v) at rest
        self.d_hat = -u0                # last disturbance estimate [N] (3,)
        self.velocity = np.zeros(3)     # last filtered velocity [m/s] (3,)

    @staticmethod
    def _vec(name, value):
        a = np.array(value, dtype=float)    # a copy: callers may mutate their arrays
        if a.shape != (3,):
            raise InputError(f'{name} must have shape (3,), got {a.shape}')
        if not np.all(np.isfinite(a)):
            raise InputError(f'{name} must be finite, got {a.tolist()!r}')
        return a

    def update(self, position, force_z, position_command, force_command_z,
               periods=1, applied=None) -> np.ndarray:
        """One control update.

        position: carrier position [m] (3,); force_z: measured pressing force [N] (positive =
        pressing); position_command [m] (3,); force_command_z [N]; periods: control periods
        since the last update (int >= 1; > 1 when robot states were missed). Returns the
        actuator force [N] (3,) for the x, y, z slides, finite and clamped to
        +-actuator_limit_n.

        An update over ``n = periods`` periods takes the last command as applied during all of
        them (the robot holds its last command): the velocity is the mean one, ``(p - p_prev)
        / (n T)``, and both low-passes advance by ``n T`` for that held input (coefficient
        ``1 - exp(-w n T)``). So the DOB integrates the commands that were applied, never
        ``n`` hypothetical ones: no wind-up across missed states. ``n = 1`` is the law above,
        bit for bit.

        ``applied`` [N] (3,), optional: the actuator force the robot reports it applied over
        the last period (a drive that did not apply a late command, its own hold did); the DOB
        then integrates that instead of this controller's last command, so that it does not
        wind up against a drive that ignored it (the pile-up of the commands ignored during a
        hold, applied at once when the drive takes commands again, slammed the tool into the
        part). None, or not three finite numbers: the last command (the in-process loops).
        """
        if isinstance(periods, bool) or not isinstance(periods, (int, np.integer)) \
                or periods < 1:
            raise InputError(f'periods must be an integer >= 1, got {periods!r}')
        p = self._vec('position', position)
        pc = self._vec('position_command', position_command)
        f = float(force_z)
        fc = float(force_command_z)
        if not math.isfinite(f):
            raise InputError(f'force_z must be finite, got {force_z!r}')
        if not math.isfinite(fc):
            raise InputError(f'force_command_z must be finite, got {force_command_z!r}')
        t = self.gains.period_s
        lv = self._lpf_v
        if periods == 1:
            v_raw = (p - self._p_prev) / t
            v_f = np.array([lv[0].update(v_raw[0]), lv[1].update(v_raw[1]),
                            lv[2].update(v_raw[2])])
            a_dob = self._a_dob
        else:
            v_raw = (p - self._p_prev) / (periods * t)
            for lp, x in zip(lv, v_raw):    # held input for n periods: y += (1 - a^n)(x - y)
                lp.y = lp.y + (1.0 - lp.a ** periods) * (x - lp.y)
            v_f = np.array([lv[0].y, lv[1].y, lv[2].y])
            a_dob = 1.0 - math.exp(-self._g * t * periods)
        self._p_prev = p
        # disturbance observer: d_hat = M g v - LPF(u_prev + M g v)
        mgv = self._m * self._g * v_raw
        u_in = self._u_prev
        if applied is not None and len(applied) == 3 and all(math.isfinite(x) for x in applied):
            u_in = np.array(applied, dtype=float)
        self._lpf += a_dob * (u_in + mgv - self._lpf)
        self.d_hat = mgv - self._lpf
        f_err = np.array([0.0, 0.0, f - fc])
        f_imp = self._kp * (pc - p) - self._kd * v_f + self._kf * f_err
        u = f_imp - self.d_hat
        lim = self.gains.actuator_limit_n
        u = np.clip(u, -lim, lim)
        if not np.all(np.isfinite(u)):    # cannot happen with finite inputs; never emit NaN
            u = np.zeros(3)
        self._u_prev = u
        self.velocity = v_f
        return u.copy()


#: Gravitational acceleration [m/s^2] of the hold law's weight feed-forward (z up).
GRAVITY = 9.81
#: The hold law's integral force per axis is kept within +-this [N]: it only has to take up
#: the weight's error and the guides' friction, a few N, not wind up in a contact.
HOLD_INTEGRAL_LIMIT_N = 5.0


class HoldLaw:
    """A position hold that tolerates loop delay: PID + feed-forward, no disturbance observer.

    Per axis i (``T = period_s``, ``M`` = ``gains.inertia``, ``w`` = ``bandwidth_rad_s``)::

        v_f = LPF_d((p - p_prev) / T)                      (the impedance law's filter)
        I  += Ki (p_cmd - p) T,  |I| <= HOLD_INTEGRAL_LIMIT_N
        u   = u_ff + Kp (p_cmd - p) - Kd v_f + I          (clamped to +-actuator_limit_n)

    with the gains that place the closed loop of the nominal mass at ``(s + w)^2 (s + w/4)``:
    ``Kd = M (2 w + w/4)``, ``Kp = M (w^2 + w^2/2)``, ``Ki = M w^3 / 4``. ``u_ff`` [N] (3,) is
    set by :meth:`reset`: by default the nominal weight ``(0, 0, M_z g)``.

    Why: the impedance law cancels every disturbance with a 30 Hz observer and damps with
    ``Kd_z = 120 N s/m`` (a loop crossover near ``Kd/M = 150 rad/s``): a few ms of loop delay
    take its phase margin (measured: unstable from about 8 ms of delay, also in air). This law
    crosses over near ``2.25 w``; at the default ``w = 6 rad/s`` it stays stable up to about
    60 ms of constant delay, at the price of a soft hold (43 N/m on z), which is all that
    waiting, retracting and holding need. The robot side's own hold (the simulator's drive,
    no delay) runs it at a high bandwidth.
    """

    def __init__(self, gains: ImpedanceGains = ImpedanceGains(), bandwidth_rad_s=6.0):
        if not isinstance(gains, ImpedanceGains):
            raise ConfigError(f'gains must be an ImpedanceGains, got {type(gains).__name__}')
        w = bandwidth_rad_s
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not math.isfinite(w) \
                or w <= 0:
            raise ConfigError(f'bandwidth_rad_s must be a finite number > 0, got {w!r}')
        m = np.array(gains.inertia)
        self.gains = gains
        self.bandwidth_rad_s = float(w)
        self.kd = m * 2.25 * w
        self.kp = m * 1.5 * w * w
        self.ki = m * 0.25 * w ** 3
        self.weight = np.array([0.0, 0.0, m[2] * GRAVITY])
        self._lpf_v = [LowPassFilter(gains.derivative_cutoff_hz, 1.0 / gains.period_s)
                       for _ in range(3)]
        self.reset(np.zeros(3))

    def reset(self, position, feed_forward=None) -> None:
        """Start at ``position`` [m] (3,) at rest, integral 0, with the feed-forward force
        ``feed_forward`` [N] (3,) (default: the nominal weight on z)."""
        p = ImpedanceController._vec('position', position)
        self.u_ff = self.weight.copy() if feed_forward is None else \
            ImpedanceController._vec('feed_forward', feed_forward)
        self._p_prev = p
        for f in self._lpf_v:
            f.reset()
            f.update(0.0)
        self.integral = np.zeros(3)     # [N] (3,)
        self.velocity = np.zeros(3)     # last filtered velocity [m/s] (3,)

    def update(self, position, position_command, periods=1) -> np.ndarray:
        """One update: ``position``, ``position_command`` [m] (3,); ``periods`` control periods
        since the last update (int >= 1: the last command was held that long). Returns the
        actuator force [N] (3,), finite, clamped to +-actuator_limit_n."""
        if isinstance(periods, bool) or not isinstance(periods, (int, np.integer)) \
                or periods < 1:
            raise InputError(f'periods must be an integer >= 1, got {periods!r}')
        p = ImpedanceController._vec('position', position)
        pc = ImpedanceController._vec('position_command', position_command)
        dt = self.gains.period_s * periods
        v_raw = (p - self._p_prev) / dt
        self._p_prev = p
        v = np.empty(3)
        for i, (lp, x) in enumerate(zip(self._lpf_v, v_raw)):
            lp.y = lp.y + (1.0 - lp.a ** periods) * (x - lp.y)
            v[i] = lp.y
        e = pc - p
        lim = HOLD_INTEGRAL_LIMIT_N
        self.integral = np.clip(self.integral + self.ki * e * dt, -lim, lim)
        u = self.u_ff + self.kp * e - self.kd * v + self.integral
        f = self.gains.actuator_limit_n
        u = np.clip(u, -f, f)
        if not np.all(np.isfinite(u)):
            u = np.zeros(3)
        self.velocity = v
        return u
