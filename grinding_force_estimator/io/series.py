"""WrenchStamped topics as arrays (:class:`WrenchSeries`) and their CDR payloads: what the bag
reader (:mod:`~grinding_force_estimator.io.bags`) and writer
(:mod:`~grinding_force_estimator.io.bagwriter`) share."""

import dataclasses
import functools
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import BagError, InputError
from grinding_force_estimator.io import cdr
from grinding_force_estimator.io.mcapfile import Payloads
from grinding_force_estimator.io.topics import STRING_TYPE, WRENCH_TYPE

_NS = 1_000_000_000

@dataclasses.dataclass
class WrenchSeries:
    """One WrenchStamped topic as arrays.

    ``stamps_ns``: header stamps, int64 ``[shape=(n,)]`` [ns] (any integer dtype is converted;
    floats are refused; order is not checked: header stamps of a real recording need not be
    monotonic). ``values``: ``[shape=(n, 6)]`` float64, force x y z [N], torque x y z [Nm];
    non-finite samples are kept as recorded (a real sensor may send NaN: reading must not lose
    or alter data) and counted by :attr:`non_finite_rows`; consumers decide (the estimator and
    ``gfe replay`` drop and count them, feature extraction refuses them). ``frame_id``: header
    frame. ``log_ns``: bag receive/log times int64 ``[shape=(n,)]`` [ns]; ``None`` means the
    same as ``stamps_ns``. Invalid input raises InputError.
    """

    stamps_ns: np.ndarray
    values: np.ndarray
    frame_id: str
    log_ns: np.ndarray = None

    def __post_init__(self):
        self.stamps_ns = _int_ns(self.stamps_ns, 'stamps_ns')
        n = self.stamps_ns.shape[0]
        values = np.asarray(self.values)
        if values.dtype.kind not in 'iuf' or values.shape != (n, 6):
            raise InputError(f'WrenchSeries.values shape {values.shape} dtype {values.dtype}: '
                             f'expected real ({n}, 6) [force xyz N, torque xyz Nm]')
        self.values = np.ascontiguousarray(values, dtype=np.float64)
        if not isinstance(self.frame_id, str):
            raise InputError(f'WrenchSeries.frame_id={self.frame_id!r}: expected a str')
        if self.log_ns is not None:
            self.log_ns = _int_ns(self.log_ns, 'log_ns')
            if self.log_ns.shape != (n,):
                raise InputError(f'WrenchSeries.log_ns shape {self.log_ns.shape}: '
                                 f'expected ({n},) like stamps_ns')

    def __len__(self):
        return self.stamps_ns.shape[0]

    @property
    def non_finite_rows(self):
        """Indices of the samples with a NaN or Inf in any axis ``[shape=(k,)]``."""
        return np.flatnonzero(~np.isfinite(self.values).all(axis=1))

    @property
    def log_times_ns(self):
        """``log_ns``, or ``stamps_ns`` when no log times were given ``[shape=(n,)]``."""
        return self.stamps_ns if self.log_ns is None else self.log_ns

    def payloads(self):
        """The messages as CDR records (:class:`Payloads`, one row per message)."""
        return Payloads(matrix=cdr.encode_wrenches(self.stamps_ns, self.values, self.frame_id))


def _int_ns(a, name):
    arr = np.asarray(a)
    if arr.ndim != 1 or (arr.size and arr.dtype.kind not in 'iu'):
        raise InputError(f'WrenchSeries.{name} shape {arr.shape} dtype {arr.dtype}: expected '
                         'a 1-D integer array of nanoseconds (int64)')
    if arr.dtype.kind == 'u' and arr.size and arr.max() > np.iinfo(np.int64).max:
        raise InputError(f'WrenchSeries.{name} has values beyond int64')
    return np.ascontiguousarray(arr, dtype=np.int64)


@dataclasses.dataclass
class BagData:
    """What :func:`read_bag` returns: ``path``, ``storage`` (``'mcap'``, ``'sqlite3'``, or
    ``'mcap-file'`` for a bare .mcap), ``series`` (topic -> :class:`WrenchSeries`) and the
    trial ``metadata`` dict (``{}`` when the bag has none)."""

    path: Path
    storage: str
    series: dict
    metadata: dict


def wrench_fz(series):
    """force.z of a :class:`WrenchSeries` [N] ``[shape=(n,)]`` (a view, positive pressing)."""
    if not isinstance(series, WrenchSeries):
        raise InputError(f'wrench_fz expects a WrenchSeries, got {type(series).__name__}')
    return series.values[:, 2]


# ----- typestore and CDR ------------------------------------------------------------------
@functools.lru_cache(maxsize=1)
def typestore():
    """The cached rosbags typestore for ROS 2 Jazzy."""
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


@functools.lru_cache(maxsize=16)
def msgdef(msgtype):
    """(ros2msg text, RIHS01 hash) of a message type, cached."""
    store = typestore()
    return store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype)


def encode_payloads(series):
    """All messages of a series as one ``[shape=(n, size)]`` uint8 array of CDR records."""
    return cdr.encode_wrenches(series.stamps_ns, series.values, series.frame_id)


def decode_payloads(raws, log_ns, topic, path):
    """CDR WrenchStamped payloads (a list of bytes or a uint8 matrix) -> WrenchSeries,
    vectorised when possible."""
    fast = cdr.decode_wrenches(raws)
    if fast is None:
        return decode_payloads_slow(raws, log_ns, topic, path)
    stamps, values, frame = fast
    return _series(stamps, values, frame, log_ns, topic, path)


def decode_payloads_slow(raws, log_ns, topic, path):
    store = typestore()
    stamps = np.empty(len(raws), dtype=np.int64)
    values = np.empty((len(raws), 6))
    frames = set()
    for i, raw in enumerate(raws):
        try:
            m = store.deserialize_cdr(bytes(raw), WRENCH_TYPE)
        except Exception as exc:  # noqa: BLE001 - any decoder failure is a corrupt bag
            raise BagError(f'{path}: topic {topic!r} message {i} is not a valid CDR '
                           f'{WRENCH_TYPE}: {exc}') from exc
        stamps[i] = m.header.stamp.sec * _NS + m.header.stamp.nanosec
        f, t = m.wrench.force, m.wrench.torque
        values[i] = (f.x, f.y, f.z, t.x, t.y, t.z)
        frames.add(m.header.frame_id)
    if len(frames) > 1:
        raise BagError(f'{path}: topic {topic!r} mixes frame_ids {sorted(frames)}')
    return _series(stamps, values, frames.pop().encode(), log_ns, topic, path)


def _series(stamps, values, frame_bytes, log_ns, topic, path):
    try:
        frame = frame_bytes.decode()
        return WrenchSeries(stamps, values, frame, log_ns=np.asarray(log_ns, dtype=np.int64))
    except (InputError, UnicodeDecodeError) as exc:
        raise BagError(f'{path}: topic {topic!r} has unusable data: {exc}') from exc


def encode_string(text):
    return bytes(typestore().serialize_cdr(typestore().types[STRING_TYPE](data=text),
                                           STRING_TYPE))
