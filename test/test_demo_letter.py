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


def test_stroke_progress_follows_the_carrier_through_the_whole_letter():
    path = letter.tool_path(letter.letter_a(0.03, 0.02, 0.4), lift_m=0.005)
    pos = letter.sample_path(path.points[0], path.points[1:], 0.005)
    stroke, along = path.stroke_progress(pos[:, :2])
    lengths = path.stroke_lengths_m()
    assert lengths == pytest.approx([math.hypot(0.01, 0.03)] * 2 + [0.012])
    # strokes in order, each once; the crossbar starts on the left leg (its descent there is
    # not the left leg again) and its travel crosses nothing it could be taken for
    # (vertical moves have no table-plane extent: a descent or lift is at its stroke's end)
    runs = [int(k) for i, k in enumerate(stroke) if i == 0 or k != stroke[i - 1]]
    assert runs == [0, 1, -1, 2]
    ends = np.array(lengths + [0.0])[stroke]
    inside = (stroke >= 0) & (along > 1e-9) & (along < ends - 1e-9)
    assert np.all(pos[inside, 2] == 0.0) and inside.sum() > 0.99 * path.grind_length_m() / 5e-6
    for k, ln in enumerate(lengths):
        a = along[stroke == k]
        assert np.all(np.diff(a) >= -1e-12) and a[0] < 1e-5
        assert a[-1] == pytest.approx(ln, abs=5e-6)
    # the carrier 1 mm beside the stroke, lagging: still on it, with its own progress
    lag = np.vstack([np.repeat(pos[:1], 200, axis=0), pos[:-200]]) + [0.0, 0.001, 0.0]
    s2, a2 = path.stroke_progress(lag[:, :2])
    assert [int(k) for i, k in enumerate(s2) if i == 0 or k != s2[i - 1]] == [0, 1, -1, 2]
    assert np.nanmax(np.abs(a2 - along)) > 0.9e-3       # 200 samples at 5 mm/s behind
    with pytest.raises(ConfigError, match=r'xy has shape \(4, 3\)'):
        path.stroke_progress(np.zeros((4, 3)))
