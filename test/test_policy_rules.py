"""Every rule of the estimator's policy against its specification, at both edges of every
range, and each rule's vectorised method (replay) against its per-sample one (the node) on
random input cut into random chunks. Expected values come from the settings, not from the
code under test."""

import math

import numpy as np
import pytest

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.batch_pipeline import run
from grinding_force_estimator.estimator.diagnosis import REASONS, ValidityConfig, \
    ValidityMonitor
from grinding_force_estimator.estimator.features import DEFAULT_CONFIG, band_edges_hz, features
from grinding_force_estimator.estimator.filters import FT_LOWPASS_HZ, LowPassFilter
from grinding_force_estimator.estimator.model_file import load_model, shipped_model_path
from grinding_force_estimator.estimator.input_rules import InputGuard, RateCheck, \
    SaturationCheck, SilenceCheck
from grinding_force_estimator.estimator.pipeline import EstimatorPipeline, PipelineConfig
from grinding_force_estimator.estimator.runtime import make_fused

MS = 1_000_000
A, R, N, O = InputGuard.ACCEPT, InputGuard.RESET, InputGuard.NONFINITE, InputGuard.OUT_OF_ORDER


def _chunks(n, rng):
    cuts = np.sort(rng.choice(np.arange(1, n), size=min(12, n - 1), replace=False))
    return list(zip(np.r_[0, cuts], np.r_[cuts, n]))


# ----- input guard ---------------------------------------------------------------------------
@pytest.mark.parametrize('dt, expect, missing', [
    (50 * MS, A, 49), (50 * MS + 1, R, 0),              # a gap: strictly above max_gap
    (-50 * MS, O, 0), (-50 * MS - 1, R, 0),             # back: out of order up to max_gap
    (0, O, 0),                                          # a repeat
    (1500 * 1000, A, 0), (1500 * 1000 + 1, A, 1),       # missing: strictly above 1.5 periods
])
def test_guard_edges(dt, expect, missing):
    g = InputGuard(max_gap_ns=50 * MS, sample_period_ns=MS)
    t0 = 10 ** 12
    assert g.check(t0, 'f', True) == A
    assert g.check(t0 + dt, 'f', True) == expect
    assert g.missing == missing
    assert g.resets == (expect == R) and g.jumps_back == (expect == R and dt < 0)


def test_guard_frame_change_and_nonfinite():
    g = InputGuard(max_gap_ns=5 * MS, sample_period_ns=2 * MS)
    assert [g.check(s, f, ok) for s, f, ok in ((0, 'a', True), (2 * MS, 'a', False),
                                               (4 * MS, 'b', True), (6 * MS, 'b', True))] \
        == [A, N, R, A]
    # the dropped sample at 2 ms is missing from the stamp sequence (4 ms > 1.5 periods)
    assert (g.nonfinite, g.frame_changes, g.resets, g.missing) == (1, 1, 1, 1)


