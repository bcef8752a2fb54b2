"""Little-endian XCDR1 (plain CDR) of the package's messages, without rclpy: the one CDR module.

rclpy's conversion between CDR bytes and Python message objects costs more per message than
the estimator's whole step; the nodes therefore subscribe with
``raw=True`` and publish ``bytes``, and this module encodes/decodes the four message types of
the loop with :mod:`struct` (pure Python, no message objects, no rclpy import). The bag tools
use the same layout vectorised with numpy (:func:`encode_wrenches`, :func:`decode_wrenches`:
whole arrays of WrenchStamped records at once); anything unusual there (big-endian, mixed
sizes or frames) is left to rosbags' deserialiser by :mod:`grinding_force_estimator.io.bags`.

* ``geometry_msgs/WrenchStamped``: header (int32 sec, uint32 nanosec, string frame_id) then
  6 float64 (force x, y, z [N], torque x, y, z [N m]) aligned to 8.
* ``sensor_msgs/JointState``: header, string[] name, float64[] position [m], velocity [m/s],
  effort, each sequence a uint32 count then the (8-aligned when not empty) values.
* ``std_msgs/Float64``.

Layout rules: a 4-byte encapsulation header ``00 01 00 00`` (CDR little endian); every
primitive is aligned to its size counted from the byte after that header; a string is a uint32
length including the NUL, the bytes and the NUL. Padding bytes are written as zeros (rclpy
leaves them uninitialised). Trailing bytes after the last field are accepted on decode (Fast
DDS may pad a payload to 4 bytes); big-endian or otherwise unsupported encapsulations and
truncated or inconsistent buffers raise :class:`~grinding_force_estimator.errors.InputError`.

Decoders return plain Python ints/floats/str. For the per-sample path the estimator uses
:func:`wrench_header` (stamp, frame bytes and data offset in one call) and writes its output
into a ``bytearray`` copy of the input with :func:`patch_wrench`.
"""

import struct

import numpy as np

from grinding_force_estimator.errors import InputError

ENCAP_LE = b'\x00\x01\x00\x00'
_ENCAP_BE_ID = b'\x00\x00'
NS_PER_S = 1_000_000_000

_HDR = struct.Struct('<iII')          # sec, nanosec, frame_id length (incl. NUL) @ 4
_U32 = struct.Struct('<I')
_F64 = struct.Struct('<d')
_F64x6 = struct.Struct('<6d')
_STAMP = struct.Struct('<iI')
#: Byte offset of force.z relative to the wrench's data offset.
FZ_OFFSET = 16


# ----- helpers -------------------------------------------------------------------------------
def _check_encap(buf):
    if len(buf) < 4:
        raise InputError(f'CDR buffer of {len(buf)} bytes is shorter than its 4-byte '
                         'encapsulation header')
    rid = bytes(buf[0:2])
    if rid != ENCAP_LE[0:2]:
        if rid == _ENCAP_BE_ID:
            raise InputError('big-endian CDR (encapsulation 00 00) is not supported')
        raise InputError(f'unsupported CDR encapsulation {bytes(buf[0:4]).hex(" ")}')


def _align(pos, n):
    """``pos`` (absolute, including the 4-byte header) aligned to ``n`` counted from byte 4."""
    return 4 + (pos - 4 + n - 1) // n * n


def _split_ns(stamp_ns):
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    if sec < -2 ** 31 or sec >= 2 ** 31:
        raise InputError(f'stamp {stamp_ns} ns is outside the int32-seconds range of '
                         'builtin_interfaces/Time')
    return sec, nsec


def _frame_bytes(frame_id):
    b = frame_id.encode() if isinstance(frame_id, str) else bytes(frame_id)
    if b'\x00' in b:
        raise InputError(f'frame_id {frame_id!r} contains a NUL character')
    return b


