"""Self-diagnosis: dominant frequency, each validity reason, thresholds from training."""

import math

import numpy as np
import pytest

from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.diagnosis import (ValidityConfig, ValidityMonitor,
                                                dominant_frequency_hz)
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.features import DEFAULT_CONFIG, FeatureConfig, features


def _tone(freq, n=512, amp=1.0):
    t = np.arange(n) / 1000.0
    return 3.0 + amp * np.sin(2 * np.pi * freq * t)


@pytest.mark.parametrize('freq', [80.0, 150.0, 230.0, 300.0])
def test_dominant_frequency_within_one_band(freq):
    f = dominant_frequency_hz(features(_tone(freq)), DEFAULT_CONFIG)
    assert abs(f - freq) < 10.0


def test_dominant_frequency_needs_log_mel():
    with pytest.raises(ConfigError, match="needs log-mel features"):
        dominant_frequency_hz(np.zeros((17, 87)), FeatureConfig(representation='stft'))


def _monitor(**kw):
    cfg = ValidityConfig(spindle_hz_min=120.0, spindle_hz_max=300.0, lateral_max_n=1.0, **kw)
    return ValidityMonitor(cfg, DEFAULT_CONFIG)


def test_held_features_are_not_read_again():
    """fresh=False (the fused estimator's held estimate): the frequency of the last fresh
    features is kept, whatever the buffer holds now; after a reset it is computed."""
    mon = _monitor()
    assert mon.update(3.0, features(_tone(230.0))) == 'ok'
    out = features(_tone(60.0))
    assert mon.update(3.0, out, fresh=False) == 'ok'
    assert mon.update(3.0, out, fresh=True) == 'spindle_out_of_range'
    mon.reset()
    assert mon.update(3.0, out, fresh=False) == 'spindle_out_of_range'


def test_each_reason():
    mon = _monitor()
    assert mon.update(None) == 'warming_up' and not mon.valid
    assert mon.update(3.0, features(_tone(230.0))) == 'ok' and mon.valid
    assert abs(mon.frequency_hz - 230.0) < 10.0
    assert mon.update(3.0, features(_tone(60.0))) == 'spindle_out_of_range'
    assert mon.update(0.1, features(_tone(300.0))) == 'no_contact'
    mon.reset()
    for _ in range(2000):
        reason = mon.update(3.0, features(_tone(230.0)), fx=3.0, fy=0.0)
    assert reason == 'lateral_motion'
    # the lateral force is low-passed: one spike does not trip it
    mon.reset()
    mon.update(3.0, None, fx=0.0)
    assert mon.update(3.0, None, fx=30.0) == 'ok'


def test_from_training_metadata():
    cfg = ValidityConfig.from_training({'spindle_hz_range': [130.0, 290.0],
                                        'lateral_max_n': 0.4})
    assert (cfg.spindle_hz_min, cfg.spindle_hz_max, cfg.lateral_max_n) == (130.0, 290.0, 0.4)
    open_cfg = ValidityConfig.from_training({})
    assert open_cfg.spindle_hz_max == math.inf
    with pytest.raises(ConfigError, match='spindle range .* is empty'):
        ValidityConfig(spindle_hz_min=300.0, spindle_hz_max=100.0)


def test_stream_exposes_features_for_the_monitor():
    est = build_estimator('cnn_ms')
    stream = est.stream()
    signal = _tone(230.0, n=600)
    for v in signal[:511]:
        assert stream.push(v) is None
        assert stream.last_features is None
    stream.push(signal[511])
    np.testing.assert_allclose(stream.last_features, features(signal[:512]), atol=1e-12)
