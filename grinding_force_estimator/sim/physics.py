"""MuJoCo model of a 3-axis grinding carrier with an unbalanced DC-motor spindle.

Mechanism (see docs/simulator.md): x, y, z slides (force actuators, driven by the impedance
controller) carry a rigid tool body with the wrist F/T site; under it a spindle on a
horizontal hinge (axis = world y) carries the grinding stone: a small eccentric mass
(unbalance, 1x vibration mostly in x and z) and a contact sphere of the stone's radius whose
centre is offset from the hinge by the radial runout. The stone touches the table plane
(z = 0) through a penalty contact computed by hand every sub-step, ``Fn = max(0, k pen + b
dpen/dt)`` with the loop stiffness k (stone + spindle + carrier compliance) applied through
``xfrc_applied`` (MuJoCo's own soft contacts couple the unbalance into the table through the
constraint solver's acceleration term, about 45 % of it, whatever solimp; see
docs/simulator.md). Coulomb
friction ``mu * Fn`` at the slip point is applied by hand once per millisecond through
``xfrc_applied`` (design notes, pitfall 1), and loads the permanent-magnet DC motor
``torque = T_stall * u - (T_stall / omega_free) * omega``. Under load the spindle slows, and so
does the 1x vibration frequency in the wrist force: that is the effect the estimator uses, made
by mechanics, not painted on the signal. A feed (ploughing) force ``c_feed * Fn`` opposes XY
motion of the tool over the part.

Published sign convention (both sensors): a frame rotated 180 deg about world x (x along world
x, y along world -y, z along world -z, i.e. z points into the part), reporting the wrench pushed
toward the part: at the wrist the wrench the carrier applies to the tool about the wrist site;
at the worktable the wrench the tool applies to the table about the table sensor origin
(``table_sensor_depth_m`` under the surface). A pressing force is +force.z on both. The wrist is
tared in air (tool weight and mean motor reaction removed) by :meth:`GrindingSim.tare`.
"""

import math
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

from grinding_force_estimator.errors import ConfigError, InputError, SimulationError

GRAVITY = 9.81          # [m/s^2]
_FLIP = np.array([1.0, -1.0, -1.0])   # world -> published sensor frame (180 deg about x)