def _read_header(buf):
    """``(stamp_ns, frame_bytes, end)``: the std_msgs/Header at byte 4; ``end`` after it."""
    _check_encap(buf)
    if len(buf) < 16:
        raise InputError(f'CDR buffer of {len(buf)} bytes is too short for a header')
    sec, nsec, strlen = _HDR.unpack_from(buf, 4)
    end = 16 + strlen
    if strlen < 1 or end > len(buf):
        raise InputError(f'CDR header frame_id length {strlen} does not fit a buffer of '
                         f'{len(buf)} bytes')
    if buf[end - 1] != 0:
        raise InputError('CDR header frame_id is not NUL-terminated')
    if nsec >= NS_PER_S:
        raise InputError(f'CDR header nanosec={nsec} is not below 1e9')
    return sec * NS_PER_S + nsec, bytes(buf[16:end - 1]), end


def _write_header(out, stamp_ns, frame):
    sec, nsec = _split_ns(stamp_ns)
    out += ENCAP_LE
    out += _HDR.pack(sec, nsec, len(frame) + 1)
    out += frame
    out += b'\x00'


def _pad(out, n):
    out += b'\x00' * (_align(len(out), n) - len(out))


# ----- WrenchStamped -------------------------------------------------------------------------
def wrench_data_offset(frame_id):
    """Byte offset of ``force.x`` in a WrenchStamped with this ``frame_id`` (str or bytes).

    ``force.z`` is at ``+ FZ_OFFSET``; the message is ``offset + 48`` bytes long.
    """
    return _align(16 + len(_frame_bytes(frame_id)) + 1, 8)


def encode_wrench(stamp_ns, frame_id, values):
    """WrenchStamped CDR ``bytes``: ``stamp_ns`` int [ns], ``frame_id``, ``values`` (6,)
    ``(fx, fy, fz [N], tx, ty, tz [N m])``."""
    frame = _frame_bytes(frame_id)
    out = bytearray()
    _write_header(out, stamp_ns, frame)
    _pad(out, 8)
    out += _F64x6.pack(*(float(v) for v in values))
    return bytes(out)


def wrench_header(buf):
    """``(stamp_ns, frame_bytes, data_offset)`` of a WrenchStamped CDR buffer, validated.

    ``data_offset`` is the byte offset of the six float64; raises :class:`InputError` for a
    big-endian, truncated or inconsistent buffer.
    """
    stamp_ns, frame, end = _read_header(buf)
    off = _align(end, 8)
    if off + 48 > len(buf):
        raise InputError(f'WrenchStamped CDR of {len(buf)} bytes is truncated (needs '
                         f'{off + 48})')
    return stamp_ns, frame, off


def wrench_values(buf, data_offset):
    """The six float64 ``(fx, fy, fz, tx, ty, tz)`` at ``data_offset`` (a tuple of floats)."""
    return _F64x6.unpack_from(buf, data_offset)


def decode_wrench(buf):
    """WrenchStamped CDR -> ``(stamp_ns, frame_id str, (fx, fy, fz, tx, ty, tz))``."""
    stamp_ns, frame, off = wrench_header(buf)
    return stamp_ns, frame.decode(errors='replace'), _F64x6.unpack_from(buf, off)


def patch_wrench(buf, data_offset, values):
    """Overwrite all six wrench values of the WrenchStamped in ``buf`` in place."""
    _F64x6.pack_into(buf, data_offset, *values)


class WrenchEncoder:
    """Encodes WrenchStamped with a fixed ``frame_id`` from a preallocated template.

    :meth:`encode` costs two ``pack_into`` and one ``bytes`` copy (publishing needs bytes).
    """

    def __init__(self, frame_id):
        self.buf = bytearray(encode_wrench(0, frame_id, (0.0,) * 6))
        self.data_offset = wrench_data_offset(frame_id)

    def encode(self, stamp_ns, fx, fy, fz, tx, ty, tz):
        buf = self.buf
        _STAMP.pack_into(buf, 4, *divmod(stamp_ns, NS_PER_S))
        _F64x6.pack_into(buf, self.data_offset, fx, fy, fz, tx, ty, tz)
        return bytes(buf)


