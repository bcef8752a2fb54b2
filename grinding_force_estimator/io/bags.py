"""rosbag2 bags read and written a chunk of messages at a time: the one place that knows bags.

A trial bag holds ``geometry_msgs/msg/WrenchStamped`` topics (the wrist sensor
:data:`topics.WRIST` in frame ``ft_sensor``, the worktable reference :data:`topics.REFERENCE` in
frame ``worktable``, optionally the estimator output :data:`topics.FILTERED`) and one
``std_msgs/msg/String`` JSON message on :data:`topics.METADATA` at the first log time. A
pressing force is positive ``force.z`` on every topic. See ``docs/bags.md``.

* Reading: :func:`open_bag` returns a :class:`BagReader` (a rosbag2 directory with mcap or
  sqlite3 storage, a bare ``.mcap`` or ``.db3``, or a directory of them without metadata.yaml:
  see ``docs/bags.md``); metadata.yaml is checked first, so that what rosbags cannot read gets
  a message saying what it is; :meth:`BagReader.chunks` yields the messages of
  chosen topics in log-time order, about ``max_messages`` at a time, as :class:`TopicChunk`
  arrays, so a bag of any length is read in bounded memory. MCAP files with a summary are
  read with :mod:`~grinding_force_estimator.io.mcapfile` (whole chunks as numpy arrays, only
  the chunks that hold a chosen topic); sqlite3 storage and MCAP files without a summary (a
  recording that was cut off) go through rosbags' reader, message by message. :func:`read_bag`
  reads every chunk of a small bag into one :class:`WrenchSeries` per topic.
* Writing: :class:`BagWriter` writes incrementally (:meth:`BagWriter.write` takes a chunk of
  several topics and writes it merged in log-time order) and atomically: the bag is written
  under a temporary name and renamed into place by :meth:`BagWriter.close`; an error
  (:meth:`BagWriter.abort`, or leaving its ``with`` block by an exception) leaves nothing at
  the path and an existing bag there intact. rosbag2 directories: metadata version 9 with
  mcap storage (:class:`~grinding_force_estimator.io.mcapfile.McapWriter`) or sqlite3
  storage (rosbags' writer; its insert is batched where the installed rosbags allows); bare
  ``.mcap`` files as the mcap tools write them. :func:`write_bag` / :func:`write_bare_mcap`
  write whole series.

WrenchStamped payloads are decoded and encoded with :mod:`grinding_force_estimator.io.cdr` as
arrays of fixed-size little-endian CDR records (checked against the rosbags typestore in the
tests); anything unusual (big-endian, differing sizes) falls back to rosbags' deserialiser.
Everything here is plain rosbags/mcap/numpy, no rclpy.
"""

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np

from grinding_force_estimator.errors import BagError
from grinding_force_estimator.io import topics
from grinding_force_estimator.io.bagwriter import STORAGES, BagWriter, write_bag, write_bare_mcap
from grinding_force_estimator.io.mcapfile import McapFile, McapUnusable, Payloads
from grinding_force_estimator.io.topics import STRING_TYPE, WRENCH_TYPE
from grinding_force_estimator.io.series import (BagData, WrenchSeries, decode_payloads,
                                               decode_payloads_slow, encode_payloads,
                                               encode_string, msgdef, typestore, wrench_fz)

__all__ = ['STORAGES', 'STRING_TYPE', 'WRENCH_TYPE', 'BagData', 'BagReader', 'BagWriter',
           'Payloads', 'TopicChunk', 'WrenchSeries', 'decode_payloads', 'decode_payloads_slow',
           'encode_payloads', 'encode_string', 'msgdef', 'open_bag', 'read_bag', 'typestore',
           'write_bag', 'write_bare_mcap', 'wrench_fz']

#: Messages per chunk of :meth:`BagReader.chunks` (about 65 s of one 1 kHz topic, ~7 MB).
CHUNK_MESSAGES = 1 << 16



