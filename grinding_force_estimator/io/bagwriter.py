"""rosbag2 bags written incrementally and atomically (re-exported by
:mod:`grinding_force_estimator.io.bags`; see its docstring and ``docs/bags.md``).

:class:`BagWriter` takes chunks of several topics and writes them merged in log-time order,
under a temporary name renamed into place by :meth:`BagWriter.close`; an error leaves nothing.
rosbag2 directories: metadata version 9 with mcap storage
(:class:`~grinding_force_estimator.io.mcapfile.McapWriter`: chunks built as numpy records) or
sqlite3 storage (rosbags' writer, its insert batched where the installed rosbags allows); bare
``.mcap`` files as the mcap tools write them. :func:`write_bag` / :func:`write_bare_mcap`
write whole series.
"""

import json
import shutil
import tempfile
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import BagError, InputError
from grinding_force_estimator.io import atomic, series as _series, topics
from grinding_force_estimator.io.mcapfile import McapWriter, Payloads
from grinding_force_estimator.io.topics import STRING_TYPE, WRENCH_TYPE

STORAGES = ('mcap', 'sqlite3')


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


def _check_topic(topic):
    if not isinstance(topic, str) or not topic.startswith('/'):
        raise InputError(f'topic {topic!r}: expected an absolute topic name like '
                         f'{topics.WRIST!r}')


