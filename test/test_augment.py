"""Training options against memorised levels (issue 13): the spectral shift along the law,
gain augmentation, band smoothness, global normalisation, weight decay, early stopping."""

import numpy as np
import pytest

from grinding_force_estimator import augment
from grinding_force_estimator import training as T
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
    aug = augment.SpectralShift(3.0, law=[-0.04, 12.0], centres_hz=CENTRES, seed=1)
    aug.set_bands(bands)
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
    # gain: one constant added per window, nothing else changes
    g = augment.SpectralShift(0.0, gain=0.5, seed=2)
    xg, yg = g.batch(x, y, torch.arange(4))
    d = (xg - x).numpy()
    assert np.allclose(d, d[:, :1, :1], atol=1e-6) and np.abs(d).max() <= 0.5
    assert np.abs(d).max() > 0.05
    np.testing.assert_array_equal(yg.numpy(), y.numpy())
    with pytest.raises(ConfigError, match='needs the law'):
        augment.SpectralShift(2.0)
    with pytest.raises(ConfigError, match='gain=-1'):
        augment.SpectralShift(0.0, gain=-1)


@pytest.fixture(scope='module')
def windows():
    trials = [T.synthetic_trial(f's{i}', seconds=3.0, force_n=1.0 + i, seed=i)
              for i in range(4)]
    config = T.model_feature_config('cnn_ms')
    ws = T.window_set(trials, config, 32)
    return config, ws


def _first_conv(est):
    import torch
    return next(m for m in est.network.modules() if isinstance(m, torch.nn.Conv1d)).weight


def test_options_change_what_they_promise(windows):
    config, ws = windows
    kw = dict(epochs=30, seed=0, progress=lambda m: None)
    base, _ = T.train_arrays('cnn_ms', config, ws.x, ws.y, **kw)
    glob, _ = T.train_arrays('cnn_ms', config, ws.x, ws.y, normalisation='global', **kw)
    assert len(base.normalisation.input_mean) == 45 and len(glob.normalisation.input_mean) == 1
    smooth, _ = T.train_arrays('cnn_ms', config, ws.x, ws.y, band_smoothness=50.0, **kw)

    def roughness(est):
        w = _first_conv(est).detach().numpy()
        return float(np.mean(np.diff(w, axis=1) ** 2))
    assert roughness(smooth) < 0.5 * roughness(base)
    wd, _ = T.train_arrays('cnn_ms', config, ws.x, ws.y, weight_decay=5.0, **kw)
    norm = lambda e: sum(float((p.detach() ** 2).sum()) for p in e.network.parameters())
    assert norm(wd) < 0.8 * norm(base)
    shifted, info = T.train_arrays('cnn_ms', config, ws.x, ws.y, shift_bands=2.0,
                                   gain_augment=0.3, **kw)
    assert not np.allclose(shifted.predict_features(ws.x[:20].astype(np.float64)),
                           base.predict_features(ws.x[:20].astype(np.float64)))


def test_early_stopping_keeps_the_best_validation_checkpoint(windows):
    config, ws = windows
    val = np.arange(len(ws)) % 5 == 0
    est, info = T.train_arrays('cnn_ms', config, ws.x[~val], ws.y[~val], ws.x[val], ws.y[val],
                               epochs=40, seed=1, report_every=4, early_stopping=True,
                               progress=lambda m: None)
    vals = {p['epoch']: p['val_rmse'] for p in info['curve']}
    assert info['best_epoch'] == min(vals, key=vals.get)
    assert info['val_rmse'] == pytest.approx(min(vals.values()), rel=1e-5)


def test_option_errors(windows, tmp_path):
    config, ws = windows
    kw = dict(epochs=1, progress=lambda m: None)
    with pytest.raises(ConfigError, match="normalisation='rank'"):
        T.train_arrays('cnn_ms', config, ws.x, ws.y, normalisation='rank', **kw)
    with pytest.raises(ConfigError, match='weight_decay=-1'):
        T.train_arrays('cnn_ms', config, ws.x, ws.y, weight_decay=-1, **kw)
    with pytest.raises(ConfigError, match="log-mel models, not 'cnn'"):
        raw = T.model_feature_config('cnn')
        T.train_arrays('cnn', raw, np.zeros((4,) + raw.shape, np.float32), np.ones(4),
                       shift_bands=1.0, **kw)
    with pytest.raises(ConfigError, match='early_stopping needs validation'):
        T.train_arrays('cnn_ms', config, ws.x, ws.y, early_stopping=True, **kw)
    data = T.write_synthetic_dataset(tmp_path / 'd', n_train=2, n_test=1, seconds=2.5)
    with pytest.raises(ConfigError, match=r"unknown training option\(s\) \['dropout'\]"):
        T.train_on_dataset(data, 'cnn_ms', epochs=1, dropout=0.5, progress=lambda m: None)
    est, meta = T.train_on_dataset(data, 'cnn_ms', epochs=2, shift_bands=1.0,
                                   progress=lambda m: None, cache=False, validation=False)
    assert meta['train_options'] == {'shift_bands': 1.0}
