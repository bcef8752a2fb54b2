#!/usr/bin/env python3
"""The noise of the drift rate measured within one air phase (fusion.AIR_SLOPE_NOISE_N_PER_S;
not in CI).

The fused estimator takes its first drift rate, before a second air zero exists, from the
least-squares slope of the 5 Hz low-passed reading within one air phase, less a noise floor.
This measures that noise: the clean simulated sensor (``SensorParams()`` defaults: white
noise, quantisation, the slow random walk; true force 0, tared at rest) of 12 seeds derived
from the development seed (``experiments.drift.DEV_SEED``), 120 s each, cut into windows of T
seconds; prints the rms, 68th and 95th percentile of |slope| per T [N/s], and the fit
``rms(1 s) * sqrt((1 - f) / T^3 + f / T)`` (white noise low-passed, and a random walk).

Usage: ``.venv/bin/python scripts/air_slope_noise.py`` (about 5 s).
"""

import numpy as np

from grinding_force_estimator.estimator.filters import LowPassFilter
from grinding_force_estimator.experiments.drift import DEV_SEED
from grinding_force_estimator.sim import sensor as S

SAMPLES = 120_000
SENSORS = 12
LENGTHS_S = (0.5, 1.0, 2.0, 4.0, 8.0)
#: The fit's random-walk fraction of the 1 s variance (fitted by hand to the printed rms).
WALK_FRACTION = 0.63


def slopes():
    """``{T [s]: |slope| [N/s] array}`` over every window of every sensor."""
    stamps = np.arange(SAMPLES, dtype=np.int64) * 1_000_000
    out = {t: [] for t in LENGTHS_S}
    for s in range(SENSORS):
        sensor = S.FTSensorModel(S.SensorParams(), seed=DEV_SEED * 100 + s)
        true = np.zeros((SAMPLES, 6))
        sensor.tare(true[:200].mean(axis=0))
        lp = LowPassFilter(5.0, 1000.0).filter(sensor.measure_series(true, stamps)[:, 2])
        for t in LENGTHS_S:
            m = int(t * 1000)
            x = np.arange(m) / 1000.0
            for a in range(2000, SAMPLES - m, m):   # after the filter's start
                out[t].append(abs(np.polyfit(x, lp[a:a + m], 1)[0]))
    return {t: np.array(v) for t, v in out.items()}


def main():
    res = slopes()
    rms = {t: float(np.sqrt(np.mean(v ** 2))) for t, v in res.items()}
    f = WALK_FRACTION
    for t, v in res.items():
        fit = rms[1.0] * np.sqrt((1.0 - f) / t ** 3 + f / t)
        print(f'T {t:4.1f} s: |slope| rms {rms[t]:.4f} N/s, 68 % {np.percentile(v, 68):.4f}, '
              f'95 % {np.percentile(v, 95):.4f} (n={v.size}); fit {fit:.4f} '
              f'({fit / rms[t] - 1:+.0%})')


if __name__ == '__main__':
    main()
