"""The frequency-map floor: exact when force sets the frequency, and as large as the friction
spread when the frequency encodes mu F; the peak finder reads a line to a fraction of a bin."""

import numpy as np
import pytest

from grinding_force_estimator.errors import InputError
from grinding_force_estimator.experiments import floor as FL
from grinding_force_estimator.training.dataset import Trial

FS = 1000.0


def _trial(name, force_n, mu_scale=1.0, seconds=3.0, split='train'):
    n = int(seconds * FS)
    t = np.arange(n) / FS
    f = 315.0 - 40.0 * force_n * mu_scale                 # the simulator's law, about
    wrist = force_n + 0.5 * np.sin(2 * np.pi * f * t)
    stamps = (np.arange(n) * 1_000_000).astype(np.int64)
    return Trial(name, split, wrist, np.full(n, force_n), stamps,
                 (int(stamps[600]), int(stamps[-1])),
                 {'kind': 'hold', 'force_command_n': force_n, 'z_command_mm': 0.0})


def test_peak_frequency_to_a_fraction_of_a_bin():
    t = np.arange(512) / FS
    for f in (123.4, 236.0, 301.7):
        w = np.sin(2 * np.pi * f * t) + 2.0
        assert FL.spectral_peak_hz(w[None, :])[0] == pytest.approx(f, abs=0.05)
    with pytest.raises(InputError, match='expected finite'):
        FL.spectral_peak_hz(np.full((1, 512), np.nan))


def test_exact_law_has_no_floor_and_friction_spread_makes_one():
    levels = np.linspace(0.5, 6.5, 9)
    train = [_trial(f'tr{i}', f) for i, f in enumerate(levels)]
    test = [_trial(f'te{i}', f + 0.25, split='test') for i, f in enumerate(levels[:-1])]
    exact = FL.floor_of_trials(train, test, stride=100)
    assert exact['rmse'] < 0.01 and exact['test_trials'] == 8
    assert set(exact['per_level']) == {f'{f + 0.25:g}' for f in levels[:-1]}
    rng = np.random.default_rng(3)
    spread = [_trial(f's{i}', f, 1 + rng.normal(0, 0.08), split='test')
              for i, f in enumerate(np.tile(levels, 3))]
    noisy = FL.floor_of_trials(train, spread, stride=100)
    # the error of a trial is mu's relative error times about F: 0.08 x rms force
    expected = 0.08 * np.sqrt(np.mean(levels ** 2))
    assert 0.5 * expected < noisy['rmse'] < 1.5 * expected
    lines = '\n'.join(FL.floor_lines(noisy))
    assert f'RMSE {noisy["rmse"]:.3f} N' in lines and '| 6.5 |' in lines


def test_too_few_trials_are_refused():
    with pytest.raises(InputError, match='needs >= 2 training'):
        FL.floor_of_trials([_trial('a', 1.0)], [_trial('b', 2.0, split='test')], stride=100)
