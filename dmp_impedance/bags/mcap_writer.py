"""The MCAP writer of the package (bags and their repair): chunked, indexed, crash-safe."""
from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from dmp_impedance.bags.errors import BagError

if TYPE_CHECKING:
    import queue
    import threading

MCAP_MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "dmp_impedance bags (python mcap)"
#: chunk compressions :class:`McapWriter` accepts ("" and "none": uncompressed)
COMPRESSIONS = ("zstd", "lz4", "none", "")


class UnbufferedFile:
    """Write-through file for the MCAP writer.

    Every record batch the writer emits (a finished chunk with its message indexes, a metadata
    record, the summary) goes straight to the kernel, so a SIGKILLed recorder leaves every
    finished chunk on disk. Not a RawIOBase on purpose: mcap would wrap it in a BufferedWriter.
    """

    def __init__(self, path: Path) -> None:
        self._f = open(path, "xb", buffering=0)  # noqa: SIM115 - closed in close()
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        total = len(view)
        while view:
            n = self._f.write(view)
            if n is None:  # pragma: no cover - non-blocking files only
                continue
            view = view[n:]
        self._pos += total
        return total

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()


_MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MSG_INDEX_HEADER = struct.Struct("<BQHI")  # opcode, record length, channel, entries length


class McapWriter:
    """Minimal MCAP writer with a lean per-message path (what the recorder needs, no more).

    Same output structure as ``mcap.writer.Writer`` (chunked, per-chunk message indexes,
    chunk CRCs, full summary: schemas, channels, statistics, chunk and metadata indexes,
    summary offsets, footer CRC) but a message costs one ``struct.pack`` and two appends.
    Schema, Channel and Metadata records go to the data section (outside chunks) at once, so
    a file cut short still has every definition in front of its messages.

    With ``background=True`` compression and file writes run in a writer thread fed by a FIFO
    queue (like rosbag2's double buffering): a slow disk (dirty-page throttling) or a slow
    compression never stalls the thread that takes messages. An error in that thread is
    raised by the next call.
    """

    def __init__(self, stream: Any, *, chunk_size: int = 1 << 20, compression: str = "zstd",
                 profile: str = "ros2", library: str = LIBRARY, background: bool = False) -> None:
        self._compress: Callable[[bytes], bytes] | None
        if compression == "zstd":
            import zstandard  # noqa: PLC0415

            self._compress = zstandard.ZstdCompressor(level=3).compress
        elif compression == "lz4":
            import lz4.frame  # noqa: PLC0415

            self._compress = lz4.frame.compress
        elif compression in ("", "none"):
            compression = ""
            self._compress = None
        else:
            raise BagError(f"unknown compression '{compression}' (zstd, lz4 or none)")
        self._compression = compression
        self._out = stream
        self._chunk_size = int(chunk_size)
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel -> [log, offset, log, offset, ...]
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._channel_counts: dict[int, int] = {}
        self._count = 0
        self._start: int | None = None
        self._end = 0
        self._metadata_count = 0
        self._finished = False
        self._error: BaseException | None = None
        stream.write(MCAP_MAGIC)
        rb = RecordBuilder()
        Header(profile=profile, library=library).write(rb)
        self._out.write(rb.end())
        self._queue: queue.SimpleQueue[tuple | None] | None = None
        self._thread: threading.Thread | None = None
        if background:
            import queue  # noqa: PLC0415
            import threading  # noqa: PLC0415

            self._queue = queue.SimpleQueue()
            self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
            self._thread.start()

    # -- output (in the writer thread when background) ---------------------------------
    def _emit(self, item: tuple) -> None:
        if self._error is not None:
            raise BagError(f"bag writer failed: {self._error}")
        if self._queue is None:
            self._process(item)
        else:
            self._queue.put(item)

    def _run(self) -> None:
        q = self._queue
        assert q is not None, "the writer thread runs only with background=True"
        while True:
            item = q.get()
            if item is None:
                return
            if self._error is not None:
                continue  # drain after a failure
            try:
                self._process(item)
            except BaseException as exc:  # noqa: BLE001 - reported by the next call
                self._error = exc

    def _process(self, item: tuple) -> None:
        kind = item[0]
        if kind == "raw":
            self._out.write(item[1])
        elif kind == "meta":
            _, name, rec = item
            self._metadata_indexes.append(MetadataIndex(offset=self._out.tell(), length=len(rec),
                                                        name=name))
            self._out.write(rec)
        else:
            self._write_chunk(*item[1:])

    def _write_chunk(self, raw: bytes, index: dict[int, list[int]], start_c: int,
                     end_c: int) -> None:
        compressed = self._compress(raw) if self._compress is not None else raw
        index_parts = []
        for cid in sorted(index):
            idx = index[cid]
            ts = idx[0::2]
            n = len(ts)
            if any(ts[i] > ts[i + 1] for i in range(n - 1)):  # rare: keep indexes sorted
                pairs = sorted(zip(ts, idx[1::2]))
                idx = [v for pair in pairs for v in pair]
            index_parts.append((cid, _MSG_INDEX_HEADER.pack(7, 6 + 16 * n, cid, 16 * n)
                                + struct.pack(f"<{2 * n}Q", *idx)))
        rb = RecordBuilder()
        Chunk(compression=self._compression, data=compressed, message_start_time=start_c,
              message_end_time=end_c, uncompressed_crc=zlib.crc32(raw),
              uncompressed_size=len(raw)).write(rb)
        chunk_rec = rb.end()
        chunk_start = self._out.tell()
        pos = chunk_start + len(chunk_rec)
        offsets: dict[int, int] = {}
        for cid, rec in index_parts:
            offsets[cid] = pos
            pos += len(rec)
        index_bytes = b"".join(rec for _, rec in index_parts)
        self._out.write(chunk_rec + index_bytes)  # one write: a crash cuts at most the tail
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=start_c, message_end_time=end_c, chunk_start_offset=chunk_start,
            chunk_length=len(chunk_rec), message_index_offsets=offsets,
            message_index_length=len(index_bytes), compression=self._compression,
            compressed_size=len(compressed), uncompressed_size=len(raw)))

    # -- records ---------------------------------------------------------------------------
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        rb = RecordBuilder()
        schema.write(rb)
        self._emit(("raw", rb.end()))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic,
                          message_encoding=message_encoding, schema_id=schema_id,
                          metadata=dict(metadata))
        self._channels.append(channel)
        self._channel_counts[channel.id] = 0
        rb = RecordBuilder()
        channel.write(rb)
        self._emit(("raw", rb.end()))
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes,
                    publish_time: int, sequence: int = 0) -> None:
        """Append one message to the chunk in progress (times in ns)."""
        buf = self._chunk
        idx = self._index.get(channel_id)
        if idx is None:
            if channel_id not in self._channel_counts:
                raise BagError(f"unknown channel id {channel_id}")
            idx = self._index[channel_id] = []
        idx += (log_time, len(buf))
        buf += _MSG_HEADER.pack(5, 22 + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        if len(buf) >= self._chunk_size:
            self.flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        rb = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(rb)
        self._emit(("meta", name, rb.end()))
        self._metadata_count += 1

    @property
    def message_count(self) -> int:
        return self._count + sum(len(v) for v in self._index.values()) // 2

    def channel_counts(self) -> dict[int, int]:
        out = dict(self._channel_counts)
        for cid, idx in self._index.items():
            out[cid] += len(idx) // 2
        return out

    def time_range(self) -> tuple[int | None, int]:
        """(first, last) log time [ns] written so far (first is None when empty)."""
        start, end = self._start, self._end
        for idx in self._index.values():
            ts = idx[0::2]
            lo, hi = min(ts), max(ts)
            start = lo if start is None or lo < start else start
            end = hi if hi > end else end
        return start, end

    def flush(self) -> None:
        """Hand the chunk in progress (with its message indexes) to the output."""
        if not self._index:
            return
        start_c, end_c = None, 0
        for cid, idx in self._index.items():
            ts = idx[0::2]
            lo, hi = min(ts), max(ts)
            start_c = lo if start_c is None or lo < start_c else start_c
            end_c = hi if hi > end_c else end_c
            self._channel_counts[cid] += len(ts)
            self._count += len(ts)
        assert start_c is not None  # self._index is not empty
        self._start = start_c if self._start is None or start_c < self._start else self._start
        self._end = end_c if end_c > self._end else self._end
        raw, index = bytes(self._chunk), self._index
        self._chunk = bytearray()
        self._index = {}
        self._emit(("chunk", raw, index, start_c, end_c))

    def finish(self) -> None:
        """Last chunk, DataEnd, summary section and footer."""
        if self._finished:
            return
        self._finished = True
        self.flush()
        if self._thread is not None:
            assert self._queue is not None  # both set together, with background=True
            self._queue.put(None)
            self._thread.join()
        if self._error is not None:
            raise BagError(f"bag writer failed: {self._error}")
        rb = RecordBuilder()
        DataEnd(data_section_crc=0).write(rb)
        self._out.write(rb.end())
        summary_start = self._out.tell()
        sb = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: int, records: list[Any]) -> None:
            if not records:
                return
            begin = sb.count
            for r in records:
                r.write(sb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + begin,
                                         group_length=sb.count - begin))

        group(Opcode.SCHEMA, self._schemas)
        group(Opcode.CHANNEL, self._channels)
        group(Opcode.STATISTICS, [Statistics(
            message_count=self._count, schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=self._metadata_count, chunk_count=len(self._chunk_indexes),
            message_start_time=self._start or 0, message_end_time=self._end,
            channel_message_counts=dict(self._channel_counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + sb.count
        for o in offsets:
            o.write(sb)
        summary = sb.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), crc)
        fb = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(fb)
        self._out.write(summary + fb.end() + MCAP_MAGIC)
