"""rosbag2 bags read and written a chunk of messages at a time: the one place that knows bags.

A trial bag holds ``geometry_msgs/msg/WrenchStamped`` topics (the wrist sensor
:data:`topics.WRIST` in frame ``ft_sensor``, the worktable reference :data:`topics.REFERENCE` in
frame ``worktable``, optionally the estimator output :data:`topics.FILTERED`) and one
``std_msgs/msg/String`` JSON message on :data:`topics.METADATA` at the first log time. A
pressing force is positive ``force.z`` on every topic. See ``docs/bags.md``.

* Reading: :func:`open_bag` returns a :class:`BagReader` (a rosbag2 directory with mcap or
  sqlite3 storage, or a bare ``.mcap``); :meth:`BagReader.chunks` yields the messages of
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


def _resolve(path):
    """(files to open, storage name) of a bag path."""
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
            return path, found.group(1) if found else 'unknown'
        mcaps = sorted(path.glob('*.mcap'))
        if len(mcaps) == 1:
            return mcaps[0], 'mcap-file'
        raise BagError(f'{path}: not a rosbag2 directory (no metadata.yaml'
                       f'{"" if not mcaps else f", {len(mcaps)} .mcap files"})')
    if path.suffix == '.mcap':
        return path, 'mcap-file'
    if path.suffix == '.db3':
        return path, 'sqlite3'
    try:
        with open(path, 'rb') as f:
            ros1 = f.read(13) == b'#ROSBAG V2.0\n'
    except OSError:
        ros1 = False
    if ros1:
        raise BagError(f'{path}: a ROS 1 bag file, not rosbag2; convert it with rosbags-convert '
                       '(pip install rosbags: rosbags-convert --src FILE.bag --dst DIR)')
    raise BagError(f'{path}: not a bag (expected a rosbag2 directory or a .mcap file)')


def _mcap_files(open_path, storage):
    """The .mcap files of a bag for the chunked reader, or None (use rosbags)."""
    if storage == 'mcap-file':
        return [open_path]
    if storage != 'mcap':
        return None
    import yaml
    try:
        info = yaml.safe_load((open_path / 'metadata.yaml').read_text())
        info = info['rosbag2_bagfile_information']
        if info.get('compression_mode') or info.get('compression_format'):
            return None             # file or message compression: rosbags knows it
        files = [open_path / Path(p).name for p in info['relative_file_paths']]
    except Exception:   # noqa: BLE001 - anything odd: let rosbags read (or refuse) it
        return None
    return files if files and all(f.suffix == '.mcap' and f.is_file() for f in files) \
        else None


class BagReader:
    """A bag opened for chunked reading (see the module docstring); use :func:`open_bag`.

    :attr:`path`, :attr:`storage` (``'mcap'``, ``'sqlite3'``, ``'mcap-file'``), :attr:`types`
    ``{topic: {message types}}``, :attr:`counts` ``{topic: messages}``,
    :attr:`message_count`, :attr:`start_ns`/:attr:`end_ns` (first/last log time [ns], None
    when empty), :attr:`msgdefs` ``{topic: (message type, definition text)}``.
    """

    def __init__(self, path):
        self.path = Path(path)
        self._open_path, self.storage = _resolve(self.path)
        self._files = None
        self._rosbags = None
        self._metadata = None
        try:
            files = _mcap_files(self._open_path, self.storage)
            if files is not None:
                try:
                    self._open_fast(files)
                except McapUnusable:
                    self._close_files()
            if self._files is None:
                self._open_rosbags()
        except BagError:
            self.close()
            raise
        except Exception as exc:  # rosbags/sqlite3/mcap/zstd errors: corrupt or truncated
            self.close()
            raise BagError(f'{self.path}: cannot read the bag (truncated or corrupt?): '
                           f'{type(exc).__name__}: {exc}') from exc

    # -- opening
    def _open_fast(self, files):
        self._files = []
        for f in files:
            self._files.append(McapFile(f))
        self.types, self.counts, self.msgdefs = {}, {}, {}
        self._channels = []                 # per file: {channel id: topic}
        starts, ends = [], []
        for mf in self._files:
            chans = {}
            for cid, (topic, msgtype, _enc, data, _menc) in mf.channels.items():
                chans[cid] = topic
                self.types.setdefault(topic, set()).add(msgtype)
                self.counts[topic] = self.counts.get(topic, 0) + mf.counts.get(cid, 0)
                self.msgdefs.setdefault(topic, (msgtype, bytes(data).decode(errors='replace')))
            self._channels.append(chans)
            if mf.start_ns is not None:
                starts.append(mf.start_ns)
                ends.append(mf.end_ns)
        self.message_count = sum(self.counts.values())
        self.start_ns = min(starts) if starts else None
        self.end_ns = max(ends) if ends else None

    def _open_rosbags(self):
        from rosbags.rosbag2 import Reader
        self._rosbags = Reader(self._open_path)
        self._rosbags.open()
        r = self._rosbags
        self.types, self.counts, self.msgdefs = {}, {}, {}
        for c in r.connections:
            self.types.setdefault(c.topic, set()).add(c.msgtype)
            self.counts[c.topic] = self.counts.get(c.topic, 0) + c.msgcount
            self.msgdefs.setdefault(c.topic, (c.msgtype, c.msgdef.data))
        self.message_count = r.message_count
        self.start_ns = r.start_time if r.message_count else None
        self.end_ns = r.end_time - 1 if r.message_count else None

    def _close_files(self):
        for f in self._files or ():
            f.close()
        self._files = None

    def close(self):
        """Release the files."""
        self._close_files()
        if self._rosbags is not None:
            try:
                self._rosbags.close()
            except Exception:  # noqa: BLE001 - closing a broken bag
                pass
            self._rosbags = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    # -- checks
    def check(self, require=(), wrench=()):
        """Raise :class:`BagError` for an empty bag, a topic of ``require`` that is missing or
        has no messages, a topic of ``wrench`` (or ``require``) that is not WrenchStamped, or
        a metadata topic that is not a std_msgs/String."""
        if not self.types or self.message_count == 0:
            raise BagError(f'{self.path}: the bag is empty (no messages)')
        for topic in require:
            if topic not in self.types:
                raise BagError(f'{self.path}: required topic {topic!r} is missing; the bag has '
                               f'{sorted(self.types)}')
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
                           f'{type(exc).__name__}: {exc}') from exc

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

    def _rosbags_chunks(self, wanted, max_messages):
        r = self._rosbags
        conns = [c for c in r.connections if c.topic in wanted]
        buf = {}
        n = 0
        for conn, log, raw in r.messages(connections=conns):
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


def open_bag(path, require=(), wrench=()):
    """Open ``path`` for chunked reading and :meth:`BagReader.check` it (close it, or use it
    as a context manager)."""
    reader = BagReader(path)
    try:
        reader.check(require, wrench)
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
