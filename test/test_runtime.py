"""The estimator at run time: every kind's stream equals its batch path, warm-up, non-finite
samples, errors, the rate check."""

import dataclasses

import numpy as np
import pytest

import grinding_force_estimator.estimator.runtime as runtime
from bad_models import any_estimator
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.streaming import StreamingWindow
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.runtime import (KINDS, STATEFUL_KINDS, check_rate,
                                              feature_config_for, make_fused)

RNG = np.random.default_rng(5)


def _any(kind):
    return any_estimator(kind, seed=3)


@pytest.mark.parametrize('kind', KINDS)
def test_stream_equals_estimate_signal(kind):
    est = _any(kind)
    signal = RNG.normal(1.0, 0.5, 900)
    stream = est.stream()
    online = [stream.push(v) for v in signal]
    assert all(v is None for v in online[:est.warmup_samples])
    online = np.array(online[est.warmup_samples:], dtype=float)
    offline = est.estimate_signal(signal)
    assert offline.shape == (900 - est.warmup_samples,)
    np.testing.assert_allclose(online, offline, rtol=0, atol=1e-12)
    if kind not in STATEFUL_KINDS:      # the single-window API agrees too
        assert est.estimate_window(signal[-512:]) == pytest.approx(offline[-1], abs=1e-12)


def test_stream_refuses_non_finite_without_storing():
    est = _any('cnn_ms')
    signal = RNG.normal(size=600)
    stream = est.stream()
    for v in signal[:560]:
        stream.push(v)
    with pytest.raises(InputError, match='non-finite sample nan'):
        stream.push(np.nan)
    out = [stream.push(v) for v in signal[560:]]
    assert out[-1] == pytest.approx(est.estimate_window(signal[-512:]), abs=1e-12)


def test_estimate_signal_same_for_any_chunk_and_workers():
    est = _any('cnn_ms')
    signal = RNG.normal(1.0, 0.5, 2500)
    ref = est.estimate_signal(signal, chunk=512, workers=1)
    for chunk, workers in ((100, 2), (7, 1), (5000, 2)):
        np.testing.assert_allclose(est.estimate_signal(signal, chunk=chunk, workers=workers),
                                   ref, rtol=0, atol=1e-12)


def test_errors_name_the_problem():
    with pytest.raises(ConfigError, match="unknown model kind 'xgb'"):
        feature_config_for('xgb')
    est = _any('cnn_ms')
    with pytest.raises(InputError, match='non-finite'):
        est.estimate_windows(np.full((2, 512), np.inf))
    with pytest.raises(InputError, match='fewer than one window'):
        est.estimate_signal(np.ones(10))
    with pytest.raises(ConfigError, match='depends on the history'):
        _any('fused').estimate_windows(np.ones((1, 512)))
    with pytest.raises(ConfigError, match="wraps a cnn_ms model, not 'fnn'"):
        make_fused(build_estimator('fnn'))
    with pytest.raises(ConfigError, match='takes force samples, not features'):
        _any('lpf').predict_features(np.ones((1, 17, 45)))


@pytest.mark.parametrize('rate, ok', [(1000.0, True), (1020.0, True), (500.0, False),
                                      (100.0, False), (float('nan'), False)])
def test_check_rate_says_what_the_model_needs(rate, ok):
    good, message = check_rate(_any('cnn_ms'), rate)
    assert good is ok
    assert '1000 Hz' in message
    if not ok:
        assert 'needs 1000 Hz' in message


def test_the_stream_writes_features_into_the_network_input_without_a_copy():
    """The 1 kHz path: features into the forward pass's own buffer (Forward.bound), the
    same estimate as the batch forward pass of the same features."""
    est = build_estimator('cnn_ms', seed=1)
    inp, run = est.forward.bound()
    ring = StreamingWindow(est.feature_config, out=inp[0])
    rng = np.random.default_rng(5)
    for v in rng.normal(2.0, 1.0, 700):
        ring.push(v)
        if ring.full:
            feats = ring.features(copy=False)
            assert np.shares_memory(feats, inp)
            want = est.forward(feats.copy()[None])[0]
            assert abs(run() - want) <= 1e-12
    with pytest.raises(InputError, match=r'out= must be a contiguous float64 array of shape '
                                         r'\(17, 45\), got \(17, 44\)'):
        StreamingWindow(est.feature_config, out=np.empty((17, 44)))


def _fused_with(**changes):
    est = _any('fused')
    return make_fused(est, dataclasses.replace(est.fusion, **changes))


def test_the_fused_stream_gets_an_ms_estimate_every_hop_ms_delay_samples_late():
    """ms_every=32, ms_delay=15: the estimate of the window ending at the q-th sample after
    the window is full (q % 32 == 0) is held from sample q + 15 to the next; it is that
    window's estimate, and fused_trace (the batch path) holds the same."""
    est = _fused_with(ms_every=32, ms_delay=15)
    rng = np.random.default_rng(3)
    signal = 2.0 + np.sin(np.arange(2000) * 1.3) + 0.1 * rng.normal(size=2000)
    stream = est.stream()
    held = []
    for v in signal:
        stream.push(v)
        held.append(np.nan if stream.last_ms is None else stream.last_ms)
    held = np.array(held)
    per_window = est.ms_signal(signal)                 # every window [shape=(n - 511,)]
    q = np.arange(signal.size) - 511
    assert np.isnan(held[q < 15]).all() and np.isfinite(held[q >= 15]).all()
    for k in range(15, q[-1] + 1):
        src = (k - 15) // 32 * 32
        assert abs(held[511 + k] - per_window[src]) <= 1e-12, k
    changes = np.flatnonzero(np.diff(held[511 + 15:]) != 0) + 1
    assert (changes % 32 == 0).all() and changes.size >= 40
    np.testing.assert_allclose(est.fused_trace(signal)['ms'], held, rtol=0, atol=1e-12)


@pytest.mark.parametrize('slice_ns', [0, 10**9])
def test_where_the_scheduled_work_runs_does_not_change_the_estimate(monkeypatch, slice_ns):
    """The work of one estimate is spread over ms_delay + 1 samples by a time budget per
    sample (runtime.SLICE_NS): one call per sample or all at once, the same bits."""
    est = _fused_with(ms_every=32, ms_delay=15)
    signal = 2.0 + np.sin(np.arange(1500) * 0.7)
    ref = est.stream()
    want = [ref.push(v) for v in signal]
    monkeypatch.setattr(runtime, 'SLICE_NS', slice_ns)
    s = est.stream()
    assert [s.push(v) for v in signal] == want


def test_ms_schedule_settings_are_checked():
    with pytest.raises(ConfigError, match=r'ms_delay=32: must be below ms_every \(32\)'):
        _fused_with(ms_every=32, ms_delay=32)
    with pytest.raises(ConfigError, match=r"ms_every=12 must divide the features' hop "
                                          r'\(32\)'):
        _fused_with(ms_every=12, ms_delay=0)
    # every sample, at once: the estimate of each window in its own sample
    est = _fused_with(ms_every=1, ms_delay=0)
    signal = 1.0 + np.sin(np.arange(700) * 0.9)
    s = est.stream()
    for v in signal:
        s.push(v)
    assert abs(s.last_ms - est.ms_signal(signal)[-1]) <= 1e-12
