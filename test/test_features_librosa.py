"""The features against librosa (the reference implementation; skipped without librosa)."""

import numpy as np
import pytest

from grinding_force_estimator.estimator import features as F

librosa = pytest.importorskip('librosa')

RNG = np.random.default_rng(1234)


def librosa_mel(x, config, pad_mode='constant'):
    return librosa.feature.melspectrogram(
        y=x, sr=1000, n_fft=256, hop_length=32, n_mels=64, htk=True, center=True,
        pad_mode=pad_mode, power=2.0, fmin=0, fmax=500, norm=None, window='hann').T


@pytest.mark.parametrize('pad_mode', ['constant', 'reflect'])
def test_mel_spectrogram_matches_librosa(pad_mode):
    config = F.FeatureConfig(pad_mode=pad_mode)
    for _ in range(5):
        x = RNG.normal(0.0, 1.0, 512) + 3.0 * np.sin(2 * np.pi * 210.0 * np.arange(512) / 1e3)
        ours = F.mel_spectrogram(x, config)
        ref = librosa_mel(x, config, pad_mode)
        assert ours.shape == ref.shape == (17, 64)
        # librosa builds its filterbank in float32; relative to each band's value
        np.testing.assert_allclose(ours, ref, rtol=1e-6, atol=1e-6 * ref.max())


def test_slaney_norm_matches_librosa():
    config = F.FeatureConfig(mel_norm='slaney')
    x = RNG.normal(size=512)
    ref = librosa.feature.melspectrogram(
        y=x, sr=1000, n_fft=256, hop_length=32, n_mels=64, htk=True, center=True,
        pad_mode='constant', power=2.0, fmin=0, fmax=500, norm='slaney').T
    np.testing.assert_allclose(F.mel_spectrogram(x, config), ref, rtol=1e-6,
                               atol=1e-6 * ref.max())


def test_mfcc_matches_librosa_on_our_log_mel():
    config = F.FeatureConfig(representation='mfcc')
    x = RNG.normal(size=512)
    logmel = np.log(F.mel_spectrogram(x) + config.log_floor)
    ref = librosa.feature.mfcc(S=logmel.T, n_mfcc=20, dct_type=2, norm='ortho').T
    np.testing.assert_allclose(F.features(x, config), ref, rtol=1e-9, atol=1e-9)


