"""Step-response metrics: known delays and overshoot are measured back."""

from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.evaluation.lag import HOLD_S, step_response

MODELS = Path(__file__).resolve().parent.parent / 'models'


def _square(n=8000, period=2000, lo=1.5, hi=4.0):
    cmd = np.where((np.arange(n) // period) % 2 == 0, lo, hi)
    steps = list(range(0, n, period))
    return cmd, steps


def test_pure_delay_and_offset_are_separated():
    cmd, steps = _square()
    a = np.exp(-1 / 50.0)                       # 50 ms first-order response
    ref = lfilter([1 - a], [1, -a], cmd, zi=[a * cmd[0]])[0]
    est = np.r_[np.full(120, ref[0]), ref[:-120]] + 2.0    # 120 ms late and 2 N offset
    r = step_response(ref, est, steps)
    assert r['steps'] == 3
    assert r['delay_50_s'] == pytest.approx(0.120, abs=0.002)
    assert r['delay_90_s'] == pytest.approx(0.120, abs=0.002)
    assert r['overshoot'] == pytest.approx(0.0, abs=0.01)


def test_overshoot_and_slower_response():
    cmd, steps = _square()
    a_ref = np.exp(-1 / 20.0)
    ref = lfilter([1 - a_ref], [1, -a_ref], cmd, zi=[a_ref * cmd[0]])[0]
    # an underdamped second-order estimate: overshoots and reaches 90 % later than 50 %
    w, z = 2 * np.pi * 3.0 / 1000.0, 0.3
    b = [w * w]
    den = [1 + 2 * z * w + w * w, -2 - 2 * z * w, 1]
    est = lfilter(b, den, cmd - cmd[0]) + cmd[0]
    r = step_response(ref, est, steps)
    assert r['overshoot'] > 0.2
    assert r['delay_90_s'] >= r['delay_50_s'] > 0.03


def test_skips_steps_without_estimate_and_validates():
    cmd, steps = _square()
    est = cmd.astype(float).copy()
    est[:2500] = np.nan                         # estimate starts late: only the last step
    r = step_response(cmd.astype(float), est, steps)
    assert r['steps'] == 1
    with pytest.raises(InputError, match='same length'):
        step_response(np.zeros(10), np.zeros(11), [0, 5])
    with pytest.raises(InputError, match='at least two increasing'):
        step_response(np.zeros(10), np.zeros(10), [5])


def test_a_brief_excursion_is_not_the_crossing():
    cmd, steps = _square()
    a = np.exp(-1 / 50.0)
    ref = lfilter([1 - a], [1, -a], cmd, zi=[a * cmd[0]])[0]
    est = np.r_[np.full(100, ref[0]), ref[:-100]]            # 100 ms late
    spiked = est.copy()
    for s in steps[1:]:                                      # a 10 ms jump to the new level
        spiked[s + 5:s + 15] = cmd[s]
    clean, r = step_response(ref, est, steps), step_response(ref, spiked, steps)
    assert clean['delay_90_s'] == pytest.approx(0.100, abs=0.002)
    assert r['delay_90_s'] == pytest.approx(clean['delay_90_s'], abs=1e-9)
    assert r['delay_50_s'] == pytest.approx(clean['delay_50_s'], abs=1e-9)
    # held for longer than HOLD_S it is the response
    held = est.copy()
    for s in steps[1:]:
        held[s + 5:s + 5 + int(2 * HOLD_S * 1000)] = cmd[s]
    assert step_response(ref, held, steps)['delay_90_s'] < 0.0


def test_medians_means_and_every_step():
    cmd, steps = _square(n=10000)
    a = np.exp(-1 / 50.0)
    ref = lfilter([1 - a], [1, -a], cmd, zi=[a * cmd[0]])[0]
    est = ref.copy()
    lags = [40, 60, 200, 50]                                 # one odd step
    for s, lag in zip(steps[1:], lags):
        est[s:s + 2000] = np.r_[np.full(lag, ref[s - 1]), ref[s:s + 2000 - lag]]
    r = step_response(ref, est, steps)
    per = [row['delay_50_s'] for row in r['per_step']]
    assert r['steps'] == 4 and per == pytest.approx([x / 1000 for x in lags], abs=0.002)
    assert r['delay_50_s'] == pytest.approx(0.055, abs=0.002)          # the median
    assert r['mean']['delay_50_s'] == pytest.approx(0.0875, abs=0.002)


@pytest.mark.slow
def test_the_shipped_fused_model_is_no_slower_than_the_lowpass_on_simulated_steps(tmp_path):
    """Issue 20's 'keep the lag': the shipped re-calibrating fused model against the 5 Hz
    low-pass on the lag experiment's quick force-step trials (1.5 N <-> 4 N in contact,
    simulated here), median 90 % delay over every step. Measured: 0.055 / 0.055 s (quick),
    0.059 / 0.059 s (the full run's three trials): in steady contact after the re-fit the
    tracker stays within its deadband, the estimate is the low-pass minus the zero."""
    from grinding_force_estimator.estimator.model_file import load_model
    from grinding_force_estimator.evaluation.lag import summarise
    from grinding_force_estimator.experiments.lag import LAG_PERIOD_S, lag_trials
    from grinding_force_estimator.training.network import build_estimator
    trials = lag_trials(tmp_path, quick=True, progress=lambda _: None)
    delays = {}
    for name, est in (('lpf', build_estimator('lpf')),
                      ('fused', load_model(MODELS / 'fused.npz'))):
        rows = []
        for t in trials:
            stop = int(t['steps'][-1]) + int(round(LAG_PERIOD_S * 1000))
            full = np.full(t['wrist'].size, np.nan)
            full[est.warmup_samples:] = est.estimate_signal(t['wrist'])
            rows += step_response(t['reference'][:stop], full[:stop], t['steps'])['per_step']
        delays[name] = summarise(rows)
    assert delays['fused']['steps'] == delays['lpf']['steps'] >= 4
    assert delays['fused']['delay_90_s'] <= delays['lpf']['delay_90_s'], delays
