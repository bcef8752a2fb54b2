"""The spectral shift, the training-time remedy against memorised levels (issue 13): the
dominant band, the law's fit, the shifted windows and labels, and the training setting."""

import numpy as np
import pytest

from grinding_force_estimator.training.synthetic import synthetic_trial, write_synthetic_dataset
from grinding_force_estimator.training.windows import window_set
from grinding_force_estimator.training import augment
from grinding_force_estimator.training import trainer as T
from grinding_force_estimator.errors import ConfigError


def _peaks(bands, steps=17, width=45, floor=-8.0):
    """Log-mel-like windows with one Gaussian peak per window at the (fractional) bands."""
    b = np.arange(width)
    x = floor + 6.0 * np.exp(-0.5 * ((b[None, :] - np.asarray(bands)[:, None]) / 1.2) ** 2)
    return np.repeat(x[:, None, :], steps, axis=1).astype(np.float32)


CENTRES = np.linspace(36.0, 360.0, 45)          # kept band centres [Hz], 7.36 Hz apart


def test_dominant_band_and_law_fit():
    bands = np.linspace(8.0, 30.0, 200)
    x = _peaks(bands)
    np.testing.assert_allclose(augment.dominant_band(x), bands, atol=0.05)
    f = augment.band_hz(bands, CENTRES)
    y = 12.0 - 0.04 * f                          # force falls 0.04 N per Hz
    law = augment.law_fit(x, y, CENTRES)
    np.testing.assert_allclose(law, [-0.04, 12.0], atol=1e-3)
    with pytest.raises(ConfigError, match='spanning more than 10 Hz'):
        augment.law_fit(_peaks(np.full(20, 10.0)), np.ones(20), CENTRES)
    # a model that keeps the lowest bands sees the DC force there: searched above 30 Hz
    dc = _peaks(np.full(5, 20.0))
    dc[:, :, 0] = 10.0
    assert augment.first_band(np.linspace(0.0, 360.0, 50)) == 5
    np.testing.assert_allclose(augment.dominant_band(dc, first=5), 20.0, atol=0.05)
    assert np.all(augment.dominant_band(dc) <= 1.0)           # without: the DC band


def test_spectral_shift_moves_the_peak_and_the_label_along_the_law():
    import torch
    bands = np.array([10.0, 20.0, 30.0, 44.0])
    x = torch.from_numpy(_peaks(bands))
    y = torch.tensor([6.0, 3.0, 0.5, 0.1])
    aug = augment.SpectralShift(3.0, law=[-0.04, 12.0], centres_hz=CENTRES,
                                dominant=augment.dominant_band(x.numpy()), seed=1)
    xs, ys = aug.batch(x, y, torch.arange(4))
    moved = augment.dominant_band(xs.numpy())
    shift = moved - bands
    assert np.all(np.abs(shift[:3]) <= 3.0 + 0.05) and np.any(np.abs(shift[:3]) > 0.5)
    # label: the law's change over the shift, -0.04 N/Hz x 7.36 Hz per band, clipped at 0 N
    expect = np.clip(y.numpy()[:3] - 0.04 * (CENTRES[1] - CENTRES[0]) * shift[:3], 0.0, None)
    np.testing.assert_allclose(ys.numpy()[:3], expect, atol=0.03)
    assert np.all(ys.numpy() >= 0.0)
    # a window labelled below 0.25 N (in the air) is not shifted
    assert torch.equal(xs[3], x[3]) and ys[3] == pytest.approx(0.1)
    with pytest.raises(ConfigError, match='max_shift_bands=-1'):
        augment.SpectralShift(-1, law=[-0.04, 12.0], centres_hz=CENTRES, dominant=bands)
    assert augment.SpectralShift.for_windows(x.numpy(), y.numpy(), None, 0.0) is None


@pytest.fixture(scope='module')
def windows():
    trials = [synthetic_trial(f's{i}', seconds=3.0, force_n=1.0 + i, seed=i)
              for i in range(4)]
    config = T.model_feature_config('cnn_ms')
    ws = window_set(trials, config, 32)
    return config, ws


@pytest.mark.slow
def test_the_shift_changes_training_and_the_config_checks_its_settings(windows, tmp_path):
    config, ws = windows
    cfg = T.PAPER.replace(epochs=30, seed=0)
    base, _ = T.train_arrays('cnn_ms', config, ws.x, ws.y, config=cfg, progress=lambda m: None)
    shifted, _ = T.train_arrays('cnn_ms', config, ws.x, ws.y, config=cfg.replace(shift_bands=2.0),
                                progress=lambda m: None)
    assert not np.allclose(shifted.predict_features(ws.x[:20].astype(np.float64)),
                           base.predict_features(ws.x[:20].astype(np.float64)))
    with pytest.raises(ConfigError, match="log-mel models, not 'cnn'"):
        raw = T.model_feature_config('cnn')
        T.train_arrays('cnn', raw, np.zeros((4,) + raw.shape, np.float32), np.ones(4),
                       config=cfg.replace(epochs=1, shift_bands=1.0), progress=lambda m: None)
    with pytest.raises(ConfigError, match='shift_bands'):
        T.PAPER.replace(shift_bands=-1.0)
    data = write_synthetic_dataset(tmp_path / 'd', n_train=2, n_test=1, seconds=2.5)
    with pytest.raises(ConfigError, match=r"unknown training settings \['dropout'\]"):
        T.train_on_dataset(data, 'cnn_ms', epochs=1, dropout=0.5, progress=lambda m: None)
    est, meta = T.train_on_dataset(data, 'cnn_ms', epochs=2, shift_bands=1.0,
                                   progress=lambda m: None, cache=False, validation=False)
    assert meta['shift_bands'] == 1.0 and meta['epochs'] == 2
    want = dict(vars(T.PAPER), epochs=2, shift_bands=1.0, validation=False)
    assert {k: meta[k] for k in T.recorded_config(T.PAPER)} == \
        {k: v for k, v in want.items() if k not in T.IN_FEATURE_CONFIG}
    assert not set(T.IN_FEATURE_CONFIG) & set(meta)        # said once: in the feature config
