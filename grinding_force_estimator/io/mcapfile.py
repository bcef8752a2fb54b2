"""MCAP files (ros2 profile) read and written a chunk at a time, with numpy.

Why not the per-message readers and writers: at a few microseconds per message they alone
would take more than half of the time budget of an hour-long 1 kHz replay (docs/DEVELOPING.md,
measurements). Here every record of a chunk is built
or parsed as rows of a uint8 array: message records of a fixed-size payload are one
``(n, 31 + size)`` array, the message indexes are arrays of ``(log_time, offset)`` pairs.

Everything else of the format (header, schema, channel, chunk, statistics, chunk index,
metadata, summary offsets, footer) is written and read with the ``mcap`` package's record
classes; the files are read back by rosbags, by mcap's own readers (with CRC checks) and by
``ros2 bag`` (the tests check the first two).

:class:`McapWriter` writes the data section as: header, schemas and channels (top level),
chunks (uncompressed, about :data:`CHUNK_BYTES` each, every one followed by its message
indexes), data end; then a summary (schemas, channels, statistics, metadata index, chunk
indexes, summary offsets) and the footer. :class:`McapFile` reads a file with a summary and
returns the messages of chosen channels one chunk at a time (:meth:`McapFile.read_chunk`);
files without a summary or chunk index raise :class:`McapUnusable` (the caller falls back to
a per-message reader). Payloads come back as :class:`Payloads`: a ``(n, size)`` uint8 array
when every message of the channel in that chunk has the same size, else a list of bytes.
"""

import zlib

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

MAGIC = b'\x89MCAP0\r\n'
#: Uncompressed bytes per chunk written (rosbags and mcap write about 1 MiB too).
CHUNK_BYTES = 1 << 20
#: Bytes of a message record before its payload: opcode, length, channel id, sequence,
#: log time, publish time.
MESSAGE_HEADER = 1 + 8 + 2 + 4 + 8 + 8
_OP_MESSAGE, _OP_CHUNK, _OP_MESSAGE_INDEX = 0x05, 0x06, 0x07


class McapUnusable(Exception):
    """The file is not one this module reads (no summary, no chunk index, unknown
    compression): read it message by message instead."""


class McapCorrupt(ValueError):
    """The file is damaged: a bad magic, a truncated or inconsistent record, a CRC mismatch."""


