"""The feature settings: :class:`FeatureConfig`, the HTK mel scale and its filterbank.

Default settings (the paper's): 1000 Hz input, the last 512 samples, STFT frame 256, hop 32,
periodic Hann window, centred framing with zero padding (``pad_mode='constant'``, librosa's
default) giving 1 + 512 // 32 = 17 frames, power spectrum (power 2), 64 HTK-mel bands over
0..500 Hz with triangles of peak 1 (``mel_norm=None``, librosa ``norm=None``), natural log with
a floor of ``log_floor``. Bands 1-5 and 51-64 (1-based) are dropped, leaving 45 bands whose
centre frequencies run from 35.7 Hz (band 6, edges 29.6-41.8 Hz) to 359.6 Hz (band 50, edges
350.9-368.5 Hz): the paper's "about 40 to 400 Hz". See :func:`band_edges_hz`. A model file
carries its FeatureConfig, so training and serving cannot disagree.
"""

import dataclasses
from functools import lru_cache

import numpy as np

from grinding_force_estimator import settings
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.settings import setting

#: The F/T sample rate the method and every default assume [Hz] (the paper's 1 kHz).
SAMPLE_RATE_HZ = 1000.0
#: Samples per estimate: the last 512 (512 ms at 1 kHz).
WINDOW = 512
REPRESENTATIONS = ('ms', 'stft', 'mfcc', 'raw')
PAD_MODES = ('constant', 'reflect')
MEL_NORMS = (None, 'slaney')


def hz_to_mel(f):
    """HTK mel scale: ``2595 log10(1 + f / 700)``. ``f`` [Hz] -> [mel]."""
    return 2595.0 * np.log10(1.0 + np.asarray(f, dtype=np.float64) / 700.0)


def mel_to_hz(m):
    """Inverse of :func:`hz_to_mel`. ``m`` [mel] -> [Hz]."""
    return 700.0 * (10.0 ** (np.asarray(m, dtype=np.float64) / 2595.0) - 1.0)


# ----- cached constants -------------------------------------------------------------------
@lru_cache(maxsize=64)
def _mel_points_hz(n_mels, fmin_hz, fmax_hz):
    return mel_to_hz(np.linspace(hz_to_mel(fmin_hz), hz_to_mel(fmax_hz), n_mels + 2))


def _filterbank(config):
    return _filterbank_cached(config.sample_rate_hz, config.frame, config.n_mels,
                              float(config.fmin_hz), float(config.fmax_hz), config.mel_norm)


@lru_cache(maxsize=64)
def _filterbank_cached(sr, n_fft, n_mels, fmin, fmax, norm):
    fftfreqs = np.fft.rfftfreq(n_fft, 1.0 / sr)
    hz = _mel_points_hz(n_mels, fmin, fmax)
    fdiff = np.diff(hz)
    ramps = hz[:, None] - fftfreqs[None, :]
    lower = -ramps[:-2] / fdiff[:-1, None]
    upper = ramps[2:] / fdiff[1:, None]
    weights = np.maximum(0.0, np.minimum(lower, upper))
    if norm == 'slaney':
        weights *= (2.0 / (hz[2:n_mels + 2] - hz[:n_mels]))[:, None]
    weights.setflags(write=False)
    return weights


def mel_filterbank(config=None):
    """HTK mel filterbank ``[shape=(n_mels, frame // 2 + 1)]``, as librosa's ``htk=True``."""
    return _filterbank(config or DEFAULT_CONFIG)


def band_edges_hz(config=None):
    """Lower edge, centre and upper edge of every mel band [Hz] ``[shape=(n_mels, 3)]``."""
    config = config or DEFAULT_CONFIG
    hz = _mel_points_hz(config.n_mels, float(config.fmin_hz), float(config.fmax_hz))
    return np.stack([hz[:-2], hz[1:-1], hz[2:]], axis=1)


def stft_bins(config):
    edges = band_edges_hz(config)[config.kept_bands]
    freqs = np.fft.rfftfreq(config.frame, 1.0 / config.sample_rate_hz)
    return np.flatnonzero((freqs >= edges[0, 0]) & (freqs <= edges[-1, 2]))


@lru_cache(maxsize=16)
def hann_window(n, dtype):
    # Periodic Hann (scipy.signal.get_window('hann', n, fftbins=True)), as librosa uses.
    w = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(n) / n)
    w = w.astype(dtype)
    w.setflags(write=False)
    return w


@lru_cache(maxsize=16)
def dct_matrix(n_in, n_out):
    # Orthonormal DCT-II, as scipy.fft.dct(type=2, norm='ortho') and librosa.feature.mfcc.
    k = np.arange(n_out)[:, None]
    n = np.arange(n_in)[None, :]
    m = np.cos(np.pi * k * (2 * n + 1) / (2 * n_in)) * np.sqrt(2.0 / n_in)
    m[0] /= np.sqrt(2.0)
    m.setflags(write=False)
    return m


