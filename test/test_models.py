"""Models: the paper's TDNN, numpy == torch, streaming == batch, model file round trip/refusals."""

import json
import os
import zipfile

import numpy as np
import pytest
import torch

from grinding_force_estimator import models as M
from grinding_force_estimator.errors import ConfigError, InputError, ModelFileError
from grinding_force_estimator.features import features

RNG = np.random.default_rng(7)


def _normalised(kind):
    est = M.build_estimator(kind, seed=3)
    f = features(RNG.normal(2.0, 1.0, (8, 512)), est.feature_config)
    axes = tuple(range(f.ndim - 1)) if f.ndim > 2 else None
    mean = np.atleast_1d(f.mean(axis=axes)).tolist()
    std = (np.atleast_1d(f.std(axis=axes)) + 0.1).tolist()
    return M.build_estimator(kind, seed=3,
                             normalisation=M.Normalisation(mean, std, 2.5, 1.7))


def test_tdnn_matches_paper_table():
    est = M.build_estimator('cnn_ms')
    net = est.network
    assert M.count_parameters(net) == 5021
    shapes = []
    x = torch.zeros(1, 17, 45)
    for layer in net:
        x = layer(x)
        shapes.append(tuple(x.shape[1:]))
    # permute, conv, relu, pool, conv, relu, pool, flatten, fc, relu, fc, relu, fc
    assert shapes[0] == (45, 17)
    assert shapes[1] == (20, 15)
    assert shapes[3] == (20, 7)
    assert shapes[4] == (10, 6)
    assert shapes[6] == (10, 3)
    assert shapes[7] == (30,)
    assert shapes[8] == (30,) and shapes[10] == (30,) and shapes[12] == (1,)
    assert sum(isinstance(m, torch.nn.ReLU) for m in net) == 4


def test_baseline_sizes():
    assert M.build_estimator('fnn_ms').network[1].in_features == 765
    assert M.build_estimator('fnn').network[1].in_features == 256
    assert [m.out_features for m in M.build_estimator('fnn').network
            if isinstance(m, torch.nn.Linear)] == [50, 50, 1]


WINDOW_KINDS = [k for k in M.NETWORK_KINDS if k not in M.STATEFUL_KINDS]


def _any(kind):
    if kind == 'lpf':
        return M.build_estimator('lpf')
    if kind == 'fused':
        return M.make_fused(_normalised('cnn_ms'))
    return _normalised(kind)


