"""Conversions (WrenchStamped <-> numpy), the input guard and pipeline == offline replay."""

import math

import numpy as np
import pytest

from grinding_force_estimator import models
from grinding_force_estimator.errors import ConfigError, InputError
from grinding_force_estimator.nodes._common import EstimatorPipeline, InputGuard
from grinding_force_estimator.replay import estimate_series


# ----- conversions -----------------------------------------------------------------------
def test_wrench_round_trip_and_stamp_ns():
    from grinding_force_estimator import conversions as cv
    values = np.array([1.5, -2.0, 30.25, 0.1, -0.2, 0.3])
    msg = cv.wrench_stamped(12_345_678_901, values, 'ft_sensor')
    assert msg.header.stamp.sec == 12 and msg.header.stamp.nanosec == 345_678_901
    assert msg.header.frame_id == 'ft_sensor'
    assert cv.stamp_to_ns(msg.header.stamp) == 12_345_678_901
    np.testing.assert_array_equal(cv.wrench_to_array(msg), values)
    stamps, arr = cv.messages_to_arrays([msg, cv.wrench_stamped(5, values * 2, 'x')])
    assert stamps.dtype == np.int64 and stamps.tolist() == [12_345_678_901, 5]
    np.testing.assert_array_equal(arr[1], values * 2)


def test_set_wrench_refuses_non_finite_and_bad_stamps():
    from grinding_force_estimator import conversions as cv
    with pytest.raises(InputError, match='fz=nan is not finite'):
        cv.wrench_stamped(0, [0, 0, math.nan, 0, 0, 0], 'f')
    with pytest.raises(InputError, match='6 values'):
        cv.wrench_stamped(0, [0, 0, 0], 'f')
    with pytest.raises(InputError, match='outside the ROS Time range'):
        cv.ns_to_stamp(-1)


def test_joint_state_xyz():
    from sensor_msgs.msg import JointState
    from grinding_force_estimator import conversions as cv
    msg = JointState(name=['z', 'x', 'y'], position=[3.0, 1.0, 2.0], velocity=[0.3, 0.1, 0.2])
    pos, vel = cv.joint_state_xyz(msg)
    assert pos.tolist() == [1.0, 2.0, 3.0] and vel.tolist() == [0.1, 0.2, 0.3]
    with pytest.raises(InputError, match="no position for joint 'y'"):
        cv.joint_state_xyz(JointState(name=['x', 'z'], position=[0.0, 0.0]))
    with pytest.raises(InputError, match='not finite'):
        cv.joint_state_xyz(JointState(name=['x', 'y', 'z'], position=[0.0, math.nan, 0.0]))


# ----- input guard -----------------------------------------------------------------------
def test_input_guard_policy():
    g = InputGuard(max_gap_ns=50_000_000, sample_period_ns=1_000_000)
    A, R, N, O = InputGuard.ACCEPT, InputGuard.RESET, InputGuard.NONFINITE, \
        InputGuard.OUT_OF_ORDER
    ms = 1_000_000
    seq = [(0, 'f', True, A), (1 * ms, 'f', True, A), (1 * ms, 'f', True, O),   # repeat
           (2 * ms, 'f', False, N), (2 * ms, 'f', True, A), (1 * ms, 'f', True, O),  # back
           (5 * ms, 'f', True, A),                       # 2 samples missing, no reset
           (56 * ms, 'f', True, R),                      # gap 51 ms > 50 ms
           (57 * ms, 'g', True, R),                      # frame change
           (1 * ms, 'g', True, R)]                       # jumped back 56 ms: a restart
    got = [g.check(s, f, ok) for s, f, ok, _ in seq]
    assert got == [e for *_, e in seq]
    assert (g.nonfinite, g.out_of_order, g.missing, g.gaps, g.frame_changes, g.jumps_back,
            g.resets, g.accepted) == (1, 2, 2, 1, 1, 1, 3, 7)
    with pytest.raises(ConfigError, match='must be > 0'):
        InputGuard(0)


# ----- the node's pipeline == the offline batch path ---------------------------------------
def _signal(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    stamps = 2_000_000_000 + t.astype(np.int64) * 1_000_000
    v = rng.normal(0, 0.05, (n, 6))
    v[:, 2] += 20 + 5 * np.sin(2 * np.pi * 0.7 * t / 1000) + np.sin(2 * np.pi * 150 * t / 1000)
    return stamps, v


def _online(est, stamps, values, frame='ft_sensor', **kw):
    pipe = EstimatorPipeline(est, 1000.0, **kw)
    idx, out = [], []
    for i, (s, v) in enumerate(zip(stamps.tolist(), values.tolist())):
        z = pipe.step(s, frame, v)
        if z is not None:
            row = list(v)
            row[2] = z
            if pipe.passthrough == 'lowpass':
                row[0], row[1], row[3], row[4], row[5] = pipe.others
            idx.append(i)
            out.append(row)
    return np.array(idx, dtype=np.int64), np.array(out).reshape(-1, 6)


@pytest.fixture(scope='module')
def cnn():
    return models.build_estimator('cnn_ms', seed=0)


@pytest.mark.parametrize('kw', [{}, {'warmup': 'none'},
                                {'passthrough': 'lowpass', 'decimation': 3}])
def test_pipeline_equals_offline_with_bad_input(cnn, kw):
    """Gaps, a repeated and a backwards stamp, NaN samples: same outputs online and batch."""
    stamps, values = _signal(1500)
    stamps[900:] += 80_000_000                   # an 80 ms gap: reset + warm up again
    stamps[300] = stamps[299]                    # repeated stamp -> dropped
    stamps[400] = stamps[398]                    # backwards -> dropped
    values[500, 2] = np.nan                      # non-finite -> dropped
    values[1200, 4] = np.inf
    idx_on, out_on = _online(cnn, stamps, values, **kw)
    idx_off, out_off = estimate_series(cnn, stamps, values, **kw)
    np.testing.assert_array_equal(idx_on, idx_off)
    np.testing.assert_allclose(out_on, out_off, rtol=0, atol=1e-9)
    assert np.isfinite(out_off).all()
    for bad in (300, 400, 500, 1200):
        assert bad not in idx_off
    if kw.get('warmup') == 'none':
        # the first output is the 512th accepted sample, after the start (3 dropped before)
        # and after the gap (sample 1200 dropped in between)
        assert idx_off[0] == 511 + 3 and idx_off[idx_off >= 900][0] == 900 + 512
    elif not kw:
        assert idx_off.size == 1500 - 4


def test_pipeline_lpf_kind_and_sample_rate_check():
    lpf = models.build_estimator('lpf')
    stamps, values = _signal(300)
    idx_on, out_on = _online(lpf, stamps, values)
    idx_off, out_off = estimate_series(lpf, stamps, values)
    np.testing.assert_allclose(out_on, out_off, atol=1e-9)
    assert idx_off.size == 300
    with pytest.raises(ConfigError, match='does not match the model'):
        EstimatorPipeline(lpf, 500.0)
    with pytest.raises(ConfigError, match="warmup='x'"):
        EstimatorPipeline(lpf, 1000.0, warmup='x')
