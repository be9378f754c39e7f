"""Random access to the messages of one MCAP file, complete or salvaged.

:class:`McapIndex` knows, per chunk, its offset, time range and channels, and per channel
the log times of its messages, so callers can list frame times or fetch one frame without
decompressing the rest of the file. The index comes from:

* the summary section of a complete file (``mcap.reader.SeekingReader.get_summary`` plus the
  MessageIndex records the chunk indexes point at), or
* for a file without a usable footer/summary (a killed writer's ``.part``, a cut copy), one
  linear walk over the records. It keeps every complete chunk before the first truncated or
  corrupt record, which is what ``mcap.reader.NonSeekingReader.iter_messages(
  log_time_order=False)`` recovers too, but it remembers the chunk offsets so later queries
  seek instead of re-reading the file.

Message iteration is in log-time order (ties in file order), filtered by topic and by time
range ``[start_ns, end_ns)``; chunk CRCs are checked when a chunk is decompressed.
"""

from __future__ import annotations

import heapq
import io
import struct
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterable, Iterator

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Message, MessageIndex, Metadata, Schema
from mcap.stream_reader import MAGIC_SIZE, breakup_chunk
from mcap.writer import MCAP0_MAGIC

_REC_HEADER = struct.Struct("<BQ")  # opcode, record length
_CACHE_CHUNKS = 4  # ~1 MiB each with the default chunk size


class McapIndexError(ValueError):
    """The file is not MCAP, or a record needed for a query is unreadable (message says which)."""


@dataclass(frozen=True)
class ChunkRef:
    offset: int  # file offset of the Chunk record (opcode byte)
    start_ns: int
    end_ns: int
    channel_ids: frozenset[int] | None  # None: unknown (no message indexes), must scan


