"""The re-calibrating bias observer (FusionConfig.air_zero): air zeros, law re-fit, drift."""

import math

import numpy as np
import pytest

from grinding_force_estimator.errors import ConfigError
from grinding_force_estimator.estimator import fusion
from grinding_force_estimator.estimator.air_noise import (AIR_SLOPE_NOISE_N_PER_S,
                                                          air_slope_floor, two_zero_rate_sigma)
from grinding_force_estimator.estimator.fusion import BiasObserver
from grinding_force_estimator.estimator.fusion_config import FusionConfig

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


def test_an_ms_reading_the_free_running_spindle_slightly_high_still_gives_zeros():
    # some trials' MS reads 0.17-0.25 N in the air: it crosses air_ms_max_n (0.2 N) every
    # 50 ms; the hysteresis keeps the air phase until a real contact
    f, ms = session([3.0, 3.0], air_s=1.5)
    flicker = np.where((np.arange(f.size) // 50) % 2 == 0, 0.17, 0.25)
    ms = np.where(f > 0, ms, flicker)
    obs = BiasObserver(FusionConfig(air_zero=True))
    est = run(obs, f, np.full(f.size, 1.0), ms)
    contact = f > 0
    assert obs.zeros >= 2
    assert np.abs(est[contact] - f[contact]).max() < 1e-9


def test_a_weight_taken_off_just_before_the_first_approach_still_zeroes_the_first_contact():
    # the mass comes off over 0.3 s, 1.3 s before the touch-down: the samples after the step
    # form the new air phase at once, confirmed when the MS has not risen 1 s later
    n_air = 1900
    step = np.clip((np.arange(n_air) - 600) / 300.0, 0.0, 1.0)
    lp_air = 1.5 * (0.5 - 0.5 * np.cos(np.pi * step))
    f = np.concatenate([np.zeros(n_air), np.full(8000, 3.0)])
    ms = np.concatenate([np.full(n_air + 300, 0.03), np.full(7700, 3.03)])
    error = np.concatenate([lp_air, np.full(8000, 1.5)])
    obs = BiasObserver(FusionConfig(air_zero=True))
    est = run(obs, f, error, ms)
    late = np.arange(f.size) > n_air + 1000
    assert obs.zeros == 2 and abs(obs.rate) < 1e-9    # the settling after a step: no drift
    assert np.abs(est[late] - f[late]).max() < 1e-6


def test_a_step_the_ms_confirms_within_the_block_is_a_touch_down_not_a_zero():
    n_air = 1000
    f = np.concatenate([np.zeros(n_air), np.full(3000, 2.0)])
    ms = np.concatenate([np.full(n_air + 300, 0.03), np.full(2700, 1.2)])
    obs = BiasObserver(FusionConfig(air_zero=True))
    est = run(obs, f, np.full(f.size, 0.5), ms)
    assert obs.zeros == 1 and obs.bias == pytest.approx(0.5, abs=1e-9)
    assert est[-1] == pytest.approx(2.0, abs=1e-9)


def test_an_ms_dip_in_a_light_contact_starts_no_air_phase():
    f, ms = session([0.6], air_s=1.5, contact_s=20.0)
    dips = (f > 0) & ((np.arange(f.size) // 300) % 5 == 0)     # 0.3 s dips, every 1.5 s
    ms = np.where(dips, 0.15, ms)
    obs = BiasObserver(FusionConfig(air_zero=True))
    states = []
    for a, m in zip(f - 1.0, ms):
        obs.update(a, a, m)
        states.append(obs.state)
    assert obs.zeros == 1
    assert not {'air', 'air_zero'} & set(states[1600:21400])


def test_an_ms_error_within_the_deadband_leaves_the_low_pass_minus_the_zero():
    # on a clean sensor the MS law wanders by 0.05 N in contact (motor heating): within the
    # tracker's deadband, the output is the low-pass minus the air zero, exactly
    f, ms = session([3.0], air_s=1.5, contact_s=30.0)
    t = np.arange(f.size) / FS
    ms = ms + np.where(f > 0, 0.05 * np.sin(2 * np.pi * t / 20.0), 0.0)
    wander = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1))
    est = run(wander, f, np.full(f.size, 0.3), ms)
    assert np.abs(est - f)[f > 0].max() < 1e-9
    follows = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.0))
    est0 = run(follows, f, np.full(f.size, 0.3), ms)
    assert np.abs(est0 - f)[f > 0].max() > 0.02


def test_the_slope_within_one_air_phase_is_believed_only_beyond_its_noise_floor():
    rng = np.random.default_rng(0)
    f, ms = session([3.0], air_s=1.5)
    wander = np.convolve(rng.normal(0, 0.03, f.size), np.ones(100) / 100, 'same')
    obs = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1))
    run(obs, f, wander, ms)
    assert obs.rate == 0.0
    t = np.arange(f.size) / FS
    ramp = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1))
    run(ramp, f, 0.1 * t, ms)
    assert ramp.rate == pytest.approx(0.1, abs=0.012)


