"""rosbag2 read/write for trials: the one place that knows topic layouts.

A trial bag holds ``geometry_msgs/msg/WrenchStamped`` topics at 1 kHz (the wrist sensor
:data:`TOPIC_WRIST` in frame ``ft_sensor``, the worktable reference :data:`TOPIC_REFERENCE` in
frame ``worktable``, optionally the estimator output :data:`TOPIC_FILTERED`) and one
``std_msgs/msg/String`` JSON message on :data:`TOPIC_METADATA` at the first stamp. A pressing
force is positive ``force.z`` on every topic. See ``docs/bags.md``.

Everything here is plain rosbags/mcap/numpy, no rclpy. WrenchStamped payloads are encoded and
decoded with :mod:`grinding_force_estimator.io.cdr` as arrays of fixed-size little-endian CDR
records (checked against the rosbags typestore in the tests); anything unusual (big-endian,
differing sizes) falls back to the rosbags deserialiser.
"""

import dataclasses
import functools
import json
import os
import re
import shutil
import tempfile
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import BagError, InputError

from grinding_force_estimator.io import atomic, cdr, topics
from grinding_force_estimator.io.topics import STRING_TYPE, WRENCH_TYPE

TOPIC_WRIST = topics.WRIST
TOPIC_REFERENCE = topics.REFERENCE
TOPIC_FILTERED = topics.FILTERED
TOPIC_METADATA = topics.METADATA
FRAME_WRIST = topics.FRAME_WRIST
FRAME_REFERENCE = topics.FRAME_REFERENCE
STORAGES = ('mcap', 'sqlite3')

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


@functools.lru_cache(maxsize=4)
def msgdef(msgtype):
    """(ros2msg text, RIHS01 hash) of a message type, cached."""
    store = typestore()
    return store.generate_msgdef(msgtype, ros_version=2)[0], store.hash_rihs01(msgtype)


def _encode_wrenches(series):
    """All messages of a series as one ``[shape=(n, size)]`` uint8 array of CDR records."""
    return cdr.encode_wrenches(series.stamps_ns, series.values, series.frame_id)


def _decode_wrenches(raws, log_ns, topic, path):
    """CDR WrenchStamped payloads (list of bytes) -> WrenchSeries, vectorised when possible."""
    fast = cdr.decode_wrenches(raws)
    if fast is None:
        return _decode_wrenches_slow(raws, log_ns, topic, path)
    stamps, values, frame = fast
    return _series(stamps, values, frame, log_ns, topic, path)


def _decode_wrenches_slow(raws, log_ns, topic, path):
    store = typestore()
    stamps = np.empty(len(raws), dtype=np.int64)
    values = np.empty((len(raws), 6))
    frames = set()
    for i, raw in enumerate(raws):
        try:
            m = store.deserialize_cdr(raw, WRENCH_TYPE)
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


def _encode_string(text):
    return bytes(typestore().serialize_cdr(typestore().types[STRING_TYPE](data=text),
                                           STRING_TYPE))


# ----- writing ------------------------------------------------------------------------------
def _check_series_dict(series):
    if not isinstance(series, dict) or not series:
        raise InputError(f'series must be a non-empty dict topic -> WrenchSeries, got '
                         f'{type(series).__name__}')
    for topic, s in series.items():
        if not isinstance(topic, str) or not topic.startswith('/'):
            raise InputError(f'topic {topic!r}: expected an absolute topic name like '
                             f'{TOPIC_WRIST!r}')
        if topic == TOPIC_METADATA:
            raise InputError(f'topic {topic!r} is reserved for the trial metadata')
        if not isinstance(s, WrenchSeries):
            raise InputError(f'series[{topic!r}] is a {type(s).__name__}, expected WrenchSeries')


