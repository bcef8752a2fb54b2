"""The fused estimator's bias observer: learns an offset, gates, converges, stays finite."""

import math

import numpy as np
import pytest

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.estimator.forward import Normalisation
from grinding_force_estimator.training.network import build_estimator
from grinding_force_estimator.estimator.runtime import make_fused
from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator.fusion import BiasObserver
from grinding_force_estimator.estimator.fusion_config import FusionConfig

RNG = np.random.default_rng(11)


def _run(obs, force, offset, ms_noise=0.3, ms_bias=0.0):
    out = []
    for f in force:
        y_lp = f + offset
        out.append(obs.update(y_lp, y_lp, f + ms_bias + RNG.normal(0, ms_noise)))
    return np.array(out)


def test_learns_a_constant_offset_quickly_and_then_slowly():
    obs = BiasObserver(FusionConfig())
    force = np.full(3000, 3.0)
    out = _run(obs, force, offset=2.0)
    assert obs.state == 'learning'
    # within 0.1 s the prior has collapsed onto the data; after 3 s the mean is well learned
    assert abs(out[100] - 3.0) < 0.2
    assert abs(obs.bias - 2.0) < 0.05
    assert np.sqrt(np.mean((out[1000:] - 3.0) ** 2)) < 0.05


def test_tracks_a_slow_drift():
    obs = BiasObserver(FusionConfig(bias_tau_s=2.0))
    n = 20000
    drift = np.linspace(0.0, 2.0, n)          # 0.1 N/s
    out = []
    for i in range(n):
        out.append(obs.update(3.0 + drift[i], 3.0 + drift[i], 3.0 + RNG.normal(0, 0.3)))
    assert abs(out[-1] - 3.0) < 0.3           # lag ~ tau * rate = 0.2 N
    assert abs(obs.bias - 2.0) < 0.3


@pytest.mark.parametrize('y_lp, y_slow, y_ms, state', [
    (3.0, 3.0, None, 'warming_up'),
    (0.2, 0.2, 0.1, 'no_contact'),
    (3.0, 3.0, 30.0, 'out_of_range'),
    (3.0, 1.0, 3.0, 'unsteady'),
])
def test_gates_keep_the_bias(y_lp, y_slow, y_ms, state):
    obs = BiasObserver(FusionConfig(force_max_n=10.0), initial_bias_n=0.7)
    for _ in range(100):
        est = obs.update(y_lp, y_slow, y_ms)
    assert obs.state == state
    assert obs.bias == 0.7
    assert est == pytest.approx(y_lp - 0.7)


def test_config_validation_and_round_trip():
    with pytest.raises(ConfigError, match='bias_tau_s=0'):
        FusionConfig(bias_tau_s=0)
    with pytest.raises(ConfigError, match=r'force range \[5.0, 1.0\] is empty'):
        FusionConfig(force_min_n=5.0, force_max_n=1.0)
    with pytest.raises(ConfigError, match="unknown fusion config keys"):
        FusionConfig.from_dict({'gain': 1})
    c = FusionConfig(force_min_n=0.2, bias_tau_s=3.0)
    assert FusionConfig.from_dict(c.to_dict()) == c
    assert FusionConfig.from_dict(FusionConfig().to_dict()).force_max_n == math.inf


def test_fused_estimator_removes_offset_that_lowpass_keeps():
    # an MS "model" that is exact: a network that outputs the label mean; label mean = 3 N
    ms = build_estimator('cnn_ms', normalisation=Normalisation([0.0] * 45, [1.0] * 45,
                                                                     3.0, 1e-9))
    fused = make_fused(ms)
    t = np.arange(6000) / 1000.0
    wrist = 3.0 + 2.0 + 0.5 * np.sin(2 * np.pi * 200 * t)        # true 3 N, 2 N offset
    est = fused.estimate_signal(wrist)
    lpf = build_estimator('lpf').estimate_signal(wrist)
    assert abs(lpf[-1] - 5.0) < 0.05
    assert abs(est[-1] - 3.0) < 0.05
    trace = fused.fused_trace(wrist)
    assert trace['bias'][-1] == pytest.approx(2.0, abs=0.05)
    # the first MS estimate: the first full window's, ms_delay samples after its end
    first = 511 + fused.fusion.ms_delay
    assert np.isnan(trace['ms'][:first]).all() and np.isfinite(trace['ms'][first:]).all()
    assert np.isfinite(est).all()


def test_fused_refuses_stateless_window_api():
    fused = make_fused(build_estimator('cnn_ms'))
    with pytest.raises(ConfigError, match='depends on the history'):
        fused.estimate_windows(np.zeros((2, 512)))
    with pytest.raises(ConfigError, match="wraps a cnn_ms model, not 'fnn'"):
        make_fused(build_estimator('fnn'))


