"""Conversions between ROS messages and numpy: WrenchStamped, stamps, JointState.

Time is integer nanoseconds (``stamp_ns``) everywhere in the package; a ROS
``builtin_interfaces/Time`` is ``(sec, nanosec)``. A wrench is ``[shape=(6,)]`` ordered
``(fx, fy, fz, tx, ty, tz)`` in [N] and [N m]. Sign convention: a pressing force is positive
``force.z`` (see docs/DEVELOPING.md).
"""

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import WrenchStamped

from grinding_force_estimator.errors import InputError

NS_PER_S = 1_000_000_000
#: Axis order of a wrench array.
AXES = ('fx', 'fy', 'fz', 'tx', 'ty', 'tz')


def stamp_to_ns(stamp):
    """``builtin_interfaces/Time`` -> int [ns]."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(stamp_ns, stamp=None):
    """int [ns] -> ``builtin_interfaces/Time`` (fills ``stamp`` in place when given).

    Raises :class:`InputError` for a negative time or one beyond the int32 seconds range.
    """
    stamp_ns = int(stamp_ns)
    sec, nanosec = divmod(stamp_ns, NS_PER_S)
    if sec < 0 or sec >= 2 ** 31:
        raise InputError(f'stamp {stamp_ns} ns is outside the ROS Time range')
    if stamp is None:
        stamp = Time()
    stamp.sec = sec
    stamp.nanosec = nanosec
    return stamp


def wrench_to_array(msg, out=None):
    """``WrenchStamped`` (or ``Wrench``) -> ``[shape=(6,)]`` float64 [N, N m]."""
    w = getattr(msg, 'wrench', msg)
    f, t = w.force, w.torque
    if out is None:
        out = np.empty(6)
    out[0], out[1], out[2] = f.x, f.y, f.z
    out[3], out[4], out[5] = t.x, t.y, t.z
    return out


def set_wrench(msg, values):
    """Write ``values`` ``[shape=(6,)]`` into ``msg`` (WrenchStamped or Wrench) in place.

    Raises :class:`InputError` for a non-finite value (a command or estimate with NaN must
    never be published).
    """
    v = [float(x) for x in values]
    if len(v) != 6:
        raise InputError(f'a wrench has 6 values, got {len(v)}')
    for name, x in zip(AXES, v):
        if not math.isfinite(x):
            raise InputError(f'wrench {name}={x!r} is not finite')
    w = getattr(msg, 'wrench', msg)
    w.force.x, w.force.y, w.force.z = v[0], v[1], v[2]
    w.torque.x, w.torque.y, w.torque.z = v[3], v[4], v[5]
    return msg


def wrench_stamped(stamp_ns, values, frame_id):
    """A new ``WrenchStamped`` with ``stamp_ns`` [ns], ``values`` [shape=(6,)], ``frame_id``."""
    msg = WrenchStamped()
    ns_to_stamp(stamp_ns, msg.header.stamp)
    msg.header.frame_id = str(frame_id)
    return set_wrench(msg, values)


def messages_to_arrays(messages):
    """A sequence of ``WrenchStamped`` -> ``(stamps_ns int64 (n,), values float64 (n, 6))``."""
    n = len(messages)
    stamps = np.empty(n, dtype=np.int64)
    values = np.empty((n, 6))
    for i, m in enumerate(messages):
        stamps[i] = stamp_to_ns(m.header.stamp)
        wrench_to_array(m, values[i])
    return stamps, values


def joint_state_xyz(msg, names=('x', 'y', 'z')):
    """``sensor_msgs/JointState`` -> ``(position (3,) [m], velocity (3,) [m/s])``.

    Joints are looked up by name; raises :class:`InputError` when one is missing or a value
    is not finite.
    """
    index = {n: i for i, n in enumerate(msg.name)}
    pos = np.empty(3)
    vel = np.zeros(3)
    for k, name in enumerate(names):
        i = index.get(name)
        if i is None or i >= len(msg.position):
            raise InputError(f'joint state has no position for joint {name!r} '
                             f'(joints: {list(msg.name)})')
        pos[k] = msg.position[i]
        if i < len(msg.velocity):
            vel[k] = msg.velocity[i]
    if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
        raise InputError(f'joint state is not finite: position {pos}, velocity {vel}')
    return pos, vel