class McapIndex:
    """Open ``path`` and index it. ``complete`` is False when the summary was unusable and the
    file was salvaged by a linear walk; ``problems`` then says why and what was cut off."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._f: BinaryIO = open(self.path, "rb")
        try:
            self.size = self.path.stat().st_size
            magic = self._f.read(MAGIC_SIZE)
            if len(magic) < MAGIC_SIZE and MCAP0_MAGIC.startswith(magic):
                raise McapIndexError(f"{self.path}: not an MCAP file ({self.size} bytes: "
                                     "empty or cut before the end of the magic bytes)")
            if magic != MCAP0_MAGIC:
                raise McapIndexError(f"{self.path}: not an MCAP file (bad magic bytes {magic[:8]!r})")
            self.schemas: dict[int, Schema] = {}
            self.channels: dict[int, Channel] = {}
            self.chunks: list[ChunkRef] = []
            self.metadata: list[Metadata] = []
            self.problems: list[str] = []
            self._times: dict[int, list[int]] | None = None
            self._chunk_indexes: list = []
            # Decoded chunks, most recent last: frame_at() for every camera at one stamp, or
            # states after frames, hit the same chunk again.
            self._cache: OrderedDict[int, list[Message]] = OrderedDict()
            self.complete = self._load_summary()
            if not self.complete or not self.chunks:
                # No summary, or an unchunked/unindexed file: one linear pass indexes it.
                self.schemas, self.channels, self.chunks, self.metadata = {}, {}, [], []
                self._walk()
        except BaseException:
            self._f.close()
            raise
        self.topics = {c.topic: c for c in self.channels.values()}

    def close(self) -> None:
        self._f.close()

    # -- indexing ---------------------------------------------------------------------------

    def _load_summary(self) -> bool:
        try:
            self._f.seek(0)
            reader = SeekingReader(self._f)
            summary = reader.get_summary()
            if summary is None:
                self.problems.append("no summary section")
                return False
            self.metadata = list(reader.iter_metadata())
        except Exception as e:  # any damage to footer/summary -> salvage instead
            self.problems.append(f"no valid footer/summary ({type(e).__name__})")
            return False
        self.schemas, self.channels = dict(summary.schemas), dict(summary.channels)
        self._chunk_indexes = summary.chunk_indexes
        self.chunks = [ChunkRef(ci.chunk_start_offset, ci.message_start_time, ci.message_end_time,
                                frozenset(ci.message_index_offsets) or None)
                       for ci in summary.chunk_indexes]
        return True

    def _read_record(self, offset: int) -> tuple[int, bytes] | None:
        """(opcode, body) of the record at ``offset``; None if it runs past the end of file."""
        self._f.seek(offset)
        head = self._f.read(_REC_HEADER.size)
        if len(head) < _REC_HEADER.size:
            return None
        opcode, length = _REC_HEADER.unpack(head)
        if offset + _REC_HEADER.size + length > self.size:
            return None
        return opcode, self._f.read(length)

    def _walk(self) -> None:
        times: dict[int, list[int]] = {}
        offset = MAGIC_SIZE
        while True:
            rec = self._read_record(offset)
            if rec is None:
                if offset < self.size:
                    self.problems.append(f"truncated record at byte {offset} of {self.size}; "
                                         f"{self.size - offset} trailing bytes dropped")
                break
            opcode, body = rec
            here, offset = offset, offset + _REC_HEADER.size + len(body)
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.CHUNK:
                    chunk = Chunk.read(stream)
                    ids: set[int] = set()
                    for r in breakup_chunk(chunk, validate_crc=True):
                        self._register(r)
                        if isinstance(r, Message):
                            ids.add(r.channel_id)
                            times.setdefault(r.channel_id, []).append(r.log_time)
                    self.chunks.append(ChunkRef(here, chunk.message_start_time,
                                                chunk.message_end_time, frozenset(ids)))
                elif opcode == Opcode.METADATA:
                    self.metadata.append(Metadata.read(stream))
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                    self._register(Schema.read(stream) if opcode == Opcode.SCHEMA else Channel.read(stream))
                elif opcode == Opcode.MESSAGE:
                    m = Message.read(stream, len(body))
                    times.setdefault(m.channel_id, []).append(m.log_time)
                    self.chunks.append(ChunkRef(here, m.log_time, m.log_time, frozenset({m.channel_id})))
                elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    break
            except Exception as e:  # a corrupt record ends what can be trusted
                self.problems.append(f"corrupt {_opname(opcode)} record at byte {here} "
                                     f"({type(e).__name__}: {e}); rest of the file dropped")
                break
        self._times = {cid: sorted(ts) for cid, ts in times.items()}

    def _register(self, r) -> None:
        if isinstance(r, Schema):
            self.schemas[r.id] = r
        elif isinstance(r, Channel):
            self.channels[r.id] = r

    # -- queries ----------------------------------------------------------------------------

    def schema_name(self, topic: str) -> str | None:
        ch = self.topics.get(topic)
        if ch is None or ch.schema_id == 0:
            return None
        s = self.schemas.get(ch.schema_id)
        return s.name if s else None

    def log_times(self, topic: str) -> list[int]:
        """Sorted log times of the messages on ``topic`` (from message indexes, no decompression)."""
        ch = self.topics.get(topic)
        if ch is None:
            return []
        if self._times is None:
            self._times = {}
        if ch.id not in self._times:
            self._times[ch.id] = sorted(self._index_times(ch.id))
        return self._times[ch.id]

    def _index_times(self, channel_id: int) -> list[int]:
        out: list[int] = []
        for ci in self._chunk_indexes:
            off = ci.message_index_offsets.get(channel_id)
            if off is None:
                if not ci.message_index_offsets:  # unindexed chunk: scan it
                    out += [m.log_time for m in self._chunk_messages(ci.chunk_start_offset)
                            if m.channel_id == channel_id]
                continue
            rec = self._read_record(off)
            if rec is None or rec[0] != Opcode.MESSAGE_INDEX:
                raise McapIndexError(f"{self.path}: no MessageIndex record at byte {off}")
            out += [t for t, _ in MessageIndex.read(ReadDataStream(io.BytesIO(rec[1]))).records]
        return out

    def _chunk_messages(self, offset: int) -> list[Message]:
        hit = self._cache.get(offset)
        if hit is not None:
            self._cache.move_to_end(offset)
            return hit
        msgs = self._decode_chunk(offset)
        self._cache[offset] = msgs
        if len(self._cache) > _CACHE_CHUNKS:
            self._cache.popitem(last=False)
        return msgs

    def _decode_chunk(self, offset: int) -> list[Message]:
        rec = self._read_record(offset)
        if rec is None:
            raise McapIndexError(f"{self.path}: record at byte {offset} runs past end of file")
        opcode, body = rec
        stream = ReadDataStream(io.BytesIO(body))
        try:
            if opcode == Opcode.MESSAGE:
                return [Message.read(stream, len(body))]
            if opcode != Opcode.CHUNK:
                raise McapIndexError(f"expected a Chunk record, found {_opname(opcode)}")
            return [r for r in breakup_chunk(Chunk.read(stream), validate_crc=True)
                    if isinstance(r, Message)]
        except McapIndexError:
            raise
        except Exception as e:  # CRC mismatch, zstd/lz4 errors, short reads: all corruption
            raise McapIndexError(f"{self.path}: corrupt chunk at byte {offset} "
                                 f"({type(e).__name__}: {e})") from e

    def messages(self, topics: Iterable[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, Message]]:
        """(topic, message) for ``topics`` with ``start_ns <= log_time < end_ns``, log-time order."""
        ids = {self.topics[t].id for t in topics if t in self.topics}
        if not ids:
            return
        lo = -1 if start_ns is None else start_ns
        hi = 1 << 64 if end_ns is None else end_ns
        todo = sorted((c for c in self.chunks
                       if c.end_ns >= lo and c.start_ns < hi
                       and (c.channel_ids is None or c.channel_ids & ids)),
                      key=lambda c: (c.start_ns, c.offset))
        heap: list[tuple[int, int, Message]] = []
        seq = 0
        for chunk in todo:
            # Nothing later than this chunk's start can still arrive before what is queued.
            while heap and heap[0][0] < chunk.start_ns:
                m = heapq.heappop(heap)[2]
                yield self.channels[m.channel_id].topic, m
            for m in self._chunk_messages(chunk.offset):
                if m.channel_id in ids and lo <= m.log_time < hi:
                    heapq.heappush(heap, (m.log_time, seq, m))
                    seq += 1
        while heap:
            m = heapq.heappop(heap)[2]
            yield self.channels[m.channel_id].topic, m


def _opname(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"opcode 0x{opcode:02x}"
