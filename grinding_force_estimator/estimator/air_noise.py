"""The measured noise of the sensor's reading in the air: what a drift rate from one air phase's
slope, or from two air zeros, can be trusted to (the re-calibrating fused estimator,
:mod:`grinding_force_estimator.estimator.fusion`; issue 20, docs/drift.md).

Every number is measured by ``scripts/air_slope_noise.py`` on the clean simulated sensor (12
sensors derived from the development seed, 120 s each, the 5 Hz low-passed reading at zero
force), which prints them again.
"""

import math

#: The slope within one air phase is believed only beyond its noise floor
#: (:func:`air_slope_floor`), at most this [N/s]: the 5 Hz low-passed reading wanders by about
#: 0.01 N over a second, so a 1 s slope is uncertain by ~0.01 N/s, which a 60 s contact would
#: integrate to 0.6 N.
AIR_SLOPE_NOISE_N_PER_S = 0.01
#: The measured noise of that slope (scripts/air_slope_noise.py: the clean simulated sensor's
#: low-passed air reading, 12 sensors of the development seed, 120 s each): its rms over a
#: phase of T seconds is 0.0179 / 0.0093 / 0.0052 / 0.0036 / 0.0026 N/s at T = 0.5 / 1 / 2 / 4
#: / 8 s, which ``AIR_SLOPE_SIGMA_1S_N_PER_S * sqrt((1 - f) / T^3 + f / T)`` with ``f =``
#: :data:`AIR_SLOPE_WALK_FRACTION` fits within 7 % (white noise, low-passed, falls as T^-1.5;
#: the sensor's slow random walk as T^-0.5).
AIR_SLOPE_SIGMA_1S_N_PER_S = 0.0093
AIR_SLOPE_WALK_FRACTION = 0.63
#: The clean sensor's air zero (the mean of a 1 s air phase) changes between two phases ``dt``
#: seconds apart by this times ``sqrt(dt)`` rms [N / sqrt(s)] (scripts/air_slope_noise.py:
#: 0.0098 / 0.0146 / 0.0206 / 0.0291 / 0.0425 N at dt = 2.5 / 5 / 10 / 20 / 40 s, the slow
#: random walk), so a drift rate from two zeros ``dt`` apart is uncertain by this over
#: ``sqrt(dt)`` [N/s] (0.0015 N/s at 20 s, a sixth of one 1 s phase's slope).
AIR_ZERO_WALK_N_PER_SQRT_S = 0.0065


def air_slope_floor(length_s):
    """The noise floor [N/s] of the least-squares drift rate of one air phase of
    ``length_s`` [s] (> 0): the slope's measured rms at that length
    (:data:`AIR_SLOPE_SIGMA_1S_N_PER_S`), at most :data:`AIR_SLOPE_NOISE_N_PER_S`: 0.01 N/s
    below about 0.92 s, 0.0093 N/s at 1 s (about the first phase of the drift matrix's
    trials), 0.006 N/s at 1.9 s (the closed-loop demo's, whose drift of 0.05 N/s the constant
    0.01 N/s floor cut to 0.044), 0.0038 N/s at 4 s. Chosen on the development seeds
    2011-2013 and eight long contacts (docs/drift.md)."""
    f = AIR_SLOPE_WALK_FRACTION
    sigma = AIR_SLOPE_SIGMA_1S_N_PER_S * math.sqrt((1.0 - f) / length_s ** 3 + f / length_s)
    return min(AIR_SLOPE_NOISE_N_PER_S, sigma)


def two_zero_rate_sigma(dt_s, change_n_per_s=None):
    """The uncertainty [N/s] of a drift rate from two air zeros ``dt_s`` [s] (> 0) apart: the
    air zero's random walk (:data:`AIR_ZERO_WALK_N_PER_SQRT_S` over ``sqrt(dt_s)``) and, when
    the rate before it also came from two zeros, its change ``change_n_per_s`` [N/s] since
    then (a drift that is no straight line: warm-up, heating under load)."""
    s = AIR_ZERO_WALK_N_PER_SQRT_S / math.sqrt(dt_s)
    return s if change_n_per_s is None else math.hypot(s, change_n_per_s)
