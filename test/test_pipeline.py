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


@pytest.mark.parametrize('air_zero', [False, True])
def test_the_fused_bias_does_not_learn_an_implausible_disagreement(shipped_ms, air_zero):
    """A -3 N reading with a contact spectrum: the MS estimate and the low-pass disagree by
    more than any sensor error explains: implausible, and the bias learns nothing, in the
    contact-only mode and in the air-zero mode (no air seen here: no zero either)."""
    from grinding_force_estimator.estimator.fusion_config import config_from_training
    training = dict(shipped_ms.meta['training'], air_windows=air_zero)
    fused = make_fused(shipped_ms, config_from_training(training))
    assert fused.fusion.air_zero is air_zero
    stamps, values = _vibration(-3.0, n=6000)
    pipe = EstimatorPipeline(fused)
    _run(pipe, stamps, values)
    assert pipe.stream.observer.state == ('no_zero' if air_zero else 'implausible')
    assert pipe.bias_n == 0.0 and pipe.reason == 'implausible'
    trace = fused.fused_trace(values[:, 2], max_deviation_n=pipe.plausibility_n)
    assert np.all(trace['bias'] == 0.0)
    if not air_zero:        # without the bound the contact-only mode would learn ~-6 N
        assert fused.fused_trace(values[:, 2])['raw_bias'][-1] < -3.0


# ----- the tare ---------------------------------------------------------------------------------
def test_tare_refuses_stale_unsettled_or_missing_input_and_says_why(cnn):
    pipe = EstimatorPipeline(cnn, _open(tare_max_age=0.1))
    with pytest.raises(InputError, match='no input sample since the last reset'):
        pipe.tare(0)
    stamps, values = _signal(700)
    arrivals = np.arange(700, dtype=np.int64) * MS
    _run(pipe, stamps[:100], values[:100], arrivals=arrivals[:100])
    with pytest.raises(InputError, match=r'only 100 samples since the last reset; the '
                                         r'low-pass settles after 191'):
        pipe.tare(int(arrivals[99]))
    _run(pipe, stamps[100:300], values[100:300], arrivals=arrivals[100:300])
    with pytest.raises(InputError, match=r'cannot tell whether the tool is in contact until '
                                         r'the window is full \(512 samples'):
        pipe.tare(int(arrivals[299]))
    _run(pipe, stamps[300:], values[300:], arrivals=arrivals[300:])
    with pytest.raises(InputError, match=r'newest input sample is 43\.000 s old '
                                         r'\(tare_max_age 0\.1 s\)'):
        pipe.tare(int(arrivals[-1]) + 43 * 10 ** 9, force=True)
    zero = pipe.tare(int(arrivals[-1]) + 50 * MS, force=True)   # untrained: MS is arbitrary
    assert zero == pytest.approx(LowPassFilter(5.0, 1000.0).filter(values[:, 2])[-1], abs=1e-9)
    assert pipe.bias_n == zero and pipe.fallback() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize('fused', [False, True])
def test_tare_in_contact_is_refused_unless_forced(shipped_ms, fused):
    """Issue 21 item 2: 3.4 N of contact (the vibration says so), ~/tare used to answer
    "tared: bias 3.40 N" and publish 0 N from then on."""
    est = make_fused(shipped_ms) if fused else shipped_ms
    pipe = EstimatorPipeline(est)
    _run(pipe, *_vibration(3.4, n=1500, hz=230.0))
    reading, thr = pipe.contact_evidence()
    assert reading == pipe.stream.last_ms and reading > 3.0 and thr < 1.0
    with pytest.raises(InputError, match=r'tare refused: the tool is in contact \(the MS '
                                         r'estimate \(vibration\) 3\.\d\d N >= contact '
                                         r'threshold 0\.\d\d N\)'):
        pipe.tare()
    assert pipe.bias_n == 0.0                       # nothing changed
    zero = pipe.tare(force=True)                    # the operator's override
    assert zero == pytest.approx(pipe.stream.lowpass, abs=1e-12) and zero > 3.0
    # in the air (the spindle free-running at 310 Hz): accepted
    air = EstimatorPipeline(est)
    _run(air, *_vibration(1.25, n=1500, hz=310.0))
    assert air.contact_evidence()[0] < thr
    assert air.tare() == pytest.approx(air.stream.lowpass, abs=1e-12)


def test_tare_of_the_low_pass_baseline_judges_its_estimate():
    from grinding_force_estimator.estimator.runtime import Estimator, feature_config_for
    pipe = EstimatorPipeline(Estimator('lpf', feature_config_for('lpf')))
    stamps, values = _vibration(0.25, n=400)
    _run(pipe, stamps, values)
    assert pipe.tare() == pytest.approx(pipe.stream.lowpass, abs=1e-12)
    _run(pipe, *_vibration(0.25 + 0.31, n=400))   # a new contact of 0.31 N over the new zero
    with pytest.raises(InputError, match=r'in contact \(its estimate 0\.3\d N'):
        pipe.tare()