class Payloads:
    """Message payloads: ``matrix`` ``[shape=(n, size)]`` uint8 when all have one size, else
    ``items`` (a list of bytes-like). ``len()`` is n; :meth:`take` selects rows."""

    __slots__ = ('matrix', 'items')

    def __init__(self, matrix=None, items=None):
        self.matrix = matrix
        self.items = items

    def __len__(self):
        return self.matrix.shape[0] if self.matrix is not None else len(self.items)

    @property
    def size(self):
        """The common payload size [bytes] (None when sizes differ)."""
        return None if self.matrix is None else self.matrix.shape[1]

    def take(self, index):
        """The payloads at ``index`` (an int array or a slice), as Payloads."""
        if self.matrix is not None:
            return Payloads(matrix=self.matrix[index])
        if isinstance(index, slice):
            return Payloads(items=self.items[index])
        items = self.items
        return Payloads(items=[items[i] for i in np.asarray(index).tolist()])

    def as_list(self):
        """Every payload as a bytes-like (the rows of the matrix as memoryviews)."""
        if self.items is not None:
            return self.items
        return list(self.matrix)

    @staticmethod
    def concatenate(parts):
        """One Payloads from several (a matrix when all matrices have one size)."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return Payloads(matrix=np.empty((0, 0), np.uint8))
        sizes = {p.size for p in parts}
        if len(sizes) == 1 and None not in sizes:
            if len(parts) == 1:
                return parts[0]
            return Payloads(matrix=np.concatenate([p.matrix for p in parts]))
        items = []
        for p in parts:
            items.extend(p.as_list())
        return Payloads(items=items)


# ----- writing -------------------------------------------------------------------------------
def _message_records(channel_id, log_ns, payloads):
    """Message records ``[shape=(n, 31 + size)]`` uint8 of a uniform payload matrix."""
    n, size = payloads.shape
    rec = np.empty((n, MESSAGE_HEADER + size), np.uint8)
    rec[:, 0] = _OP_MESSAGE
    rec[:, 1:9] = np.frombuffer(np.uint64(22 + size).tobytes(), np.uint8)
    rec[:, 9:11] = np.frombuffer(np.uint16(channel_id).tobytes(), np.uint8)
    rec[:, 11:15] = 0
    times = np.ascontiguousarray(log_ns, dtype='<u8').view(np.uint8).reshape(n, 8)
    rec[:, 15:23] = times
    rec[:, 23:31] = times
    rec[:, 31:] = payloads
    return rec


def _message_record(channel_id, log_ns, payload):
    """One message record as bytes (variable-size payloads)."""
    head = (bytes([_OP_MESSAGE]) + int(22 + len(payload)).to_bytes(8, 'little')
            + int(channel_id).to_bytes(2, 'little') + bytes(4)
            + int(log_ns).to_bytes(8, 'little') * 2)
    return head + bytes(payload)


class McapWriter:
    """Writes an MCAP file to the binary stream ``out`` (see the module docstring).

    :meth:`add_schema` and :meth:`add_channel` (before the first message) return ids;
    :meth:`write` takes ``[(channel_id, log_ns [shape=(n,)] int, Payloads), ...]`` and writes
    their messages merged in log-time order (stable: equal times keep the order given);
    :meth:`add_metadata` a metadata record; :meth:`finish` the summary and footer.
    """

    def __init__(self, out, profile='ros2', library='grinding_force_estimator'):
        from mcap.data_stream import RecordBuilder
        from mcap.records import Header
        self._out = out
        self._builder = RecordBuilder
        self._schemas, self._channels = [], []
        self._chunk_indexes, self._metadata_indexes = [], []
        self._counts = {}
        self._start = self._end = None
        self._messages = 0
        self._out.write(MAGIC)
        self._emit(Header(profile=profile, library=library))

    def _emit(self, *records):
        b = self._builder()
        for r in records:
            r.write(b)
        data = b.end()
        pos = self._out.tell()
        self._out.write(data)
        return pos, len(data)

    def add_schema(self, name, encoding, data):
        """A schema (``name`` the message type, ``encoding`` e.g. ``'ros2msg'``, ``data`` the
        definition text or bytes); returns its id."""
        from mcap.records import Schema
        data = data.encode() if isinstance(data, str) else bytes(data)
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._emit(schema)
        return schema.id

    def add_channel(self, topic, schema_id, message_encoding='cdr', metadata=None):
        """A channel of ``topic`` with schema ``schema_id``; returns its id."""
        from mcap.records import Channel
        ch = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                     metadata=dict(metadata or {}), schema_id=schema_id)
        self._channels.append(ch)
        self._counts[ch.id] = 0
        self._emit(ch)
        return ch.id

    def add_metadata(self, name, data):
        """A metadata record ``name`` with the str -> str map ``data``."""
        from mcap.records import Metadata, MetadataIndex
        offset, length = self._emit(Metadata(name=name, metadata=dict(data)))
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def write(self, batches):
        """Write the messages of ``batches`` ``[(channel_id, log_ns, Payloads), ...]`` merged
        by log time, in chunks of about :data:`CHUNK_BYTES`."""
        blocks = [(cid, np.asarray(t, dtype=np.int64), p) for cid, t, p in batches if len(p)]
        if not blocks:
            return
        for cid, t, p in blocks:
            if t.shape != (len(p),):
                raise ValueError(f'channel {cid}: {t.shape[0]} log times for {len(p)} payloads')
            if t.min() < 0:
                raise ValueError(f'channel {cid}: negative log time {int(t.min())} ns')
        times = np.concatenate([t for _, t, _ in blocks])
        which = np.concatenate([np.full(t.size, i, np.int32) for i, (_, t, _) in
                                enumerate(blocks)])
        sizes = np.concatenate([
            np.full(len(p), MESSAGE_HEADER + p.size, np.int64) if p.size is not None else
            np.array([MESSAGE_HEADER + len(x) for x in p.items], np.int64)
            for _, _, p in blocks])
        row = np.concatenate([np.arange(t.size) for _, t, _ in blocks])
        order = np.argsort(times, kind='stable')
        ends = np.cumsum(sizes[order])
        start = 0
        while start < order.size:
            # the messages of this chunk: up to CHUNK_BYTES (at least one)
            stop = int(np.searchsorted(ends, (ends[start - 1] if start else 0) + CHUNK_BYTES,
                                       side='right'))
            stop = max(stop, start + 1)
            self._chunk(blocks, order[start:stop], times, which, row, sizes)
            start = stop

    def _chunk(self, blocks, sel, times, which, row, sizes):
        from mcap.records import Chunk, ChunkIndex
        sz = sizes[sel]
        offsets = np.concatenate([[0], np.cumsum(sz)[:-1]]).astype(np.int64)
        buf = np.empty(int(sz.sum()), np.uint8)
        w = which[sel]
        for i, (cid, t, p) in enumerate(blocks):
            mine = np.flatnonzero(w == i)
            if mine.size == 0:
                continue
            r = row[sel[mine]]
            if p.size is not None:
                rec = _message_records(cid, t[r], p.matrix[r])
                # rows of a writable strided view: one contiguous copy per message (they do
                # not overlap: each message has its own byte range)
                sliding_window_view(buf, rec.shape[1], writeable=True)[offsets[mine]] = rec
            else:
                for o, k in zip(offsets[mine].tolist(), r.tolist()):
                    rec = _message_record(cid, int(t[k]), p.items[k])
                    buf[o:o + len(rec)] = np.frombuffer(rec, np.uint8)
        data = buf.tobytes()
        t_sel = times[sel]
        t0, t1 = int(t_sel.min()), int(t_sel.max())
        chunk_start = self._out.tell()
        _, chunk_length = self._emit(Chunk(compression='', data=data, message_start_time=t0,
                                           message_end_time=t1,
                                           uncompressed_crc=zlib.crc32(data),
                                           uncompressed_size=len(data)))
        index_offsets = {}
        index_start = self._out.tell()
        parts = []
        pos = index_start
        for i, (cid, _, _) in enumerate(blocks):
            mine = np.flatnonzero(w == i)
            if mine.size == 0:
                continue
            pairs = np.empty((mine.size, 2), '<u8')
            pairs[:, 0] = t_sel[mine]
            pairs[:, 1] = offsets[mine]
            body = pairs.tobytes()
            rec = (bytes([_OP_MESSAGE_INDEX]) + int(6 + len(body)).to_bytes(8, 'little')
                   + int(cid).to_bytes(2, 'little') + len(body).to_bytes(4, 'little') + body)
            index_offsets[cid] = pos
            pos += len(rec)
            parts.append(rec)
            self._counts[cid] += int(mine.size)
        self._out.write(b''.join(parts))
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=chunk_start,
            chunk_length=chunk_length, message_index_offsets=index_offsets,
            message_index_length=pos - index_start, compression='',
            compressed_size=len(data), uncompressed_size=len(data)))
        self._messages += int(sel.size)
        self._start = t0 if self._start is None else min(self._start, t0)
        self._end = t1 if self._end is None else max(self._end, t1)

    @property
    def message_count(self):
        """Messages written so far."""
        return self._messages

    def finish(self):
        """Write the data end, the summary and the footer (the stream stays open)."""
        from mcap.records import DataEnd, Footer, Statistics, SummaryOffset
        self._emit(DataEnd(data_section_crc=0))
        summary_start = self._out.tell()
        groups = []

        def group(opcode, records):
            if records:
                pos, length = self._emit(*records)
                groups.append(SummaryOffset(group_opcode=opcode, group_start=pos,
                                            group_length=length))

        group(0x03, self._schemas)
        group(0x04, self._channels)
        group(0x0B, [Statistics(
            message_count=self._messages, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=len(self._metadata_indexes), chunk_count=len(self._chunk_indexes),
            message_start_time=self._start or 0, message_end_time=self._end or 0,
            channel_message_counts=dict(self._counts))])
        group(0x0D, self._metadata_indexes)
        group(0x08, self._chunk_indexes)
        offset_start = self._out.tell()
        if groups:
            self._emit(*groups)
        self._emit(Footer(summary_start=summary_start, summary_offset_start=offset_start,
                          summary_crc=0))
        self._out.write(MAGIC)


# ----- reading -------------------------------------------------------------------------------
def _decompressor(name):
    if name == '':
        return None
    if name == 'zstd':
        try:
            from compression import zstd      # Python >= 3.14
        except ImportError:
            try:
                from backports import zstd
            except ImportError:
                import zstandard as zstd
        return zstd.decompress
    if name == 'lz4':
        import lz4.frame
        return lz4.frame.decompress
    raise McapUnusable(f'chunk compression {name!r} is not supported here')


class McapFile:
    """An MCAP file with a summary, read a chunk at a time (see the module docstring).

    :attr:`channels` ``{id: (topic, message type, schema encoding, schema data, message
    encoding)}``, :attr:`counts` ``{id: messages}``, :attr:`chunks` the chunk indexes in
    order of their first log time, :attr:`start_ns`/:attr:`end_ns` the first/last log time
    (None when empty). Raises :class:`McapUnusable` for a file without a usable summary and
    :class:`McapCorrupt` for a damaged one.
    """

    def __init__(self, path):
        from mcap.reader import make_reader
        self.path = path
        self._f = open(path, 'rb')
        try:
            head = self._f.read(len(MAGIC))
            if head != MAGIC:
                raise McapCorrupt(f'{path}: not an MCAP file (bad magic {head[:8]!r})')
            self._f.seek(0)
            try:
                summary = make_reader(self._f).get_summary()
            except McapCorrupt:
                raise
            except Exception as exc:   # no footer / summary: truncated, or still being written
                raise McapUnusable(f'no readable summary: {type(exc).__name__}: {exc}') \
                    from exc
            if summary is None or summary.statistics is None:
                raise McapUnusable('no summary or statistics section')
            if summary.statistics.message_count and not summary.chunk_indexes:
                raise McapUnusable('messages outside chunks (no chunk index)')
            for ci in summary.chunk_indexes:
                _decompressor(ci.compression)
            self.channels = {}
            for cid, ch in summary.channels.items():
                schema = summary.schemas.get(ch.schema_id)
                self.channels[cid] = (ch.topic, schema.name if schema else '',
                                      schema.encoding if schema else '',
                                      schema.data if schema else b'', ch.message_encoding)
            self.counts = dict(summary.statistics.channel_message_counts)
            self.chunks = sorted(summary.chunk_indexes,
                                 key=lambda c: (c.message_start_time, c.chunk_start_offset))
            stats = summary.statistics
            self.start_ns = stats.message_start_time if stats.message_count else None
            self.end_ns = stats.message_end_time if stats.message_count else None
        except BaseException:
            self._f.close()
            raise

    def close(self):
        self._f.close()

    def _read(self, offset, length):
        self._f.seek(offset)
        data = self._f.read(length)
        if len(data) != length:
            raise McapCorrupt(f'{self.path}: truncated at byte {offset + len(data)} (a record of '
                           f'{length} bytes at {offset})')
        return data

    def _records(self, ci):
        """The uncompressed records of chunk ``ci`` as a uint8 array."""
        raw = self._read(ci.chunk_start_offset, ci.chunk_length)
        if raw[0] != _OP_CHUNK:
            raise McapCorrupt(f'{self.path}: no chunk record at byte {ci.chunk_start_offset}')
        head = np.frombuffer(raw, '<u8', count=3, offset=9)
        size = int(head[2])
        crc = int.from_bytes(raw[33:37], 'little')
        n = int.from_bytes(raw[37:41], 'little')
        compression = raw[41:41 + n].decode()
        p = 41 + n
        length = int.from_bytes(raw[p:p + 8], 'little')
        data = raw[p + 8:p + 8 + length]
        if len(data) != length:
            raise McapCorrupt(f'{self.path}: chunk at byte {ci.chunk_start_offset} is truncated')
        dec = _decompressor(compression)
        if dec is not None:
            try:
                data = dec(data)
            except Exception as exc:
                raise McapCorrupt(f'{self.path}: chunk at byte {ci.chunk_start_offset} does not '
                               f'decompress ({compression}): {exc}') from exc
        if len(data) != size or (crc and zlib.crc32(data) != crc):
            raise McapCorrupt(f'{self.path}: chunk at byte {ci.chunk_start_offset} is corrupt '
                           '(size or CRC mismatch)')
        return np.frombuffer(data, np.uint8)

    def _index(self, ci, wanted):
        """``{channel id: record offsets in the chunk [shape=(m,)] int64}`` from its message
        indexes (None when the chunk has none)."""
        if not ci.message_index_offsets:
            return None
        first = min(ci.message_index_offsets.values())
        blob = self._read(first, ci.message_index_length)
        out = {}
        for cid, off in ci.message_index_offsets.items():
            if cid not in wanted:
                continue
            p = off - first
            if blob[p] != _OP_MESSAGE_INDEX:
                raise McapCorrupt(f'{self.path}: no message index record at byte {off}')
            nbytes = int.from_bytes(blob[p + 11:p + 15], 'little')
            pairs = np.frombuffer(blob, '<u8', count=nbytes // 8, offset=p + 15).reshape(-1, 2)
            out[cid] = pairs[:, 1].astype(np.int64)
        return out

    @staticmethod
    def _walk(recs, wanted):
        """Offsets of the wanted channels' message records by walking every record."""
        out = {cid: [] for cid in wanted}
        pos, end = 0, recs.size
        data = recs.tobytes()
        while pos + 9 <= end:
            length = int.from_bytes(data[pos + 1:pos + 9], 'little')
            if data[pos] == _OP_MESSAGE and pos + 11 <= end:
                cid = int.from_bytes(data[pos + 9:pos + 11], 'little')
                if cid in out:
                    out[cid].append(pos)
            pos += 9 + length
        return {cid: np.asarray(v, np.int64) for cid, v in out.items() if v}

    def read_chunk(self, ci, wanted):
        """The messages of the channels ``wanted`` (a set of ids) in chunk ``ci``:
        ``{id: (log_ns [shape=(m,)] int64, Payloads)}`` in record order."""
        recs = self._records(ci)
        index = self._index(ci, wanted)
        if index is None:
            index = self._walk(recs, wanted)
        out = {}
        for cid, off in index.items():
            if off.size == 0:
                continue
            if off.max() + MESSAGE_HEADER > recs.size:
                raise McapCorrupt(f'{self.path}: message index points beyond its chunk')
            # rows of a strided view of the records: one contiguous copy per message
            head = sliding_window_view(recs, MESSAGE_HEADER)[off]
            if np.any(head[:, 0] != _OP_MESSAGE) or np.any(
                    head[:, 9:11].copy().view('<u2')[:, 0] != cid):
                raise McapCorrupt(f'{self.path}: the message index of channel {cid} does not '
                               'point at its message records (corrupt file)')
            length = head[:, 1:9].copy().view('<u8')[:, 0].astype(np.int64)
            log_ns = head[:, 15:23].copy().view('<u8')[:, 0].astype(np.int64)
            size = length - 22
            if size.min() < 0 or np.any(off + 9 + length > recs.size):
                raise McapCorrupt(f'{self.path}: a message record of channel {cid} overruns its '
                               'chunk (corrupt file)')
            if np.all(size == size[0]):
                s0 = int(size[0])
                matrix = sliding_window_view(recs[MESSAGE_HEADER:], s0)[off] if s0 else \
                    np.empty((off.size, 0), np.uint8)
                payloads = Payloads(matrix=matrix)
            else:
                mv = memoryview(recs)
                payloads = Payloads(items=[mv[o + MESSAGE_HEADER:o + MESSAGE_HEADER + s]
                                           for o, s in zip(off.tolist(), size.tolist())])
            out[cid] = (log_ns, payloads)
        return out
