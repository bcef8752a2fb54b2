"""The node's logic without DDS: input guard, rate check, silence, warm-up, decimation,
pass-through, self-diagnosis and plausibility, fallback, the tare, the settings. Expected values
are computed from the definitions (the low-pass difference equation, the estimator's batch path),
not from the pipeline itself."""

import math

import numpy as np
import pytest

from grinding_force_estimator import settings

from grinding_force_estimator.estimator import model_file
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.pipeline import (REASONS, RUNTIME, EstimatorPipeline,
                                                         InputGuard, PipelineConfig, RateCheck)
from grinding_force_estimator.estimator.runtime import make_fused

MS = 1_000_000
T0 = 2_000_000_000


def _signal(n, seed=0, force=20.0, hz=150.0):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    stamps = T0 + t.astype(np.int64) * MS
    v = rng.normal(0, 0.05, (n, 6))
    v[:, 2] += force + 5 * np.sin(2 * np.pi * 0.7 * t / 1000) + \
        np.sin(2 * np.pi * hz * t / 1000)
    return stamps, v


def _run(pipe, stamps, values, frame='ft_sensor', arrivals=None):
    idx, out, reasons = [], [], []
    arrivals = [None] * len(stamps) if arrivals is None else list(arrivals)
    for i, (s, v, a) in enumerate(zip(stamps.tolist(), values.tolist(), arrivals)):
        z = pipe.step(s, frame, v, a)
        reasons.append(pipe.reason)
        if z is not None:
            idx.append(i)
            out.append(z)
    return np.array(idx, dtype=np.int64), np.array(out), reasons


@pytest.fixture(scope='module')
def cnn():
    return build_estimator('cnn_ms', seed=0)


@pytest.fixture(scope='module')
def shipped_ms():
    return model_file.load_model(model_file.shipped_model_path(model_file.SHIPPED_MS))


def _open(**changes):
    """Settings with the self-diagnosis of an untrained model out of the way."""
    return PipelineConfig(invalid_output='estimate', plausibility_n=math.inf, **changes)


# ----- input guard and rate check ------------------------------------------------------------
def test_input_guard_policy():
    g = InputGuard(max_gap_ns=50 * MS, sample_period_ns=MS)
    A, R, N, O = InputGuard.ACCEPT, InputGuard.RESET, InputGuard.NONFINITE, \
        InputGuard.OUT_OF_ORDER
    seq = [(0, 'f', True, A), (1 * MS, 'f', True, A), (1 * MS, 'f', True, O),   # repeat
           (2 * MS, 'f', False, N), (2 * MS, 'f', True, A), (1 * MS, 'f', True, O),  # back
           (5 * MS, 'f', True, A),                       # 2 samples missing, no reset
           (56 * MS, 'f', True, R),                      # gap 51 ms > 50 ms
           (57 * MS, 'g', True, R),                      # frame change
           (1 * MS, 'g', True, R)]                       # jumped back 56 ms: a restart
    got = [g.check(s, f, ok) for s, f, ok, _ in seq]
    assert got == [e for *_, e in seq]
    assert (g.nonfinite, g.out_of_order, g.missing, g.gaps, g.frame_changes, g.jumps_back,
            g.resets, g.accepted) == (1, 2, 2, 1, 1, 1, 3, 7)
    with pytest.raises(ConfigError, match='must be > 0'):
        InputGuard(0)


@pytest.mark.parametrize('period_ms, mismatch', [(1.0, False), (2.0, True), (10.0, True),
                                                  (1.2, False)])
def test_rate_check_from_stamps(period_ms, mismatch):
    check = RateCheck(1000.0, 0.25)
    stamps = (np.arange(1500) * period_ms * MS).astype(np.int64)
    flags = [check.update(int(s)) for s in stamps]
    assert check.mismatch is mismatch
    assert check.rate_hz == pytest.approx(1000.0 / period_ms, rel=1e-6)
    assert check.mismatches == int(mismatch)
    if mismatch:            # reported after the minimum of 50 intervals, not before
        assert not any(flags[:50]) and all(flags[51:])