@dataclasses.dataclass(frozen=True)
class FeatureConfig:
    """Every setting the features need; a model file carries one, so training and serving agree.

    Validates itself on construction and raises :class:`ConfigError` naming the bad value.
    """

    sample_rate_hz: float = setting(SAMPLE_RATE_HZ, 'Input sample rate [Hz]', low=1.0)
    window: int = setting(WINDOW, 'Samples per estimate: the last window samples', low=2)
    frame: int = setting(256, 'STFT frame length = FFT size [samples]', low=2)
    hop: int = setting(32, 'STFT hop [samples]', low=1)
    n_mels: int = setting(64, 'HTK-mel bands over fmin_hz..fmax_hz', low=1)
    fmin_hz: float = setting(0.0, 'Lower edge of the mel filterbank [Hz]', low=0.0)
    fmax_hz: float = setting(500.0, 'Upper edge of the mel filterbank [Hz]', low=0.0)
    power: float = setting(2.0, 'Exponent of the STFT magnitude (2: power)', low=1e-6)
    center: bool = setting(True, 'Centred framing (frame // 2 padded on both sides)')
    pad_mode: str = setting('constant', 'Padding of centred framing: constant = zeros',
                            choices=PAD_MODES)
    mel_norm: str = setting(None, 'None: triangles of peak 1; slaney: unit area',
                            choices=MEL_NORMS, kind=str)
    drop_low: int = setting(5, 'Lowest mel bands dropped (drift lives there)', low=0)
    drop_high: int = setting(14, 'Highest mel bands dropped', low=0)
    representation: str = setting('ms', 'Feature kind', choices=REPRESENTATIONS)
    n_mfcc: int = setting(20, 'MFCC coefficients kept (representation mfcc)', low=1)
    raw_decimation: int = setting(
        2, 'Averaging factor of the raw representation (2: 256 samples at 2 ms)', low=1)
    log_floor: float = setting(1e-10, 'Added to the mel power before the log [N^2]',
                               low=1e-300)

    def __post_init__(self):
        settings.validate(self)

        def bad(name, why):
            raise ConfigError(f'FeatureConfig.{name}={getattr(self, name)!r}: {why}')

        if self.window < self.frame:
            bad('window', f'must be >= frame ({self.frame})')
        if self.hop > self.frame:
            bad('hop', f'must be in 1..frame ({self.frame})')
        if self.fmax_hz > self.sample_rate_hz / 2:
            bad('fmax_hz', f'must be <= Nyquist ({self.sample_rate_hz / 2} Hz)')
        if self.fmax_hz <= self.fmin_hz:
            bad('fmax_hz', f'must be > fmin_hz ({self.fmin_hz})')
        if self.drop_low + self.drop_high >= self.n_mels:
            bad('drop_low', f'drop_low + drop_high ({self.drop_low} + {self.drop_high}) leaves '
                f'no band of n_mels={self.n_mels}')
        if self.n_mfcc > self.n_mels:
            bad('n_mfcc', f'must be in 1..n_mels ({self.n_mels})')
        if self.window % self.raw_decimation:
            bad('raw_decimation', f'must be >= 1 and divide window ({self.window})')
        if self.center and self.pad_mode == 'reflect' and self.window <= self.frame // 2:
            bad('window', 'reflect padding needs window > frame // 2')
        empty = np.flatnonzero(_filterbank(self).max(axis=1) <= 0)
        if empty.size:
            bad('n_mels', f'mel bands {[int(i) + 1 for i in empty]} (1-based) contain no FFT '
                f'bin at frame={self.frame}, sample_rate_hz={self.sample_rate_hz}')

    # ----- derived quantities -------------------------------------------------------------
    @property
    def n_frames(self):
        """STFT frames per window (17 by default)."""
        if self.center:
            return 1 + self.window // self.hop
        return 1 + (self.window - self.frame) // self.hop

    @property
    def kept_bands(self):
        """0-based indices of the kept mel bands (5..49 by default)."""
        return np.arange(self.drop_low, self.n_mels - self.drop_high)

    @property
    def shape(self):
        """Shape of :func:`features` for one window, e.g. ``(17, 45)`` or ``(256,)``."""
        if self.representation == 'raw':
            return (self.window // self.raw_decimation,)
        if self.representation == 'ms':
            return (self.n_frames, len(self.kept_bands))
        if self.representation == 'mfcc':
            return (self.n_frames, self.n_mfcc)
        return (self.n_frames, len(stft_bins(self)))

    def to_dict(self):
        """JSON-serialisable dict (the form stored in model files)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data):
        """Build from :meth:`to_dict` output; unknown keys raise :class:`ConfigError`."""
        if not isinstance(data, dict):
            raise ConfigError(f'feature config must be a dict, got {type(data).__name__}')
        return settings.from_mapping(cls, data, 'feature config keys')

    def replace(self, **changes):
        """A copy with ``changes`` applied (validated)."""
        return dataclasses.replace(self, **changes)


DEFAULT_CONFIG = FeatureConfig()