@pytest.mark.parametrize('kind', WINDOW_KINDS)
def test_numpy_inference_equals_torch(kind):
    est = _normalised(kind)
    x = RNG.normal(2.0, 1.0, (5, 512))
    f = features(x, est.feature_config)
    n = est.normalisation
    mean, std = np.asarray(n.input_mean), np.asarray(n.input_std)
    with torch.no_grad():
        net = est.network.double()       # compare in float64 (numpy ops were already built)
        ref = net(torch.from_numpy((f - mean) / std)).numpy()[:, 0]
    ref = n.label_mean + n.label_std * ref
    np.testing.assert_allclose(est.estimate_windows(x), ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize('kind', M.KINDS)
def test_stream_equals_estimate_signal(kind):
    est = _any(kind)
    signal = RNG.normal(1.0, 0.5, 900)
    stream = est.stream()
    online = [stream.push(v) for v in signal]
    assert all(v is None for v in online[:est.warmup_samples])
    online = np.array(online[est.warmup_samples:], dtype=float)
    offline = est.estimate_signal(signal)
    assert offline.shape == (900 - est.warmup_samples,)
    np.testing.assert_allclose(online, offline, rtol=0, atol=1e-9)
    # single-window API agrees too
    if kind not in M.STATEFUL_KINDS:
        assert est.estimate_window(signal[-512:]) == pytest.approx(offline[-1], abs=1e-9)


def test_lowpass_discrete_form():
    lpf = M.LowPassFilter(5.0, 1000.0)
    a = np.exp(-2 * np.pi * 5.0 / 1000.0)
    assert lpf.a == pytest.approx(a)
    assert lpf.update(3.0) == 3.0                     # seeded with the first sample
    assert lpf.update(4.0) == pytest.approx(a * 3.0 + (1 - a) * 4.0)
    step = M.LowPassFilter(5.0).filter(np.r_[0.0, np.ones(999)])
    # first-order: 63 % after one time constant (1 / (2 pi 5) s = 31.8 ms)
    assert step[32] == pytest.approx(1 - np.exp(-32 / 31.83), abs=0.01)
    with pytest.raises(ConfigError, match='cutoff_hz=600'):
        M.LowPassFilter(600, 1000.0)
    with pytest.raises(InputError, match='non-finite'):
        lpf.update(float('nan'))


def test_stream_refuses_non_finite_without_storing():
    est = _normalised('cnn_ms')
    signal = RNG.normal(size=600)
    stream = est.stream()
    for v in signal[:560]:
        stream.push(v)
    with pytest.raises(InputError):
        stream.push(np.nan)
    out = [stream.push(v) for v in signal[560:]]
    np.testing.assert_allclose(out[-1], est.estimate_window(signal[-512:]), atol=1e-9)


@pytest.mark.parametrize('kind', M.KINDS)
def test_model_file_round_trip(tmp_path, kind):
    est = _any(kind)
    path = est.save(tmp_path / f'{kind}.pt', training={'epochs': 3, 'seed': 1})
    loaded = M.load_model(path)
    assert loaded.kind == kind
    assert loaded.feature_config == est.feature_config
    assert loaded.meta['training'] == {'epochs': 3, 'seed': 1}
    x = RNG.normal(size=800)
    np.testing.assert_array_equal(loaded.estimate_signal(x), est.estimate_signal(x))
    if kind == 'fused':
        assert loaded.fusion == est.fusion
    assert not list(tmp_path.glob('.*tmp*'))


def _rewrite(path, out, mutate):
    payload = torch.load(path, weights_only=True)
    meta = json.loads(payload['meta'])
    mutate(payload, meta)
    payload['meta'] = json.dumps(meta)
    torch.save(payload, out)
    return out


@pytest.fixture
def model_file(tmp_path):
    return _normalised('cnn_ms').save(tmp_path / 'good.pt')


def test_refuses_missing_file(tmp_path):
    with pytest.raises(ModelFileError, match='does not exist'):
        M.load_model(tmp_path / 'nope.pt')


def test_refuses_truncated_file(tmp_path, model_file):
    data = model_file.read_bytes()
    bad = tmp_path / 'truncated.pt'
    bad.write_bytes(data[:len(data) // 2])
    with pytest.raises(ModelFileError, match='cannot load model file'):
        M.load_model(bad)


def test_refuses_garbage(tmp_path):
    bad = tmp_path / 'garbage.pt'
    bad.write_bytes(os.urandom(4096))
    with pytest.raises(ModelFileError, match='cannot load model file'):
        M.load_model(bad)


def test_refuses_future_version(tmp_path, model_file):
    out = _rewrite(model_file, tmp_path / 'future.pt',
                   lambda p, m: p.__setitem__('format_version', 99))
    with pytest.raises(ModelFileError, match='format_version 99'):
        M.load_model(out)


def test_refuses_unknown_kind(tmp_path, model_file):
    out = _rewrite(model_file, tmp_path / 'kind.pt', lambda p, m: m.__setitem__('kind', 'svm'))
    with pytest.raises(ModelFileError, match="unknown model kind 'svm'"):
        M.load_model(out)


def test_refuses_config_that_does_not_fit(tmp_path, model_file):
    def wrong_bands(p, m):
        m['feature_config']['drop_low'] = 2      # 48 bands, but weights expect 45
    out = _rewrite(model_file, tmp_path / 'bands.pt', wrong_bands)
    with pytest.raises(ModelFileError, match='does not fit'):
        M.load_model(out)

    def wrong_window(p, m):
        m['feature_config']['window'] = 100      # invalid: window < frame
    out = _rewrite(model_file, tmp_path / 'window.pt', wrong_window)
    with pytest.raises(ModelFileError, match='window=100'):
        M.load_model(out)


def test_refuses_not_a_model(tmp_path):
    path = tmp_path / 'other.pt'
    torch.save({'weights': torch.zeros(3)}, path)
    with pytest.raises(ModelFileError, match='not a grinding_force_estimator model file'):
        M.load_model(path)


class _Payload:
    def __reduce__(self):
        return (open, (os.environ['GFE_MARKER'], 'w'))


def test_pickle_payload_never_runs(tmp_path, monkeypatch):
    marker = tmp_path / 'marker'
    monkeypatch.setenv('GFE_MARKER', str(marker))
    path = tmp_path / 'evil.pt'
    torch.save({'format': M.FORMAT, 'format_version': 1, 'meta': '{}', 'x': _Payload()}, path)
    assert zipfile.is_zipfile(path)
    with pytest.raises(ModelFileError, match='cannot load model file .* safely'):
        M.load_model(path)
    assert not marker.exists()


def test_unknown_kind_and_estimator_errors():
    with pytest.raises(ConfigError, match="unknown model kind 'xgb'"):
        M.build_estimator('xgb')
    est = M.build_estimator('cnn_ms')
    with pytest.raises(InputError, match='non-finite'):
        est.estimate_windows(np.full((2, 512), np.inf))
    with pytest.raises(InputError, match='fewer than one window'):
        est.estimate_signal(np.ones(10))


@pytest.mark.parametrize('kind', WINDOW_KINDS)
def test_single_window_runner_equals_batch_path(kind):
    # one window (the node's path) runs through prebuilt calls with biases folded into the
    # weights; it must give the batch path's numbers, also from two threads at once
    from concurrent.futures import ThreadPoolExecutor
    est = _normalised(kind)
    assert est._ops.single is not None
    f = features(RNG.normal(2.0, 1.0, (6, 512)), est.feature_config)
    batch = est.predict_features(f)
    single = np.array([est.predict_features(f[i:i + 1])[0] for i in range(6)])
    np.testing.assert_allclose(single, batch, rtol=1e-12, atol=1e-12)
    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(lambda i: [est.predict_features(f[j:j + 1])[0]
                                        for j in range(6) for _ in range(50)], range(2)))
    for run in runs:
        np.testing.assert_allclose(np.reshape(run, (6, 50)), np.repeat(batch[:, None], 50, 1),
                                   rtol=1e-12, atol=1e-12)


def test_estimate_signal_same_for_any_chunk_and_workers():
    est = _normalised('cnn_ms')
    signal = RNG.normal(1.0, 0.5, 2500)
    ref = est.estimate_signal(signal, chunk=512, workers=1)
    for chunk, workers in ((100, 2), (7, 1), (5000, 2)):
        np.testing.assert_allclose(est.estimate_signal(signal, chunk=chunk, workers=workers),
                                   ref, rtol=0, atol=1e-12)