# ----- the pipeline against its definition ------------------------------------------------------
def _definition(est, fz, cutoff=5.0):
    """Warm-up: the low-passed force.z; then the batch estimator (per segment)."""
    warm = LowPassFilter(cutoff, 1000.0).filter(fz[:est.warmup_samples])
    return np.concatenate([warm, est.estimate_signal(fz)])


def test_clean_stream_is_warm_up_low_pass_then_the_estimator(cnn):
    stamps, values = _signal(1400)
    pipe = EstimatorPipeline(cnn, _open())
    idx, out, reasons = _run(pipe, stamps, values)
    assert idx.tolist() == list(range(1400))
    expect = _definition(cnn, values[:, 2])
    # the stream runs one window at a time; the BLAS rounds it differently from a batch
    np.testing.assert_allclose(out, expect, rtol=0, atol=1e-12)
    assert reasons[:511] == ['warming_up'] * 511 and pipe.ready
    assert pipe.reason_counts['warming_up'] == 511
    assert sum(pipe.reason_counts.values()) == 1400 and set(pipe.reason_counts) == set(REASONS)


def test_bad_input_is_dropped_and_a_gap_warms_up_again(cnn):
    stamps, values = _signal(1500)
    stamps[900:] += 80 * MS                      # an 80 ms gap: reset + warm up again
    stamps[300] = stamps[299]                    # repeated stamp -> dropped
    stamps[400] = stamps[398]                    # backwards -> dropped
    values[500, 2] = np.nan                      # non-finite -> dropped
    values[1200, 4] = np.inf
    pipe = EstimatorPipeline(cnn, _open())
    idx, out, _ = _run(pipe, stamps, values)
    kept = [i for i in range(1500) if i not in (300, 400, 500, 1200)]
    assert idx.tolist() == kept and np.isfinite(out).all()
    first, second = [i for i in kept if i < 900], [i for i in kept if i >= 900]
    expect = np.concatenate([_definition(cnn, values[first, 2]),
                             _definition(cnn, values[second, 2])])
    np.testing.assert_allclose(out, expect, rtol=0, atol=1e-12)
    g = pipe.guard
    assert (g.gaps, g.out_of_order, g.nonfinite, g.resets) == (1, 2, 2, 1)


def test_warmup_none_decimation_and_low_passed_passthrough(cnn):
    stamps, values = _signal(1300)
    pipe = EstimatorPipeline(cnn, _open(warmup='none', decimation=3, passthrough='lowpass'))
    got = []
    for s, v in zip(stamps.tolist(), values.tolist()):
        z = pipe.step(s, 'ft_sensor', v)
        if z is not None:
            got.append([z] + list(pipe.others))
    got = np.array(got)
    est = cnn.estimate_signal(values[:, 2])
    np.testing.assert_allclose(got[:, 0], est[::3], rtol=0, atol=1e-12)
    others = LowPassFilter(5.0, 1000.0).filter(values[:, [0, 1, 3, 4, 5]], axis=0)
    np.testing.assert_allclose(got[:, 1:], others[511::3], rtol=0, atol=1e-12)


def test_silence_on_the_arrival_clock_resets_although_the_stamps_continue(cnn):
    stamps, values = _signal(1300)
    arrivals = (np.arange(1300) * MS).astype(np.int64)
    arrivals[700:] += 300 * MS                   # the stream stalled 0.3 s (> max_silence)
    pipe = EstimatorPipeline(cnn, _open())
    _, _, reasons = _run(pipe, stamps, values, arrivals=arrivals)
    assert pipe.silences == 1 and pipe.guard.resets == 0
    assert reasons[699] != 'warming_up' and reasons[700] == 'warming_up'
    assert reasons[700 + 510] == 'warming_up' and reasons[700 + 511] != 'warming_up'
    quiet = EstimatorPipeline(cnn, _open(max_silence=0.5))
    _run(quiet, stamps, values, arrivals=arrivals)
    assert quiet.silences == 0


