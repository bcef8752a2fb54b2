#!/usr/bin/env python3
"""The noise of the drift rate measured within one air phase (air_noise.AIR_SLOPE_NOISE_N_PER_S;
not in CI).

The fused estimator takes its first drift rate, before a second air zero exists, from the
least-squares slope of the 5 Hz low-passed reading within one air phase, less a noise floor.
This measures that noise: the clean simulated sensor (``SensorParams()`` defaults: white
noise, quantisation, the slow random walk; true force 0, tared at rest) of 12 seeds derived
from the development seed (``experiments.drift.DEV_SEED``), 120 s each, cut into windows of T
seconds; prints the rms, 68th and 95th percentile of |slope| per T [N/s], and beside them
the shipped model of ``estimator/air_noise.py``, ``AIR_SLOPE_SIGMA_1S_N_PER_S * sqrt((1 - f)
/ T^3 + f / T)`` (white noise low-passed, and a random walk).

It also measures what a rate from two air zeros rests on
(``air_noise.AIR_ZERO_WALK_N_PER_SQRT_S``): the change between the means of two 1 s phases
``dt`` seconds apart, rms [N] and over ``sqrt(dt)`` [N / sqrt(s)], beside the shipped
``two_zero_rate_sigma(dt)``.

Usage: ``.venv/bin/python scripts/air_slope_noise.py`` (about 10 s).
"""

import numpy as np

from grinding_force_estimator.estimator.air_noise import (AIR_SLOPE_SIGMA_1S_N_PER_S,
                                                          AIR_SLOPE_WALK_FRACTION,
                                                          two_zero_rate_sigma)
from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.experiments.drift import DEV_SEED
from grinding_force_estimator.sim import sensor as S

SAMPLES = 120_000
SENSORS = 12
LENGTHS_S = (0.5, 1.0, 2.0, 4.0, 8.0)
GAPS_S = (2.5, 5.0, 10.0, 20.0, 40.0)


def readings():
    """The 5 Hz low-passed air reading [N] of each clean sensor, ``[shape=(SAMPLES,)]``."""
    stamps = np.arange(SAMPLES, dtype=np.int64) * 1_000_000
    for s in range(SENSORS):
        sensor = S.FTSensorModel(S.SensorParams(), seed=DEV_SEED * 100 + s)
        true = np.zeros((SAMPLES, 6))
        sensor.tare(true[:200].mean(axis=0))
        yield LowPassFilter(5.0, 1000.0).filter(sensor.measure_series(true, stamps)[:, 2])


def zero_changes():
    """``{dt [s]: change [N] array}``: the mean of a 1 s phase ``dt`` later less this one's."""
    out = {dt: [] for dt in GAPS_S}
    for lp in readings():
        for dt in GAPS_S:
            m = int(dt * 1000)
            for a in range(2000, SAMPLES - m - 1000, 3000):
                out[dt].append(lp[a + m:a + m + 1000].mean() - lp[a:a + 1000].mean())
    return {dt: np.array(v) for dt, v in out.items()}


def slopes():
    """``{T [s]: |slope| [N/s] array}`` over every window of every sensor."""
    out = {t: [] for t in LENGTHS_S}
    for lp in readings():
        for t in LENGTHS_S:
            m = int(t * 1000)
            x = np.arange(m) / 1000.0
            for a in range(2000, SAMPLES - m, m):   # after the filter's start
                out[t].append(abs(np.polyfit(x, lp[a:a + m], 1)[0]))
    return {t: np.array(v) for t, v in out.items()}


def main():
    res = slopes()
    rms = {t: float(np.sqrt(np.mean(v ** 2))) for t, v in res.items()}
    f = AIR_SLOPE_WALK_FRACTION         # the shipped model (air_noise), against the measurement
    for t, v in res.items():
        fit = AIR_SLOPE_SIGMA_1S_N_PER_S * np.sqrt((1.0 - f) / t ** 3 + f / t)
        print(f'T {t:4.1f} s: |slope| rms {rms[t]:.4f} N/s, 68 % {np.percentile(v, 68):.4f}, '
              f'95 % {np.percentile(v, 95):.4f} (n={v.size}); fit {fit:.4f} '
              f'({fit / rms[t] - 1:+.0%})')
    for dt, v in zero_changes().items():
        r = float(np.sqrt(np.mean(v ** 2)))
        print(f'zeros {dt:4.1f} s apart: change rms {r:.4f} N, over sqrt(dt) '
              f'{r / np.sqrt(dt):.4f} N/sqrt(s), rate {r / dt:.5f} N/s (n={v.size}); '
              f'model {two_zero_rate_sigma(dt):.5f} N/s')


if __name__ == '__main__':
    main()
