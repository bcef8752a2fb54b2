"""Features: librosa reference, shapes, band frequencies, tones, streaming == batch, errors."""

import numpy as np
import pytest

from grinding_force_estimator import features as F
from grinding_force_estimator.errors import ConfigError, InputError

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


def test_default_shapes_and_dtypes():
    x = RNG.normal(size=(3, 2, 512))
    assert F.features(x).shape == (3, 2, 17, 45)
    assert F.mel_spectrogram(x).shape == (3, 2, 17, 64)
    assert F.features(x.astype(np.float32)).dtype == np.float32
    assert F.features(x).dtype == np.float64
    shapes = {rep: F.features(x[0, 0], F.FeatureConfig(representation=rep)).shape
              for rep in F.REPRESENTATIONS}
    assert shapes == {'ms': (17, 45), 'stft': (17, 87), 'mfcc': (17, 20), 'raw': (256,)}
    assert F.features(x[0, 0], F.FeatureConfig(drop_low=0)).shape == (17, 50)
    # non-centred framing has only 9 frames, as the design notes say
    assert F.FeatureConfig(center=False).n_frames == 9


def test_batch_equals_single():
    x = RNG.normal(size=(4, 512))
    batch = F.features(x)
    for i in range(4):
        np.testing.assert_array_equal(batch[i], F.features(x[i]))


def test_kept_band_centre_frequencies():
    edges = F.band_edges_hz()
    kept = edges[F.DEFAULT_CONFIG.kept_bands]
    assert kept.shape == (45, 3)
    assert kept[0, 1] == pytest.approx(35.708, abs=0.01)
    assert kept[-1, 1] == pytest.approx(359.649, abs=0.01)
    assert kept[0, 0] == pytest.approx(29.63, abs=0.01)
    assert kept[-1, 2] == pytest.approx(368.47, abs=0.01)
    # no empty band: every band contains at least one FFT bin
    fb = F.mel_filterbank()
    assert (fb.max(axis=1) > 0).all()
    assert ((fb > 0).sum(axis=1) >= 1).all()


@pytest.mark.parametrize('freq', [60.0, 150.0, 233.0, 315.0])
def test_pure_tone_lands_in_its_band(freq):
    t = np.arange(512) / 1000.0
    x = np.sin(2 * np.pi * freq * t)
    mel = F.mel_spectrogram(x)[8]          # a frame well inside the window
    band = int(np.argmax(mel))
    lo, centre, hi = F.band_edges_hz()[band]
    assert lo <= freq <= hi


def test_streaming_equals_batch():
    signal = RNG.normal(size=1500) + np.linspace(0, 5, 1500)
    stream = F.StreamingWindow()
    batch = F.features_of_signal(signal, dtype=np.float64)
    out = []
    for v in signal:
        stream.push(v)
        if stream.full:
            out.append(stream.features())
    out = np.array(out)
    assert out.shape == batch.shape == (1500 - 511, 17, 45)
    np.testing.assert_allclose(out, batch, rtol=0, atol=1e-12)


def test_streaming_refuses_non_finite_and_recovers():
    stream = F.StreamingWindow()
    signal = RNG.normal(size=600)
    for v in signal[:550]:
        stream.push(v)
    with pytest.raises(InputError, match='non-finite sample nan'):
        stream.push(float('nan'))
    with pytest.raises(InputError, match='non-finite sample inf'):
        stream.push(float('inf'))
    for v in signal[550:]:
        stream.push(v)
    np.testing.assert_array_equal(stream.window(), signal[-512:])
    assert np.isfinite(stream.features()).all()


def test_streaming_window_not_full_raises():
    stream = F.StreamingWindow()
    stream.push(1.0)
    with pytest.raises(InputError, match='not full yet: 1 of 512'):
        stream.window()
    stream.reset()
    assert stream.count == 0 and not stream.full


def test_features_of_signal_stride_alignment():
    signal = RNG.normal(size=700)
    f = F.features_of_signal(signal, stride=10, dtype=np.float64)
    ends = F.window_end_indices(700, stride=10)
    assert len(ends) == f.shape[0]
    np.testing.assert_allclose(f[3], F.features(signal[ends[3] - 511:ends[3] + 1]), atol=1e-12)


@pytest.mark.parametrize('bad, match', [
    (np.full(512, np.nan), '512 non-finite'),
    (np.ones(100), r'shape \(\.\.\., 512\), got \(100,\)'),
    (np.array(['a'] * 512), 'real numbers'),
])
def test_bad_input_raises(bad, match):
    with pytest.raises(InputError, match=match):
        F.features(bad)


def test_signal_errors():
    with pytest.raises(InputError, match='fewer than one window'):
        F.features_of_signal(np.ones(100))
    x = np.ones(1000)
    x[700] = np.inf
    with pytest.raises(InputError, match='1 non-finite'):
        F.features_of_signal(x)