@dataclass(frozen=True)
class GrinderParams:
    """Every physical parameter of the simulated grinder (SI units unless stated).

    Randomisable per trial (see :func:`randomise_params`): ``mu``, ``winding_temp_rise_c``,
    ``winding_heating_c_per_s``, ``supply_level``, ``supply_ripple``, ``unbalance_scale``,
    ``runout_m``; ``grain_noise_rms`` is a per-millisecond random process whose seed is the
    simulator seed.
    """

    timestep_s: float = 0.25e-3         # MuJoCo sub-step [s]; 1 ms / timestep_s integer, <=0.5 ms
    # carrier masses: the x slide moves everything, y moves y+z+tool, z moves z+tool [kg]
    mass_x_slide_kg: float = 0.18
    mass_y_slide_kg: float = 0.60
    mass_z_slide_kg: float = 0.57
    mass_tool_kg: float = 0.20          # motor housing + wrist flange (below the wrist site)
    slide_damping_ns_per_m: float = 2.0   # viscous guide friction per slide [N s/m]
    spindle_drop_m: float = 0.05        # hinge axis below the wrist site [m]
    # stone / spindle
    stone_mass_kg: float = 0.03
    stone_radius_m: float = 0.015
    spindle_inertia_kgm2: float = 7.0e-6   # rotor + stone about the spindle axis [kg m^2]
    eccentricity_m: float = 8.5e-6      # unbalance (ISO 1940 ~G16): ~1 N at 315 Hz
    unbalance_scale: float = 1.0        # wear factor on eccentricity [-]
    runout_m: float = 2.0e-6            # radial runout of the stone surface [m]
    bearing_damping_nms: float = 6.0e-7   # viscous bearing + air drag [N m s/rad]
    # DC motor
    stall_torque_nm: float = 0.085      # at nominal supply and winding temperature [N m]
    free_speed_hz: float = 320.0        # no-load speed at nominal supply [Hz]
    supply_level: float = 1.0           # supply voltage / nominal [-]
    supply_ripple: float = 0.0          # relative ripple amplitude on the supply [-]
    supply_ripple_hz: float = 100.0     # ripple frequency (rectified 50 Hz mains) [Hz]
    winding_temp_rise_c: float = 0.0    # winding temperature above nominal at t=0 [degC]
    winding_heating_c_per_s: float = 0.0   # winding heating during the trial [degC/s]
    winding_tempco_per_c: float = 0.004   # copper resistance +0.4 %/degC [1/degC]
    # contact
    contact_stiffness_n_per_m: float = 5.0e4   # penalty (loop) stiffness [N/m]
    contact_damping_ns_per_m: float = 20.0     # penalty damping [N s/m]
    mu: float = 0.5                     # grinding friction coefficient [-]
    grain_noise_rms: float = 0.15       # relative rms of the grain noise on mu [-]
    grain_noise_tau_s: float = 0.02     # correlation time of the grain noise [s]
    feed_force_ratio: float = 0.3       # ploughing force / Fn opposing XY feed [-]
    feed_velocity_eps_m_per_s: float = 1.0e-3   # regularisation of the feed direction [m/s]
    slip_velocity_eps_m_per_s: float = 0.01     # regularisation of the slip direction [m/s]
    table_sensor_depth_m: float = 0.02  # reference sensor origin below the table surface [m]
    start_height_m: float = 1.0e-3      # initial gap between stone and table [m]

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f'GrinderParams.{f.name} must be a finite number, got {v!r}')
        nonneg = ('runout_m', 'bearing_damping_nms', 'supply_ripple', 'winding_temp_rise_c',
                  'winding_heating_c_per_s', 'grain_noise_rms', 'feed_force_ratio',
                  'slide_damping_ns_per_m', 'contact_damping_ns_per_m', 'mu',
                  'eccentricity_m', 'unbalance_scale', 'table_sensor_depth_m',
                  'winding_tempco_per_c', 'start_height_m')
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in nonneg:
                if v < 0:
                    raise ConfigError(f'GrinderParams.{f.name} must be >= 0, got {v!r}')
            elif v <= 0:
                raise ConfigError(f'GrinderParams.{f.name} must be > 0, got {v!r}')
        if self.timestep_s > 0.5e-3:
            raise ConfigError(f'GrinderParams.timestep_s={self.timestep_s!r} must be <= 0.5 ms '
                              '(vibration amplitude converges only at 0.5 ms or below)')
        n = 1e-3 / self.timestep_s
        if abs(n - round(n)) > 1e-6:
            raise ConfigError(f'GrinderParams.timestep_s={self.timestep_s!r} must divide 1 ms')
        if self.supply_ripple >= 0.5:
            raise ConfigError(f'GrinderParams.supply_ripple={self.supply_ripple!r} must be < 0.5')
        if self.mu > 2:
            raise ConfigError(f'GrinderParams.mu={self.mu!r} must be <= 2')

    def to_dict(self):
        return asdict(self)


#: Ranges of the per-trial randomisation (uniform): name -> (low, high).
#: Per-trial ranges. Friction: one grinding session (one stone on one material, as in each of
#: the paper's experiments) varies by about +-8 % around its mean (dressing state, coolant,
#: temperature) on top of the fast grain noise; across stones and materials mu spans 0.3-0.6.
#: The frequency encodes mu * F, so a model is valid for the session (material) it was trained
#: on: simulate other sessions with the dataset setting ``mu_range`` (``gfe simulate
#: --mu-range 0.3,0.6``) and re-calibrate (``gfe train --labels tared-sensor``).
SESSION_MU_RANGE = (0.42, 0.50)
RANDOM_RANGES = {
    'mu': SESSION_MU_RANGE,
    'winding_temp_rise_c': (0.0, 10.0),
    'winding_heating_c_per_s': (0.0, 0.5),
    'supply_level': (0.985, 1.015),
    'supply_ripple': (0.0, 0.01),
    'unbalance_scale': (0.8, 1.3),
    'runout_m': (1.0e-6, 5.0e-6),
}