# ----- reading ------------------------------------------------------------------------------
@dataclasses.dataclass
class TopicChunk:
    """The messages of one topic in one chunk: ``log_ns`` int64 ``[shape=(n,)]`` [ns] in
    log-time order and their CDR ``payloads`` (:class:`Payloads`)."""

    topic: str
    msgtype: str
    log_ns: np.ndarray
    payloads: Payloads
    path: str = ''

    def __len__(self):
        return self.log_ns.shape[0]

    def wrenches(self):
        """The messages as a :class:`WrenchSeries` (BagError when they are not WrenchStamped
        or mix frame_ids)."""
        if self.msgtype != WRENCH_TYPE:
            raise BagError(f'{self.path}: topic {self.topic!r} has type {self.msgtype}, '
                           f'expected {WRENCH_TYPE}')
        p = self.payloads
        return decode_payloads(p.matrix if p.matrix is not None else p.items, self.log_ns,
                                self.topic, self.path)


#: Storage plugins of a rosbag2 directory this reader reads, and the metadata versions.
READ_STORAGES = {'mcap': '.mcap', 'sqlite3': '.db3'}
METADATA_VERSIONS = (1, 9)
#: Keys of ``rosbag2_bagfile_information`` rosbags needs (versions 1-3 may lack some).
_METADATA_KEYS = ('relative_file_paths', 'topics_with_message_count', 'message_count',
                  'duration', 'starting_time')


def _reindex(path, storage=None):
    return (f'recreate metadata.yaml with `ros2 bag reindex {path}'
            + (f' -s {storage}' if storage else '') + '` (ROS 2 Humble or later)')


@dataclasses.dataclass
class _Bag:
    """What a bag path is: ``files`` to open (a rosbag2 directory: ``[directory]``), the
    ``storage`` ('mcap', 'sqlite3' for a rosbag2 directory or a bare .db3, 'mcap-file') and
    for a rosbag2 directory its parsed metadata ``info``."""

    files: list
    storage: str
    info: dict = None


def _resolve(path):
    """The :class:`_Bag` of a bag path; BagError for what cannot be read, saying what to do."""
    if not path.exists():
        raise BagError(f'{path}: no such bag (directory or .mcap file)')
    if path.is_dir():
        if (path / 'metadata.yaml').exists():
            info, storage = _metadata(path)
            return _Bag([path], storage, info)
        return _bare_directory(path)
    if path.suffix == '.mcap':
        return _Bag([path], 'mcap-file')
    if path.suffix == '.db3':
        return _Bag([path], 'sqlite3')
    try:
        with open(path, 'rb') as f:
            ros1 = f.read(13) == b'#ROSBAG V2.0\n'
    except OSError:
        ros1 = False
    if ros1:
        raise BagError(f'{path}: a ROS 1 bag file, not rosbag2; convert it with rosbags-convert '
                       '(pip install rosbags: rosbags-convert --src FILE.bag --dst DIR)')
    raise BagError(f'{path}: not a bag (expected a rosbag2 directory or a .mcap file)')


def _bare_directory(path):
    """A directory without metadata.yaml: its one storage file, or its .mcap files read as the
    parts of one split bag (checked not to overlap in time when opened)."""
    mcaps, db3s = sorted(path.glob('*.mcap')), sorted(path.glob('*.db3'))
    if mcaps and db3s:
        raise BagError(f'{path}: no metadata.yaml, and both .mcap and .db3 files '
                       f'{[p.name for p in mcaps + db3s]}: pass the bag file to read itself')
    if mcaps:
        return _Bag(mcaps, 'mcap-file')
    if len(db3s) == 1:
        return _Bag(db3s, 'sqlite3')
    if db3s:
        raise BagError(f'{path}: no metadata.yaml, and {len(db3s)} .db3 files '
                       f'{[p.name for p in db3s]}: the parts of a split sqlite3 bag are read '
                       f'together only through metadata.yaml; {_reindex(path, "sqlite3")}, '
                       'or pass one .db3 file')
    raise BagError(f'{path}: not a rosbag2 directory (no metadata.yaml, no .mcap or .db3 file)')