def test_tare_in_air_sets_bias_and_the_no_contact_level():
    obs = BiasObserver(FusionConfig(contact_threshold_n=0.5, air_margin_n=0.3))
    # in the air the reading drifted to 1.2 N and the MS network reads 1.0 N
    obs.tare(1.2, 1.0)
    assert obs.bias == 1.2 and obs.air_level_n == 1.0
    assert obs.contact_threshold_n == pytest.approx(1.3)
    assert obs.update(1.2, 1.2, 1.1) == pytest.approx(0.0)
    assert obs.state == 'no_contact' and obs.bias == 1.2
    obs.update(4.2, 4.2, 3.1)
    assert obs.state == 'learning'


def test_stream_tare():
    ms = build_estimator('cnn_ms', normalisation=Normalisation([0.0] * 45, [1.0] * 45,
                                                                     0.8, 1e-9))
    stream = make_fused(ms).stream()
    with pytest.raises(InputError, match='cannot tare before the first sample'):
        stream.tare()
    t = np.arange(1000) / 1000.0
    for v in 1.5 + 0.3 * np.sin(2 * np.pi * 300 * t):
        stream.push(v)
    assert stream.tare() == pytest.approx(1.5, abs=0.05)
    assert stream.observer.air_level_n == pytest.approx(0.8, abs=1e-6)
    assert stream.push(1.5) == pytest.approx(0.0, abs=0.05)
    # a window model's estimate is drift-free: its tare zeroes only the low-pass fallback
    cnn = build_estimator('cnn_ms')
    plain, untared = cnn.stream(), cnn.stream()
    for v in 1.5 + 0.3 * np.sin(2 * np.pi * 300 * t):
        plain.push(v)
        untared.push(v)
    assert plain.tare() == plain.lowpass == plain.tare_offset_n
    assert plain.fallback() == 0.0 and untared.fallback() == untared.lowpass
    assert plain.push(1.5) == untared.push(1.5)


def _feed(obs, z, n, force=3.0):
    """``n`` steady samples whose MS estimate is off by ``-z`` (so ``y_lp - y_ms = z``)."""
    out = []
    for _ in range(n):
        out.append(obs.update(force, force, force - z))
    return np.array(out)


def test_offset_decision_has_hysteresis_between_the_deadband_and_twice_it():
    # fast observer, no fade: the applied bias is the trusted zero or the raw bias
    obs = BiasObserver(FusionConfig(offset_deadband_n=0.5, bias_tau_s=0.02, offset_fade_s=0.0))
    _feed(obs, 0.75, 500)              # between d and 2d, never above 2d: not an offset
    assert obs.raw_bias == pytest.approx(0.75, abs=1e-3)
    assert obs.bias == 0.0 and not obs.offset_detected   # (the graded ramp applied 0.375)
    _feed(obs, -1.2, 500)              # past 2d: an offset, applied in full
    assert obs.offset_detected and obs.bias == obs.raw_bias == pytest.approx(-1.2, abs=1e-3)
    _feed(obs, -0.75, 500)             # back between d and 2d: the decision holds
    assert obs.offset_detected and obs.bias == pytest.approx(-0.75, abs=1e-3)
    _feed(obs, -0.3, 500)              # below d: withdrawn
    assert not obs.offset_detected and obs.bias == 0.0
    # measured from the trusted zero (the tare), and a tare resets the decision
    _feed(obs, 2.0, 500)
    assert obs.offset_detected
    obs.tare(1.5)
    assert not obs.offset_detected and obs.bias == 1.5
    assert obs.update(4.0, 4.0, None) == pytest.approx(2.5)
    # no deadband: the raw bias always
    plain = BiasObserver(FusionConfig(offset_deadband_n=0.0, bias_tau_s=0.02))
    _feed(plain, 0.3, 500)
    assert plain.bias == plain.raw_bias == pytest.approx(0.3, abs=1e-3)


def test_first_decision_is_immediate_and_later_changes_fade_without_a_jump():
    c = FusionConfig(offset_deadband_n=0.5, bias_tau_s=0.02, offset_fade_s=0.5)
    obs = BiasObserver(c)
    out = _feed(obs, 2.0, 1)                  # the first update: a 2 N offset, at once
    assert obs.offset_detected and obs.bias == obs.raw_bias == pytest.approx(2.0, abs=0.05)
    assert out[-1] == pytest.approx(3.0 - obs.raw_bias)
    later = BiasObserver(c)
    _feed(later, 0.2, 200)                    # first decision: no offset
    assert later.bias == 0.0
    out = _feed(later, 1.5, 1000)             # an offset appears later: faded in over 0.5 s
    assert later.offset_detected
    k = int(np.argmax(out < 3.0 - 1e-9))      # first sample with any correction
    assert np.max(np.abs(np.diff(out[k:]))) < 1.5 / 500 + 0.01   # no jump of the estimate
    assert out[k + 250] == pytest.approx(3.0 - 0.5 * later.raw_bias, abs=0.02)
    assert out[-1] == pytest.approx(1.5, abs=1e-3)
    out = _feed(later, 0.1, 1000)             # gone again: faded out, no jump
    assert not later.offset_detected and later.bias == 0.0 and out[-1] == 3.0
    # the withdrawn bias was ~d = 0.5 N when the decision flipped; what moves per sample is
    # the fast (20 ms) learning, never that 0.5 N at once
    assert np.max(np.abs(np.diff(out))) < 0.1


