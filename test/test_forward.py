"""The numpy forward pass: equals torch for every architecture, one window equals a batch,
threads do not share buffers, bad weights are refused."""

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
import torch

from grinding_force_estimator.errors import ModelFileError
from grinding_force_estimator.estimator.features import features
from grinding_force_estimator.estimator.forward import Forward, Normalisation, parameter_shapes
from grinding_force_estimator.training.network import build_estimator, network_of
from grinding_force_estimator.estimator.runtime import NETWORK_KINDS, STATEFUL_KINDS

RNG = np.random.default_rng(7)
WINDOW_KINDS = [k for k in NETWORK_KINDS if k not in STATEFUL_KINDS]


def _normalised(kind):
    est = build_estimator(kind, seed=3)
    f = features(RNG.normal(2.0, 1.0, (8, 512)), est.feature_config)
    axes = tuple(range(f.ndim - 1)) if f.ndim > 2 else None
    mean = np.atleast_1d(f.mean(axis=axes)).tolist()
    std = (np.atleast_1d(f.std(axis=axes)) + 0.1).tolist()
    return build_estimator(kind, seed=3, normalisation=Normalisation(mean, std, 2.5, 1.7))


@pytest.mark.parametrize('kind', WINDOW_KINDS)
def test_numpy_equals_torch(kind):
    est = _normalised(kind)
    x = RNG.normal(2.0, 1.0, (5, 512))
    f = features(x, est.feature_config)
    n = est.normalisation
    mean, std = np.asarray(n.input_mean), np.asarray(n.input_std)
    with torch.no_grad():
        net = network_of(est).double()
        ref = net(torch.from_numpy((f - mean) / std)).numpy()[:, 0]
    ref = n.label_mean + n.label_std * ref
    np.testing.assert_allclose(est.estimate_windows(x), ref, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize('kind', WINDOW_KINDS)
def test_one_window_equals_the_batch_also_from_two_threads(kind):
    # the BLAS rounds a one-row product differently from a batch (another kernel): equal to
    # rounding, not bit for bit
    est = _normalised(kind)
    f = features(RNG.normal(2.0, 1.0, (6, 512)), est.feature_config)
    batch = est.predict_features(f)
    single = np.array([est.forward(f[i:i + 1])[0] for i in range(6)])
    np.testing.assert_allclose(single, batch, rtol=1e-12, atol=1e-12)
    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(lambda i: [float(est.forward(f[j:j + 1])[0])
                                        for j in range(6) for _ in range(50)], range(2)))
    for run in runs:
        np.testing.assert_allclose(np.reshape(run, (6, 50)), np.repeat(batch[:, None], 50, 1),
                                   rtol=1e-12, atol=1e-12)


def test_a_batch_is_the_same_in_any_chunking():
    est = _normalised('cnn_ms')
    f = features(RNG.normal(2.0, 1.0, (700, 512)), est.feature_config)
    ref = est.forward.batch(f, chunk=700)
    for chunk in (1, 7, 256):
        np.testing.assert_allclose(est.forward.batch(f, chunk=chunk), ref, rtol=1e-12,
                                   atol=1e-12)
    np.testing.assert_array_equal(est.forward.batch(f, chunk=256), est.forward.batch(f, 256))


@pytest.mark.parametrize('change, match', [
    (lambda w: w.pop('1.weight'), "weights '1.weight' are missing"),
    (lambda w: w.__setitem__('4.bias', np.zeros(3)), r"'4.bias' have shape \(3,\)"),
    (lambda w: w.__setitem__('99.weight', np.zeros(1)), r"\['99.weight'\] do not belong"),
    (lambda w: w['12.weight'].__setitem__((0, 0), np.inf), 'contain NaN or Inf'),
])
def test_weights_that_do_not_fit_are_refused(change, match):
    est = build_estimator('cnn_ms', seed=0)
    weights = {k: v.copy() for k, v in est.weights.items()}
    assert set(weights) == set(parameter_shapes(est.arch))
    change(weights)
    with pytest.raises(ModelFileError, match=match):
        Forward(est.arch, weights, est.normalisation, (17, 45))
