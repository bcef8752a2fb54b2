"""Features: shapes, band frequencies, tones, the padder, batch == stream == per window (bit
for bit), errors. The librosa comparison is in test_features_librosa.py."""

import numpy as np
import pytest

from grinding_force_estimator.estimator import features as F
from grinding_force_estimator.estimator.streaming import StreamingWindow
from grinding_force_estimator.errors import ConfigError, InputError

RNG = np.random.default_rng(1234)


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
    stream = StreamingWindow()
    batch = F.features_of_signal(signal, dtype=np.float64)
    out = []
    for v in signal:
        stream.push(v)
        if stream.full:
            out.append(stream.features())
    out = np.array(out)
    assert out.shape == batch.shape == (1500 - 511, 17, 45)
    np.testing.assert_array_equal(out, batch)


@pytest.mark.parametrize('stride', [32, 16, 24])
def test_streaming_every_stride_samples_equals_batch(stride):
    """The fused estimator's schedule: features every ``stride`` samples, bit for bit the
    batch's. 32 (the hop) and 16 reuse the interior frames after a run of windows; 24 does
    not divide the hop and computes every window whole, which is as exact."""
    signal = RNG.normal(size=2200) + np.linspace(0, 5, 2200)
    stream = StreamingWindow(stride=stride)
    batch = F.features_of_signal(signal, stride=stride, dtype=np.float64)
    out = []
    for i, v in enumerate(signal):
        stream.push(v)
        if stream.full and (i - 511) % stride == 0:
            out.append(stream.features())
    assert len(out) == batch.shape[0] > 12
    np.testing.assert_array_equal(np.array(out), batch)
    assert (stream._run > stream._stream[2]) is (32 % stride == 0)    # the reuse ran


def test_feature_calls_run_later_give_the_window_they_were_asked_for():
    """feature_calls copies the window at once: run after more pushes (the schedule spreads
    them over the next samples), the result is still that window's."""
    signal = RNG.normal(size=1800)
    stream = StreamingWindow(stride=32)
    got, want = [], []
    for i, v in enumerate(signal):
        stream.push(v)
        if stream.full and (i - 511) % 32 == 0:
            calls = stream.feature_calls()
            want.append(F.features(signal[i - 511:i + 1]))
        elif stream.full and (i - 511) % 32 == 7:
            for call in calls:
                call()
            got.append(stream.buffer.copy())
    np.testing.assert_array_equal(np.array(got), np.array(want[:len(got)]))
    with pytest.raises(InputError, match='stride=0: must be an integer >= 1'):
        StreamingWindow(stride=0)


def test_streaming_refuses_non_finite_and_recovers():
    stream = StreamingWindow()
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
    stream = StreamingWindow()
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
    np.testing.assert_array_equal(f[3], F.features(signal[ends[3] - 511:ends[3] + 1]))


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
    ({'window': 512.5}, 'window=512.5: must be an integer'),
    ({'hop': 300}, r'hop=300: must be in 1..frame'),
    ({'mel_norm': 'htk'}, "mel_norm='htk': expected one of"),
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
    # features_of_signal shares interior frames between windows; it must not change a bit
    config = F.FeatureConfig(representation=rep, pad_mode=pad_mode)
    signal = RNG.normal(size=2000) + np.linspace(0.0, 4.0, 2000)
    fast = F.features_of_signal(signal, config, stride=stride, dtype=np.float64, chunk=100)
    slow = F.features(F.sliding_windows(signal, config, stride), config)
    assert fast.shape == slow.shape
    np.testing.assert_array_equal(fast, slow)


@pytest.mark.parametrize('kwargs', [{'pad_mode': 'reflect'}, {}, {'center': False},
                                    {'representation': 'mfcc', 'pad_mode': 'reflect'},
                                    {'representation': 'stft'}])
def test_streaming_reuses_interior_frames_only_when_consecutive(kwargs):
    # the stream reuses interior frames of earlier windows once 256 consecutive windows were
    # computed; skipped samples, repeated calls and resets must fall back to the whole window
    config = F.FeatureConfig(**kwargs)
    signal = RNG.normal(size=2300) + np.linspace(0.0, 3.0, 2300)
    stream = StreamingWindow(config)
    checked = 0
    for i, v in enumerate(signal):
        stream.push(v)
        if i == 1200:
            stream.reset()
        if not stream.full or 1000 <= i < 1040 and i % 3:     # a stretch of skipped calls
            continue
        got = stream.features(copy=False)
        np.testing.assert_array_equal(got, F.features(signal[i - 511:i + 1], config))
        if i % 97 == 0:                                      # a repeated call
            np.testing.assert_array_equal(stream.features(), got)
        checked += 1
    assert checked > 1200
    if stream._stream is not None:   # the fast path ran again after the reset (checked above)
        assert stream._run > stream._stream[2]


@pytest.mark.parametrize('pad_mode', ['constant', 'reflect'])
def test_padder_equals_numpy_pad(pad_mode):
    # the one padding implementation of every feature path must be numpy.pad's (librosa's)
    config = F.FeatureConfig(pad_mode=pad_mode)
    x = RNG.normal(size=(3, 512))
    padder = F._Padder(config, np.float64, 4)
    np.testing.assert_array_equal(padder.pad(x), np.pad(x, ((0, 0), (128, 128)),
                                                        mode=pad_mode))
    np.testing.assert_array_equal(padder.frames[1, 5], padder.buf[1, 160:416])


def test_mel_spectrogram_and_power_share_the_feature_core():
    x = RNG.normal(size=(2, 512))
    power = F.power_spectrogram(x)
    mel = F.mel_spectrogram(x)
    np.testing.assert_allclose(mel, power @ F.mel_filterbank().T, rtol=1e-12)
    logmel = np.log(mel[..., F.DEFAULT_CONFIG.kept_bands] + F.DEFAULT_CONFIG.log_floor)
    np.testing.assert_allclose(F.features(x), logmel, rtol=1e-12, atol=1e-12)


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
