"""The F/T sensor error model: hysteresis, vibration pass-through, drifts, noise, determinism."""

import dataclasses
import json

import numpy as np
import pytest

from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.sim.sensor import (FTSensorModel, SensorParams,
                                                 hysteresis_push_test)

MS = 1_000_000
QUIET = dict(noise_n=0.0, random_walk_sigma_n=0.0, quantisation_n=0.0, gain_error=0.0,
             warmup_amplitude_n=0.0, creep_fraction=0.0, randomise=False)
LINEAR = {**QUIET, 'hysteresis_residual_n': 0.0}


def _const(n, fz, start_ns=0):
    w = np.zeros((n, 6))
    w[:, 2] = fz
    return w, start_ns + np.arange(n, dtype=np.int64) * MS


def _ramp_profile(peak, up=400, down=400, rest=600):
    return np.concatenate([np.zeros(rest), np.linspace(0, peak, up), np.linspace(peak, 0, down),
                           np.zeros(rest)])


def test_residual_after_one_push_nominal():
    quiet = hysteresis_push_test(SensorParams(**QUIET), seed=0, pushes=1)
    assert quiet['residuals_n'][0][0] == pytest.approx(4.31, abs=1e-4)  # low-pass tail
    noisy = hysteresis_push_test(SensorParams(randomise=False), seed=0, pushes=1)
    assert noisy['mean_n'] == pytest.approx(4.31, abs=0.05)


def test_residual_any_peak_above_twice_largest_radius():
    p = SensorParams(**QUIET)
    for peak in (95.0, 100.0, 150.0):
        assert hysteresis_push_test(p, pushes=1, peak_n=peak)['mean_n'] == pytest.approx(
            4.31, abs=1e-4)
    # a 40 N push moves the plays of radius 15 N and 30 N part way: 15 + 10 + 0 of 90
    small = hysteresis_push_test(p, pushes=1, peak_n=40.0)['mean_n']
    assert small == pytest.approx(4.31 * (15 + 10) / 90, abs=0.01)


def test_no_accumulation_over_nine_pushes():
    r = hysteresis_push_test(SensorParams(**QUIET), seed=0, pushes=9)
    assert np.allclose(r['residuals_n'][0], 4.31, atol=1e-9)
    # same-direction pushes: the zero stays where the first push left it
    p = SensorParams(**QUIET)
    z = np.concatenate([_ramp_profile(100.0) for _ in range(5)])
    w, st = _const(z.size, 0.0)
    w[:, 2] = z
    s = FTSensorModel(p)
    s.tare(w[0])
    out = s.measure_series(w, st)[:, 2]
    seg = _ramp_profile(100.0).size
    rests = [out[(k + 1) * seg - 100:(k + 1) * seg].mean() for k in range(5)]
    assert np.allclose(rests, 4.31, atol=1e-6)


def test_residual_spread_across_trials():
    r = hysteresis_push_test(SensorParams(), seed=100, pushes=1, trials=300)
    first = np.asarray(r['first_residuals_n'])
    assert first.mean() == pytest.approx(4.31, abs=0.25)      # ~4 standard errors
    assert first.var(ddof=1) == pytest.approx(1.54, rel=0.35)  # ~3 standard errors
    assert first.min() > 0


def _amplitude(x, f_hz):
    t = np.arange(x.size) * 1e-3
    basis = np.column_stack([np.sin(2 * np.pi * f_hz * t), np.cos(2 * np.pi * f_hz * t),
                             np.ones_like(t)])
    coef, *_ = np.linalg.lstsq(basis, x, rcond=None)
    return float(np.hypot(coef[0], coef[1]))


@pytest.mark.parametrize('f_hz', [40.0, 200.0, 315.0])
def test_vibration_keeps_its_amplitude(f_hz):
    p = SensorParams(randomise=False, gain_error=0.0)
    n = 3000
    w, st = _const(n, 20.0)
    w[:, 2] += np.sin(2 * np.pi * f_hz * np.arange(n) * 1e-3)
    s = FTSensorModel(p, seed=1)
    s.tare(np.zeros(6))
    out = s.measure_series(w, st)[1000:, 2]
    assert _amplitude(out, f_hz) == pytest.approx(1.0, rel=0.05)
    quiet = FTSensorModel(SensorParams(**QUIET)).measure_series(w, st)[1000:, 2]
    assert _amplitude(quiet, f_hz) == pytest.approx(1.0, rel=0.01)


def test_offset_tare_weight_and_drift():
    w, st = _const(2000, 10.0)
    base = FTSensorModel(SensorParams(**LINEAR))
    base.tare(np.zeros(6))
    ref = base.measure_series(w, st)[:, 2]
    assert np.allclose(ref, 10.0)

    off = FTSensorModel(SensorParams(**LINEAR, offset_n=2.0))
    off.tare(np.zeros(6))
    assert np.allclose(off.measure_series(w, st)[:, 2], 12.0)

    tw = FTSensorModel(SensorParams(**LINEAR, tare_weight_n=2.0))
    tw.tare(np.zeros(6))
    assert np.allclose(tw.measure_series(w, st)[:, 2], 8.0)

    dr = FTSensorModel(SensorParams(**LINEAR, drift_rate_n_per_s=0.5))
    dr.tare(np.zeros(6))
    out = dr.measure_series(w, st)[:, 2]
    assert np.allclose(out, 10.0 + 0.5 * (st - st[0]) * 1e-9)


