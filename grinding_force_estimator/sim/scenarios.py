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
* ``'profile'``: one or more contacts per trial (``contacts``: one force profile per contact,
  piecewise-linear knots ``((t_s, force_n), ...)`` in time since that contact's detection).
  Per contact: approach (as 'hold'), detect the contact, ramp over ``ramp_s`` into the profile
  (z command ``contact_z + z_command_mm``, force command the profile), follow it to its last
  knot, then retract: the force command ramps to 0 and the z command to ``retract_m`` above
  the contact point over ``ramp_s``, and the tool stays in the air for ``air_s`` before the
  next approach. Random force levels, steps and slow sweeps within a contact (the
  calibration protocol of ``docs/calibration.md``) and several contacts per bag at known
  contact times are both this kind; :func:`step_profile` builds the knots of steps/sweeps and
  :func:`profile_duration_s` the trial length a schedule needs.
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

from grinding_force_estimator.control import ImpedanceGains
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim, randomise_params
from grinding_force_estimator.sim.episode import Episode
from grinding_force_estimator.io import topics

#: Default force command [N]: with 1.5 N/mm the z commands -2..+2 mm give 6.5..0.5 N true
#: force, above the ~0.25 N lift-off preload and (with the 0.085 Nm motor) above 80 Hz for
#: mu up to 0.6.
DEFAULT_FORCE_N = 3.5
KINDS = ('hold', 'force_step', 'hysteresis', 'profile')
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
    #: kind 'profile': one force profile per contact, knots ((t_s, force_n), ...) [s, N]
    contacts: tuple = ()
    air_s: float = 1.0          #: kind 'profile': time in the air after each retract [s]
    retract_m: float = 1.0e-3   #: kind 'profile': retract height above the contact point [m]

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
        for name in ('air_s', 'retract_m'):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise ConfigError(f'TrialSpec.{name} must be a finite number >= 0, got {v!r}')
        if not 0.0 <= self.retract_m <= 0.05:
            raise ConfigError(f'TrialSpec.retract_m={self.retract_m!r} must be in [0, 0.05] m')
        object.__setattr__(self, 'contacts', _check_contacts(self.contacts, self.kind))


def _check_contacts(contacts, kind):
    """Validated ``contacts``: a tuple of profiles, each a tuple of (t_s, force_n) float pairs
    with strictly increasing times >= 0 and forces in [0, 50] N."""
    if kind != 'profile':
        if contacts:
            raise ConfigError(f"TrialSpec.contacts applies to kind 'profile', not {kind!r}")
        return ()
    try:
        out = tuple(tuple((float(t), float(f)) for t, f in prof) for prof in contacts)
    except (TypeError, ValueError):
        raise ConfigError(f'TrialSpec.contacts={contacts!r}: expected one sequence of '
                          '(t_s, force_n) knots per contact') from None
    if not out:
        raise ConfigError("TrialSpec.contacts is empty: kind 'profile' needs at least one "
                          'contact')
    for i, prof in enumerate(out):
        if not prof:
            raise ConfigError(f'TrialSpec.contacts[{i}] has no knots')
        ts = [t for t, _ in prof]
        fs = [f for _, f in prof]
        if not all(math.isfinite(v) for v in ts + fs):
            raise ConfigError(f'TrialSpec.contacts[{i}]={prof!r}: knots must be finite')
        if ts[0] < 0 or any(b <= a for a, b in zip(ts, ts[1:])):
            raise ConfigError(f'TrialSpec.contacts[{i}]: knot times {ts!r} must be >= 0 and '
                              'strictly increasing')
        if ts[-1] <= 0:
            raise ConfigError(f'TrialSpec.contacts[{i}]: the last knot time must be > 0, got '
                              f'{ts[-1]!r}')
        if min(fs) < 0 or max(fs) > 50:
            raise ConfigError(f'TrialSpec.contacts[{i}]: forces {fs!r} must be in [0, 50] N')
    return out


def step_profile(levels_n, hold_s, transition_s=0.001):
    """Knots ((t_s, force_n), ...) of a force profile that holds each of ``levels_n`` [N] for
    ``hold_s`` [s] and moves linearly to the next over ``transition_s`` [s] (1 ms: a step; a
    few seconds: a slow sweep). Starts at t = 0 (the contact's detection)."""
    levels = [float(v) for v in levels_n]
    if not levels:
        raise ConfigError('step_profile: levels_n is empty')
    if not (hold_s > 0 and math.isfinite(hold_s)) or not (transition_s > 0
                                                          and math.isfinite(transition_s)):
        raise ConfigError(f'step_profile: hold_s={hold_s!r} and transition_s={transition_s!r} '
                          'must be finite and > 0')
    knots, t = [], 0.0
    for i, f in enumerate(levels):
        if i:
            t += transition_s
        knots.append((round(t, 6), f))
        t += hold_s
        knots.append((round(t, 6), f))
    return tuple(knots)


#: Time allowed for each approach (from the start or from ``retract_m`` above the contact
#: point to the detection) in :func:`profile_duration_s` [s].
APPROACH_ALLOWANCE_S = 1.2


def profile_duration_s(contacts, tare_s=0.2, ramp_s=0.3, air_s=1.0):
    """Trial length [s] a 'profile' schedule needs: tare, then per contact an approach
    (:data:`APPROACH_ALLOWANCE_S`), its profile, the retract (``ramp_s``) and ``air_s``."""
    contacts = _check_contacts(contacts, 'profile')
    return round(tare_s + sum(APPROACH_ALLOWANCE_S + prof[-1][0] + ramp_s + air_s
                              for prof in contacts), 3)


class _ContactSchedule:
    """Commands of a 'profile' trial, one call per millisecond (see the module docstring).

    Phases per contact: 'approach' -> 'contact' (touch-down ramp, then the profile) ->
    'retract' (force to 0, z to ``retract_m`` above the contact point over ``ramp_s``, then
    ``air_s`` in the air) -> next contact, and 'done' after the last.
    """

    def __init__(self, spec, start):
        self.spec = spec
        self.start = start
        self.phase = 'approach'
        self.index = 0
        self.contacts = []      # per contact: dict of sample indices
        self._cur = None
        self.p_cmd = np.array([start[0], start[1], spec.approach_target_m])
        self.f_cmd = 0.0

    def command(self, k, s):
        """(p_cmd (3,), f_cmd) for step ``k``; ``s``: the previous sample (None at first)."""
        spec = self.spec
        if self.phase == 'approach':
            if self._cur is None:
                self._cur = {'approach_k': k}
            self.p_cmd = np.array([self.start[0], self.start[1], spec.approach_target_m])
            self.f_cmd = 0.0
            if s is not None and s.contact_force > spec.contact_threshold_n:
                self._cur.update(detected_k=k, contact_z=float(s.position[2]))
                self.phase = 'contact'
        if self.phase == 'contact':
            cur = self._cur
            prof = spec.contacts[self.index]
            tc = (k - cur['detected_k']) * 1e-3
            if tc < prof[-1][0]:
                r = min(1.0, tc / spec.ramp_s)
                f_target = float(np.interp(tc, [t for t, _ in prof], [f for _, f in prof]))
                z0 = cur['contact_z']
                z_target = z0 + spec.z_command_mm * 1e-3
                self.p_cmd = np.array([self.start[0], self.start[1], z0 + r * (z_target - z0)])
                self.f_cmd = f_target if r >= 1.0 else r * f_target
            else:
                cur.update(retract_k=k, f_from=self.f_cmd, z_from=float(self.p_cmd[2]))
                self.phase = 'retract'
        if self.phase == 'retract':
            cur = self._cur
            tr = (k - cur['retract_k']) * 1e-3
            q = min(1.0, tr / spec.ramp_s) if spec.ramp_s > 0 else 1.0
            z_up = cur['contact_z'] + spec.retract_m
            self.p_cmd = np.array([self.start[0], self.start[1],
                                   cur['z_from'] + q * (z_up - cur['z_from'])])
            self.f_cmd = (1.0 - q) * cur['f_from']
            if tr >= spec.ramp_s + spec.air_s:
                self.contacts.append(cur)
                self._cur = None
                self.index += 1
                self.phase = 'approach' if self.index < len(spec.contacts) else 'done'
                if self.phase == 'approach':
                    return self.command(k, None)
        return self.p_cmd, self.f_cmd

    def finish(self, stamps, contact, settle_s):
        """Per-contact metadata after the run; raises SimulationError when a contact was not
        reached or its profile did not end within the trial."""
        from grinding_force_estimator.errors import SimulationError
        spec = self.spec
        done = list(self.contacts)
        if self._cur is not None and 'retract_k' in self._cur:
            done.append(self._cur)      # the last air pause may be cut short by the end
        if len(done) < len(spec.contacts):
            need = profile_duration_s(spec.contacts, spec.tare_s, spec.ramp_s, spec.air_s)
            raise SimulationError(
                f'trial seed={spec.seed}: {len(done)} of {len(spec.contacts)} contacts '
                f'completed within duration_s={spec.duration_s}; the schedule needs about '
                f'{need:g} s (profile_duration_s)')
        n = stamps.size
        out = []
        for i, c in enumerate(done):
            lo = c['approach_k']
            hi = done[i + 1]['approach_k'] if i + 1 < len(done) else n
            touching = np.flatnonzero(contact[lo:hi] > 0.0)
            det_ns = int(stamps[c['detected_k']])
            ret_ns = int(stamps[c['retract_k']])
            out.append({
                'start_ns': int(stamps[lo + touching[0]]),
                'end_ns': int(stamps[lo + touching[-1]]),
                'detected_ns': det_ns, 'retract_ns': ret_ns,
                'contact_z_m': c['contact_z'],
                'phase_ns': [min(det_ns + int(round(settle_s * 1e9)), ret_ns), ret_ns],
                'profile': [list(kn) for kn in spec.contacts[i]]})
        return out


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
        from grinding_force_estimator.io import bags
        return {topics.WRIST: bags.WrenchSeries(self.stamps_ns, self.wrist,
                                                    topics.FRAME_WRIST),
                topics.REFERENCE: bags.WrenchSeries(self.stamps_ns, self.reference,
                                                        topics.FRAME_REFERENCE)}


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
    n = int(round(spec.duration_s * 1000))
    tare_k = int(round(spec.tare_s * 1000))
    ep = Episode(sim, spec.gains, tare_step=tare_k, what=f'trial {spec.dataset}')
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

    def feedback(sample):  # the force fed back: the wrist's or the contact force, low-passed
        nonlocal f_lp
        f_lp = a_f * f_lp + (1.0 - a_f) * (sample.wrist[2] if per_sample_sensor
                                            else sample.contact_force)
        return f_lp

    start = ep.start.copy()
    p_cmd = start.copy()
    f_cmd = 0.0
    contact_k = None
    contact_z = None
    ramp_from = None
    xy = np.array(spec.xy_m)
    s = None
    sched = _ContactSchedule(spec, start) if spec.kind == 'profile' else None
    for k in range(n):
        if hyst:
            sim.set_hand_force(np.array([0.0, 0.0, profile[k]]))
        elif sched is not None:
            if k >= tare_k:
                p_cmd, f_cmd = sched.command(k, s)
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
        s = ep.step(p_cmd, f_cmd, feedback)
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
    elif sched is not None:
        contacts = sched.finish(stamps, contact, spec.settle_s)
        meta['contacts'] = contacts
        meta['air_s'] = float(spec.air_s)
        meta['retract_m'] = float(spec.retract_m)
        meta['contact_start_ns'] = contacts[0]['detected_ns']
        meta['contact_z_m'] = contacts[0]['contact_z_m']
        # one range for training/evaluation: from the first contact's settled start to the
        # last contact's retract (with several contacts it includes the air between them,
        # labelled with the reference force, ~0 N there); per contact see meta['contacts']
        meta['contact_phase_ns'] = [contacts[0]['phase_ns'][0], contacts[-1]['phase_ns'][1]]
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
