"""Scripted 1 kHz trials: :class:`GrindingSim` driven by :class:`ImpedanceController`.

Kinds (``TrialSpec.kind``):

* ``'hold'``: tare in air (``tare_s``), approach (position command ``approach_target_m`` below
  the table, force command 0), detect contact (true contact force > ``contact_threshold_n``;
  the contact point is the tool z at that instant), then ramp over ``ramp_s`` to the z command
  ``contact_z + z_command_mm`` (z up: +1 mm = 1 mm *above* the contact point = 1.5 N less) and
  the force command ``force_command_n``; hold until ``duration_s``. Optional XY motion
  (``xy_m``, Data4): a linear move of the command starting ``xy_delay_s`` after contact,
  lasting ``xy_duration_s``.
* ``'force_step'``: like hold with z command 0, the force command alternates between
  ``force_step_n[0]`` and ``force_step_n[1]`` every ``step_period_s`` after the settle time
  (for measuring the estimator's lag; the frequency itself needs ~0.6 s to settle: physics).
* ``'hysteresis'``: the paper's hand-push test in air, spindle off: ``pushes`` alternating
  pushes of ``push_peak_n`` on the tool (+ presses like a contact, - pulls), the controller
  holds position; the residual is the measured wrist force.z after each release (mean of the
  last 0.3 s of the rest) times the push's sign.

Controller force feedback: by default (``control_force='true'``) the controller sees the true
contact force low-passed at ``force_filter_hz``, i.e. a clean reference-sensor signal. That
keeps the true force law ``F = F_cmd + 1.5 N/mm (contact_z - p_cmd_z)`` identical across
Data1-Data4, so that the only difference between datasets is the wrist sensor's error, as in
the paper (Data2's offset was added in software after recording; a controller fed by a 2 N
offset wrist sensor would press 2 N less and lift off at +2 mm). ``control_force='wrist'``
feeds the low-passed measured wrist force.z instead, like a robot without a reference sensor.

The wrist sensor model is applied after the physics in one vectorised pass
(``FTSensorModel.measure_series`` is bit-identical to per-sample calls), split at the tare
instant, unless ``control_force='wrist'`` needs it per sample.
"""

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from grinding_force_estimator.control import ImpedanceController, ImpedanceGains
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim, randomise_params

#: Default force command [N]: with 1.5 N/mm the z commands -2..+2 mm give 6.5..0.5 N true
#: force, above the ~0.25 N lift-off preload and (with the 0.085 Nm motor) above 80 Hz for
#: mu up to 0.6.
DEFAULT_FORCE_N = 3.5
KINDS = ('hold', 'force_step', 'hysteresis')
MS = 1_000_000


