"""The letter "A" and its tool path (demo/letter.py): strokes, path layout and timing, and the
constant-speed sampling the controller's path follower uses."""

import math

import numpy as np
import pytest

from grinding_force_estimator.demo import letter
from grinding_force_estimator.errors import ConfigError


def test_letter_a_strokes_and_path():
    strokes = letter.letter_a(0.03, 0.02, 0.4)
    assert len(strokes) == 3
    np.testing.assert_allclose(strokes[0][1], [0.01, 0.03])          # apex
    np.testing.assert_allclose(strokes[2], [[0.004, 0.012], [0.016, 0.012]])
    path = letter.tool_path(strokes, lift_m=0.005)
    assert path.points.shape[1] == 3 and path.grind.size == path.points.shape[0] - 1
    assert path.grind_length_m() == pytest.approx(2 * math.hypot(0.01, 0.03) + 0.012)
    # grinding segments lie on the surface, the path starts and ends lifted
    seg_z = path.points[:-1, 2][path.grind]
    assert np.all(seg_z == 0.0)
    assert path.points[0, 2] == path.points[-1, 2] == 0.005
    windows = path.stroke_windows_s(0.005)
    assert len(windows) == 3
    assert windows[0] == pytest.approx((1.0, 1.0 + math.hypot(0.01, 0.03) / 0.005))
    with pytest.raises(ConfigError, match='crossbar_frac=1.5'):
        letter.letter_a(crossbar_frac=1.5)
    with pytest.raises(ConfigError, match='strokes is empty'):
        letter.tool_path([])


def test_sample_path_constant_speed_like_the_follower():
    pts = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.01, 0.01, 0.0]])
    c = letter.sample_path(pts[0], pts[1:], 0.005)
    steps = np.linalg.norm(np.diff(c, axis=0), axis=1)
    assert np.all(steps <= 5e-6 + 1e-12)
    assert np.allclose(steps[:-2], 5e-6, atol=1e-9)   # constant speed (corner included)
    np.testing.assert_allclose(c[-1], pts[-1])
    assert c.shape[0] == 4001
