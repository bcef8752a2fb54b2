"""Conversions between ROS messages and numpy: WrenchStamped, stamps, JointState."""

import math

import numpy as np
import pytest

from grinding_force_estimator.errors import InputError


# ----- conversions -----------------------------------------------------------------------
def test_wrench_round_trip_and_stamp_ns():
    from grinding_force_estimator.nodes import conversions as cv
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
    from grinding_force_estimator.nodes import conversions as cv
    with pytest.raises(InputError, match='fz=nan is not finite'):
        cv.wrench_stamped(0, [0, 0, math.nan, 0, 0, 0], 'f')
    with pytest.raises(InputError, match='6 values'):
        cv.wrench_stamped(0, [0, 0, 0], 'f')
    with pytest.raises(InputError, match='outside the ROS Time range'):
        cv.ns_to_stamp(-1)


def test_joint_state_xyz():
    from sensor_msgs.msg import JointState
    from grinding_force_estimator.nodes import conversions as cv
    msg = JointState(name=['z', 'x', 'y'], position=[3.0, 1.0, 2.0], velocity=[0.3, 0.1, 0.2])
    pos, vel = cv.joint_state_xyz(msg)
    assert pos.tolist() == [1.0, 2.0, 3.0] and vel.tolist() == [0.1, 0.2, 0.3]
    with pytest.raises(InputError, match="no position for joint 'y'"):
        cv.joint_state_xyz(JointState(name=['x', 'z'], position=[0.0, 0.0]))
    with pytest.raises(InputError, match='not finite'):
        cv.joint_state_xyz(JointState(name=['x', 'y', 'z'], position=[0.0, math.nan, 0.0]))