# ----- JointState ----------------------------------------------------------------------------
def encode_joint_state(stamp_ns, frame_id, names, position=(), velocity=(), effort=()):
    """sensor_msgs/JointState CDR ``bytes`` (position [m], velocity [m/s], effort)."""
    frame = _frame_bytes(frame_id)
    out = bytearray()
    _write_header(out, stamp_ns, frame)
    _pad(out, 4)
    out += _U32.pack(len(names))
    for n in names:
        b = _frame_bytes(n)
        _pad(out, 4)
        out += _U32.pack(len(b) + 1)
        out += b
        out += b'\x00'
    for seq in (position, velocity, effort):
        _pad(out, 4)
        out += _U32.pack(len(seq))
        if len(seq):
            _pad(out, 8)
            out += struct.pack(f'<{len(seq)}d', *(float(v) for v in seq))
    return bytes(out)


def decode_joint_state(buf):
    """JointState CDR -> ``(stamp_ns, frame_id, names, position, velocity, effort)``.

    ``names`` a tuple of str, the three arrays tuples of float. Raises :class:`InputError`.
    """
    stamp_ns, frame, pos = _read_header(buf)
    size = len(buf)
    pos = _align(pos, 4)
    if pos + 4 > size:
        raise InputError(f'JointState CDR of {size} bytes is truncated (name count)')
    (count,) = _U32.unpack_from(buf, pos)
    pos += 4
    if count > (size - pos) // 5:
        raise InputError(f'JointState CDR name count {count} does not fit {size} bytes')
    names = []
    for _ in range(count):
        pos = _align(pos, 4)
        if pos + 4 > size:
            raise InputError(f'JointState CDR of {size} bytes is truncated (a name)')
        (n,) = _U32.unpack_from(buf, pos)
        pos += 4
        if n < 1 or pos + n > size or buf[pos + n - 1] != 0:
            raise InputError(f'JointState CDR name of length {n} is malformed or truncated')
        names.append(bytes(buf[pos:pos + n - 1]).decode(errors='replace'))
        pos += n
    arrays = []
    for what in ('position', 'velocity', 'effort'):
        pos = _align(pos, 4)
        if pos + 4 > size:
            raise InputError(f'JointState CDR of {size} bytes is truncated ({what} count)')
        (n,) = _U32.unpack_from(buf, pos)
        pos += 4
        if n:
            pos = _align(pos, 8)
            if pos + 8 * n > size:
                raise InputError(f'JointState CDR {what} of {n} values is truncated '
                                 f'({size} bytes)')
            arrays.append(struct.unpack_from(f'<{n}d', buf, pos))
            pos += 8 * n
        else:
            arrays.append(())
    return (stamp_ns, frame.decode(errors='replace'), tuple(names), arrays[0], arrays[1],
            arrays[2])


class JointStateEncoder:
    """Encodes JointState with fixed frame, names and array lengths from a template."""

    def __init__(self, frame_id, names, n_position, n_velocity, n_effort=0):
        zeros = (0.0,)
        tmpl = encode_joint_state(0, frame_id, names, zeros * n_position, zeros * n_velocity,
                                  zeros * n_effort)
        self.buf = bytearray(tmpl)
        self._structs = []
        # the array offsets, found by walking the template's layout
        pos = _align(16 + len(_frame_bytes(frame_id)) + 1, 4) + 4
        for n in names:
            pos = _align(pos, 4) + 4 + len(_frame_bytes(n)) + 1
        for n in (n_position, n_velocity, n_effort):
            pos = _align(pos, 4) + 4
            if n:
                pos = _align(pos, 8)
            self._structs.append((pos, struct.Struct(f'<{n}d'), n))
            pos += 8 * n
        if pos != len(tmpl):     # the layout walk disagrees with the encoder: a bug here
            raise RuntimeError(f'JointStateEncoder layout {pos} != {len(tmpl)} bytes')

    def encode(self, stamp_ns, position, velocity, effort=()):
        """CDR ``bytes``; the arrays must have the template's lengths."""
        buf = self.buf
        _STAMP.pack_into(buf, 4, *divmod(stamp_ns, NS_PER_S))
        for (off, st, n), seq in zip(self._structs, (position, velocity, effort)):
            if n:
                st.pack_into(buf, off, *seq)
        return bytes(buf)


# ----- std_msgs ------------------------------------------------------------------------------
_FLOAT64_FMT = struct.Struct('<4sd')