@pytest.mark.parametrize('kwargs, match', [
    ({'window': 128}, r'window=128: must be >= frame \(256\)'),
    ({'fmax_hz': 600.0}, r'fmax_hz=600.0: must be <= Nyquist'),
    ({'drop_low': 30, 'drop_high': 34}, 'leaves no band'),
    ({'pad_mode': 'wrap'}, "pad_mode='wrap'"),
    ({'hop': 0}, 'hop=0'),
    ({'n_mels': 256, 'drop_high': 100}, r'mel bands \[.*\] \(1-based\) contain no FFT bin'),
    ({'representation': 'wavelet'}, "representation='wavelet'"),
    ({'window': 512.0}, 'window=512.0: must be an integer'),
    ({'sample_rate_hz': float('nan')}, 'must be a finite number'),
])
def test_bad_config_raises(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        F.FeatureConfig(**kwargs)


def test_config_round_trip_and_unknown_keys():
    config = F.FeatureConfig(drop_low=2, representation='stft')
    assert F.FeatureConfig.from_dict(config.to_dict()) == config
    with pytest.raises(ConfigError, match=r"unknown feature config keys \['bogus'\]"):
        F.FeatureConfig.from_dict({'bogus': 1})


def test_float32_in_float32_out_close_to_float64():
    x = RNG.normal(size=512)
    f64 = F.features(x)
    f32 = F.features(x.astype(np.float32))
    assert f32.dtype == np.float32
    np.testing.assert_allclose(f32, f64, atol=1e-3)


@pytest.mark.parametrize('pad_mode', ['constant', 'reflect'])
@pytest.mark.parametrize('rep', ['ms', 'stft', 'mfcc', 'raw'])
@pytest.mark.parametrize('stride', [1, 7, 32])
def test_batch_signal_path_equals_per_window(rep, stride, pad_mode):
    # features_of_signal shares interior frames between windows; it must not change a number
    config = F.FeatureConfig(representation=rep, pad_mode=pad_mode)
    signal = RNG.normal(size=2000) + np.linspace(0.0, 4.0, 2000)
    fast = F.features_of_signal(signal, config, stride=stride, dtype=np.float64, chunk=100)
    slow = F.features(F.sliding_windows(signal, config, stride), config)
    assert fast.shape == slow.shape
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-11)


@pytest.mark.parametrize('kwargs', [{'pad_mode': 'reflect'}, {}, {'center': False},
                                    {'representation': 'mfcc', 'pad_mode': 'reflect'},
                                    {'representation': 'stft'}])
def test_streaming_reuses_interior_frames_only_when_consecutive(kwargs):
    # the stream reuses interior frames of earlier windows once 256 consecutive windows were
    # computed; skipped samples, repeated calls and resets must fall back to the whole window
    config = F.FeatureConfig(**kwargs)
    signal = RNG.normal(size=2300) + np.linspace(0.0, 3.0, 2300)
    stream = F.StreamingWindow(config)
    checked = 0
    for i, v in enumerate(signal):
        stream.push(v)
        if i == 1200:
            stream.reset()
        if not stream.full or 1000 <= i < 1040 and i % 3:     # a stretch of skipped calls
            continue
        got = stream.features(copy=False)
        np.testing.assert_allclose(got, F.features(signal[i - 511:i + 1], config), rtol=0,
                                   atol=1e-12)
        if i % 97 == 0:                                      # a repeated call
            np.testing.assert_allclose(stream.features(), got, rtol=0, atol=1e-12)
        checked += 1
    assert checked > 1200
    plan = stream._plan
    if plan._stream is not None:     # the fast path ran again after the reset (checked above)
        assert plan._run > plan._stream[3]


def test_edge_segments_rebuild_the_reflect_padded_frames():
    config = F.FeatureConfig(pad_mode='reflect')
    x = RNG.normal(size=512)
    padded = np.pad(x, 128, mode='reflect')
    for k, (lo, hi) in enumerate(F._frame_masks(config)):
        if lo == 0 and hi == 256:
            continue
        frame = np.full(256, np.nan)
        for j0, j1, u0, step in F._edge_segments(config, k):
            frame[j0:j1] = x[u0 + step * np.arange(j1 - j0)]
        np.testing.assert_array_equal(frame, padded[32 * k:32 * k + 256])


def test_features_of_signal_apply_runs_per_chunk():
    signal = RNG.normal(size=3000)
    config = F.FeatureConfig(pad_mode='reflect')
    full = F.features_of_signal(signal, config, dtype=np.float64)
    sizes = []

    def head(f):
        sizes.append(f.shape[0])
        return f[:, 8, :3].copy()

    for workers in (1, 2):
        sizes.clear()
        got = F.features_of_signal(signal, config, dtype=np.float64, chunk=500,
                                   workers=workers, apply=head)
        np.testing.assert_array_equal(got, full[:, 8, :3])
        assert sorted(sizes) == [489] + [500] * 4


def test_matmul_blocks_equal_one_product(monkeypatch):
    a = RNG.normal(size=(1000, 88))
    b = RNG.normal(size=(88, 45))
    monkeypatch.setattr(F, '_MATMUL_MACS', 88 * 45 * 7)      # blocks of 7 rows
    out = F._matmul(a, b, np.empty((1000, 45)))
    np.testing.assert_allclose(out, a @ b, rtol=1e-13, atol=1e-12)