def test_small_signal_slope_of_hysteresis():
    """Calibrated on the small-signal branch: within the dead band of all plays (grinding
    forces after a tare at rest, |F| < smallest radius) the slope is exactly 1; on the
    large-signal branch it is 1 + sum(w)."""
    p = SensorParams(**QUIET)
    w, st = _const(3000, 3.0)
    s = FTSensorModel(p)
    s.tare(np.zeros(6))
    out = s.measure_series(w, st)[-1, 2]
    assert out == pytest.approx(3.0, rel=1e-6)
    w, st = _const(3000, 100.0)
    s = FTSensorModel(p)
    s.tare(np.zeros(6))
    assert s.measure_series(w, st)[-1, 2] == pytest.approx(
        100.0 * (1 + sum(p.play_weights())) - 4.31, rel=1e-6)


def test_tare_zeroes_current_load():
    p = SensorParams(randomise=True)
    s = FTSensorModel(p, seed=4)
    w, st = _const(500, 7.0)
    s.measure_series(w, st)
    s.tare(w[-1])
    w2, st2 = _const(500, 7.0, start_ns=st[-1] + MS)
    assert abs(s.measure_series(w2, st2)[:, 2].mean()) < 0.05


def test_warmup_and_creep_follow_their_laws():
    # warm-up: A (1 - exp(-t / tau)); sampled sparsely over an hour
    p = SensorParams(**{**LINEAR, 'warmup_amplitude_n': 0.4})
    s = FTSensorModel(p)
    s.tare(np.zeros(6))
    st = np.arange(0, 3600 * 1000, 100, dtype=np.int64) * MS
    out = s.measure_series(np.zeros((st.size, 6)), st)[:, 2]
    t = st * 1e-9
    assert np.allclose(out, 0.4 * (1 - np.exp(-t / 900.0)), atol=1e-12)
    # creep: 0.1 % of the load after 30 min (1.8e6 samples at 1 kHz, in chunks)
    c = FTSensorModel(SensorParams(**{**LINEAR, 'creep_fraction': 1e-3}))
    c.tare(np.zeros(6))
    last = None
    for k in range(18):
        w, st = _const(100_000, 100.0, start_ns=k * 100_000 * MS)
        last = c.measure_series(w, st)[-1, 2]
    assert last - 100.0 == pytest.approx(0.1, rel=0.01)


def test_noise_rms_and_quantisation_step():
    p = SensorParams(randomise=False, random_walk_sigma_n=0.0, warmup_amplitude_n=0.0,
                     noise_n=0.2)
    s = FTSensorModel(p, seed=3)
    w, st = _const(20000, 0.0)
    s.tare(w[0])
    out = s.measure_series(w, st)
    assert np.std(out[:, :3], axis=0) == pytest.approx([0.2] * 3, rel=0.05)
    q = 1 / 16
    assert np.allclose(out[:, :3] / q, np.round(out[:, :3] / q), atol=1e-9)
    assert np.allclose(out[:, 3:] / (q * 0.01), np.round(out[:, 3:] / (q * 0.01)), atol=1e-6)
    assert np.std(out[:, 3:], axis=0) == pytest.approx([0.002] * 3, rel=0.05)
    # small noise on a constant: the reading sits on the nearest step
    fine = FTSensorModel(SensorParams(**{**QUIET, 'quantisation_n': 0.25}))
    w, st = _const(10, 1.1)
    assert np.allclose(fine.measure_series(w, st)[:, 2], 1.0)


def test_gain_error_drawn_within_bounds():
    gains = np.array([FTSensorModel(SensorParams(), seed=k).gain for k in range(50)])
    assert np.all(np.abs(gains - 1) <= 0.005)
    assert gains.std() > 0.001
    assert np.all(FTSensorModel(SensorParams(randomise=False)).gain == 1.005)


