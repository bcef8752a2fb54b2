"""GrindingSim + scenarios: the frequency-force effect from mechanics, force law, sensor
effects on the wrist only, XY friction, hysteresis, determinism, validation."""

import numpy as np
import pytest

from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.sim.physics import GrinderParams, GrindingSim, randomise_params
from grinding_force_estimator.sim.scenarios import TrialSpec, hysteresis_duration_s, run_trial
from grinding_force_estimator.sim.sensor import SensorParams


def dominant_hz(x):
    """Frequency [Hz] of the largest FFT peak of a 1 kHz signal (mean removed, Hann)."""
    x = np.asarray(x) - np.mean(x)
    spec = np.abs(np.fft.rfft(x * np.hanning(x.size)))
    spec[:10] = 0.0                      # ignore the slow drift below 10 Hz
    return float(np.fft.rfftfreq(x.size, 1e-3)[np.argmax(spec)])


@pytest.fixture(scope='module')
def force_sweep():
    out = {}
    for f in (1.0, 2.0, 3.0, 4.0):
        r = run_trial(TrialSpec(force_command_n=f, duration_s=3.0, randomise=False, seed=5,
                                sensor=SensorParams(randomise=False)))
        out[f] = r
    return out


def test_wrist_frequency_falls_monotonically_with_force(force_sweep):
    freqs = []
    for f, r in force_sweep.items():
        sl = r.contact_slice()
        hz = dominant_hz(r.wrist[sl, 2])     # measured wrist force.z, with sensor errors
        assert 80.0 <= hz <= 320.0
        # the vibration is the spindle's 1x rotation: mechanics, not a painted tone
        assert hz == pytest.approx(np.mean(r.spindle_hz[sl]), abs=4.0)
        freqs.append(hz)
    assert all(b < a - 15.0 for a, b in zip(freqs, freqs[1:])), freqs
    slope = np.polyfit([r.reference[r.contact_slice(), 2].mean()
                        for r in force_sweep.values()], freqs, 1)[0]
    assert -35.0 < slope < -22.0          # about -28 Hz/N at mu 0.5


@pytest.mark.parametrize('z_mm', [-2.0, 0.0, 2.0])
def test_reference_follows_force_law(z_mm):
    r = run_trial(TrialSpec(z_command_mm=z_mm, duration_s=2.5, randomise=False, seed=2))
    sl = r.contact_slice()
    expect = 3.5 - 1.5 * z_mm                       # F = F_cmd + 1.5 N/mm (contact - cmd)
    got = r.reference[sl, 2].mean()
    # the contact compliance (5e4 N/m vs the 1500 N/m law) costs 3 %: tolerance 4 % + 0.05 N
    assert got == pytest.approx(expect, rel=0.04, abs=0.05)
    assert r.contact_force[sl].min() > 0.2         # stays in contact
    assert np.allclose(r.reference[sl, 2], r.contact_force[sl])


def test_hysteresis_mean_residual():
    spec = TrialSpec(kind='hysteresis', duration_s=hysteresis_duration_s(9), randomise=False,
                     sensor=SensorParams(randomise=False), seed=3)
    r = run_trial(spec)
    res = r.metadata['hysteresis_residuals_n']
    assert len(res) == 9
    assert np.mean(res) == pytest.approx(4.31, abs=0.3)
    assert np.max(np.abs(r.wrist_true[:, 2])) == pytest.approx(100.0, abs=2.0)
    assert np.all(r.contact_force == 0.0)          # pushed in air, clear of the table


def test_offsets_on_wrist_not_reference():
    base = dict(duration_s=2.5, seed=7, randomise=False)
    runs = {k: run_trial(TrialSpec(sensor=SensorParams(randomise=False, **kw), **base))
            for k, kw in (('d1', {}), ('d2', {'offset_n': 2.0}), ('d3', {'tare_weight_n': 2.0}))}
    sl = runs['d1'].contact_slice()
    w = {k: r.wrist[sl, 2].mean() for k, r in runs.items()}
    assert w['d2'] - w['d1'] == pytest.approx(2.0, abs=0.1)
    assert w['d3'] - w['d1'] == pytest.approx(-2.0, abs=0.1)
    for k in ('d2', 'd3'):   # the controller uses the true force: identical physics
        np.testing.assert_array_equal(runs[k].reference, runs['d1'].reference)