def test_the_slope_floor_is_the_measured_slope_noise_at_the_phase_s_length():
    assert air_slope_floor(0.5) == air_slope_floor(0.9) == AIR_SLOPE_NOISE_N_PER_S
    # scripts/air_slope_noise.py: rms 0.0093 / 0.0052 / 0.0036 / 0.0026 N/s at 1 / 2 / 4 / 8 s
    for t, rms in ((1.0, 0.0093), (2.0, 0.0052), (4.0, 0.0036), (8.0, 0.0026)):
        assert air_slope_floor(t) == pytest.approx(rms, rel=0.08)
    # a 0.05 N/s drift before the first contact: the rate of a 3 s air phase is within its
    # floor of the ramp (the 0.01 N/s of a 1 s phase would cut it to 0.04)
    for air_s in (3.0, 1.0):
        n = int(air_s * FS) + 10
        f, ms = session([3.0], air_s=air_s)
        obs = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1))
        run(obs, f[:n], 0.05 * np.arange(n) / FS, ms[:n])
        assert obs.zeros == 1
        if air_s == 3.0:        # about 2.5 s of live samples: floor 0.0045 N/s
            assert 0.05 - air_slope_floor(2.0) < obs.rate < 0.05 - air_slope_floor(3.0)
        else:
            assert obs.rate == pytest.approx(0.05 - AIR_SLOPE_NOISE_N_PER_S, abs=1e-9)


def test_a_slow_light_touch_down_is_not_absorbed_into_the_zero():
    # 0.5 N reached over 0.4 s, the MS reading only 0.3 N of it (below the air phase's exit
    # level): a running mean would chase the rise and never see a jump
    n_air, n_rise = 1500, 400
    rise = 0.5 * (0.5 - 0.5 * np.cos(np.pi * np.arange(n_rise) / n_rise))
    f = np.concatenate([np.zeros(n_air), rise, np.full(8000, 0.5)])
    lag = np.concatenate([np.zeros(n_air + 400), np.full(f.size - n_air - 400, 0.3)])
    ms = 0.05 + lag
    obs = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1))
    est = run(obs, f, np.full(f.size, 0.7), ms)
    contact = np.arange(f.size) > n_air + n_rise
    assert obs.zeros == 1 and obs.bias == pytest.approx(0.7, abs=1e-4)   # the guard's
    assert np.abs(est[contact] - f[contact]).max() < 1e-4       # first 25 ms of the rise


def test_the_air_the_ms_window_covered_before_its_first_estimate_gives_the_start_up_zero():
    # the paper's trials: 0.6 s of air, of which the MS (512 ms window) sees only the last
    # 0.1 s; its first "air" vouches for the window, so the samples before it make the zero
    n_warm, n_air = 511, 100
    f = np.concatenate([np.zeros(n_warm + n_air), np.full(5000, 3.0)])
    ms = [None] * n_warm + [0.03] * (n_air + 300) + [3.03] * 4700
    error = np.concatenate([np.full(250, -0.5), np.full(f.size - 250, 2.0)])  # tared late
    obs = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1))
    est = np.array([obs.update(a, a, m) for a, m in zip(f + error, ms)])
    contact = np.arange(f.size) > n_warm + n_air + 300
    assert obs.zeros == 1 and obs.bias == pytest.approx(2.0, abs=1e-9)
    assert np.abs(est[contact] - f[contact]).max() < 1e-9


def test_the_deadband_is_wide_after_a_zero_and_relaxes_with_time_since_it():
    """A 0.2 N MS-law disagreement appearing after the re-fit (the MS reads 0.2 N low from 3 s
    into the contact) on a clean sensor: within the fresh deadband (0.4 N, relaxing towards
    0.1 N with track_fresh_s 10 s: above 0.2 N for 11 s after the zero) nothing moves; late
    in a long contact the same disagreement is tracked."""
    f, ms = session([3.0], air_s=1.5, contact_s=60.0)
    t = np.arange(f.size) / FS
    ms = ms - np.where((f > 0) & (t > 1.5 + 3.0), 0.2, 0.0)
    fresh = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1,
                                      track_fresh_deadband_n=0.4, track_fresh_s=10.0))
    est = run(fresh, f, np.zeros(f.size), ms)
    contact = f > 0
    early = contact & (t < 1.5 + 9.0)
    late = contact & (t > 1.5 + 40.0)
    assert np.abs(est - f)[early].max() < 1e-9
    assert np.abs(est - f)[late].max() > 0.05
    constant = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1))
    est_c = run(constant, f, np.zeros(f.size), ms)
    assert np.abs(est_c - f)[early].max() > 0.01    # the constant deadband moves early