def test_same_seed_identical_different_seed_differs():
    rng = np.random.default_rng(0)
    w = rng.normal(0, 5, (3000, 6))
    st = np.arange(3000, dtype=np.int64) * MS
    a = FTSensorModel(SensorParams(), seed=7).measure_series(w, st)
    b = FTSensorModel(SensorParams(), seed=7).measure_series(w, st)
    c = FTSensorModel(SensorParams(), seed=8).measure_series(w, st)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_measure_equals_measure_series_in_any_split():
    rng = np.random.default_rng(1)
    n = 1500
    t = np.arange(n) * 1e-3
    w = rng.normal(0, 0.3, (n, 6))
    w[:, 2] += 60 * np.sin(2 * np.pi * 1.3 * t) + np.sin(2 * np.pi * 250 * t)
    st = 5 * MS + np.arange(n, dtype=np.int64) * MS
    p = SensorParams(offset_n=0.3, drift_rate_n_per_s=0.01, tare_weight_n=1.0)
    whole = FTSensorModel(p, seed=5)
    whole.tare(w[0])
    ref = whole.measure_series(w, st)
    single = FTSensorModel(p, seed=5)
    single.tare(w[0])
    one = np.array([single.measure(w[i], st[i]) for i in range(n)])
    assert np.array_equal(ref, one)
    chunked = FTSensorModel(p, seed=5)
    chunked.tare(w[0])
    cuts = [0, 1, 2, 17, 400, 401, 999, n]
    parts = [chunked.measure_series(w[a:b], st[a:b]) for a, b in zip(cuts, cuts[1:])]
    assert np.array_equal(ref, np.concatenate(parts))


def test_pressing_is_positive_and_saturates():
    s = FTSensorModel(SensorParams(**QUIET))
    w, st = _const(10, 0.0)
    w[:, 2] = [0, 10, 50, 100, 199, 250, 300, 0, -250, 0]
    out = s.measure_series(w, st)[:, 2]
    assert out[1] > 0 and out[5] == 200.0 and out[8] == -200.0


@pytest.mark.parametrize('field,value,match', [
    ('hysteresis_residual_n', -1.0, r'hysteresis_residual_n=-1\.0: must be >= 0'),
    ('hysteresis_residual_n', 30.0, r'hysteresis_residual_n=30\.0: too large'),
    ('hysteresis_spread', 2.0, r'hysteresis_spread=2\.0'),
    ('hysteresis_radii_n', (5.0, 5.0), r'hysteresis_radii_n=\(5\.0, 5\.0\)'),
    ('hysteresis_radii_n', [5.0, -1.0], r'hysteresis_radii_n=\(5\.0, -1\.0\)'),
    ('hysteresis_radii_n', 5.0, r'hysteresis_radii_n=5\.0'),
    ('hysteresis_lowpass_hz', 600.0, r'hysteresis_lowpass_hz=600\.0'),
    ('creep_fraction', 0.5, r'creep_fraction=0\.5'),
    ('full_scale_n', 0.0, r'full_scale_n=0\.0: must be > 0'),
    ('warmup_tau_s', -900.0, r'warmup_tau_s=-900\.0'),
    ('random_walk_tau_s', 0, r'random_walk_tau_s=0'),
    ('noise_n', float('nan'), r'noise_n=nan: must be finite'),
    ('quantisation_n', -0.1, r'quantisation_n=-0\.1'),
    ('gain_error', 0.7, r'gain_error=0\.7'),
    ('offset_n', 'two', r"offset_n='two': must be a real number"),
    ('drift_rate_n_per_s', float('inf'), r'drift_rate_n_per_s=inf'),
    ('randomise', 1, r'randomise=1: must be a bool'),
])
def test_bad_params_raise_config_error(field, value, match):
    with pytest.raises(ConfigError, match=match):
        SensorParams(**{field: value})


def test_bad_inputs_raise():
    s = FTSensorModel(SensorParams())
    with pytest.raises(InputError, match=r'shape \(5,\)'):
        s.measure(np.zeros(5), 0)
    with pytest.raises(InputError, match='non-finite'):
        s.measure_series(np.full((2, 6), np.nan), np.array([0, 1]))
    with pytest.raises(InputError, match='integer nanoseconds'):
        s.measure_series(np.zeros((2, 6)), np.array([0.0, 1.0]))
    with pytest.raises(InputError, match='not strictly increasing at index 1'):
        s.measure_series(np.zeros((2, 6)), np.array([5, 5]))
    with pytest.raises(InputError, match=r'stamp_ns=1\.5: expected integer nanoseconds'):
        s.measure(np.zeros(6), 1.5)
    s.measure(np.zeros(6), 10)
    with pytest.raises(InputError, match=r'stamps_ns\[0\]=10 not after the previous stamp 10'):
        s.measure(np.zeros(6), 10)
    with pytest.raises(ConfigError, match=r'seed=-1'):
        FTSensorModel(SensorParams(), seed=-1)
    with pytest.raises(ConfigError, match='trials=0'):
        hysteresis_push_test(trials=0)
    with pytest.raises(ConfigError, match='exceeds full_scale_n'):
        hysteresis_push_test(peak_n=500.0)


def test_params_dict_round_trip():
    p = SensorParams(offset_n=2.0, hysteresis_radii_n=(10.0, 40.0))
    d = json.loads(json.dumps(p.to_dict()))
    assert SensorParams.from_dict(d) == p
    with pytest.raises(ConfigError, match=r"unknown fields \['bogus'\]"):
        SensorParams.from_dict({'bogus': 1})


def test_params_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        SensorParams().noise_n = 1.0
