"""The Preston depth map (demo/preston.py): analytic pass depth, removal peak, validation,
statistics along strokes."""

import math

import numpy as np
import pytest

from grinding_force_estimator.demo import preston
from grinding_force_estimator.errors import ConfigError, InputError


def _pass(force_n, spindle_hz, v=0.005, length=0.02, p=preston.PrestonParams()):
    n = int(round(length / v * 1000))
    x = np.linspace(0.0, length, n)
    xy = np.column_stack([x, np.zeros(n)])
    return preston.depth_map(xy, np.full(n, force_n), np.full(n, spindle_hz),
                             extent_m=(0.0, length, 0.0, 0.0), params=p)


def test_straight_pass_matches_the_analytic_depth():
    p = preston.PrestonParams()
    m = _pass(3.0, 200.0, p=p)
    v_s = 2 * math.pi * 200.0 * p.stone_radius_m
    expect = p.k_p_per_pa * 3.0 * v_s / (math.sqrt(2 * math.pi) * p.sigma_m * 0.005)
    mid = m.at(np.array([[0.01, 0.0]]))[0]
    assert mid == pytest.approx(expect, rel=0.01)
    assert 40e-6 < expect < 50e-6          # design notes: ~45-55 um at 3 N, 5 mm/s
    # the groove is a Gaussian across the path
    off = m.at(np.array([[0.01, p.sigma_m]]))[0]
    assert off / mid == pytest.approx(math.exp(-0.5), rel=0.02)


def test_removal_peaks_near_half_the_stall_force():
    # spindle speed falling linearly to stall at 8 N: F * f(F) peaks at 4 N
    forces = np.linspace(0.5, 7.5, 15)
    speed = 315.0 * (1.0 - forces / 8.0)
    rate = preston.peak_removal_rate(forces, speed)
    assert forces[int(np.argmax(rate))] == pytest.approx(4.0, abs=0.5)


def test_no_force_no_removal_and_validation():
    m = _pass(0.0, 300.0)
    assert m.depth_m.max() == 0.0
    with pytest.raises(InputError, match='non-finite'):
        preston.depth_map(np.zeros((3, 2)), np.array([1.0, np.nan, 1.0]), np.ones(3))
    with pytest.raises(InputError, match=r'xy_m \(3, 3\)'):
        preston.depth_map(np.zeros((3, 3)), np.ones(3), np.ones(3))
    with pytest.raises(ConfigError, match='sigma_m=-1'):
        preston.PrestonParams(sigma_m=-1)
    with pytest.raises(ConfigError, match='resolution_m'):
        preston.PrestonParams(resolution_m=2e-3)


def test_depth_stats_along_strokes():
    m = _pass(3.0, 200.0)
    st = preston.depth_stats(m, [np.array([[0.0, 0.0], [0.02, 0.0]])], end_margin_m=4e-3)
    assert st['std_um'] < 0.02 * st['mean_um']
    assert st['map_max_um'] >= st['max_um'] > 0
    assert st['removed_mm3'] > 0