def test_a_rate_from_two_zeros_keeps_the_fresh_deadband_for_longer():
    """The same 0.2 N MS-law disagreement (from 3 s into each 20 s contact) on a clean sensor:
    after one air phase the deadband (0.5 N relaxing to 0.1 N) relaxes with track_fresh_s
    (scaled by the 1.35 s phase's slope floor, 0.79) and is 0.18 N at the contact's end: the
    tracker moves; after two zeros the rate is known to 0.0013 N/s and the relaxation runs at
    TRACK_PACE_MIN (half): 0.25 N at the end, the output is the low-pass minus the zero,
    exactly."""
    f, ms = session([3.0, 3.0], air_s=1.5, contact_s=20.0)
    t = np.arange(f.size) / FS
    contact = f > 0
    first = contact & (t < 22.0)
    since = t - np.where(first, 1.5, 23.0)
    ms = ms - np.where(contact & (since > 3.0), 0.2, 0.0)
    obs = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1,
                                    track_fresh_deadband_n=0.5, track_fresh_s=10.0))
    est = run(obs, f, np.zeros(f.size), ms)
    assert np.abs(est - f)[first].max() > 1e-3     # moving at the end of the first
    assert np.abs(est - f)[contact & ~first].max() < 1e-9
    assert obs.zeros == 2 and obs.rate == 0.0       # the last air phase is still open
    # the two zeros: the means of the first and the second air phase, about 22 s apart
    assert obs.rate_sigma == pytest.approx(two_zero_rate_sigma(22.0), rel=0.03)


def test_the_two_zero_rate_uncertainty_is_the_measured_zero_walk_and_the_rate_s_change():
    # scripts/air_slope_noise.py: a 1 s zero moves by 0.0146 / 0.0291 N rms over 5 / 20 s
    for dt, walk in ((5.0, 0.0146), (20.0, 0.0291)):
        assert two_zero_rate_sigma(dt) * dt == pytest.approx(walk, rel=0.05)
    assert two_zero_rate_sigma(20.0) < air_slope_floor(1.0) / 5
    # a rate that changed between zeros (a drift that is no straight line) is as uncertain
    assert two_zero_rate_sigma(20.0, 0.02) == pytest.approx(0.02, rel=0.01)
    assert two_zero_rate_sigma(20.0, -0.02) == two_zero_rate_sigma(20.0, 0.02)


@pytest.mark.parametrize('held, ends', [(32, False), (33, True)])
def test_one_held_ms_estimate_above_the_air_level_does_not_end_the_air_phase(held, ends):
    """On the hop schedule (ms_every 32) one MS estimate lasts 32 samples: an air phase ends
    only on two estimates above its exit level (33 samples), as one per-sample excursion
    under 20 samples does not end it every sample."""
    cfg = FusionConfig(air_zero=True, ms_every=32, ms_delay=15)
    obs = BiasObserver(cfg)
    n = 1000
    ms = np.full(n, 0.03)
    ms[600:600 + held] = 0.8                # above air_ms_max_n + hysteresis (0.4 N)
    run(obs, np.zeros(n), np.full(n, 1.5), ms)
    assert obs.zeros == (1 if ends else 0)  # the phase ended (its zero out), or runs on
    assert BiasObserver(FusionConfig(air_zero=True))._ms_confirm == 20


def test_heating_that_starts_in_a_heavy_pass_after_light_ones_is_still_followed():
    """Two light contacts (0.6 N: no heating, two zeros agree on no drift, rate_sigma 0.002
    N/s), then 60 s at 5 N with the bridge heating (0.15 N/N through a 60 s lag: 0.5 N by the
    end): the MS law is exact, so every disagreement is the drift. The relaxation at no less
    than TRACK_PACE_MIN of its pace follows it; at the rate's own pace (a sixth) the deadband
    stays wide and lets a third more error through."""
    parts_f = []
    for level, dur in ((0.6, 10.0), (0.6, 10.0), (5.0, 60.0)):
        parts_f += [np.zeros(1500), np.full(int(dur * FS), level)]
    f = np.concatenate(parts_f + [np.zeros(1500)])
    ms = 0.03 + f
    heat = np.zeros(f.size)
    x, a = 0.0, 1.0 / (60.0 * FS)
    for i, v in enumerate(f):
        x += a * (0.15 * v - x)
        heat[i] = x
    last = (np.arange(f.size) > 3 * 1500 + 20_000) & (f > 0)

    def last_rmse(pace_min):
        fusion.TRACK_PACE_MIN = pace_min
        obs = BiasObserver(FusionConfig(air_zero=True, track_deadband_n=0.1,
                                        track_fresh_deadband_n=0.35, track_fresh_s=8.0))
        e = run(obs, f, heat, ms)[last] - f[last]
        return float(np.sqrt(np.mean(e ** 2)))

    shipped = fusion.TRACK_PACE_MIN
    try:
        floored, free = last_rmse(shipped), last_rmse(0.0)
    finally:
        fusion.TRACK_PACE_MIN = shipped
    plain = float(np.sqrt(np.mean(heat[last] ** 2)))     # the low-pass minus the zero
    assert floored < 0.5 * plain and floored < 0.8 * free     # 0.136, 0.182, 0.320 N