def test_force_level_dependent_ms_error_in_the_graded_zone_does_not_slow_the_steps():
    """The measured failure of the graded ramp (docs/reproduction.md, lag): an MS model off by
    +0.45 N at 1.5 N and +0.95 N at 4 N, no sensor offset, deadband 0.47 N. The raw bias wanders
    between the two levels' errors after every step; the applied bias must stay put, so the
    fused step response is the low-pass's."""
    from grinding_force_estimator.evaluation.lag import step_response
    fs, period = 1000, 2000
    c = FusionConfig(offset_deadband_n=0.465, steady_band_n=0.45, settle_samples=20)
    level = np.repeat([1.5, 4.0, 1.5, 4.0, 1.5, 4.0], period)
    ref = LowPassFilter(15.0, fs).filter(level)          # the contact force's own rise
    lp = LowPassFilter(c.lpf_cutoff_hz, fs).filter(ref)
    slow = LowPassFilter(c.slow_cutoff_hz, fs).filter(ref)
    ms_err = np.where(ref > 2.75, 0.95, 0.45)
    ms = LowPassFilter(2.0, fs).filter(ref + ms_err)     # the MS model lags
    obs = BiasObserver(c)
    est, bias, raw = np.empty(ref.size), np.empty(ref.size), np.empty(ref.size)
    for i in range(ref.size):
        est[i] = obs.update(lp[i], slow[i], ms[i] if i >= 511 else None)
        bias[i], raw[i] = obs.bias, obs.raw_bias
    steps = np.arange(period, ref.size, period)
    after = slice(period, None)
    assert np.ptp(raw[after]) > 0.1 and np.max(np.abs(raw[after])) > 0.465  # in the zone
    assert np.all(bias == 0.0)
    fused, lpf = step_response(ref, est, steps), step_response(ref, lp, steps)
    assert fused['steps'] == lpf['steps'] == 4
    assert fused['delay_90_s'] == pytest.approx(lpf['delay_90_s'], abs=1e-9)


def test_deadband_leaves_the_lowpass_under_a_per_trial_ms_error_and_removes_an_offset():
    force = np.full(4000, 3.0)
    plain = BiasObserver(FusionConfig(offset_deadband_n=0.5))
    out = _run(plain, force, offset=0.0, ms_noise=0.1, ms_bias=0.3)
    assert abs(plain.raw_bias + 0.3) < 0.05       # learned the MS model's own error ...
    assert plain.bias == 0.0 and out[-1] == 3.0   # ... but does not apply it
    shifted = BiasObserver(FusionConfig(offset_deadband_n=0.5))
    out = _run(shifted, force, offset=2.0, ms_noise=0.1, ms_bias=0.3)
    assert abs(out[-1] - 3.3) < 0.05 and shifted.bias == shifted.raw_bias


def test_first_update_waits_for_settle_samples_and_averages_them():
    c = FusionConfig(settle_samples=20)
    obs = BiasObserver(c)
    # one MS excursion (z = 2 N for one sample) between gate closures is never learned
    for _ in range(3):
        obs.update(3.0, 3.0, 0.1)
        obs.update(5.0, 5.0, 3.0)                  # z = 2 for one sample
        assert obs.state == 'settling' and obs.bias == 0.0
    for _ in range(18):
        obs.update(5.0, 5.0, 3.0)
    assert obs.state == 'settling' and obs.bias == 0.0 and not obs.learned
    zs = [2.0 + 0.1 * k for k in range(-10, 10)]   # mean 1.95 is learned in one update
    obs.reset()
    for z in zs:
        obs.update(3.0 + z, 3.0 + z, 3.0)
    assert obs.learned and obs.state == 'learning'
    assert obs.bias == pytest.approx(float(np.mean(zs)), abs=1e-3)
    # once learned, a new opening learns from its first sample
    obs.update(3.0, 3.0, 0.1)
    obs.update(5.0, 5.0, 3.0)
    assert obs.state == 'learning'