def _metadata(path):
    """``(info, storage)`` of a rosbag2 directory's metadata.yaml, refused (BagError) with a
    message of its own for what rosbags cannot read: another metadata version, an empty or
    unknown storage plugin, a serialization format other than cdr, missing keys or files."""
    import yaml
    meta = path / 'metadata.yaml'
    try:
        info = yaml.safe_load(meta.read_text())['rosbag2_bagfile_information']
        if not isinstance(info, dict):
            raise TypeError(type(info).__name__)
    except OSError as exc:
        raise BagError(f'{path}: cannot read metadata.yaml: {exc}') from exc
    except Exception as exc:  # noqa: BLE001 - YAML syntax, not a mapping, no top-level key
        raise BagError(f'{path}: metadata.yaml is not rosbag2 metadata (no '
                       f'rosbag2_bagfile_information mapping: {type(exc).__name__}: {exc}); '
                       f'{_reindex(path)}') from exc
    version = info.get('version')
    lo, hi = METADATA_VERSIONS
    if not isinstance(version, int) or isinstance(version, bool) or not lo <= version <= hi:
        newer = isinstance(version, int) and version > hi
        raise BagError(f'{path}: metadata version {version!r} not supported: this reader takes '
                       f'rosbag2 metadata versions {lo}-{hi} (ROS 2 Jazzy writes {hi})'
                       + ('; convert the bag with `ros2 bag convert` of ROS 2 Jazzy, or try a '
                          'newer rosbags (pip install -U rosbags)' if newer else
                          f'; {_reindex(path)}'))
    missing = [k for k in _METADATA_KEYS if k not in info]
    if missing:
        raise BagError(f'{path}: metadata version {version} not supported: metadata.yaml lacks '
                       f'{missing}; {_reindex(path)}')
    names = [Path(str(p)).name for p in info.get('relative_file_paths') or ()]
    storage = info.get('storage_identifier')
    suffixes = sorted({Path(n).suffix for n in names})
    guess = next((s for s, x in READ_STORAGES.items() if suffixes == [x]), None)
    if storage not in READ_STORAGES:
        what = 'empty' if storage in (None, '') else f'{storage!r} unknown'
        raise BagError(f'{path}: storage plugin {what} (storage_identifier {storage!r} in '
                       'metadata.yaml): this reader reads mcap and sqlite3 bags'
                       + (f'; the files {names} are {guess}: set "storage_identifier: {guess}" '
                          f'or {_reindex(path, guess)}' if guess else
                          f'; the files are {names}: convert the bag to mcap with '
                          '`ros2 bag convert`'))
    formats = {}
    for t in info.get('topics_with_message_count') or ():
        tm = (t or {}).get('topic_metadata') or {}
        fmt = tm.get('serialization_format', 'cdr')
        if fmt != 'cdr':
            formats.setdefault(fmt, []).append(tm.get('name'))
    if formats:
        raise BagError(f'{path}: unsupported serialization format '
                       + ', '.join(f'{f!r} (topics {ts})' for f, ts in sorted(formats.items()))
                       + ': this reader decodes cdr, what ROS 2 records')
    lost = [n for n in names if not (path / n).is_file()]
    if lost:
        raise BagError(f'{path}: files listed in metadata.yaml are missing: {lost}')
    mode = str(info.get('compression_mode') or '').lower()
    fmt = info.get('compression_format') or None
    if mode not in ('', 'none') and fmt != 'zstd':
        raise BagError(f'{path}: unsupported {mode} compression {fmt!r} (zstd is read)')
    return info, storage


def _mcap_files(bag):
    """The .mcap files of a bag for the chunked reader, or None (use rosbags)."""
    if bag.storage == 'mcap-file':
        return bag.files
    if bag.storage != 'mcap':
        return None
    info, root = bag.info, bag.files[0]
    if info.get('compression_mode') or info.get('compression_format'):
        return None             # file or message compression: rosbags knows it
    files = [root / Path(str(p)).name for p in info.get('relative_file_paths') or ()]
    return files if files and all(f.suffix == '.mcap' and f.is_file() for f in files) \
        else None