@dataclass(frozen=True)
class TrialSpec:
    """Everything that defines one trial; deterministic given ``seed``.

    Lengths [m], forces [N], times [s]; ``z_command_mm`` [mm] relative to the contact point, z up
    (negative = into the part = more force). ``sensor``: a ``sim.sensor.SensorParams`` or None
    (ideal wrist sensor). ``randomise``: draw the per-trial grinder parameters
    (``physics.RANDOM_RANGES``); otherwise ``grinder`` is used as is.
    """

    kind: str = 'hold'
    dataset: str = 'data1'
    split: str = 'train'
    index: int = 0
    seed: int = 0
    z_command_mm: float = 0.0
    force_command_n: float = DEFAULT_FORCE_N
    duration_s: float = 8.0
    xy_m: tuple = (0.0, 0.0)
    mu_range: tuple = None      # per-trial friction range; None: physics.SESSION_MU_RANGE
    xy_delay_s: float = 1.0
    xy_duration_s: float = 4.0
    sensor: object = None
    randomise: bool = True
    grinder: GrinderParams = field(default_factory=GrinderParams)
    gains: ImpedanceGains = field(default_factory=ImpedanceGains)
    control_force: str = 'true'
    force_filter_hz: float = 30.0
    tare_s: float = 0.2
    approach_target_m: float = -1.5e-3
    contact_threshold_n: float = 0.2
    ramp_s: float = 0.3
    settle_s: float = 1.0
    force_step_n: tuple = (1.5, 4.0)
    step_period_s: float = 2.0
    pushes: int = 9
    push_peak_n: float = 100.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ConfigError(f'TrialSpec.kind={self.kind!r}: expected one of {KINDS}')
        if self.control_force not in ('true', 'wrist'):
            raise ConfigError(f"TrialSpec.control_force={self.control_force!r}: expected "
                              "'true' or 'wrist'")
        for name in ('z_command_mm', 'force_command_n', 'duration_s', 'force_filter_hz',
                     'tare_s', 'approach_target_m', 'contact_threshold_n', 'ramp_s',
                     'settle_s', 'step_period_s', 'push_peak_n', 'xy_delay_s',
                     'xy_duration_s'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ConfigError(f'TrialSpec.{name} must be a finite number, got {v!r}')
        if not 0.5 <= self.duration_s <= 3600:
            raise ConfigError(f'TrialSpec.duration_s={self.duration_s!r} must be in [0.5, 3600]')
        if self.force_command_n < 0:
            raise ConfigError(f'TrialSpec.force_command_n={self.force_command_n!r} must be >= 0')
        if abs(self.z_command_mm) > 10:
            raise ConfigError(f'TrialSpec.z_command_mm={self.z_command_mm!r} must be within '
                              '+-10 mm')
        xy = tuple(float(v) for v in self.xy_m)
        if len(xy) != 2 or not all(math.isfinite(v) and abs(v) <= 0.2 for v in xy):
            raise ConfigError(f'TrialSpec.xy_m={self.xy_m!r} must be 2 finite values within '
                              '+-0.2 m')
        object.__setattr__(self, 'xy_m', xy)
        if self.xy_duration_s <= 0:
            raise ConfigError(f'TrialSpec.xy_duration_s={self.xy_duration_s!r} must be > 0')
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) \
                or self.seed < 0:
            raise ConfigError(f'TrialSpec.seed={self.seed!r} must be an int >= 0')
        if not isinstance(self.pushes, int) or self.pushes < 1:
            raise ConfigError(f'TrialSpec.pushes={self.pushes!r} must be an int >= 1')
        lo_hi = tuple(float(v) for v in self.force_step_n)
        if len(lo_hi) != 2 or min(lo_hi) < 0:
            raise ConfigError(f'TrialSpec.force_step_n={self.force_step_n!r} must be two '
                              'forces >= 0')
        object.__setattr__(self, 'force_step_n', lo_hi)


@dataclass
class TrialResult:
    """Arrays of one trial (n samples at 1 kHz) and its metadata (JSON-serialisable dict).

    stamps_ns int64 (n,) [ns]; wrist, wrist_true, reference (n, 6) [N, Nm] in the published
    frame (pressing = +force.z); position (n, 3) [m]; spindle_hz (n,) [Hz]; contact_force (n,)
    [N]; force_command (n,) [N]; z_command (n,) [m] (absolute position command z).
    """

    stamps_ns: np.ndarray
    wrist: np.ndarray
    wrist_true: np.ndarray
    reference: np.ndarray
    position: np.ndarray
    spindle_hz: np.ndarray
    contact_force: np.ndarray
    force_command: np.ndarray
    z_command: np.ndarray
    metadata: dict

    def contact_slice(self):
        """Index slice of ``metadata['contact_phase_ns']`` (the range to train/evaluate on)."""
        a, b = self.metadata['contact_phase_ns']
        return slice(int(np.searchsorted(self.stamps_ns, a)),
                     int(np.searchsorted(self.stamps_ns, b, side='right')))

    def series(self):
        """Topic -> ``bags.WrenchSeries`` for :func:`bags.write_bag`."""
        from grinding_force_estimator import bags
        return {bags.TOPIC_WRIST: bags.WrenchSeries(self.stamps_ns, self.wrist,
                                                    bags.FRAME_WRIST),
                bags.TOPIC_REFERENCE: bags.WrenchSeries(self.stamps_ns, self.reference,
                                                        bags.FRAME_REFERENCE)}


def _jsonable(d):
    out = {}
    for k, v in d.items():
        if isinstance(v, tuple):
            v = list(v)
        out[k] = v
    return out