def test_restart_keeps_what_was_learned():
    obs = BiasObserver(FusionConfig())
    _run(obs, np.full(2000, 3.0), offset=1.0, ms_noise=0.05)
    bias, p = obs.bias, obs.p
    obs.restart()
    assert obs.bias == bias and obs.p == p and obs.learned and obs.state == 'warming_up'


@pytest.mark.parametrize('kw, match', [
    ({'settle_samples': 0}, r'settle_samples=0: must be >= 1'),
    ({'settle_samples': 2.5}, r'settle_samples=2.5'),
    ({'offset_deadband_n': -0.1}, r'offset_deadband_n=-0.1: must be >= 0'),
    ({'offset_deadband_n': math.inf}, r'offset_deadband_n=inf'),
    ({'offset_fade_s': -1.0}, r'offset_fade_s=-1.0: must be >= 0'),
    ({'offset_fade_s': math.inf}, r'offset_fade_s=inf'),
])
def test_new_settings_are_validated(kw, match):
    with pytest.raises(ConfigError, match=match):
        FusionConfig(**kw)


def test_config_from_training_reads_the_ms_models_facts():
    from grinding_force_estimator.estimator import fusion_config as F
    c = F.config_from_training({'val_rmse': 0.135, 'label_min_n': 0.2, 'label_max_n': 6.9})
    assert c.offset_deadband_n == pytest.approx(F.DEADBAND_PER_VAL_RMSE * 0.135)
    assert (c.force_min_n, c.force_max_n) == (0.2, 6.9)
    assert c.settle_samples == F.TUNED_SETTLE_SAMPLES
    assert c.steady_band_n == F.TUNED_STEADY_BAND_N
    bare = F.config_from_training({'val_rmse': None, 'label_min_n': 'x'},
                                  contact_threshold_n=0.7)
    assert bare.offset_deadband_n == 0.0 and bare.force_min_n == -math.inf
    assert bare.contact_threshold_n == 0.7
    assert F.offset_deadband_from_validation(float('nan')) == 0.0
    # make_fused without a config uses them (the demo's path)
    ms = build_estimator('cnn_ms', meta={'training': {'val_rmse': 0.1}})
    assert make_fused(ms).fusion.offset_deadband_n == pytest.approx(0.4)
    # a model trained with the spectral shift (the law recipe): half the factor
    c = F.config_from_training({'val_rmse': 0.3, 'shift_bands': 3.0})
    assert c.offset_deadband_n == pytest.approx(F.DEADBAND_PER_VAL_RMSE_SHIFTED * 0.3) \
        == pytest.approx(0.6)


def test_stream_equals_batch_with_settling_and_deadband():
    ms = build_estimator('cnn_ms', normalisation=Normalisation([0.0] * 45, [1.0] * 45,
                                                                     3.0, 0.3))
    fused = make_fused(ms, FusionConfig(settle_samples=30, offset_deadband_n=0.3,
                                          steady_band_n=0.45))
    rng = np.random.default_rng(3)
    t = np.arange(3000) / 1000.0
    wrist = 5.0 + 0.4 * np.sin(2 * np.pi * (200 + 30 * t) * t) + rng.normal(0, 0.05, t.size)
    batch = fused.fused_trace(wrist)
    stream = fused.stream()
    online = np.array([stream.push(v) for v in wrist])
    np.testing.assert_allclose(online, batch['estimate'], rtol=0, atol=1e-9)
    assert np.isfinite(batch['raw_bias']).all()
    codes = set(batch['state'].tolist())
    assert BiasObserver.STATES.index('settling') in codes


def test_in_air_learning_only_when_enabled():
    off = BiasObserver(FusionConfig(force_min_n=0.5, force_max_n=7.0, settle_samples=10))
    on = BiasObserver(FusionConfig(force_min_n=0.5, force_max_n=7.0, settle_samples=10,
                                   air_learning_max_n=0.2))
    for _ in range(200):             # in the air: the wrist reads its 2 N offset, MS ~0 N
        off.update(2.0, 2.0, 0.03)
        on.update(2.0, 2.0, 0.03)
    assert off.state == 'no_contact' and off.bias == 0.0
    assert on.state == 'learning' and on.bias == pytest.approx(1.97, abs=1e-3)
    on.update(2.3, 2.3, 0.35)        # between air and contact: no learning
    assert on.state == 'no_contact'
    c = FusionConfig(air_learning_max_n=0.2)
    assert FusionConfig.from_dict(c.to_dict()) == c
    assert FusionConfig().to_dict()['air_learning_max_n'] is None
    from grinding_force_estimator.estimator import fusion_config as F
    air = F.config_from_training({'air_windows': True})     # reads ~0 N in the air
    assert air.air_zero and air.offset_deadband_n == 0.0
    assert not F.config_from_training({'air_windows': False}).air_zero
    assert F.config_from_training({'air_windows': False}).air_learning_max_n == -math.inf
