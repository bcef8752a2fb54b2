"""The one first-order low-pass: the difference equation, seeding, the whole-signal path."""

import numpy as np
import pytest

from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.estimator.filters import LowPassFilter


def test_discrete_form_and_seeding():
    lpf = LowPassFilter(5.0, 1000.0)
    a = np.exp(-2 * np.pi * 5.0 / 1000.0)
    assert lpf.a == a and lpf.b == 1.0 - a
    assert lpf.update(3.0) == 3.0                     # seeded with the first sample
    assert lpf.update(4.0) == a * 3.0 + (1.0 - a) * 4.0
    lpf.reset()
    assert lpf.y is None and lpf.update(7.0) == 7.0
    zero = LowPassFilter(5.0, 1000.0, initial=0.0)
    assert zero.update(1.0) == 1.0 - a


def test_step_response_is_first_order():
    step = LowPassFilter(5.0).filter(np.r_[0.0, np.ones(999)])
    # 63 % after one time constant (1 / (2 pi 5) s = 31.8 ms)
    assert step[32] == pytest.approx(1 - np.exp(-32 / 31.83), abs=0.01)


@pytest.mark.parametrize('initial', [None, 0.0, 2.5])
def test_whole_signal_equals_sample_by_sample(initial):
    x = np.random.default_rng(0).normal(3.0, 1.0, (2000, 3))
    batch = LowPassFilter(7.0, 1000.0, initial=initial).filter(x, axis=0)
    for col in range(3):
        f = LowPassFilter(7.0, 1000.0, initial=initial)
        online = np.array([f.update(v) for v in x[:, col]])
        np.testing.assert_allclose(batch[:, col], online, rtol=0, atol=1e-12)


def test_refusals():
    with pytest.raises(ConfigError, match='cutoff_hz=600'):
        LowPassFilter(600, 1000.0)
    with pytest.raises(ConfigError, match='sample_rate_hz=0'):
        LowPassFilter(5.0, 0)
    lpf = LowPassFilter()
    lpf.update(1.0)
    for bad in (float('nan'), float('inf'), -float('inf')):
        with pytest.raises(InputError, match='non-finite'):
            lpf.update(bad)
    assert lpf.y == 1.0                                # the state was not touched
    with pytest.raises(InputError, match='non-finite'):
        lpf.filter([1.0, float('nan')])