#: rosbags' request to report an issue: not for our users (the bag is what is unusual).
_REPORT = re.compile(r'[;,.]?\s*please report (an )?issue\.?', re.IGNORECASE)


def _reason(exc):
    """``Type: message`` of a storage library's exception, without any "please report"."""
    return f'{type(exc).__name__}: {_REPORT.sub("", str(exc)).strip()}'


class BagReader:
    """A bag opened for chunked reading (see the module docstring); use :func:`open_bag`.

    :attr:`path`, :attr:`storage` (``'mcap'``, ``'sqlite3'``, ``'mcap-file'``), :attr:`types`
    ``{topic: {message types}}``, :attr:`counts` ``{topic: messages}``,
    :attr:`message_count`, :attr:`start_ns`/:attr:`end_ns` (first/last log time [ns], None
    when empty), :attr:`msgdefs` ``{topic: (message type, definition text)}``.
    """

    def __init__(self, path):
        self.path = Path(path)
        bag = _resolve(self.path)
        self.storage = bag.storage
        self._files = None
        self._rosbags = []
        self._metadata = None
        try:
            files = _mcap_files(bag)
            if files is not None:
                try:
                    self._open_fast(files)
                except McapUnusable:
                    self._close_files()
            if self._files is None:
                self._open_rosbags(bag.files)
            self._check_encodings()
            if len(bag.files) > 1:
                self._check_split(bag.files)
        except BagError:
            self.close()
            raise
        except Exception as exc:  # rosbags/sqlite3/mcap/zstd errors: corrupt or truncated
            self.close()
            raise BagError(f'{self.path}: cannot read the bag (truncated or corrupt?): '
                           f'{_reason(exc)}') from exc

    # -- opening
    def _open_fast(self, files):
        self._files = []
        for f in files:
            self._files.append(McapFile(f))
        self.types, self.counts, self.msgdefs, self._encodings = {}, {}, {}, {}
        self._channels = []                 # per file: {channel id: topic}
        self._spans = []                    # per file: (first, last log time) or None
        for mf in self._files:
            chans = {}
            for cid, (topic, msgtype, _enc, data, menc) in mf.channels.items():
                chans[cid] = topic
                self.types.setdefault(topic, set()).add(msgtype)
                self.counts[topic] = self.counts.get(topic, 0) + mf.counts.get(cid, 0)
                self.msgdefs.setdefault(topic, (msgtype, bytes(data).decode(errors='replace')))
                self._encodings.setdefault(menc, []).append(topic)
            self._channels.append(chans)
            self._spans.append(None if mf.start_ns is None else (mf.start_ns, mf.end_ns))
        self._totals()

    def _open_rosbags(self, files):
        from rosbags.rosbag2 import Reader
        self.types, self.counts, self.msgdefs, self._encodings = {}, {}, {}, {}
        self._spans = []
        for f in files:
            r = Reader(f)
            r.open()
            self._rosbags.append(r)
            for c in r.connections:
                self.types.setdefault(c.topic, set()).add(c.msgtype)
                self.counts[c.topic] = self.counts.get(c.topic, 0) + c.msgcount
                self.msgdefs.setdefault(c.topic, (c.msgtype, c.msgdef.data))
                fmt = getattr(c.ext, 'serialization_format', 'cdr')
                self._encodings.setdefault(fmt, []).append(c.topic)
            self._spans.append((r.start_time, r.end_time - 1) if r.message_count else None)
        self._totals()

    def _totals(self):
        self.message_count = sum(self.counts.values())
        spans = [s for s in self._spans if s is not None]
        self.start_ns = min(a for a, _ in spans) if spans else None
        self.end_ns = max(b for _, b in spans) if spans else None

    def _check_encodings(self):
        other = {f: sorted(set(ts)) for f, ts in self._encodings.items() if f != 'cdr'}
        if other:
            raise BagError(f'{self.path}: unsupported serialization format '
                           + ', '.join(f'{f!r} (topics {ts})' for f, ts in sorted(other.items()))
                           + ': this reader decodes cdr, what ROS 2 records')

    def _check_split(self, files):
        """Several .mcap files of a directory without metadata.yaml are read as the parts of
        one split bag: refused when their log times overlap (separate recordings)."""
        parts = sorted((s, f.name) for s, f in zip(self._spans, files) if s is not None)
        for (a, fa), (b, fb) in zip(parts, parts[1:]):
            if b[0] <= a[1]:
                raise BagError(
                    f'{self.path}: no metadata.yaml and {len(files)} .mcap files read as the '
                    f'parts of one split bag, but {fa} and {fb} overlap in time '
                    f'({(a[1] - b[0]) / 1e9:.3f} s): separate recordings, not one bag; pass '
                    'each .mcap file as a bag of its own')

    def _close_files(self):
        for f in self._files or ():
            f.close()
        self._files = None

    def close(self):
        """Release the files."""
        self._close_files()
        for r in self._rosbags:
            try:
                r.close()
            except Exception:  # noqa: BLE001 - closing a broken bag
                pass
        self._rosbags = []

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # -- checks
    def check(self, require=(), wrench=(), options=None):
        """Raise :class:`BagError` for an empty bag, a topic of ``require`` that is missing or
        has no messages, a topic of ``wrench`` (or ``require``) that is not WrenchStamped, or
        a metadata topic that is not a std_msgs/String. ``options`` ``{topic: command-line
        option}`` (e.g. ``{'/netft_data': '--wrench-topic'}``): what a missing topic's
        message suggests."""
        if not self.types or self.message_count == 0:
            raise BagError(f'{self.path}: the bag is empty (no messages)')
        taken = set(require) | set(wrench)
        for topic in require:
            if topic not in self.types:
                raise BagError(f'{self.path}: required topic {topic!r} is missing; '
                               + self.topic_hint((options or {}).get(topic), taken))
        for topic in dict.fromkeys(tuple(require) + tuple(wrench)):
            types = self.types.get(topic, set())
            if types and types != {WRENCH_TYPE}:
                raise BagError(f'{self.path}: topic {topic!r} has type {sorted(types)}, '
                               f'expected {WRENCH_TYPE}')
        meta = self.types.get(topics.METADATA, set())
        if meta and meta != {STRING_TYPE}:
            raise BagError(f'{self.path}: topic {topics.METADATA!r} has type {sorted(meta)}, '
                           f'expected {STRING_TYPE}')
        for topic in require:
            if not self.counts.get(topic):
                raise BagError(f'{self.path}: required topic {topic!r} has no messages')

    def wrench_topics(self):
        """The WrenchStamped topics of the bag, sorted."""
        return sorted(t for t, ty in self.types.items() if ty == {WRENCH_TYPE})

    def topic_hint(self, option=None, taken=()):
        """For a message about a missing WrenchStamped topic: the bag's topics, which of them
        are WrenchStamped (those not in ``taken``, the topics already in use) and, with
        ``option`` (e.g. ``'--wrench-topic'``), the option that picks one."""
        free = [t for t in self.wrench_topics() if t not in set(taken)]
        text = f'the bag has {sorted(self.types)}'
        if not free:
            used = any(t in self.types for t in taken)
            return text + f'; {"no other" if used else "none"} is a {WRENCH_TYPE}'
        if len(free) == 1:
            text += f'; its only {WRENCH_TYPE} topic is {free[0]!r}'
        else:
            text += f'; its {WRENCH_TYPE} topics are {free}'
        if option:
            text += f': pass {option} {free[0]}' if len(free) == 1 else \
                f': pass {option} with one of them'
        return text

    @property
    def metadata(self):
        """The trial metadata (the JSON object on :data:`topics.METADATA`; ``{}`` when none)."""
        if self._metadata is None:
            self._metadata = {}
            if self.counts.get(topics.METADATA):
                for chunk in self.chunks([topics.METADATA], max_messages=1):
                    self._metadata = _parse_metadata(chunk[topics.METADATA], self.path)
                    break
        return self._metadata

    # -- messages
    def chunks(self, topics, max_messages=CHUNK_MESSAGES):
        """Yield ``{topic: TopicChunk}`` for the ``topics`` present, in log-time order, each
        chunk holding about ``max_messages`` messages (topics without messages in a chunk
        are absent from it). Raises :class:`BagError` for damaged data."""
        wanted = [t for t in dict.fromkeys(topics) if t in self.types]
        if not wanted:
            return
        try:
            if self._files is not None:
                yield from self._fast_chunks(set(wanted), max_messages)
            else:
                yield from self._rosbags_chunks(set(wanted), max_messages)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - decoder/storage errors of a damaged bag
            raise BagError(f'{self.path}: cannot read the bag (truncated or corrupt?): '
                           f'{_reason(exc)}') from exc

    def _chunk(self, topic, times, payloads):
        msgtype = next(iter(self.types[topic]))
        return TopicChunk(topic, msgtype, times, payloads, str(self.path))

    def _fast_chunks(self, wanted, max_messages):
        entries = []
        for fi, mf in enumerate(self._files):
            ids = {cid for cid, t in self._channels[fi].items() if t in wanted}
            for k, ci in enumerate(mf.chunks):
                if not ci.message_index_offsets or ids & set(ci.message_index_offsets):
                    entries.append((ci.message_start_time, fi, k, ci, ids))
        entries.sort(key=lambda e: e[:3])
        pending = {}            # topic -> [(times, payloads)]
        count = 0
        for j, (_, fi, _, ci, ids) in enumerate(entries):
            for cid, (t, p) in self._files[fi].read_chunk(ci, ids).items():
                pending.setdefault(self._channels[fi][cid], []).append((t, p))
                count += t.size
            last = j + 1 == len(entries)
            if count < max_messages and not last:
                continue
            safe = math.inf if last else entries[j + 1][0]
            out, count = {}, 0
            for topic, parts in pending.items():
                if not parts:
                    continue
                times = np.concatenate([t for t, _ in parts])
                pay = Payloads.concatenate([p for _, p in parts])
                order = np.argsort(times, kind='stable')
                times = times[order]
                ready = int(np.searchsorted(times, safe, side='left')) if not last else \
                    times.size
                rest = order[ready:]
                if ready:
                    out[topic] = self._chunk(topic, times[:ready], pay.take(order[:ready]))
                pending[topic] = [(times[ready:], pay.take(rest))] if rest.size else []
                count += rest.size
            if out:
                yield from self._split(out, max_messages)

    @staticmethod
    def _split(out, max_messages):
        """``out`` ({topic: TopicChunk}) as pieces of at most ``max_messages`` messages, cut
        at log times (an MCAP chunk may hold more messages than a piece)."""
        total = sum(len(c) for c in out.values())
        if total <= max_messages:
            yield out
            return
        times = np.sort(np.concatenate([c.log_ns for c in out.values()]), kind='stable')
        cuts = times[max_messages::max_messages]
        lo = {t: 0 for t in out}
        for k in range(cuts.size + 1):
            piece = {}
            for topic, c in out.items():
                hi = int(np.searchsorted(c.log_ns, cuts[k], side='left')) if k < cuts.size \
                    else len(c)
                if hi > lo[topic]:
                    sl = slice(lo[topic], hi)
                    piece[topic] = TopicChunk(topic, c.msgtype, c.log_ns[sl],
                                              c.payloads.take(sl), c.path)
                lo[topic] = hi
            if piece:
                yield piece

    def _rosbags_messages(self, wanted):
        """``(connection, log time, raw)`` of the ``wanted`` topics, the files one after
        another in time order (the parts of a split bag do not overlap: :meth:`_check_split`)."""
        order = sorted(range(len(self._rosbags)), key=lambda k: self._spans[k] or (0, 0))
        for k in order:
            r = self._rosbags[k]
            yield from r.messages(connections=[c for c in r.connections if c.topic in wanted])

    def _rosbags_chunks(self, wanted, max_messages):
        buf = {}
        n = 0
        for conn, log, raw in self._rosbags_messages(wanted):
            times, raws = buf.setdefault(conn.topic, ([], []))
            times.append(log)
            raws.append(raw)
            n += 1
            if n >= max_messages:
                yield {t: self._chunk(t, np.asarray(ts, np.int64), Payloads(items=rs))
                       for t, (ts, rs) in buf.items()}
                buf, n = {}, 0
        if buf:
            yield {t: self._chunk(t, np.asarray(ts, np.int64), Payloads(items=rs))
                   for t, (ts, rs) in buf.items()}