# ----- self-diagnosis: plausibility -------------------------------------------------------------
def _vibration(mean_n, n=2500, hz=230.0, seed=3):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 1000.0
    values = np.zeros((n, 6))
    values[:, 2] = mean_n + 0.8 * np.sin(2 * np.pi * hz * t) + rng.normal(0, 0.05, n)
    return T0 + np.arange(n, dtype=np.int64) * MS, values


def test_an_estimate_the_sensor_contradicts_is_implausible(shipped_ms):
    """The issue's case: a pulling -3 N, or 10 N, with a vibration that says ~3-5 N."""
    stamps, values = _vibration(0.0)
    ms = float(np.median(shipped_ms.estimate_signal(values[:, 2])[-1000:]))
    assert 1.0 < ms < 6.0                       # the frequency reads a contact force
    pipe = EstimatorPipeline(shipped_ms)
    bound = pipe.plausibility_n
    assert bound == pytest.approx(shipped_ms.meta['training'].get('plausibility_n') or 4.0)
    for mean, expect in ((ms, 'ok'), (ms + 0.5 * bound, 'ok'), (-3.0, 'implausible'),
                         (ms + bound + 2.0, 'implausible')):
        stamps, values = _vibration(mean)
        pipe = EstimatorPipeline(shipped_ms)
        _, out, reasons = _run(pipe, stamps, values)
        assert reasons[-1] == expect, (mean, ms)
        if expect == 'implausible':           # the fallback: the low-passed sensor
            lp = LowPassFilter(5.0, 1000.0).filter(values[:, 2])
            np.testing.assert_allclose(out[-500:], lp[-500:], rtol=0, atol=1e-9)
            assert pipe.invalid >= 1000
    off = EstimatorPipeline(shipped_ms, PipelineConfig(plausibility_n=math.inf))
    _run(off, *_vibration(-3.0))
    assert off.reason_counts['implausible'] == 0


def test_the_fused_bias_does_not_learn_an_implausible_disagreement(shipped_ms):
    fused = make_fused(shipped_ms)
    stamps, values = _vibration(-3.0, n=6000)
    pipe = EstimatorPipeline(fused)
    _run(pipe, stamps, values)
    assert pipe.stream.observer.state == 'implausible'
    assert pipe.bias_n == 0.0 and pipe.reason == 'implausible'
    trace = fused.fused_trace(values[:, 2], max_deviation_n=pipe.plausibility_n)
    assert np.all(trace['bias'] == 0.0)
    learns = fused.fused_trace(values[:, 2])        # without the bound it would learn ~-6 N
    assert learns['raw_bias'][-1] < -3.0


# ----- the tare ---------------------------------------------------------------------------------
def test_tare_refuses_stale_unsettled_or_missing_input_and_says_why(cnn):
    pipe = EstimatorPipeline(cnn, _open(tare_max_age=0.1))
    with pytest.raises(InputError, match='no input sample since the last reset'):
        pipe.tare(0)
    stamps, values = _signal(300)
    arrivals = np.arange(300, dtype=np.int64) * MS
    _run(pipe, stamps[:100], values[:100], arrivals=arrivals[:100])
    with pytest.raises(InputError, match=r'only 100 samples since the last reset; the '
                                         r'low-pass settles after 191'):
        pipe.tare(int(arrivals[99]))
    _run(pipe, stamps[100:], values[100:], arrivals=arrivals[100:])
    with pytest.raises(InputError, match=r'newest input sample is 43\.000 s old '
                                         r'\(tare_max_age 0\.1 s\)'):
        pipe.tare(int(arrivals[-1]) + 43 * 10 ** 9)
    zero = pipe.tare(int(arrivals[-1]) + 50 * MS)
    assert zero == pytest.approx(LowPassFilter(5.0, 1000.0).filter(values[:, 2])[-1], abs=1e-9)
    assert pipe.bias_n == zero and pipe.fallback() == pytest.approx(0.0, abs=1e-12)