def _metadata_text(metadata):
    if metadata is None:
        return None
    if not isinstance(metadata, dict):
        raise InputError(f'metadata must be a dict, got {type(metadata).__name__}')
    try:
        return json.dumps(metadata, sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise InputError(f'metadata is not JSON-serialisable: {exc}') from exc


def _yaml_info(storage, file_name, topic_list, counts, start, end):
    """The rosbag2 metadata (version 9) as the dict under ``rosbag2_bagfile_information``."""
    count = sum(counts.values())
    duration = max(0, end - start) if count else 0
    start = start if count else 0
    return {
        'version': 9, 'storage_identifier': storage, 'relative_file_paths': [file_name],
        'duration': {'nanoseconds': duration},
        'starting_time': {'nanoseconds_since_epoch': start}, 'message_count': count,
        'topics_with_message_count': [
            {'topic_metadata': {'name': t, 'type': ty, 'serialization_format': 'cdr',
                                'offered_qos_profiles': [], 'type_description_hash': h},
             'message_count': counts[t]} for t, ty, h in topic_list],
        'compression_format': '', 'compression_mode': '',
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': count}],
        'custom_data': None, 'ros_distro': 'jazzy'}


class BagWriter:
    """Writes a bag incrementally and atomically (see the module docstring).

    ``storage``: ``'mcap'`` or ``'sqlite3'`` (a rosbag2 directory at ``path``) or
    ``'mcap-file'`` (a bare ``.mcap`` at ``path``). :meth:`add_topic` declares a topic,
    :meth:`write` writes ``{topic: (log_ns, Payloads)}``, :meth:`write_series` whole
    :class:`~.bags.WrenchSeries`, :meth:`write_metadata` the trial metadata; :meth:`close` installs
    the bag and returns its Path. An existing ``path`` raises :class:`BagError` unless
    ``overwrite`` (and then only a rosbag2 directory or a file is replaced).
    """

    def __init__(self, path, storage='mcap', overwrite=False):
        if storage not in STORAGES + ('mcap-file',):
            raise BagError(f'storage={storage!r}: expected one of {STORAGES} or mcap-file')
        self.path = _prepare_target(path, overwrite)
        if storage == 'mcap-file' and self.path.suffix != '.mcap':
            raise BagError(f'{self.path}: a bare mcap file must end in .mcap')
        self.storage = storage
        self._topics = {}           # topic -> (msgtype, rihs01, channel id / connection)
        self._counts = {}
        self._start = self._end = None
        self._closed = False
        self._tmp_parent = Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.tmp-',
                                                 dir=self.path.parent))
        try:
            self._target = self._tmp_parent / self.path.name
            if storage == 'sqlite3':
                from rosbags.rosbag2 import StoragePlugin, Writer
                self._rb = Writer(self._target, version=9,
                                  storage_plugin=StoragePlugin.SQLITE3)
                self._rb.open()
                self._mcap = None
            else:
                self._rb = None
                if storage == 'mcap':
                    self._target.mkdir()
                    self._file_name = f'{self.path.name}_0.mcap'
                    self._fh = open(self._target / self._file_name, 'wb')
                else:
                    self._fh = open(self._target, 'wb')
                self._mcap = McapWriter(self._fh)
                self._schemas = {}
        except BaseException:
            shutil.rmtree(self._tmp_parent, ignore_errors=True)
            raise

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False

    def _fail(self, what, exc):
        self.abort()
        if isinstance(exc, (BagError, InputError)):
            raise exc
        raise BagError(f'{self.path}: {what} the {self.storage} bag failed: {exc}') from exc

    def add_topic(self, topic, msgtype=WRENCH_TYPE, definition=None):
        """Declare ``topic`` of ``msgtype`` (``definition``: its ros2msg text; default: the
        Jazzy typestore's)."""
        _check_topic(topic)
        if topic in self._topics:
            return
        try:
            text, rihs = _series.msgdef(msgtype) if definition is None else \
                (definition, _rihs_or_empty(msgtype))
            if self._rb is not None:
                conn = self._rb.add_connection(topic, msgtype, msgdef=text,
                                               rihs01=rihs or 'RIHS01_' + '0' * 64)
                self._topics[topic] = (msgtype, rihs, conn)
            else:
                sid = self._schemas.get(msgtype)
                if sid is None:
                    sid = self._schemas[msgtype] = self._mcap.add_schema(msgtype, 'ros2msg',
                                                                         text)
                cid = self._mcap.add_channel(topic, sid, 'cdr',
                                             {'offered_qos_profiles': '[]'} if
                                             self.storage == 'mcap' else {})
                self._topics[topic] = (msgtype, rihs, cid)
            self._counts[topic] = 0
        except Exception as exc:  # noqa: BLE001
            self._fail('opening', exc)

    def write(self, batches):
        """Write ``{topic: (log_ns [shape=(n,)] int, Payloads)}`` (declared topics), merged
        in log-time order."""
        if self._closed:
            raise BagError(f'{self.path}: the writer is closed')
        try:
            items = []
            for topic, (times, payloads) in batches.items():
                if topic not in self._topics:
                    raise InputError(f'{self.path}: topic {topic!r} was not declared '
                                     '(add_topic)')
                times = np.asarray(times, dtype=np.int64)
                if not len(payloads):
                    continue
                items.append((topic, times, payloads))
                self._counts[topic] += len(payloads)
                lo, hi = int(times.min()), int(times.max())
                self._start = lo if self._start is None else min(self._start, lo)
                self._end = hi if self._end is None else max(self._end, hi)
            if self._mcap is not None:
                self._mcap.write([(self._topics[t][2], ts, p) for t, ts, p in items])
            else:
                self._sqlite_write(items)
        except Exception as exc:  # noqa: BLE001 - disk full, bad data: nothing is installed
            self._fail('writing', exc)

    def _sqlite_write(self, items):
        rb = self._rb
        cursor = getattr(rb.storage, 'cursor', None)
        for topic, times, payloads in items:
            conn = self._topics[topic][2]
            rows = payloads.as_list()
            if cursor is not None and hasattr(rb, 'counts'):
                # the rosbag2 sqlite3 schema's messages table, batched (rosbags inserts one
                # row per call); counts and time range as its write() keeps them
                cursor.executemany(
                    'INSERT INTO messages (topic_id, timestamp, data) VALUES(?, ?, ?)',
                    zip([conn.id] * len(rows), times.tolist(), (bytes(r) for r in rows)))
                rb.counts[conn.id] += len(rows)
                rb.min_timestamp = min(rb.min_timestamp, int(times.min()))
                rb.max_timestamp = max(rb.max_timestamp, int(times.max()))
            else:
                for ts, raw in zip(times.tolist(), rows):
                    rb.write(conn, ts, bytes(raw))

    def write_series(self, series):
        """Write ``{topic: WrenchSeries}`` (declaring the topics), merged by log time."""
        _check_series(series)
        for topic in series:
            self.add_topic(topic)
        self.write({t: (s.log_times_ns, s.payloads()) for t, s in series.items()})

    def write_metadata(self, metadata, log_ns):
        """The trial ``metadata`` (a JSON-serialisable dict) as one std_msgs/String on
        :data:`topics.METADATA` at ``log_ns`` [ns]."""
        text = _metadata_text(metadata)
        if text is None:
            return
        if topics.METADATA in self._topics:
            raise InputError(f'{self.path}: the metadata was written already')
        self.add_topic(topics.METADATA, STRING_TYPE)
        self.write({topics.METADATA: (np.array([int(log_ns)]),
                                     Payloads(items=[_series.encode_string(text)]))})

    def close(self):
        """Finish the bag and install it at :attr:`path`; returns the Path."""
        if self._closed:
            return self.path
        try:
            if not any(self._counts.values()):
                raise BagError(f'{self.path}: refusing to write an empty bag (no messages)')
            if self._rb is not None:
                self._rb.close()
            else:
                if self.storage == 'mcap':
                    info = _yaml_info('mcap', self._file_name,
                                      [(t, ty, h) for t, (ty, h, _) in self._topics.items()],
                                      self._counts, self._start, self._end)
                    import yaml
                    text = yaml.safe_dump(info, sort_keys=False)
                    self._mcap.add_metadata('rosbag2', {'serialized_metadata': text})
                    self._mcap.finish()
                    self._fh.close()
                    (self._target / 'metadata.yaml').write_text(yaml.safe_dump(
                        {'rosbag2_bagfile_information': info}, sort_keys=False))
                else:
                    self._mcap.finish()
                    self._fh.close()
            atomic.install(self._target, self.path)
        except Exception as exc:  # noqa: BLE001
            self._fail('closing', exc)
        finally:
            self._closed = True
            shutil.rmtree(self._tmp_parent, ignore_errors=True)
        return self.path

    def abort(self):
        """Drop everything written; nothing appears at :attr:`path`."""
        self._closed = True
        try:
            if self._rb is not None:
                self._rb.abort()
            elif not self._fh.closed:
                self._fh.close()
        except Exception:  # noqa: BLE001 - aborting a broken writer
            pass
        shutil.rmtree(self._tmp_parent, ignore_errors=True)