def _metadata_text(metadata):
    if metadata is None:
        return None
    if not isinstance(metadata, dict):
        raise InputError(f'metadata must be a dict, got {type(metadata).__name__}')
    try:
        return json.dumps(metadata, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InputError(f'metadata is not JSON-serialisable: {exc}') from exc


def _first_log_ns(series):
    return min(int(s.log_times_ns.min()) for s in series.values() if len(s))


def _prepare_target(path, overwrite):
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise BagError(f'{path} exists already; pass overwrite=True to replace it')
        if path.is_dir() and not (path / 'metadata.yaml').exists():
            raise BagError(f'{path} exists and is not a rosbag2 directory (no metadata.yaml); '
                           'refusing to replace it even with overwrite=True')
    if not path.parent.is_dir():
        raise BagError(f'{path}: parent directory {path.parent} does not exist')
    return path


def write_bag(path, series, metadata=None, storage='mcap', overwrite=False):
    """Write a rosbag2 directory (format version 9) at ``path`` and return it (Path).

    ``series``: topic -> :class:`WrenchSeries` (written as WrenchStamped, bag time =
    ``log_ns`` or the stamps); ``metadata``: a JSON-serialisable dict written as one
    std_msgs/String message on :data:`TOPIC_METADATA` at the earliest log time; ``storage``:
    ``'mcap'`` or ``'sqlite3'``. The bag is written in a temporary sibling directory and
    renamed when complete, so a failure leaves nothing at ``path``. An existing ``path`` raises
    BagError unless ``overwrite=True`` (and then only a rosbag2 directory is replaced).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        raise BagError(f'storage={storage!r}: expected one of {STORAGES}')
    _check_series_dict(series)
    meta_text = _metadata_text(metadata)
    path = _prepare_target(path, overwrite)
    encoded = {topic: _encode_wrenches(s) for topic, s in series.items()}
    if not any(len(s) for s in series.values()) and meta_text is None:
        raise BagError(f'{path}: refusing to write an empty bag (no messages)')
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    tmp_parent = Path(tempfile.mkdtemp(prefix=f'.{path.name}.tmp-', dir=path.parent))
    try:
        bag_dir = tmp_parent / path.name
        with Writer(bag_dir, version=Writer.VERSION_LATEST, storage_plugin=plugin) as writer:
            if meta_text is not None:
                text, rihs = msgdef(STRING_TYPE)
                conn = writer.add_connection(TOPIC_METADATA, STRING_TYPE, msgdef=text,
                                             rihs01=rihs)
                t0 = _first_log_ns(series) if any(len(s) for s in series.values()) else 0
                writer.write(conn, t0, _encode_string(meta_text))
            text, rihs = msgdef(WRENCH_TYPE)
            for topic, s in series.items():
                conn = writer.add_connection(topic, WRENCH_TYPE, msgdef=text, rihs01=rihs)
                write = writer.write
                buf = encoded[topic]
                for ts, row in zip(s.log_times_ns.tolist(), buf):
                    write(conn, ts, row.tobytes())
        atomic.install(bag_dir, path)
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f'{path}: writing the {storage} bag failed: {exc}') from exc
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return path


def write_bare_mcap(path, series, metadata=None):
    """Write a bare ``.mcap`` file (no metadata.yaml; ros2 profile, ros2msg schemas, CDR) with
    mcap-ros2-support's writer, as the mcap tools produce it, and return its Path.

    Same ``series``/``metadata`` as :func:`write_bag`. Written to a temporary sibling and
    renamed; an existing ``path`` raises BagError.
    """
    from mcap_ros2.writer import Writer

    _check_series_dict(series)
    meta_text = _metadata_text(metadata)
    path = Path(path)
    if path.exists():
        raise BagError(f'{path} exists already, not overwriting')
    if path.suffix != '.mcap':
        raise BagError(f'{path}: a bare mcap file must end in .mcap')
    fd, tmp = tempfile.mkstemp(prefix=f'.{path.name}.tmp-', dir=path.parent)
    try:
        with os.fdopen(fd, 'wb') as f:
            writer = Writer(f)
            if meta_text is not None:
                schema = writer.register_msgdef(STRING_TYPE, msgdef(STRING_TYPE)[0])
                t0 = _first_log_ns(series) if any(len(s) for s in series.values()) else 0
                writer.write_message(TOPIC_METADATA, schema, {'data': meta_text}, log_time=t0,
                                     publish_time=t0)
            schema = writer.register_msgdef(WRENCH_TYPE, msgdef(WRENCH_TYPE)[0])
            for topic, s in series.items():
                for stamp, log, v in zip(s.stamps_ns.tolist(), s.log_times_ns.tolist(),
                                         s.values.tolist()):
                    sec, nsec = divmod(stamp, _NS)
                    msg = {'header': {'stamp': {'sec': sec, 'nanosec': nsec},
                                      'frame_id': s.frame_id},
                           'wrench': {'force': {'x': v[0], 'y': v[1], 'z': v[2]},
                                      'torque': {'x': v[3], 'y': v[4], 'z': v[5]}}}
                    writer.write_message(topic, schema, msg, log_time=log, publish_time=log)
            writer.finish()
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


# ----- reading ------------------------------------------------------------------------------
def _resolve(path):
    """(path to open with rosbags, storage name)."""
    if not path.exists():
        raise BagError(f'{path}: no such bag (directory or .mcap file)')
    if path.is_dir():
        meta = path / 'metadata.yaml'
        if meta.exists():
            try:
                text = meta.read_text()
            except OSError as exc:
                raise BagError(f'{path}: cannot read metadata.yaml: {exc}') from exc
            found = re.search(r'storage_identifier:\s*[\'"]?(\w+)', text)
            storage = found.group(1) if found else 'unknown'
            return path, storage
        mcaps = sorted(path.glob('*.mcap'))
        if len(mcaps) == 1:
            return mcaps[0], 'mcap-file'
        raise BagError(f'{path}: not a rosbag2 directory (no metadata.yaml'
                       f'{"" if not mcaps else f", {len(mcaps)} .mcap files"})')
    if path.suffix == '.mcap':
        return path, 'mcap-file'
    if path.suffix == '.db3':
        return path, 'sqlite3'
    raise BagError(f'{path}: not a bag (expected a rosbag2 directory or a .mcap file)')


def read_bag(path, topics=None, require=(TOPIC_WRIST,)):
    """Read a trial bag into arrays.

    ``path``: a rosbag2 directory (mcap or sqlite3, e.g. from ``ros2 bag record``) or a bare
    ``.mcap`` file. ``topics``: WrenchStamped topics to read (``None``: every WrenchStamped
    topic in the bag); a listed topic that is absent is skipped unless it is in ``require``.
    ``require``: topics that must be present with at least one message (always read).
    The metadata topic, if present, is parsed as JSON.

    Returns :class:`BagData`; series in bag (log-time) order. Raises BagError naming the path
    and topic for a missing path, a truncated or corrupt file, an empty bag, a missing required
    topic or a topic of the wrong message type.
    """
    from rosbags.rosbag2 import Reader

    path = Path(path)
    open_path, storage = _resolve(path)
    require = tuple(require or ())
    wanted = None if topics is None else set(topics) | set(require)
    try:
        with Reader(open_path) as reader:
            conns = list(reader.connections)
            by_topic = {}
            for c in conns:
                by_topic.setdefault(c.topic, set()).add(c.msgtype)
            if not conns or reader.message_count == 0:
                raise BagError(f'{path}: the bag is empty (no messages)')
            for topic in require:
                if topic not in by_topic:
                    raise BagError(f'{path}: required topic {topic!r} is missing; the bag has '
                                   f'{sorted(by_topic)}')
            check = set(require) if wanted is None else wanted
            for topic in check:
                types = by_topic.get(topic, set())
                if types and types != {WRENCH_TYPE}:
                    raise BagError(f'{path}: topic {topic!r} has type {sorted(types)}, '
                                   f'expected {WRENCH_TYPE}')
            meta_types = by_topic.get(TOPIC_METADATA, set())
            if meta_types and meta_types != {STRING_TYPE}:
                raise BagError(f'{path}: topic {TOPIC_METADATA!r} has type '
                               f'{sorted(meta_types)}, expected {STRING_TYPE}')
            read = [c for c in conns if c.msgtype == WRENCH_TYPE
                    and (wanted is None or c.topic in wanted)]
            read += [c for c in conns if c.topic == TOPIC_METADATA]
            raws = {c.topic: [] for c in read}
            logs = {c.topic: [] for c in read}
            for conn, log, raw in reader.messages(connections=read):
                raws[conn.topic].append(raw)
                logs[conn.topic].append(log)
    except BagError:
        raise
    except Exception as exc:  # rosbags/sqlite3/mcap/zstd errors for corrupt or truncated data
        raise BagError(f'{path}: cannot read the bag (truncated or corrupt?): '
                       f'{type(exc).__name__}: {exc}') from exc

    metadata = {}
    meta_raws = raws.pop(TOPIC_METADATA, [])
    logs.pop(TOPIC_METADATA, None)
    if meta_raws:
        try:
            text = typestore().deserialize_cdr(meta_raws[0], STRING_TYPE).data
            metadata = json.loads(text)
        except Exception as exc:  # noqa: BLE001
            raise BagError(f'{path}: topic {TOPIC_METADATA!r} is not a JSON std_msgs/String: '
                           f'{exc}') from exc
        if not isinstance(metadata, dict):
            raise BagError(f'{path}: topic {TOPIC_METADATA!r} holds a JSON '
                           f'{type(metadata).__name__}, expected an object')
    series = {}
    for topic, rs in raws.items():
        if not rs:
            if topic in require:
                raise BagError(f'{path}: required topic {topic!r} has no messages')
            continue
        series[topic] = _decode_wrenches(rs, logs[topic], topic, path)
    return BagData(path=path, storage=storage, series=series, metadata=metadata)