def _parse_metadata(chunk, path):
    raw = chunk.payloads.as_list()[0]
    try:
        metadata = json.loads(typestore().deserialize_cdr(bytes(raw), STRING_TYPE).data)
    except Exception as exc:  # noqa: BLE001
        raise BagError(f'{path}: topic {topics.METADATA!r} is not a JSON std_msgs/String: '
                       f'{exc}') from exc
    if not isinstance(metadata, dict):
        raise BagError(f'{path}: topic {topics.METADATA!r} holds a JSON '
                       f'{type(metadata).__name__}, expected an object')
    return metadata


def open_bag(path, require=(), wrench=(), options=None):
    """Open ``path`` for chunked reading and :meth:`BagReader.check` it (close it, or use it
    as a context manager); ``options`` ``{topic: command-line option}`` for the messages."""
    reader = BagReader(path)
    try:
        reader.check(require, wrench, options)
        if reader.counts.get(topics.METADATA):
            reader.metadata     # noqa: B018 - parse it now: a bad one is refused up front
    except BaseException:
        reader.close()
        raise
    return reader


def read_bag(path, topics=None, require=(topics.WRIST,)):
    """Read a (small) trial bag into arrays: every chunk of :meth:`BagReader.chunks`.

    ``path``: a rosbag2 directory (mcap or sqlite3, e.g. from ``ros2 bag record``) or a bare
    ``.mcap`` file. ``topics``: WrenchStamped topics to read (``None``: every WrenchStamped
    topic in the bag); a listed topic that is absent is skipped unless it is in ``require``.
    ``require``: topics that must be present with at least one message (always read).
    The metadata topic, if present, is parsed as JSON.

    Returns :class:`BagData`; series in bag (log-time) order. Raises BagError naming the path
    and topic for a missing path, a truncated or corrupt file, an empty bag, a missing required
    topic or a topic of the wrong message type.
    """
    require = tuple(require or ())
    with BagReader(path) as reader:
        wanted = list(dict.fromkeys(require + tuple(topics))) if topics is not None else None
        reader.check(require, wanted or ())
        metadata = reader.metadata
        read = wanted if wanted is not None else reader.wrench_topics()
        parts = {}
        for chunk in reader.chunks(read):
            for topic, tc in chunk.items():
                parts.setdefault(topic, []).append(tc.wrenches())
        series = {}
        for topic in read:
            got = parts.get(topic)
            if not got:
                continue
            series[topic] = got[0] if len(got) == 1 else _join(got, topic, reader.path)
        return BagData(path=Path(path), storage=reader.storage, series=series,
                       metadata=metadata)


def _join(parts, topic, path):
    frames = sorted({p.frame_id for p in parts})
    if len(frames) > 1:
        raise BagError(f'{path}: topic {topic!r} mixes frame_ids {frames}')
    return WrenchSeries(np.concatenate([p.stamps_ns for p in parts]),
                        np.concatenate([p.values for p in parts]), frames[0],
                        log_ns=np.concatenate([p.log_times_ns for p in parts]))