def encode_float64(value):
    """std_msgs/Float64 CDR ``bytes`` (12 bytes)."""
    return _FLOAT64_FMT.pack(ENCAP_LE, value)


def decode_float64(buf):
    """std_msgs/Float64 CDR -> float."""
    _check_encap(buf)
    if len(buf) < 12:
        raise InputError(f'Float64 CDR of {len(buf)} bytes is truncated (needs 12)')
    return _F64.unpack_from(buf, 4)[0]


# ----- WrenchStamped arrays (the bag tools) --------------------------------------------------
def encode_wrenches(stamps_ns, values, frame_id):
    """Many WrenchStamped with one ``frame_id`` as one uint8 array ``[shape=(n, size)]`` of
    CDR records (row ``i``: stamp ``stamps_ns[i]`` [ns], ``values[i]`` ``[shape=(6,)]``).

    Equals :func:`encode_wrench` row by row (tested). Raises :class:`InputError` for a stamp
    outside the int32 seconds of builtin_interfaces/Time or a NUL in the frame.
    """
    frame = _frame_bytes(frame_id)
    data_off = wrench_data_offset(frame)
    size = data_off + 48
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    values = np.asarray(values, dtype='<f8')
    n = stamps_ns.shape[0]
    sec, nsec = np.divmod(stamps_ns, NS_PER_S)
    if n and (sec.min() < -2**31 or sec.max() >= 2**31):
        raise InputError(f'stamps {int(stamps_ns.min())}..{int(stamps_ns.max())} ns are '
                         'outside the int32-seconds range of builtin_interfaces/Time')
    buf = np.zeros((n, size), dtype=np.uint8)
    buf[:, 0:4] = np.frombuffer(ENCAP_LE, dtype=np.uint8)
    buf[:, 4:8] = sec.astype('<i4').view(np.uint8).reshape(n, 4)
    buf[:, 8:12] = nsec.astype('<u4').view(np.uint8).reshape(n, 4)
    buf[:, 12:16] = np.frombuffer(_U32.pack(len(frame) + 1), np.uint8)
    buf[:, 16:16 + len(frame)] = np.frombuffer(frame, dtype=np.uint8)
    buf[:, data_off:size] = np.ascontiguousarray(values).view(np.uint8).reshape(n, 48)
    return buf


def decode_wrenches(payloads):
    """Many WrenchStamped CDR payloads (a list of bytes-like, or a uint8 array
    ``[shape=(n, size)]`` of one record per row) ->
    ``(stamps_ns int64 [shape=(n,)], values float64 [shape=(n, 6)], frame bytes)``, or None
    when they are not all little-endian records of one size with one frame_id (the caller
    then decodes them one by one)."""
    n = len(payloads)
    if n == 0:
        return None
    if isinstance(payloads, np.ndarray):        # already one uint8 row per message
        if payloads.ndim != 2 or payloads.dtype != np.uint8:
            return None
    first = bytes(payloads[0][:16])
    if len(first) < 16 or first[:4] != ENCAP_LE:
        return None
    size = len(payloads[0])
    (strlen,) = _U32.unpack_from(first, 12)
    if strlen < 1 or 16 + strlen > size:
        return None
    frame = bytes(payloads[0][16:16 + strlen - 1])
    data_off = wrench_data_offset(frame)
    if data_off + 48 != size or (not isinstance(payloads, np.ndarray)
                                 and any(len(p) != size for p in payloads)):
        return None
    buf = payloads if isinstance(payloads, np.ndarray) else \
        np.frombuffer(b''.join(payloads), dtype=np.uint8).reshape(n, size)
    if not (np.all(buf[:, :4] == buf[0, :4]) and np.all(buf[:, 12:16 + strlen]
                                                       == buf[0, 12:16 + strlen])):
        return None
    sec = buf[:, 4:8].copy().view('<i4')[:, 0].astype(np.int64)
    nsec = buf[:, 8:12].copy().view('<u4')[:, 0].astype(np.int64)
    if n and nsec.max() >= NS_PER_S:
        return None
    values = buf[:, data_off:size].copy().view('<f8').astype(np.float64)
    return sec * NS_PER_S + nsec, values, frame
