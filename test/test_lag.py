"""Step-response metrics: known delays and overshoot are measured back."""

import numpy as np
import pytest
from scipy.signal import lfilter

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.evaluation.lag import step_response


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