def test_one_tare_for_node_and_stream_sets_the_fused_in_air_level(shipped_ms):
    fused = make_fused(shipped_ms)
    stamps, values = _vibration(1.25, n=1500, hz=310.0)     # in the air: spindle free-running
    pipe = EstimatorPipeline(fused)
    _run(pipe, stamps, values)
    obs = pipe.stream.observer
    zero = pipe.tare()
    assert zero == obs.bias == obs.reference_bias
    assert zero == pytest.approx(pipe.stream.lowpass, abs=1e-12)
    assert obs.air_level_n == pipe.stream.last_ms       # the stream's tare: air level recorded
    pipe.reset()                                        # a gap keeps the tare
    assert pipe.bias_n == zero


# ----- settings ---------------------------------------------------------------------------------
def test_settings_accept_integers_for_doubles_and_name_bad_values():
    c = PipelineConfig(saturation_n=50, max_gap=1)
    assert c.saturation_n == 50.0 and isinstance(c.saturation_n, float)
    for kwargs, match in (({'decimation': 2.5}, r'decimation=2\.5: must be an integer'),
                          ({'warmup': 'x'}, r"warmup='x': expected one of \('lowpass', "
                                            r"'none'\)"),
                          ({'saturation_n': 0.0}, r'saturation_n=0\.0: must be >= 0\.1'),
                          ({'max_gap': float('nan')}, 'must be a finite number'),
                          ({'invalid_output': True}, 'must be a string')):
        with pytest.raises(ConfigError, match=match):
            PipelineConfig(**kwargs)
    with pytest.raises(ConfigError, match=r"unknown settings \['bogus'\]"):
        settings.from_mapping(PipelineConfig, {'bogus': 1})


def test_run_time_settings_apply_and_read_only_ones_are_refused(cnn):
    assert set(RUNTIME) >= {'warmup', 'decimation', 'passthrough', 'invalid_output',
                            'saturation_n', 'plausibility_n', 'tare_max_age'}
    assert 'max_gap' not in RUNTIME and 'sample_rate_hz' not in RUNTIME
    pipe = EstimatorPipeline(cnn)
    pipe.set('saturation_n', 50)
    assert pipe.config.saturation_n == 50.0
    with pytest.raises(ConfigError, match="'max_gap' cannot be changed at run time"):
        pipe.set('max_gap', 1.0)
    with pytest.raises(ConfigError, match='does not match the model'):
        EstimatorPipeline(cnn, PipelineConfig(sample_rate_hz=500.0))


def test_saturation_gives_the_fallback(cnn):
    stamps, values = _signal(900)
    values[700:, 0] = 80.0
    pipe = EstimatorPipeline(cnn, PipelineConfig(saturation_n=50))
    _, out, reasons = _run(pipe, stamps, values)
    assert reasons[800] == 'saturated' and pipe.saturated == 200
    lp = LowPassFilter(5.0, 1000.0).filter(values[:, 2])
    np.testing.assert_allclose(out[700:], lp[700:], rtol=0, atol=1e-9)


def test_a_reset_clears_the_rate_mismatch_until_the_new_stream_shows_one(cnn):
    slow = T0 + np.arange(300, dtype=np.int64) * 2 * MS            # 500 Hz
    fast = slow[-1] + 100 * MS + np.arange(700, dtype=np.int64) * MS   # a gap, then 1 kHz
    stamps = np.concatenate([slow, fast])
    values = np.zeros((stamps.size, 6))
    values[:, 2] = 1.0
    pipe = EstimatorPipeline(cnn, _open())
    _, _, reasons = _run(pipe, stamps, values)
    assert reasons[299] == 'rate_mismatch' and pipe.guard.gaps == 1
    assert reasons[300:] == ['warming_up'] * 511 + [reasons[811]] * 189
    assert not pipe.rate_mismatch and pipe.rate.mismatches == 1