def test_tare_while_saturated_is_refused_even_forced(cnn):
    stamps, values = _signal(800)
    values[700:, 2] = 5000.0
    pipe = EstimatorPipeline(cnn, _open())
    _run(pipe, stamps, values)
    with pytest.raises(InputError, match=r'saturated \(\|force\| > saturation_n 1000\.0 N\)'):
        pipe.tare(force=True)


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
    pipe = EstimatorPipeline(cnn, PipelineConfig(saturation_n=50, passthrough='raw'))
    _, out, reasons = _run(pipe, stamps, values)
    assert reasons[800] == 'saturated' and pipe.saturated == 200
    assert pipe.saturation_events == 1 and pipe.saturating and pipe.others_held
    held = LowPassFilter(5.0, 1000.0).filter(values[:700, 2])[-1]
    np.testing.assert_array_equal(out[700:], held)    # the last clean low-pass, held
    assert pipe.others == list(values[699, [0, 1, 3, 4, 5]])


@pytest.mark.parametrize('fused', [False, True])
def test_saturated_samples_never_leave_the_range_nor_poison_the_state(shipped_ms, fused):
    """Issue 21 item 3: 1e9 N on force.z for 0.5 s gave force.z up to 1e9 N and still 154 N
    half a second after the input was back."""
    est = make_fused(shipped_ms) if fused else shipped_ms
    stamps, values = _vibration(3.0, n=3000)
    values[1000:1500, 2] = 1e9
    values[1200:1300, 1] = -1e9                   # the other axes too
    pipe = EstimatorPipeline(est, PipelineConfig(passthrough='lowpass'))
    outs, others, reasons = [], [], []
    for s_, v in zip(stamps.tolist(), values.tolist()):
        outs.append(pipe.step(s_, 'ft_sensor', v))
        others.append(list(pipe.others))
        reasons.append(pipe.reason)
    outs, others = np.array(outs), np.array(others)
    assert np.abs(outs).max() <= 1000.0 and np.abs(others).max() <= 1000.0
    clean = np.r_[0:1000, 1500:3000]
    lp = LowPassFilter(5.0, 1000.0).filter(values[clean, 2])
    bias = pipe.bias_n
    # held during the saturation, the clean low-pass right from the first sample back
    np.testing.assert_allclose(outs[1000:1500], lp[999] - bias, rtol=0, atol=1e-9)
    np.testing.assert_allclose(outs[1500:2011], lp[1000:1511] - bias, rtol=0, atol=1e-9)
    lp_fx = LowPassFilter(5.0, 1000.0).filter(values[clean, 0])
    np.testing.assert_allclose(others[1000:1500, 0], lp_fx[999], rtol=0, atol=1e-12)
    np.testing.assert_allclose(others[1500:, 0], lp_fx[1000:], rtol=0, atol=1e-12)
    # invalid while saturated and for window - 1 = 511 clean samples after it, then valid
    assert set(reasons[1000:2011]) == {'saturated'} and reasons[2011] != 'saturated'
    assert pipe.saturated == 500 and pipe.saturation_events == 1 and not pipe.saturating
    assert reasons[-1] == 'ok' and abs(outs[-1] - 3.0) < 1.0
    # the batch executor says the same
    from grinding_force_estimator.estimator.batch_pipeline import run
    idx, b_out, b_pipe = run(est, stamps, values, config=pipe.config, chunk=700)
    np.testing.assert_allclose(b_out[:, 2], outs, rtol=0, atol=1e-12)
    np.testing.assert_allclose(b_out[:, [0, 1, 3, 4, 5]], others, rtol=0, atol=1e-12)
    assert b_pipe.saturation_events == 1 and b_pipe.reason_counts == pipe.reason_counts


def test_the_published_force_is_clamped_to_the_saturation_limit(shipped_ms):
    """An estimate or fallback beyond +-saturation_n (a bias, a network) is clamped to it."""
    stamps, values = _vibration(3.0, n=1500)
    pipe = EstimatorPipeline(shipped_ms, PipelineConfig(saturation_n=4.5))
    pipe.stream.tare_offset_n = -2.0              # the fallback reads 5 N
    _, out, _ = _run(pipe, stamps, values)
    assert out.max() == 4.5 and pipe.saturated == 0


def test_saturation_publishes_nothing_with_invalid_output_none(cnn):
    stamps, values = _signal(900)
    values[700:750, 2] = -2e3
    pipe = EstimatorPipeline(cnn, PipelineConfig(invalid_output='none'))
    idx, _, reasons = _run(pipe, stamps, values)
    assert not set(range(700, 750)) & set(idx.tolist())
    assert reasons[700:750] == ['saturated'] * 50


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