def test_xy_motion_adds_lateral_friction():
    base = dict(duration_s=4.0, seed=4, randomise=False, xy_delay_s=0.5, xy_duration_s=3.0)
    still = run_trial(TrialSpec(**base))
    moving = run_trial(TrialSpec(xy_m=(0.02, -0.03), **base))
    c = moving.metadata['contact_start_ns']
    sl = (moving.stamps_ns > c + 1.0e9) & (moving.stamps_ns < c + 3.0e9)
    # the slides follow the ramp with the impedance lag Kd v / Kp (about 1-2 mm)
    np.testing.assert_allclose(moving.position[-1, :2], [0.02, -0.03], atol=3e-3)
    # world -y motion: the feed force on the table is world -y -> +y in the published frame
    assert moving.reference[sl, 1].mean() > 0.5
    assert abs(still.reference[sl, 1].mean()) < 0.05
    assert moving.reference[sl, 0].mean() > still.reference[sl, 0].mean() + 0.3


def test_same_seed_identical_and_seed_matters():
    spec = TrialSpec(duration_s=1.5, seed=11, sensor=SensorParams())
    a, b = run_trial(spec), run_trial(spec)
    for name in ('wrist', 'wrist_true', 'reference', 'position', 'spindle_hz', 'stamps_ns'):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.metadata == b.metadata
    c = run_trial(TrialSpec(duration_s=1.5, seed=12, sensor=SensorParams()))
    assert not np.array_equal(a.wrist, c.wrist)
    assert a.stamps_ns.dtype == np.int64 and np.all(np.diff(a.stamps_ns) == 1_000_000)


def test_sim_step_api_and_no_load_speed():
    sim = GrindingSim(GrinderParams(), seed=0)
    s = sim.step(sim.hold_force())
    assert s.stamp_ns == 1_000_000 == sim.stamp_ns
    assert s.wrist.shape == s.wrist_true.shape == s.reference.shape == (6,)
    assert s.position.shape == s.velocity.shape == (3,) and s.tool_xy.shape == (2,)
    assert s.contact_force == 0.0 and np.all(s.reference == 0.0)
    assert s.spindle_hz == pytest.approx(sim.no_load_speed_hz(), rel=1e-3)
    assert 310.0 < sim.no_load_speed_hz() < 320.0
    with pytest.raises(InputError, match='actuator_force'):
        sim.step([0.0, np.nan, 0.0])
    with pytest.raises(InputError, match='actuator_force'):
        sim.step([0.0, 0.0])


def test_params_validation_and_randomisation():
    with pytest.raises(ConfigError, match='timestep_s=0.001'):
        GrinderParams(timestep_s=1e-3)
    with pytest.raises(ConfigError, match='mu must be >= 0'):
        GrinderParams(mu=-0.1)
    with pytest.raises(ConfigError, match='stone_radius_m must be > 0'):
        GrinderParams(stone_radius_m=0.0)
    with pytest.raises(ConfigError, match="kind='spin'"):
        TrialSpec(kind='spin')
    p = randomise_params(GrinderParams(), np.random.default_rng(0))
    assert 0.42 <= p.mu <= 0.50 and 1e-6 <= p.runout_m <= 5e-6
    wide = [randomise_params(GrinderParams(), np.random.default_rng(i), (0.3, 0.6)).mu
            for i in range(50)]
    assert 0.3 <= min(wide) < 0.35 and 0.55 < max(wide) <= 0.6
    with pytest.raises(ConfigError, match=r'mu_range=\(0.6, 0.3\)'):
        randomise_params(GrinderParams(), np.random.default_rng(0), (0.6, 0.3))


def test_force_step_scenario_alternates_levels():
    spec = TrialSpec(kind='force_step', duration_s=6.0, randomise=False, seed=6,
                     force_step_n=(1.5, 4.0), step_period_s=1.5)
    r = run_trial(spec)
    first = r.metadata['first_step_ns']
    assert r.metadata['contact_phase_ns'][0] == first
    t = (r.stamps_ns - first) * 1e-9
    for lo, hi, level in ((1.0, 1.5, 1.5), (2.5, 3.0, 4.0), (4.0, 4.45, 1.5)):
        m = (t > lo) & (t < hi)
        assert r.reference[m, 2].mean() == pytest.approx(level, rel=0.05)
    # the spindle lags the force step (mechanical time constant ~0.17 s)
    m1 = (t > 1.52) & (t < 1.6)
    m2 = (t > 2.8) & (t < 3.0)
    assert r.spindle_hz[m1].mean() > r.spindle_hz[m2].mean() + 30.0
