"""cdr: byte-exact against rclpy's serializer (padding aside), round trips, refusals."""

import math
import random

import pytest

from grinding_force_estimator.io import cdr
from grinding_force_estimator.errors import InputError

pytestmark = pytest.mark.ros      # needs rclpy (the reference serializer), not DDS


def _align(pos, n):
    return 4 + (pos - 4 + n - 1) // n * n


def _wrench_padding(frame):
    end = 16 + len(frame.encode()) + 1
    return set(range(end, _align(end, 8)))


def _joint_padding(frame, names, arrays):
    pad = set()
    pos = 16 + len(frame.encode()) + 1

    def align(p, n):
        a = _align(p, n)
        pad.update(range(p, a))
        return a
    pos = align(pos, 4) + 4
    for n in names:
        pos = align(pos, 4) + 4 + len(n.encode()) + 1
    for seq in arrays:
        pos = align(pos, 4) + 4
        if seq:
            pos = align(pos, 8) + 8 * len(seq)
    return pad, pos


def _same_but_padding(mine, theirs, padding, length):
    """rclpy leaves padding (and, for JointState, a few trailing bytes) uninitialised."""
    assert len(mine) == length
    assert len(theirs) >= length and len(theirs) - length <= 8
    assert all(mine[i] == 0 for i in padding)
    diff = [i for i in range(length) if mine[i] != theirs[i]]
    assert set(diff) <= padding, (diff, mine.hex(), theirs.hex())


@pytest.mark.parametrize('frame_len', list(range(0, 20)) + [31, 32, 33, 100])
def test_wrench_byte_exact_and_round_trip(frame_len):
    from geometry_msgs.msg import WrenchStamped
    from rclpy.serialization import deserialize_message, serialize_message
    rng = random.Random(frame_len)
    frame = ''.join(rng.choice('abcxyz_/0') for _ in range(frame_len))
    stamp_ns = rng.randrange(0, 2 ** 31) * 10 ** 9 + rng.randrange(10 ** 9)
    values = [rng.uniform(-1e3, 1e3) for _ in range(6)]
    msg = WrenchStamped()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10 ** 9)
    f, t = msg.wrench.force, msg.wrench.torque
    f.x, f.y, f.z, t.x, t.y, t.z = values
    theirs = serialize_message(msg)
    mine = cdr.encode_wrench(stamp_ns, frame, values)
    off = cdr.wrench_data_offset(frame)
    _same_but_padding(mine, theirs, _wrench_padding(frame), off + 48)
    assert cdr.decode_wrench(theirs) == (stamp_ns, frame, tuple(values))
    assert cdr.decode_wrench(mine) == (stamp_ns, frame, tuple(values))
    back = deserialize_message(mine, WrenchStamped)
    assert back.header.frame_id == frame and back.wrench.torque.z == values[5]
    # the in-place patch changes the wrench only
    buf = bytearray(theirs)
    s, fb, data_off = cdr.wrench_header(buf)
    assert (s, fb, data_off) == (stamp_ns, frame.encode(), off)
    new = [v + 1.25 for v in values]
    cdr.patch_wrench(buf, data_off, new)
    patched = deserialize_message(bytes(buf), WrenchStamped)
    assert patched.wrench.force.z == new[2] and patched.wrench.force.y == new[1]
    assert patched.header.frame_id == frame and patched.wrench.torque.x == new[3]
    assert (patched.header.stamp.sec, patched.header.stamp.nanosec) == divmod(stamp_ns, 10 ** 9)
    enc = cdr.WrenchEncoder(frame)
    assert enc.encode(stamp_ns, *values) == mine


@pytest.mark.parametrize('seed', range(12))
def test_joint_state_byte_exact_and_round_trip(seed):
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    rng = random.Random(seed)
    frame = 'f' * rng.randrange(0, 9)
    names = ['j' * rng.randrange(0, 6) for _ in range(rng.randrange(0, 5))]
    arrays = [[rng.uniform(-5, 5) for _ in range(rng.choice((0, 1, 3)))] for _ in range(3)]
    stamp_ns = rng.randrange(0, 10 ** 12)
    msg = JointState()
    msg.header.frame_id = frame
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 10 ** 9)
    msg.name = names
    msg.position, msg.velocity, msg.effort = arrays
    theirs = serialize_message(msg)
    mine = cdr.encode_joint_state(stamp_ns, frame, names, *arrays)
    padding, length = _joint_padding(frame, names, arrays)
    _same_but_padding(mine, theirs, padding, length)
    expect = (stamp_ns, frame, tuple(names), *map(tuple, arrays))
    assert cdr.decode_joint_state(theirs) == expect
    assert cdr.decode_joint_state(mine) == expect
    back = deserialize_message(mine, JointState)
    assert list(back.name) == names and list(back.velocity) == arrays[1]
    enc = cdr.JointStateEncoder(frame, names, *map(len, arrays))
    assert enc.encode(stamp_ns, *arrays) == mine


def test_float64_byte_exact():
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64
    for v in (0.0, -1.5, 1e300, math.pi):
        assert cdr.encode_float64(v) == serialize_message(Float64(data=v))
        assert cdr.decode_float64(serialize_message(Float64(data=v))) == v


def test_truncated_big_endian_and_malformed_buffers_are_refused():
    good = cdr.encode_wrench(1_500_000_000, 'ft_sensor', range(6))
    for n in (0, 3, 10, 16, 20, len(good) - 1):
        with pytest.raises(InputError, match='truncated|too short|shorter|does not fit'):
            cdr.decode_wrench(good[:n])
    with pytest.raises(InputError, match='big-endian'):
        cdr.decode_wrench(b'\x00\x00\x00\x00' + good[4:])
    with pytest.raises(InputError, match='unsupported CDR encapsulation'):
        cdr.decode_wrench(b'\x00\x07\x00\x00' + good[4:])
    bad_len = bytearray(good)
    bad_len[12:16] = (10 ** 6).to_bytes(4, 'little')
    with pytest.raises(InputError, match='does not fit'):
        cdr.decode_wrench(bytes(bad_len))
    no_nul = bytearray(good)
    no_nul[16 + 9] = ord('x')
    with pytest.raises(InputError, match='NUL'):
        cdr.decode_wrench(bytes(no_nul))
    js = cdr.encode_joint_state(5, '', ['x', 'y', 'z'], [1.0, 2.0, 3.0], [0.0] * 3)
    for n in (17, 24, 30, len(js) - 1):
        with pytest.raises(InputError, match='truncated|does not fit|malformed'):
            cdr.decode_joint_state(js[:n])
    huge = bytearray(js)
    huge[20:24] = (2 ** 31).to_bytes(4, 'little')        # the name count
    with pytest.raises(InputError, match='does not fit'):
        cdr.decode_joint_state(bytes(huge))
    with pytest.raises(InputError, match='big-endian'):
        cdr.decode_float64(b'\x00\x00\x00\x00' + bytes(8))
    with pytest.raises(InputError, match='truncated'):
        cdr.decode_float64(cdr.encode_float64(1.0)[:11])
    with pytest.raises(InputError, match='NUL character'):
        cdr.encode_wrench(0, 'a\x00b', range(6))
    with pytest.raises(InputError, match='int32-seconds'):
        cdr.encode_wrench(2 ** 31 * 10 ** 9, 'a', range(6))