def randomise_params(params: GrinderParams, rng: np.random.Generator,
                     mu_range=None) -> GrinderParams:
    """Draw the per-trial parameters of :data:`RANDOM_RANGES` uniformly (others unchanged).

    ``mu_range``: (low, high) friction range replacing the session default
    :data:`SESSION_MU_RANGE`.
    """
    ranges = dict(RANDOM_RANGES)
    if mu_range is not None:
        lo, hi = (float(v) for v in mu_range)
        if not 0.0 < lo <= hi <= 1.5:
            raise ConfigError(f'mu_range={tuple(mu_range)!r}: expected 0 < low <= high <= 1.5')
        ranges['mu'] = (lo, hi)
    return replace(params, **{k: float(rng.uniform(lo, hi)) for k, (lo, hi) in ranges.items()})


def _cross(a, b):
    """Cross product of two 3-tuples (numpy's np.cross is ~20 us per call)."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def build_mjcf(p: GrinderParams) -> str:
    """Return the MJCF XML of the grinder for parameters ``p``."""
    r = p.stone_radius_m
    z0 = p.spindle_drop_m + r            # carriage z at which the stone touches z = 0
    j = p.spindle_inertia_kgm2
    ecc = p.eccentricity_m * p.unbalance_scale
    d = p.slide_damping_ns_per_m
    return f'''<mujoco model="grinder">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="{p.timestep_s!r}" gravity="0 0 {-GRAVITY}" integrator="implicitfast"/>
  <default>
    <geom contype="0" conaffinity="0" condim="1"/>
  </default>
  <worldbody>
    <geom name="table" type="plane" size="0.3 0.3 0.01"/>
    <body name="x_slide" pos="0 0 {z0!r}">
      <joint name="x" type="slide" axis="1 0 0" damping="{d!r}"/>
      <inertial pos="0 0 0" mass="{p.mass_x_slide_kg!r}" diaginertia="1e-3 1e-3 1e-3"/>
      <body name="y_slide">
        <joint name="y" type="slide" axis="0 1 0" damping="{d!r}"/>
        <inertial pos="0 0 0" mass="{p.mass_y_slide_kg!r}" diaginertia="1e-3 1e-3 1e-3"/>
        <body name="z_slide">
          <joint name="z" type="slide" axis="0 0 1" damping="{d!r}"/>
          <inertial pos="0 0 0" mass="{p.mass_z_slide_kg!r}" diaginertia="1e-3 1e-3 1e-3"/>
          <body name="tool">
            <inertial pos="0 0 {-0.5 * p.spindle_drop_m!r}" mass="{p.mass_tool_kg!r}"
                      diaginertia="2e-4 2e-4 1e-4"/>
            <site name="wrist" pos="0 0 0"/>
            <body name="spindle" pos="0 0 {-p.spindle_drop_m!r}">
              <joint name="spin" type="hinge" axis="0 1 0" damping="{p.bearing_damping_nms!r}"/>
              <inertial pos="{ecc!r} 0 0" mass="{p.stone_mass_kg!r}"
                        diaginertia="{0.5 * j!r} {j!r} {0.5 * j!r}"/>
              <geom name="stone" type="cylinder" size="{r!r} 0.004" pos="{p.runout_m!r} 0 0"
                    zaxis="0 1 0"/>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="ax" joint="x"/>
    <motor name="ay" joint="y"/>
    <motor name="az" joint="z"/>
    <general name="spindle" joint="spin" gainprm="{p.stall_torque_nm!r}" biastype="affine"
             biasprm="0 0 0"/>
  </actuator>
  <sensor>
    <force name="wrist_force" site="wrist"/>
    <torque name="wrist_torque" site="wrist"/>
  </sensor>
</mujoco>
'''


@dataclass
class SimSample:
    """One 1 ms sample of the simulator (all wrenches in the published sensor frame).

    stamp_ns: simulated time [ns]; wrist (6,): measured wrist wrench [N, Nm] (sensor errors if a
    sensor model is given), pressing = +force.z; wrist_true (6,): the tared wrist wrench without
    sensor errors; reference (6,): worktable reference wrench [N, Nm], pressing = +force.z;
    position (3,): tool tip position [m] (x, y of the spindle; z of the stone's lowest point
    without runout, table surface at z = 0); velocity (3,) [m/s]; spindle_hz: spindle rotation
    frequency [Hz]; contact_force: true normal contact force [N] (1 ms mean); tool_xy (2,):
    contact point in the table plane [m]; wrist_raw (6,): the physical, untared wrist wrench
    [N, Nm] (tool weight and motor reaction included) that a sensor model is fed with.
    """

    stamp_ns: int
    wrist: np.ndarray
    wrist_true: np.ndarray
    reference: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    spindle_hz: float
    contact_force: float
    tool_xy: np.ndarray
    wrist_raw: np.ndarray = None


class GrindingSim:
    """The grinder, advanced 1 ms per :meth:`step` with sub-steps of ``params.timestep_s``."""

    def __init__(self, params: GrinderParams = GrinderParams(), seed: int = 0, sensor=None):
        import mujoco
        if not isinstance(params, GrinderParams):
            raise ConfigError(f'params must be a GrinderParams, got {type(params).__name__}')
        self._mj = mujoco
        self.params = params
        self.sensor = sensor
        self.rng = np.random.default_rng(seed)
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(params))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._nsub = int(round(1e-3 / params.timestep_s))
        self._omega_free = 2.0 * math.pi * params.free_speed_hz
        self._jspin = m.joint('spin').qposadr[0]
        self._vspin = m.joint('spin').dofadr[0]
        self._b_spindle = m.body('spindle').id
        self._b_tool = m.body('tool').id
        self._s_force = m.sensor('wrist_force').adr[0]
        self._site_wrist = m.site('wrist').id
        self._a_spin = m.actuator('spindle').id
        self._z0 = params.spindle_drop_m + params.stone_radius_m
        self.stamp_ns = 0
        self._grain = 0.0
        self._grain_a = math.exp(-1e-3 / params.grain_noise_tau_s)
        self._contact_prev = 0.0
        self.motor_enabled = True
        self._hand = False
        self.hand_force = np.zeros(3)     # external force on the tool [N] world (hysteresis)
        # start: stone start_height_m above the table, spindle at its steady no-load speed
        self.data.qpos[m.joint('z').qposadr[0]] = params.start_height_m
        self.data.qvel[self._vspin] = self.no_load_speed_hz() * 2.0 * math.pi
        self._set_motor(0.0)
        mujoco.mj_forward(m, self.data)
        # tare state: physical wrist wrench of the tool at rest in air (weight only) until tare()
        w = (params.mass_tool_kg + params.stone_mass_kg) * GRAVITY
        self._zero = np.array([0.0, 0.0, -w, 0.0, 0.0, 0.0])
        self._ring = np.zeros((128, 6))
        self._ring_n = 0

    def hold_force(self):
        """Actuator force [N] (3,) that holds the carrier and tool against gravity."""
        p = self.params
        return np.array([0.0, 0.0, (p.mass_z_slide_kg + p.mass_tool_kg + p.stone_mass_kg)
                         * GRAVITY])

    # ------------------------------------------------------------------ motor
    def no_load_speed_hz(self):
        """Steady no-load spindle speed with bearing drag at t = 0 [Hz]."""
        p = self.params
        ts = self._stall_torque(0.0)
        w = ts * p.supply_level / (ts / self._omega_free + p.bearing_damping_nms)
        return w / (2.0 * math.pi)

    def _stall_torque(self, t):
        p = self.params
        dtemp = p.winding_temp_rise_c + p.winding_heating_c_per_s * t
        return p.stall_torque_nm / (1.0 + p.winding_tempco_per_c * dtemp)

    def _set_motor(self, t):
        p = self.params
        ts = self._stall_torque(t)
        m = self.model
        m.actuator_gainprm[self._a_spin, 0] = ts
        m.actuator_biasprm[self._a_spin, 2] = -ts / self._omega_free
        u = p.supply_level * (1.0 + p.supply_ripple
                              * math.sin(2.0 * math.pi * p.supply_ripple_hz * t))
        self.data.ctrl[self._a_spin] = u if self.motor_enabled else 0.0
        if not self.motor_enabled:
            m.actuator_biasprm[self._a_spin, 2] = 0.0

    # ------------------------------------------------------------------ state
    def tare(self, physical_wrench=None) -> None:
        """Zero the wrist: ``wrist_true`` becomes the physical wrench minus ``physical_wrench``
        (6,) [N, Nm] (default: the mean physical wrench of the last 128 ms, which averages the
        unbalance vibration out), and the sensor model (if any) is tared with the same wrench.
        """
        if physical_wrench is None:
            if self._ring_n < 16:
                raise SimulationError(f'tare() needs >= 16 samples of history, got '
                                      f'{self._ring_n}')
            n = min(self._ring_n, len(self._ring))
            physical_wrench = self._ring[:n].mean(axis=0)
        w = np.asarray(physical_wrench, dtype=float)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise InputError(f'physical_wrench must be finite with shape (6,), got {w!r}')
        self._zero = w.copy()
        if self.sensor is not None:
            self.sensor.tare(w.copy())

    def set_hand_force(self, force) -> None:
        """Apply an external 'hand' force [N] (3,) in world axes to the tool body (hysteresis
        scenario); it acts until changed. A push that presses the tool into the sensor like a
        contact is +z world."""
        f = np.asarray(force, dtype=float)
        if f.shape != (3,) or not np.all(np.isfinite(f)):
            raise InputError(f'hand force must be finite with shape (3,), got {f!r}')
        self.hand_force = f.copy()
        self._hand = bool(np.any(f))

    def step(self, actuator_force) -> SimSample:
        """Apply ``actuator_force`` [N] (3,) to the x, y, z slides for 1 ms; return the sample."""
        mujoco = self._mj
        u = np.asarray(actuator_force, dtype=float)
        if u.shape != (3,) or not math.isfinite(u[0] + u[1] + u[2]) \
                or not np.isfinite(u).all():
            raise InputError(f'actuator_force must be finite with shape (3,), got {u!r}')
        m, d, p = self.model, self.data, self.params
        t = self.stamp_ns * 1e-9
        d.ctrl[0:3] = u
        self._set_motor(t)
        # friction + feed force from the previous millisecond's normal force (pitfall 1)
        self._grain = (self._grain_a * self._grain + math.sqrt(1.0 - self._grain_a ** 2)
                       * p.grain_noise_rms * self.rng.standard_normal())
        fn = self._contact_prev
        q, qv = d.qpos, d.qvel
        px, py = float(q[0]), float(q[1])
        vx, vy = float(qv[0]), float(qv[1])
        f_fric = (0.0, 0.0, 0.0)
        f_feed = (0.0, 0.0, 0.0)
        xfrc = d.xfrc_applied
        xfrc[:] = 0.0
        if fn > 0.0:
            mu = max(0.0, p.mu * (1.0 + self._grain))
            omega = float(qv[self._vspin])
            ax = d.xpos[self._b_spindle]
            # slip velocity of the stone surface at the contact point pc = (px, py, 0):
            # v = v_carrier + (0, omega, 0) x (pc - axis)
            rz = -float(ax[2])
            sx, sy = vx + omega * rz, vy
            eps = p.slip_velocity_eps_m_per_s
            k = -mu * fn / math.sqrt(sx * sx + sy * sy + eps * eps)
            f_fric = (k * sx, k * sy, 0.0)
            e2 = p.feed_velocity_eps_m_per_s
            k = -p.feed_force_ratio * fn / math.sqrt(vx * vx + vy * vy + e2 * e2)
            f_feed = (k * vx, k * vy, 0.0)
            for body, f in ((self._b_spindle, f_fric), (self._b_tool, f_feed)):
                c = d.xipos[body]
                r = (px - c[0], py - c[1], -c[2])
                xfrc[body] = (f[0], f[1], f[2]) + _cross(r, f)
        if self._hand:
            xfrc[self._b_tool, 0:3] += self.hand_force
        acc = np.zeros(6)
        touch = 0.0
        sf = self._s_force
        k_c, b_c, ro = p.contact_stiffness_n_per_m, p.contact_damping_ns_per_m, p.runout_m
        sp = self._b_spindle
        base = xfrc[sp].copy()
        js, vs = self._jspin, self._vspin
        for _ in range(self._nsub):
            # penalty normal force at the stone's lowest point (runout: centre offset ro)
            th = q[js]
            w = qv[vs]
            pen = ro * math.sin(th) - q[2]
            if pen > 0.0:
                fz = k_c * pen + b_c * (ro * math.cos(th) * w - qv[2])
                fz = fz if fz > 0.0 else 0.0
            else:
                fz = 0.0
            if fz > 0.0 or touch > 0.0:
                c = d.xipos[sp]
                rx, ry, rz = q[0] - c[0], q[1] - c[1], -c[2]
                xfrc[sp] = base + (0.0, 0.0, fz, ry * fz, -rx * fz, 0.0)
            mujoco.mj_step(m, d)
            acc += d.sensordata[sf:sf + 6]
            touch += fz
        acc /= self._nsub
        fn = touch / self._nsub
        self._contact_prev = fn
        if not math.isfinite(float(d.qvel.sum()) + float(acc.sum())) or \
                abs(d.qpos[2]) > 0.5:
            raise SimulationError(f'simulation unstable at t={t:.3f} s: '
                                  f'qpos={d.qpos.tolist()!r}')
        self.stamp_ns += 1_000_000
        # wrist: MuJoCo's force/torque sensor gives the wrench the parent (carrier) applies to
        # the tool, in the site frame (world-aligned here). Publish it in the flipped frame.
        physical = np.concatenate([_FLIP * acc[0:3], _FLIP * acc[3:6]])
        self._ring[self._ring_n % len(self._ring)] = physical
        self._ring_n += 1
        wrist_true = physical - self._zero
        if self.sensor is not None:
            wrist = np.asarray(self.sensor.measure(physical, self.stamp_ns), dtype=float)
        else:
            wrist = wrist_true.copy()
        # reference: wrench the tool applies to the table about the table sensor origin
        f_table = (-f_fric[0] - f_feed[0], -f_fric[1] - f_feed[1], -fn)
        pos = np.array([d.qpos[0], d.qpos[1], d.qpos[2]])
        arm = (pos[0], pos[1], p.table_sensor_depth_m)
        tau = _cross(arm, f_table)
        reference = np.array([f_table[0], -f_table[1], -f_table[2],
                              tau[0], -tau[1], -tau[2]])
        pc = pos[0:2].copy()
        return SimSample(stamp_ns=self.stamp_ns, wrist=wrist, wrist_true=wrist_true,
                         reference=reference, position=pos, velocity=d.qvel[0:3].copy(),
                         spindle_hz=float(d.qvel[self._vspin] / (2.0 * math.pi)),
                         contact_force=float(fn), tool_xy=pc[0:2].copy(),
                         wrist_raw=physical)