def run_trial(spec: TrialSpec, progress=None) -> TrialResult:
    """Simulate one trial; ``progress(done_s, total_s)`` is called about once per sim second."""
    from grinding_force_estimator.sim.sensor import FTSensorModel

    if not isinstance(spec, TrialSpec):
        raise ConfigError(f'spec must be a TrialSpec, got {type(spec).__name__}')
    ss = np.random.SeedSequence(int(spec.seed))
    s_params, s_sim, s_sensor = ss.spawn(3)
    grinder = spec.grinder
    hyst = spec.kind == 'hysteresis'
    if hyst and grinder.start_height_m < 0.02:
        # the hand pushes move the held tool by ~+-5 mm: keep it clear of the table
        grinder = dataclasses.replace(grinder, start_height_m=0.03)
    if spec.randomise:
        grinder = randomise_params(grinder, np.random.default_rng(s_params), spec.mu_range)
    sensor = None
    if spec.sensor is not None:
        sensor = FTSensorModel(spec.sensor, seed=int(s_sensor.generate_state(1)[0]))
    per_sample_sensor = spec.control_force == 'wrist' and sensor is not None
    sim = GrindingSim(grinder, seed=int(s_sim.generate_state(1)[0]),
                      sensor=sensor if per_sample_sensor else None)
    ctrl = ImpedanceController(spec.gains)
    n = int(round(spec.duration_s * 1000))
    u = sim.hold_force()
    p0 = sim.step(u).position           # start at rest, the weight held (no free fall)
    ctrl.reset(p0, u)
    if hyst:
        sim.motor_enabled = False
        sim.data.qvel[sim._vspin] = 0.0
        profile, signs, windows = _push_profile(spec, n)
    stamps = np.empty(n, dtype=np.int64)
    wrist = np.empty((n, 6))
    raw = np.empty((n, 6))
    wrist_true = np.empty((n, 6))
    reference = np.empty((n, 6))
    position = np.empty((n, 3))
    spindle = np.empty(n)
    contact = np.empty(n)
    fcmd_log = np.empty(n)
    zcmd_log = np.empty(n)
    a_f = math.exp(-2.0 * math.pi * spec.force_filter_hz * 1e-3)
    f_lp = 0.0
    start = p0.copy()
    p_cmd = start.copy()
    f_cmd = 0.0
    tare_k = int(round(spec.tare_s * 1000))
    contact_k = None
    contact_z = None
    ramp_from = None
    xy = np.array(spec.xy_m)
    s = None
    for k in range(n):
        t = k * 1e-3
        if k == tare_k:
            sim.tare()
        if hyst:
            sim.set_hand_force(np.array([0.0, 0.0, profile[k]]))
        elif k >= tare_k:
            if contact_k is None:
                p_cmd = np.array([start[0], start[1], spec.approach_target_m])
                f_cmd = 0.0
                if s is not None and s.contact_force > spec.contact_threshold_n:
                    contact_k = k
                    contact_z = float(s.position[2])
                    ramp_from = (contact_z, 0.0)
            if contact_k is not None:
                tc = (k - contact_k) * 1e-3
                r = min(1.0, tc / spec.ramp_s)
                z_target = contact_z + spec.z_command_mm * 1e-3
                f_target = spec.force_command_n
                if spec.kind == 'force_step' and tc >= spec.settle_s:
                    phase = int((tc - spec.settle_s) // spec.step_period_s)
                    f_target = spec.force_step_n[phase % 2]
                elif spec.kind == 'force_step':
                    f_target = spec.force_step_n[0]
                p_cmd = np.array([start[0], start[1],
                                  ramp_from[0] + r * (z_target - ramp_from[0])])
                f_cmd = f_target if r >= 1.0 else r * f_target
                if np.any(xy) and tc >= spec.xy_delay_s:
                    q = min(1.0, (tc - spec.xy_delay_s) / spec.xy_duration_s)
                    p_cmd[0:2] = start[0:2] + q * xy
        s = sim.step(u)
        if per_sample_sensor:
            f_meas = s.wrist[2]
        else:
            f_meas = s.contact_force
        f_lp = a_f * f_lp + (1.0 - a_f) * f_meas
        u = ctrl.update(s.position, f_lp, p_cmd, f_cmd)
        stamps[k] = s.stamp_ns
        wrist[k] = s.wrist
        raw[k] = s.wrist_raw
        wrist_true[k] = s.wrist_true
        reference[k] = s.reference
        position[k] = s.position
        spindle[k] = s.spindle_hz
        contact[k] = s.contact_force
        fcmd_log[k] = f_cmd
        zcmd_log[k] = p_cmd[2]
        if progress is not None and k % 1000 == 999:
            progress((k + 1) * 1e-3, n * 1e-3)
    if sensor is not None and not per_sample_sensor:
        # the tare happened before step tare_k, i.e. after samples [0, tare_k)
        first = sensor.measure_series(raw[:tare_k], stamps[:tare_k])
        sensor.tare(sim._zero)
        wrist = np.concatenate([first, sensor.measure_series(raw[tare_k:], stamps[tare_k:])])
    end_ns = int(stamps[-1])
    meta = {
        'kind': spec.kind, 'dataset': spec.dataset, 'split': spec.split,
        'trial_index': int(spec.index), 'seed': int(spec.seed),
        'z_command_mm': float(spec.z_command_mm), 'force_command_n': float(spec.force_command_n),
        'duration_s': float(spec.duration_s), 'xy_m': list(spec.xy_m),
        'offset_n': float(getattr(spec.sensor, 'offset_n', 0.0)),
        'drift_rate_n_per_s': float(getattr(spec.sensor, 'drift_rate_n_per_s', 0.0)),
        'tare_weight_n': float(getattr(spec.sensor, 'tare_weight_n', 0.0)),
        'tare_ns': int(stamps[tare_k - 1]) if tare_k > 0 else 0,
        'control_force': spec.control_force, 'randomise': bool(spec.randomise),
        'grinder': _jsonable(grinder.to_dict()),
        'sensor': (_jsonable(dataclasses.asdict(spec.sensor)) if spec.sensor is not None
                   else None),
        'sample_period_ns': MS,
    }
    if sensor is not None:
        meta['sensor_draws'] = {'hysteresis_scale': float(sensor.hysteresis_scale),
                                'gain': [float(g) for g in sensor.gain],
                                'warmup_amplitude_n': float(sensor.warmup_amplitude_n)}
    if hyst:
        res = [float(sg * (wrist[a:b, 2] - wrist_true[a:b, 2]).mean())
               for sg, (a, b) in zip(signs, windows)]
        meta['hysteresis_residuals_n'] = res
        meta['push_peak_n'] = float(spec.push_peak_n)
        meta['contact_start_ns'] = None
        meta['contact_phase_ns'] = [int(stamps[0]), end_ns]
    else:
        if contact_k is None:
            from grinding_force_estimator.errors import SimulationError
            raise SimulationError(f'trial seed={spec.seed}: no contact within '
                                  f'duration_s={spec.duration_s}')
        c_ns = int(stamps[contact_k])
        meta['contact_start_ns'] = c_ns
        meta['contact_z_m'] = contact_z
        begin = min(c_ns + int(round(spec.settle_s * 1e9)), end_ns)
        meta['contact_phase_ns'] = [begin, end_ns]
        if spec.kind == 'force_step':
            meta['force_step_n'] = list(spec.force_step_n)
            meta['step_period_s'] = float(spec.step_period_s)
            meta['first_step_ns'] = begin
    return TrialResult(stamps_ns=stamps, wrist=wrist, wrist_true=wrist_true,
                       reference=reference, position=position, spindle_hz=spindle,
                       contact_force=contact, force_command=fcmd_log, z_command=zcmd_log,
                       metadata=meta)


def _push_profile(spec, n):
    """Hand force z [N] (n,) of the hysteresis test: 0.6 s rest, then per push a 0.4 s cosine
    ramp to +-peak, 0.1 s hold, ramp down, 0.6 s rest; also the push signs and the index
    windows (last 0.3 s of each rest) the residuals are measured over."""
    rest, ramp, hold = 600, 400, 100
    r = 0.5 - 0.5 * np.cos(np.pi * np.arange(ramp) / ramp)
    prof = np.zeros(n)
    k = int(round(spec.tare_s * 1000)) + rest
    signs, windows = [], []
    for i in range(spec.pushes):
        sign = 1.0 if i % 2 == 0 else -1.0
        push = sign * spec.push_peak_n * np.concatenate([r, np.ones(hold), r[::-1]])
        if k + push.size + rest > n:
            raise ConfigError(f'TrialSpec.duration_s={spec.duration_s!r} too short for '
                              f'{spec.pushes} pushes (needs {hysteresis_duration_s(spec):.1f} s)')
        prof[k:k + push.size] = push
        k += push.size + rest
        windows.append((k - 300, k))
        signs.append(sign)
    return prof, signs, windows


def hysteresis_duration_s(spec_or_pushes=9, tare_s=0.2):
    """Trial length [s] the hysteresis test needs for ``pushes`` pushes."""
    if isinstance(spec_or_pushes, TrialSpec):
        pushes, tare_s = spec_or_pushes.pushes, spec_or_pushes.tare_s
    else:
        pushes = int(spec_or_pushes)
    return tare_s + 0.6 + pushes * (0.9 + 0.6) + 0.05