def _rihs_or_empty(msgtype):
    try:
        return _series.msgdef(msgtype)[1]
    except Exception:  # noqa: BLE001 - a type the Jazzy typestore does not know
        return ''


def _check_series(series, non_empty=False):
    """Refuse anything but ``{topic: WrenchSeries}`` (and, ``non_empty``, an empty dict)."""
    if not isinstance(series, dict) or (non_empty and not series):
        raise InputError(f'series must be a {"non-empty " if non_empty else ""}dict topic -> '
                         f'WrenchSeries, got {type(series).__name__}')
    for topic, s in series.items():
        _check_topic(topic)
        if topic == topics.METADATA:
            raise InputError(f'topic {topic!r} is reserved for the trial metadata')
        if not isinstance(s, _series.WrenchSeries):
            raise InputError(f'series[{topic!r}] is a {type(s).__name__}, expected '
                             'WrenchSeries')


def _first_log_ns(series):
    return min(int(s.log_times_ns.min()) for s in series.values() if len(s))


def _write_whole(path, series, metadata, storage, overwrite):
    _check_series(series, non_empty=True)
    meta_text = _metadata_text(metadata)
    if not any(len(s) for s in series.values()) and meta_text is None:
        raise BagError(f'{path}: refusing to write an empty bag (no messages)')
    with BagWriter(path, storage, overwrite) as w:
        if meta_text is not None:
            w.write_metadata(metadata, _first_log_ns(series) if any(
                len(s) for s in series.values()) else 0)
        w.write_series(series)
    return w.path


def write_bag(path, series, metadata=None, storage='mcap', overwrite=False):
    """Write a rosbag2 directory (format version 9) at ``path`` and return it (Path).

    ``series``: topic -> :class:`~.bags.WrenchSeries` (written as WrenchStamped, bag time =
    ``log_ns`` or the stamps); ``metadata``: a JSON-serialisable dict written as one
    std_msgs/String message on :data:`topics.METADATA` at the earliest log time; ``storage``:
    ``'mcap'`` or ``'sqlite3'``. Written atomically (:class:`BagWriter`). An existing
    ``path`` raises BagError unless ``overwrite=True`` (and then only a rosbag2 directory is
    replaced).
    """
    if storage not in STORAGES:
        raise BagError(f'storage={storage!r}: expected one of {STORAGES}')
    return _write_whole(path, series, metadata, storage, overwrite)


def write_bare_mcap(path, series, metadata=None, overwrite=False):
    """Write a bare ``.mcap`` file (no metadata.yaml; ros2 profile, ros2msg schemas, CDR),
    as the mcap tools produce it, and return its Path. Same ``series``/``metadata`` as
    :func:`write_bag`; atomic; an existing ``path`` raises BagError unless ``overwrite``.
    """
    path = Path(path)
    if path.suffix != '.mcap':
        raise BagError(f'{path}: a bare mcap file must end in .mcap')
    return _write_whole(path, series, metadata, 'mcap-file', overwrite)