@pytest.mark.parametrize('seed', [0, 1, 2])
@pytest.mark.parametrize('ordered', [True, False])
def test_guard_check_many_equals_check(seed, ordered):
    rng = np.random.default_rng(seed)
    n = 400
    dts = rng.choice([MS, MS, MS, 2 * MS, 3 * MS, 60 * MS], size=n)
    if not ordered:
        dts = np.where(rng.random(n) < 0.05, rng.choice([0, -MS, -80 * MS], size=n), dts)
    stamps = (10 ** 12 + np.cumsum(dts)).astype(np.int64)
    finite = rng.random(n) > 0.03
    frames = [('a', 'b')[int(i // 150) % 2] for i in range(n)]
    one, many = InputGuard(50 * MS, MS), InputGuard(50 * MS, MS)
    want = [(i, a == R) for i, a in enumerate(one.check(s, f, ok) for s, f, ok in
                                              zip(stamps.tolist(), frames, finite.tolist()))
            if a <= R]
    got = []
    for a, b in _chunks(n, rng):
        acc, reset = many.check_many(stamps[a:b], frames[a:b], finite[a:b])
        got += list(zip((acc + a).tolist(), reset.tolist()))
    assert got == want and many.counters() == one.counters()
    assert many.last_stamp_ns == one.last_stamp_ns and many.frame_id == one.frame_id


# ----- silence ---------------------------------------------------------------------------------
def test_silence_edges_and_check_many():
    s = SilenceCheck(250 * MS)
    assert not s.check(0) and not s.check(250 * MS) and s.check(500 * MS + 1)
    assert s.silences == 1
    rng = np.random.default_rng(4)
    arrivals = np.cumsum(rng.choice([MS, 2 * MS, 300 * MS], size=300, p=[.9, .08, .02]))
    one, many = SilenceCheck(250 * MS), SilenceCheck(250 * MS)
    want = [one.check(int(a)) for a in arrivals]
    got = np.concatenate([many.check_many(arrivals[a:b]) for a, b in _chunks(300, rng)])
    assert got.tolist() == want and many.silences == one.silences >= 1


# ----- rate check ------------------------------------------------------------------------------
@pytest.mark.parametrize('tolerance, interval_ns, on', [
    (0.25, 1_250_000, True), (0.25, 1_250_001, False), (0.25, 750_000, True),
    (0.25, 749_999, False), (0.5, 1_400_000, True), (0.5, 1_500_001, False)])
def test_rate_tolerance_edges(tolerance, interval_ns, on):
    """All intervals at ``interval_ns``: a mismatch exactly when they are off-rate."""
    check = RateCheck(1000.0, tolerance)
    for i in range(100):
        check.update(i * interval_ns)
    assert check.mismatch is (not on)


def test_rate_mismatch_needs_fewer_than_half_on_rate_and_min_intervals():
    check = RateCheck(1000.0, 0.25)
    assert (check.intervals, check.min_intervals) == (1000, 50)
    t, flags = 0, [check.update(0)]
    for i in range(1, 1201):              # alternate off / on rate
        t += 3 * MS if i % 2 else MS
        flags.append(check.update(t))
    # interval i (1-based) is on-rate when even; the last min(i, 1000) are judged
    want = [False] + [i >= 50 and 2 * sum(1 - j % 2 for j in range(max(1, i - 999), i + 1))
                      < min(i, 1000) for i in range(1, 1201)]
    # exactly half on-rate (even i) is no mismatch, one short of half (odd i) is
    assert flags == want and not any(flags[:51]) and flags[51] and not flags[52]
    fresh = RateCheck(1000.0, 0.25)
    flags = [fresh.update(i * 3 * MS) for i in range(60)]
    assert flags.index(True) == 50         # the 50th interval is the first judged


@pytest.mark.parametrize('seed', [0, 1])
def test_rate_update_many_equals_update(seed):
    rng = np.random.default_rng(seed)
    n = 3000                                # 1 kHz, then 500 Hz, then 1 kHz again
    dts = np.where((np.arange(n) > 1000) & (np.arange(n) < 1900), 2 * MS, MS)
    dts = dts + rng.integers(-300_000, 300_000, n)
    stamps = np.cumsum(dts).astype(np.int64)
    one, many = RateCheck(1000.0, 0.25), RateCheck(1000.0, 0.25)
    want = [one.update(int(s)) for s in stamps]
    got = []
    for a, b in _chunks(n, rng):
        got += many.update_many(stamps[a:b]).tolist()
    assert got == want and many.mismatches == one.mismatches >= 1
    assert many.rate_hz == one.rate_hz and many.mismatch == one.mismatch
    assert [many.update(int(s)) for s in stamps[-1] + np.arange(1, 30) * 2 * MS] == \
        [one.update(int(s)) for s in stamps[-1] + np.arange(1, 30) * 2 * MS]


# ----- saturation ------------------------------------------------------------------------------
@pytest.mark.parametrize('axis', [0, 1, 2])
@pytest.mark.parametrize('sign', [1.0, -1.0])
def test_saturation_edges_on_each_force_axis(axis, sign):
    check = SaturationCheck(50.0, hold=3)
    v = [0.0] * 6
    v[axis] = sign * 50.0                   # at the limit: not saturated
    assert check.check(*v[:3]) == SaturationCheck.CLEAN
    v[axis] = sign * math.nextafter(50.0, math.inf)
    assert check.check(*v[:3]) == SaturationCheck.SATURATED
    assert [check.check(0.0, 0.0, 0.0) for _ in range(4)] == [SaturationCheck.HELD] * 3 + \
        [SaturationCheck.CLEAN]
    assert (check.samples, check.events) == (1, 1)


def test_torques_do_not_saturate():
    pipe = EstimatorPipeline(load_model(shipped_model_path('cnn_ms.npz')),
                             PipelineConfig(saturation_n=5.0))
    pipe.step(0, 'f', (0.0, 0.0, 1.0, 1e6, -1e6, 1e6))
    assert pipe.saturated == 0


def test_saturation_check_many_equals_check():
    rng = np.random.default_rng(7)
    n = 2000
    values = rng.normal(0, 1, (n, 6))
    for start in rng.choice(n - 20, 15, replace=False):
        values[start:start + rng.integers(1, 20), rng.integers(0, 6)] = 1e4
    one, many = SaturationCheck(100.0, 40), SaturationCheck(100.0, 40)
    want, got = [], []
    for a, b in _chunks(n, rng):
        want += [one.check(*v[:3]) for v in values[a:b].tolist()]
        got += many.check_many(values[a:b]).tolist()
        if a > n // 2:                   # a reset ends a hold, in both
            one.reset()
            many.reset()
    assert got == want and (many.samples, many.events, many.active, many.holding) == \
        (one.samples, one.events, one.active, one.holding)
    assert SaturationCheck.HELD in want


# ----- validity monitor --------------------------------------------------------------------------
def _tone(freq, n=512):
    return 3.0 + np.sin(2 * np.pi * freq * np.arange(n) / 1000.0)


def _centre(feats):
    centres = band_edges_hz(DEFAULT_CONFIG)[DEFAULT_CONFIG.kept_bands, 1]
    return float(centres[np.argmax(feats.sum(axis=0))])


@pytest.mark.parametrize('margin', [15.0, 0.0, 40.0])
def test_spindle_range_and_its_margin_edges(margin):
    feats = features(_tone(230.0))
    f = _centre(feats)

    def reason(lo, hi):
        cfg = ValidityConfig(spindle_hz_min=lo, spindle_hz_max=hi, frequency_margin_hz=margin)
        return ValidityMonitor(cfg, DEFAULT_CONFIG).update(3.0, feats)

    assert reason(f + margin, 400.0) == 'ok'               # f == min - margin: in range
    assert reason(f + margin + 1e-9, 400.0) == 'spindle_out_of_range'
    assert reason(50.0, f - margin) == 'ok'                # f == max + margin: in range
    assert reason(50.0, f - margin - 1e-9) == 'spindle_out_of_range'


@pytest.mark.parametrize('threshold', [0.3, 1.5])
def test_contact_threshold_edge(threshold):
    mon = ValidityMonitor(ValidityConfig(contact_threshold_n=threshold), DEFAULT_CONFIG)
    assert mon.update(threshold) == 'ok'
    assert mon.update(math.nextafter(threshold, -math.inf)) == 'no_contact'


@pytest.mark.parametrize('margin', [0.5, 0.0, 2.0])
def test_lateral_edge_and_margin(margin):
    cfg = ValidityConfig(lateral_max_n=1.0, lateral_margin_n=margin)
    edge = 1.0 + margin                     # a constant force: the low-pass is exact
    assert ValidityMonitor(cfg).update(3.0, None, fx=edge) == 'ok'
    over = math.nextafter(edge, math.inf)
    assert ValidityMonitor(cfg).update(3.0, None, fx=over) == 'lateral_motion'
    assert ValidityMonitor(cfg).update(3.0, None, fx=0.6 * over, fy=0.8 * over * 1.0001) == \
        'lateral_motion'


def test_plausibility_edge():
    mon = ValidityMonitor()
    assert mon.update(3.0, None, deviation_n=4.0, plausibility_n=4.0) == 'ok'
    assert mon.update(3.0, None, deviation_n=math.nextafter(4.0, 5.0), plausibility_n=4.0) \
        == 'implausible'
    assert mon.update(3.0, None, deviation_n=1e9, plausibility_n=math.inf) == 'ok'


def test_lateral_cutoff_is_the_one_given():
    mon = ValidityMonitor(ValidityConfig(lateral_max_n=1.0, lateral_margin_n=0.0,
                                         lateral_cutoff_hz=2.0))
    fx = np.r_[0.0, np.full(400, 1.2)]
    lp = LowPassFilter(2.0, 1000.0).filter(fx)
    reasons = [mon.update(3.0, None, fx=v) for v in fx]
    assert reasons == ['lateral_motion' if v > 1.0 else 'ok' for v in lp]
    assert mon.lateral_cutoff_hz == 2.0


def test_reasons_many_equals_update():
    rng = np.random.default_rng(3)
    cfg = ValidityConfig(spindle_hz_min=150.0, spindle_hz_max=280.0, lateral_max_n=1.0,
                         contact_threshold_n=0.5)
    one, many = ValidityMonitor(cfg, DEFAULT_CONFIG), ValidityMonitor(cfg, DEFAULT_CONFIG)
    n = 120
    tones = rng.choice([100.0, 200.0, 260.0, 330.0], n)
    feats = features(np.stack([_tone(f) for f in tones]))
    est = np.where(rng.random(n) < 0.1, np.nan, rng.uniform(-1, 4, n))
    dev = np.where(rng.random(n) < 0.2, np.nan, rng.uniform(0, 6, n))
    has = rng.random(n) > 0.2
    fx, fy = rng.uniform(-2, 2, n), rng.uniform(-2, 2, n)
    want = [one.update(None if e != e else e, f if h else None, a, b, None if d != d else d,
                       4.0) for e, f, h, a, b, d in zip(est, feats, has, fx, fy, dev)]
    from grinding_force_estimator.estimator.diagnosis import dominant_bands
    band = np.where(has, dominant_bands(feats), -1)
    got = many.reasons_many(est, band, many.lateral_many(fx, fy), dev, 4.0)
    assert [REASONS[c] for c in got] == want and len(set(want)) == len(REASONS)
    assert many.frequency_hz == one.frequency_hz


# ----- plausibility against the raw bias --------------------------------------------------------
class _Observer:
    """A bias observer whose raw bias (50 N learned) is not applied (0 N)."""
    raw_bias, bias, contact_threshold_n = 50.0, 0.0, 0.5

    def update(self, y_lp, y_slow, y_ms):
        return y_lp - self.bias

    def restart(self):
        pass


def test_plausibility_is_judged_against_the_raw_not_the_applied_bias():
    fused = make_fused(load_model(shipped_model_path('cnn_ms.npz')))
    pipe = EstimatorPipeline(fused)
    pipe.stream.observer = _Observer()
    t = np.arange(600) / 1000.0
    for i, z in enumerate(3.4 + 0.8 * np.sin(2 * np.pi * 230 * t)):
        pipe.step(i * MS, 'f', (0.0, 0.0, float(z), 0.0, 0.0, 0.0))
    s = pipe.stream
    assert s.deviation_n == abs(s.last_ms - (s.lowpass - 50.0))
    assert abs(s.last_ms - s.lowpass) < pipe.plausibility_n < s.deviation_n
    assert pipe.reason == 'implausible'


# ----- settings away from their defaults ---------------------------------------------------------
@pytest.fixture(scope='module')
def shipped():
    return load_model(shipped_model_path('cnn_ms.npz'))


def test_window_models_honour_a_non_default_lowpass_cutoff(shipped):
    """Warm-up output, fallback and pass-through at lowpass_cutoff_hz; the lateral check stays
    at the cut-off its training bound was measured with."""
    cfg = PipelineConfig(lowpass_cutoff_hz=2.0, passthrough='lowpass', plausibility_n=1e-9)
    rng = np.random.default_rng(0)
    n = 1500
    values = rng.normal(0, 0.3, (n, 6))
    values[:, 2] += 3.0 + 0.8 * np.sin(2 * np.pi * 230 * np.arange(n) / 1000.0)
    stamps = np.arange(n, dtype=np.int64) * MS
    pipe = EstimatorPipeline(shipped, cfg)
    assert pipe.stream.lowpass_cutoff_hz == 2.0
    assert pipe.monitor.lateral_cutoff_hz == \
        (shipped.meta['training'].get('lateral_cutoff_hz') or FT_LOWPASS_HZ)
    out, others, reasons = [], [], []
    for s, v in zip(stamps.tolist(), values.tolist()):
        out.append(pipe.step(s, 'f', v))
        others.append(list(pipe.others))
        reasons.append(pipe.reason)
    lp = LowPassFilter(2.0, 1000.0).filter(values, axis=0)
    assert reasons[:511] == ['warming_up'] * 511 and set(reasons[511:]) == {'implausible'}
    np.testing.assert_allclose(out, lp[:, 2], rtol=0, atol=1e-9)       # warm-up + fallback
    np.testing.assert_allclose(others, lp[:, [0, 1, 3, 4, 5]], rtol=0, atol=1e-12)
    _, b_out, _ = run(shipped, stamps, values, 'f', cfg, chunk=333)
    np.testing.assert_allclose(b_out[:, 2], out, rtol=0, atol=1e-12)


def test_rate_tolerance_setting_reaches_the_check(shipped):
    stamps = np.cumsum(np.full(700, 1_400_000)).astype(np.int64)      # 714 Hz
    values = np.zeros((700, 6))
    values[:, 2] = 1.0
    reasons = {}
    for tol in (0.25, 0.5):
        pipe = EstimatorPipeline(shipped, PipelineConfig(rate_tolerance=tol))
        for s, v in zip(stamps.tolist(), values.tolist()):
            pipe.step(s, 'f', v)
        reasons[tol] = pipe.rate_mismatch
    assert reasons == {0.25: True, 0.5: False}


def test_max_gap_and_max_silence_settings(shipped):
    pipe = EstimatorPipeline(shipped, PipelineConfig(max_gap=0.01, max_silence=0.02))
    v = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    pipe.step(0, 'f', v, 0)
    pipe.step(10 * MS, 'f', v, 10 * MS)               # 10 ms: not above max_gap
    pipe.step(20 * MS + 1, 'f', v, 20 * MS + 1)       # above: a gap
    pipe.step(21 * MS, 'f', v, 40 * MS + 1)           # 20 ms on the arrival clock...
    pipe.step(22 * MS, 'f', v, 60 * MS + 2)           # ...and 20 ms + 1 ns: a silence
    assert (pipe.guard.gaps, pipe.silences) == (1, 1)


def test_invalid_output_estimate_never_publishes_a_saturated_or_off_rate_estimate(shipped):
    pipe = EstimatorPipeline(shipped, PipelineConfig(invalid_output='estimate',
                                                     saturation_n=100.0))
    t = np.arange(800) / 1000.0
    fz = 3.0 + 0.8 * np.sin(2 * np.pi * 230 * t)
    fz[700:] = 200.0
    out = [pipe.step(i * MS, 'f', (0.0, 0.0, float(z), 0.0, 0.0, 0.0))
           for i, z in enumerate(fz)]
    held = LowPassFilter(5.0, 1000.0).filter(fz[:700])[-1]
    np.testing.assert_allclose(out[700:], held, rtol=0, atol=1e-12)
    assert len(set(out[700:])) == 1 and pipe.reason == 'saturated'


def test_tare_max_age_setting_and_plausibility_setting_at_run_time(shipped):
    pipe = EstimatorPipeline(shipped, PipelineConfig(tare_max_age=0.5))
    t = np.arange(800) / 1000.0
    for i, z in enumerate(0.8 * np.sin(2 * np.pi * 310 * t)):
        pipe.step(i * MS, 'f', (0.0, 0.0, float(z), 0.0, 0.0, 0.0), i * MS)
    with pytest.raises(InputError, match=r'0\.501 s old \(tare_max_age 0\.5 s\)'):
        pipe.tare(799 * MS + 501 * MS, force=True)
    pipe.tare(799 * MS + 499 * MS, force=True)
    pipe.set('plausibility_n', 0.01)
    assert pipe.plausibility_n == 0.01


def test_lowpass_update_many_equals_update_bit_for_bit():
    rng = np.random.default_rng(9)
    x = rng.normal(0, 3, 3000)
    one, many = LowPassFilter(5.0, 1000.0), LowPassFilter(5.0, 1000.0)
    want = np.array([one.update(v) for v in x])
    got = np.concatenate([many.update_many(x[a:b]) for a, b in _chunks(x.size, rng)])
    assert got.tobytes() == want.tobytes() and many.y == one.y
    assert many.update_many(np.empty(0)).size == 0 and many.y == one.y
