"""The re-calibrating bias observer (FusionConfig.air_zero): air zeros, law re-fit, drift."""

import math

import numpy as np
import pytest

from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.fusion import BiasObserver, FusionConfig

FS = 1000.0


def run(obs, force, error, ms, slow=None):
    """Feed per-sample true force + sensor error as the low-pass (and the slow low-pass),
    and the MS estimate; returns the estimates."""
    lp = np.asarray(force) + np.asarray(error)
    slow = lp if slow is None else slow
    return np.array([obs.update(a, b, m) for a, b, m in zip(lp, slow, ms)])


def session(levels, air_s=1.0, contact_s=10.0, ms_scale=1.0, ms_air=0.03):
    """True force and MS estimate of air phases and held contacts [N], per sample."""
    f, m = [], []
    for level in levels:
        f += [np.zeros(int(air_s * FS)), np.full(int(contact_s * FS), level)]
        m += [np.full(int(air_s * FS), ms_air), np.full(int(contact_s * FS),
                                                        ms_air + ms_scale * level)]
    f.append(np.zeros(int(air_s * FS)))
    m.append(np.full(int(air_s * FS), ms_air))
    return np.concatenate(f), np.concatenate(m)


def test_an_offset_is_measured_exactly_in_the_air_and_removed_in_contact():
    f, ms = session([3.0, 5.0])
    obs = BiasObserver(FusionConfig(air_zero=True))
    est = run(obs, f, np.full(f.size, 2.0), ms)
    contact = f > 0
    assert np.abs(est[contact] - f[contact]).max() < 1e-9
    assert obs.bias == pytest.approx(2.0, abs=1e-9) and obs.state == 'air_zero'
    assert obs.zeros == 2             # the last air phase is still open


def test_a_drift_ramp_is_followed_from_the_air_zeros():
    f, ms = session([2.0, 4.0, 6.0])
    t = np.arange(f.size) / FS
    obs = BiasObserver(FusionConfig(air_zero=True))
    est = run(obs, f, 0.08 * t, ms)
    contact = f > 0
    err = est[contact] - f[contact]
    assert np.sqrt(np.mean(err ** 2)) < 0.03
    assert obs.rate == pytest.approx(0.08, abs=0.005)
    plain = f + 0.08 * t              # what the uncorrected low-pass reads
    assert np.sqrt(np.mean((plain[contact] - f[contact]) ** 2)) > 1.0


def test_another_stone_is_refitted_not_taken_for_an_offset():
    f, ms = session([3.0, 3.0], ms_scale=0.6)       # the MS law reads 40 % low
    obs = BiasObserver(FusionConfig(air_zero=True))
    est = run(obs, f, np.zeros(f.size), ms)
    assert obs.scale == pytest.approx(0.6, abs=1e-6)
    assert np.abs(est - f).max() < 1e-9             # the bias never moved


def test_drift_growing_in_contact_is_tracked_by_the_refitted_ms_law():
    f, ms = session([4.0], contact_s=60.0, ms_scale=0.8)
    t = np.arange(f.size) / FS
    error = np.where(t > 3.0, 0.02 * (t - 3.0), 0.0)    # starts after the re-fit
    obs = BiasObserver(FusionConfig(air_zero=True, track_tau_s=8.0))
    est = run(obs, f, error, ms)
    late = (t > 40) & (f > 0)
    assert np.abs(est[late] - f[late]).max() < 0.05
    assert np.abs(error[late]).max() > 0.7


def test_a_touch_down_before_the_ms_window_sees_it_does_not_enter_the_zero():
    n_air, n_touch = 1000, 300
    f = np.concatenate([np.zeros(n_air), np.full(n_touch, 2.0), np.full(3000, 2.0)])
    ms = np.concatenate([np.full(n_air + n_touch, 0.03), np.full(3000, 2.03)])
    obs = BiasObserver(FusionConfig(air_zero=True))
    states = []
    for a, m in zip(f + 0.5, ms):
        obs.update(a, a, m)
        states.append(obs.state)
    assert obs.bias == pytest.approx(0.5, abs=1e-9)
    assert 'touch_down' in states[n_air:n_air + n_touch]


def test_before_any_zero_nothing_is_learned():
    obs = BiasObserver(FusionConfig(air_zero=True), initial_bias_n=0.1)
    for _ in range(100):
        obs.update(3.0, 3.0, 2.0)
    assert obs.state == 'no_zero' and obs.bias == 0.1


def test_tare_is_a_trusted_zero_and_restart_keeps_it():
    obs = BiasObserver(FusionConfig(air_zero=True))
    obs.update(1.2, 1.2, 0.05)
    obs.tare(1.2, 0.05)
    assert obs.bias == 1.2 and obs.refit_pending and obs.ms_air_n == 0.05
    obs.restart()
    assert obs.bias == 1.2 and obs.zeros == 1


@pytest.mark.parametrize('kw, match', [
    ({'air_zero': True, 'offset_deadband_n': 0.5}, r'offset_deadband_n=0.5: the re-calibrating'),
    ({'scale_min': 2.0, 'scale_max': 1.0}, r'scale range \[2.0, 1.0\] is empty'),
    ({'track_tau_s': 0.0}, r'track_tau_s=0.0: must be >= 0.01'),
    ({'air_zero': 1}, r'air_zero=1: must be true or false'),
])
def test_settings_are_validated(kw, match):
    with pytest.raises(ConfigError, match=match):
        FusionConfig(**kw)


def test_settings_round_trip_through_the_model_file_dict():
    c = FusionConfig(air_zero=True, track_tau_s=20.0, force_max_n=7.0)
    assert FusionConfig.from_dict(c.to_dict()) == c
    assert FusionConfig().to_dict()['force_min_n'] is None
    assert math.isinf(FusionConfig.from_dict({'force_min_n': None}).force_min_n)


def test_a_step_in_the_air_that_the_ms_never_confirms_starts_a_new_air_phase():
    obs = BiasObserver(FusionConfig(air_zero=True))
    lp = np.concatenate([np.zeros(1000), np.full(3000, 1.5)])     # a tare mass taken off
    for a in lp:
        obs.update(a, a, 0.03)
    assert obs.state == 'air_zero' and obs.bias == pytest.approx(1.5, abs=1e-9)
