"""rosbag2-compatible MCAP bags: writer, reader, info and recovery (no rclpy needed).

A *bag* is what ``ros2 bag record -s mcap`` (Jazzy) writes::

    demo/                      bag directory
      metadata.yaml            rosbag2_bagfile_information, version 9
      demo_0.mcap              MCAP, profile "ros2"

Inside the MCAP file: one Schema per message type (``name = pkg/msg/Type``, ``encoding =
ros2msg``, the complete ``.msg`` text as rosbag2 builds it, see :mod:`dmp_impedance.msgdefs`),
one Channel per topic (``message_encoding = cdr``, metadata ``offered_qos_profiles`` = YAML
string with Jazzy string enums and ``topic_type_hash`` = ``RIHS01_...``), one Message per
sample with ``log_time`` = receive time [ns] and ``publish_time`` = source time [ns], chunk
compression (zstd by default), a full summary with statistics and indexes, and at close a
``rosbag2`` metadata record holding the complete serialized bag metadata.

Writing (:class:`BagWriter`) takes already-serialized CDR bytes; recording nodes hand over
the bytes exactly as they came off the wire. :func:`encode` turns an rclpy message into clean
CDR (``rclpy.serialization.serialize_message`` leaves junk padding after trailing empty
``float64[]`` sequences, which ``rosbags`` rejects).

Reading (:func:`read_messages`, :func:`bag_info`) accepts a bag directory written by this
package or by rosbag2 from Humble to Jazzy (``metadata.yaml`` versions 4-9, string or integer
QoS enums, MCAP storage, optionally file-compressed ``.mcap.zstd``), a directory of
``<name>_<N>.mcap`` files without ``metadata.yaml``, or a bare ``.mcap`` file. Every problem
(missing path, unknown format, SQLite3 or ROS 1 bag, truncated file, corrupt chunk, bad
metadata) is a :class:`BagError` whose message names the file and the problem.

A file cut short (the recorder was SIGKILLed, the disk filled up) has no footer or summary.
:func:`reindex` salvages every complete record, rewrites the file with a summary (the
original is kept as ``<file>.truncated``) and rebuilds ``metadata.yaml``.
"""
from __future__ import annotations

import heapq
import importlib
import importlib.util
import io
import os
import re
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Iterable, Iterator, NamedTuple, Sequence

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.opcode import Opcode
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from dmp_impedance import msgdefs

__all__ = [
    "BagError",
    "BagInfo",
    "BagMessage",
    "BagWriter",
    "OfferedQos",
    "TopicInfo",
    "bag_info",
    "decode",
    "encode",
    "message_class",
    "read_decoded",
    "read_messages",
    "reindex",
    "validate_metadata",
]

METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"
MCAP_MAGIC = b"\x89MCAP0\r\n"
LIBRARY = "dmp_impedance bag.py (python mcap)"
#: rmw's "infinite" duration as rosbag2 writes it: 9223372036 s + 854775807 ns = 2**63-1 ns
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807
_INFINITE_NS = 2**63 - 1
_FILE_RE = re.compile(r"^(.+)_(\d+)\.mcap$")


class BagError(Exception):
    """A bag cannot be read or written; the message names the file and the problem."""


# =========================================================================== QoS
_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
               "best_available")


def _enum_name(value: Any, names: tuple[str, ...], what: str) -> str:
    if isinstance(value, bool):
        raise ValueError(f"bad QoS {what}: {value!r}")
    if isinstance(value, int):
        if 0 <= value < len(names):
            return names[value]
        return "unknown"
    text = str(value).strip().lower()
    if text.isdigit():
        return _enum_name(int(text), names, what)
    if text not in names:
        raise ValueError(f"bad QoS {what}: {value!r}")
    return text


def _duration(value: Any) -> tuple[int, int]:
    """``{sec, nsec}`` -> (sec, nsec); Foxy's 2147483647/4294967295 and >= 2**63-1 ns are infinite."""
    if isinstance(value, dict):
        sec, nsec = int(value.get("sec", 0)), int(value.get("nsec", 0))
    else:
        sec, nsec = int(value[0]), int(value[1])
    if (sec, nsec) == (2147483647, 4294967295) or sec * 1_000_000_000 + nsec >= _INFINITE_NS:
        return INFINITE_SEC, INFINITE_NSEC
    return sec, nsec


@dataclass(frozen=True)
class OfferedQos:
    """One publisher's offered QoS as rosbag2 stores it (Jazzy: lower-case string enums).

    Durations are ``(sec, nsec)``; rmw's infinite is ``(9223372036, 854775807)``. ``history``
    and ``depth`` are ``unknown``/``0`` for discovered publishers (DDS does not transmit them).
    """

    history: str = "unknown"
    depth: int = 0
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: tuple[int, int] = (INFINITE_SEC, INFINITE_NSEC)
    lifespan: tuple[int, int] = (INFINITE_SEC, INFINITE_NSEC)
    liveliness: str = "automatic"
    liveliness_lease_duration: tuple[int, int] = (INFINITE_SEC, INFINITE_NSEC)
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """rosbag2 v9 form (key order as rosbag2 writes it)."""
        return {
            "history": self.history,
            "depth": int(self.depth),
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": {"sec": self.deadline[0], "nsec": self.deadline[1]},
            "lifespan": {"sec": self.lifespan[0], "nsec": self.lifespan[1]},
            "liveliness": self.liveliness,
            "liveliness_lease_duration": {"sec": self.liveliness_lease_duration[0],
                                          "nsec": self.liveliness_lease_duration[1]},
            "avoid_ros_namespace_conventions": bool(self.avoid_ros_namespace_conventions),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "OfferedQos":
        """Parse one entry of either form (Jazzy strings or Humble/Iron integers)."""
        inf = {"sec": INFINITE_SEC, "nsec": INFINITE_NSEC}
        return cls(
            history=_enum_name(d.get("history", 3), _HISTORY, "history"),
            depth=int(d.get("depth", 0)),
            reliability=_enum_name(d.get("reliability", 1), _RELIABILITY, "reliability"),
            durability=_enum_name(d.get("durability", 2), _DURABILITY, "durability"),
            deadline=_duration(d.get("deadline", inf)),
            lifespan=_duration(d.get("lifespan", inf)),
            liveliness=_enum_name(d.get("liveliness", 1), _LIVELINESS, "liveliness"),
            liveliness_lease_duration=_duration(d.get("liveliness_lease_duration", inf)),
            avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)),
        )

    @classmethod
    def from_rclpy(cls, profile: Any) -> "OfferedQos":
        """From an ``rclpy.qos.QoSProfile`` (e.g. ``TopicEndpointInfo.qos_profile``), duck-typed."""

        def dur(d: Any) -> tuple[int, int]:
            ns = int(getattr(d, "nanoseconds", 0))
            if ns <= 0 or ns >= _INFINITE_NS:  # rmw reports "unspecified" as 0 -> infinite
                return INFINITE_SEC, INFINITE_NSEC
            return ns // 1_000_000_000, ns % 1_000_000_000

        return cls(
            history=_enum_name(int(profile.history), _HISTORY, "history"),
            depth=int(profile.depth),
            reliability=_enum_name(int(profile.reliability), _RELIABILITY, "reliability"),
            durability=_enum_name(int(profile.durability), _DURABILITY, "durability"),
            deadline=dur(profile.deadline),
            lifespan=dur(profile.lifespan),
            liveliness=_enum_name(int(profile.liveliness), _LIVELINESS, "liveliness"),
            liveliness_lease_duration=dur(profile.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
        )


def as_offered_qos(q: Any) -> OfferedQos:
    """An :class:`OfferedQos`, a rosbag2 QoS dict or an rclpy ``QoSProfile`` -> OfferedQos."""
    if isinstance(q, OfferedQos):
        return q
    if isinstance(q, dict):
        return OfferedQos.from_dict(q)
    if hasattr(q, "reliability") and hasattr(q, "durability"):
        return OfferedQos.from_rclpy(q)
    raise TypeError(f"not a QoS profile: {q!r}")


def parse_qos_profiles(value: Any) -> list[OfferedQos]:
    """``offered_qos_profiles`` in any rosbag2 form (YAML string, list, empty) -> list."""
    if value is None or value == "" or value == []:
        return []
    if isinstance(value, str):
        value = yaml.safe_load(value)
        if value is None:
            return []
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list):
        raise ValueError(f"offered_qos_profiles is neither a list nor a YAML string: {value!r}")
    return [OfferedQos.from_dict(d) for d in value]


def qos_profiles_yaml(profiles: Sequence[OfferedQos]) -> str:
    """Channel-metadata form: the YAML block sequence as a string ("" when empty)."""
    if not profiles:
        return ""
    return _dump_yaml([p.to_dict() for p in profiles]).rstrip("\n")


# =========================================================================== YAML
class _Dumper(yaml.SafeDumper):
    """Block style, indented sequences like yaml-cpp, no anchors/aliases, ``~`` for null."""

    def ignore_aliases(self, data: Any) -> bool:  # noqa: ARG002
        return True

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> Any:  # noqa: ARG002
        return super().increase_indent(flow, False)


_Dumper.add_representer(type(None), lambda d, _: d.represent_scalar("tag:yaml.org,2002:null", "~"))


def _dump_yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False,
                     allow_unicode=True, width=4096)


# =========================================================================== metadata
@dataclass
class TopicInfo:
    """One topic of a bag."""

    name: str
    type: str
    serialization_format: str = "cdr"
    offered_qos_profiles: list[OfferedQos] = field(default_factory=list)
    type_description_hash: str = ""
    message_count: int = 0


@dataclass
class FileStats:
    path: str
    start_ns: int
    duration_ns: int
    message_count: int


def metadata_dict(topics: Sequence[TopicInfo], files: Sequence[FileStats], *,
                  ros_distro: str = "jazzy", custom_data: dict[str, str] | None = None,
                  compression_format: str = "", compression_mode: str = "") -> dict[str, Any]:
    """The BagMetadata (version 9) as rosbag2 Jazzy serializes it (no top-level key)."""
    starts = [f.start_ns for f in files if f.message_count]
    ends = [f.start_ns + f.duration_ns for f in files if f.message_count]
    start = min(starts) if starts else 0
    end = max(ends) if ends else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": int(end - start)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(sum(f.message_count for f in files)),
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.type,
                    "serialization_format": t.serialization_format,
                    "offered_qos_profiles": [q.to_dict() for q in t.offered_qos_profiles],
                    "type_description_hash": t.type_description_hash,
                },
                "message_count": int(t.message_count),
            }
            for t in topics
        ],
        "compression_format": compression_format,
        "compression_mode": compression_mode,
        "relative_file_paths": [f.path for f in files],
        "files": [
            {
                "path": f.path,
                "starting_time": {"nanoseconds_since_epoch": int(f.start_ns)},
                "duration": {"nanoseconds": int(f.duration_ns)},
                "message_count": int(f.message_count),
            }
            for f in files
        ],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ros_distro,
    }


def validate_metadata(doc: Any) -> list[str]:
    """Problems rosbag2's metadata decoder (``rosbag2_storage/yaml.hpp``) would hit; [] = fine.

    ``doc`` is the parsed ``metadata.yaml`` (with the ``rosbag2_bagfile_information`` key).
    """
    problems: list[str] = []
    if not isinstance(doc, dict) or "rosbag2_bagfile_information" not in doc:
        return ["missing top-level key rosbag2_bagfile_information"]
    m = doc["rosbag2_bagfile_information"]
    if not isinstance(m, dict):
        return ["rosbag2_bagfile_information is not a map"]

    def need(d: Any, key: str, kind: type | tuple[type, ...], where: str) -> Any:
        if not isinstance(d, dict) or key not in d:
            problems.append(f"{where}: missing '{key}'")
            return None
        v = d[key]
        if not isinstance(v, kind) or (kind is int and isinstance(v, bool)):
            problems.append(f"{where}: '{key}' has type {type(v).__name__}")
            return None
        return v

    version = need(m, "version", int, "bag")
    if version is None:
        return problems
    need(m, "storage_identifier", str, "bag")
    d = need(m, "duration", dict, "bag")
    if d is not None:
        need(d, "nanoseconds", int, "duration")
    s = need(m, "starting_time", dict, "bag")
    if s is not None:
        need(s, "nanoseconds_since_epoch", int, "starting_time")
    need(m, "message_count", int, "bag")
    paths = need(m, "relative_file_paths", list, "bag")
    if paths is not None and not all(isinstance(p, str) for p in paths):
        problems.append("relative_file_paths: not all strings")
    topics = need(m, "topics_with_message_count", list, "bag") or []
    for i, t in enumerate(topics):
        where = f"topics_with_message_count[{i}]"
        need(t, "message_count", int, where)
        tm = need(t, "topic_metadata", dict, where)
        if tm is None:
            continue
        for key in ("name", "type", "serialization_format"):
            need(tm, key, str, where)
        if version >= 4:
            if version >= 9:
                q = need(tm, "offered_qos_profiles", list, where)
                for j, p in enumerate(q or []):
                    for key in ("history", "reliability", "durability", "liveliness"):
                        v = need(p, key, str, f"{where}.offered_qos_profiles[{j}]")
                        if isinstance(v, str) and v.isdigit():
                            problems.append(f"{where}: v9 QoS '{key}' must be a string enum")
                    for key in ("deadline", "lifespan", "liveliness_lease_duration"):
                        dd = need(p, key, dict, f"{where}.offered_qos_profiles[{j}]")
                        if dd is not None:
                            need(dd, "sec", int, key)
                            need(dd, "nsec", int, key)
                    need(p, "depth", int, f"{where}.offered_qos_profiles[{j}]")
                    need(p, "avoid_ros_namespace_conventions", bool,
                         f"{where}.offered_qos_profiles[{j}]")
            else:
                need(tm, "offered_qos_profiles", str, where)
        if version >= 7:
            need(tm, "type_description_hash", str, where)
    if version >= 3:
        need(m, "compression_format", str, "bag")
        need(m, "compression_mode", str, "bag")
    if version >= 5:
        files = need(m, "files", list, "bag") or []
        for i, f in enumerate(files):
            where = f"files[{i}]"
            need(f, "path", str, where)
            need(f, "message_count", int, where)
            st = need(f, "starting_time", dict, where)
            if st is not None:
                need(st, "nanoseconds_since_epoch", int, where)
            du = need(f, "duration", dict, where)
            if du is not None:
                need(du, "nanoseconds", int, where)
    if version >= 6:
        if "custom_data" not in m:
            problems.append("bag: missing 'custom_data'")
        elif m["custom_data"] is not None and not isinstance(m["custom_data"], dict):
            problems.append("bag: 'custom_data' is not a map")
    if version >= 8:
        need(m, "ros_distro", str, "bag")
    return problems


# =========================================================================== writer
class _UnbufferedFile:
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


_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                "": CompressionType.NONE}



_MSG_HEADER = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log, publish
_MSG_INDEX_HEADER = struct.Struct("<BQHI")  # opcode, record length, channel, entries length


class FastMcapWriter:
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
        self._start = None  # type: int | None
        self._end = 0
        self._metadata_count = 0
        self._finished = False
        self._error: BaseException | None = None
        stream.write(MCAP_MAGIC)
        rb = RecordBuilder()
        Header(profile=profile, library=library).write(rb)
        self._out.write(rb.end())
        self._queue = None
        self._thread = None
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
        while True:
            item = self._queue.get()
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


def _is_bag_content(p: Path) -> bool:
    return p.name == METADATA_FILE or p.suffix == ".mcap" or p.name.endswith((".mcap.truncated",
                                                                             ".mcap.zstd"))


def prepare_bag_dir(path: str | os.PathLike[str], overwrite: bool = False) -> Path:
    """Create the bag directory ``path`` (refuses an existing bag unless ``overwrite``).

    An existing empty directory is used as is. With ``overwrite`` an existing *bag* directory
    (only ``metadata.yaml`` and ``*.mcap`` files) is emptied; anything else is refused, so a
    wrong path never deletes unrelated files.
    """
    bag_dir = Path(path)
    if bag_dir.exists():
        if not bag_dir.is_dir():
            raise BagError(f"{bag_dir}: exists and is not a directory (refusing to overwrite)")
        content = list(bag_dir.iterdir())
        if content:
            if not overwrite:
                raise BagError(f"{bag_dir}: bag already exists (set overwrite to replace it)")
            foreign = [p.name for p in content if not (p.is_file() and _is_bag_content(p))]
            if foreign:
                raise BagError(f"{bag_dir}: not a bag directory (contains {foreign[0]}); "
                               "refusing to delete it")
            for p in content:
                p.unlink()
    else:
        if not bag_dir.parent.exists():
            raise BagError(f"{bag_dir}: parent directory {bag_dir.parent} does not exist")
        bag_dir.mkdir()
    return bag_dir


class BagWriter:
    """Write a rosbag2 (Jazzy, MCAP) bag from serialized CDR messages; rclpy not needed.

    >>> with BagWriter("out/demo") as bag:                      # doctest: +SKIP
    ...     bag.add_topic("/robot/joint_states", "sensor_msgs/msg/JointState",
    ...                   qos_profiles=[OfferedQos(reliability="reliable")])
    ...     bag.write("/robot/joint_states", t_ns, cdr_bytes)

    ``compression``: chunk compression, ``zstd`` (default), ``lz4`` or ``none``. ``chunk_size``:
    uncompressed bytes per chunk [B]; a chunk is written when it is full, on :meth:`flush` and
    at :meth:`close`, and everything written survives a crash of the process. ``overwrite``
    replaces an existing bag (see :func:`prepare_bag_dir`). Schemas (``ros2msg``) and type
    hashes come from the installed interface files unless given to :meth:`add_topic`.
    ``background``: compress and write chunks in a writer thread (the recorder uses this so
    disk stalls never delay taking messages). Not thread-safe: call it from one thread.
    """

    def __init__(self, path: str | os.PathLike[str], *, compression: str = "zstd",
                 chunk_size: int = 1 << 20, overwrite: bool = False, ros_distro: str = "jazzy",
                 custom_data: dict[str, str] | None = None, library: str = LIBRARY,
                 background: bool = False) -> None:
        if compression not in _COMPRESSION:
            raise BagError(f"unknown compression '{compression}' (zstd, lz4 or none)")
        if chunk_size < 1:
            raise BagError(f"chunk_size must be positive, got {chunk_size}")
        self.path = prepare_bag_dir(path, overwrite)
        self.file_name = f"{self.path.name}_0.mcap"
        self.file_path = self.path / self.file_name
        self.ros_distro = ros_distro
        self.custom_data = dict(custom_data or {})
        self._stream = _UnbufferedFile(self.file_path)
        self._mcap = FastMcapWriter(self._stream, chunk_size=int(chunk_size),
                                    compression=compression, profile="ros2", library=library,
                                    background=background)
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, int] = {}
        self._info: dict[int, TopicInfo] = {}
        self.closed = False
        self._add = self._mcap.add_message

    # -- setup -------------------------------------------------------------------------
    def add_topic(self, topic: str, type_name: str, *, qos_profiles: Sequence[Any] = (),
                  type_hash: str | None = None, definition: tuple[str, str] | None = None,
                  serialization_format: str = "cdr") -> int:
        """Register ``topic`` (idempotent); returns the channel id used by :meth:`write_id`.

        ``qos_profiles``: the publishers' offered QoS (:class:`OfferedQos`, rosbag2 dicts or
        rclpy ``QoSProfile`` objects); the player re-creates publishers from them.
        ``definition`` = ``(encoding, text)`` overrides the installed schema. A type without
        any known definition gets an empty schema with encoding ``unknown``, as rosbag2 does.
        """
        if topic in self._topics:
            return self._topics[topic]
        full = msgdefs.normalize_type_name(type_name)
        if full not in self._schemas:
            if definition is None:
                try:
                    definition = msgdefs.message_definition(full)
                except msgdefs.DefinitionNotFound:
                    definition = ("unknown", "")
            self._schemas[full] = self._mcap.register_schema(
                full, definition[0], definition[1].encode("utf-8"))
        if type_hash is None:
            type_hash = msgdefs.type_hash(full)
        profiles = [as_offered_qos(q) for q in qos_profiles]
        cid = self._mcap.register_channel(
            topic, serialization_format, self._schemas[full],
            {"offered_qos_profiles": qos_profiles_yaml(profiles), "topic_type_hash": type_hash or ""},
        )
        self._topics[topic] = cid
        self._info[cid] = TopicInfo(topic, full, serialization_format, profiles, type_hash or "")
        return cid

    def set_offered_qos(self, topic: str, qos_profiles: Sequence[OfferedQos]) -> None:
        """Update the QoS profiles reported in ``metadata.yaml`` (e.g. new publishers seen)."""
        self._info[self._topics[topic]].offered_qos_profiles = [as_offered_qos(q)
                                                                 for q in qos_profiles]

    @property
    def topics(self) -> dict[str, int]:
        """Topic name -> channel id."""
        return dict(self._topics)

    # -- writing -------------------------------------------------------------------------
    def write_id(self, channel_id: int, log_time_ns: int, data: bytes,
                 publish_time_ns: int | None = None) -> None:
        """Append one message (fast path, ``channel_id`` from :meth:`add_topic`)."""
        self._add(channel_id, log_time_ns, data,
                  log_time_ns if publish_time_ns is None else publish_time_ns)

    @property
    def add_message(self) -> Any:
        """The raw fast path ``add(channel_id, log_time_ns, data, publish_time_ns)``."""
        return self._add

    def write(self, topic: str, log_time_ns: int, data: bytes,
              publish_time_ns: int | None = None) -> None:
        """Append one message on a registered topic; times in ns since the epoch."""
        try:
            cid = self._topics[topic]
        except KeyError:
            raise BagError(f"{self.file_path}: topic {topic} was not added") from None
        self.write_id(cid, log_time_ns, data, publish_time_ns)

    @property
    def message_count(self) -> int:
        return self._mcap.message_count

    def counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        per = self._mcap.channel_counts()
        return {info.name: per[cid] for cid, info in self._info.items()}

    def flush(self) -> None:
        """Close the chunk in progress and hand everything to the OS (crash-safe point)."""
        if not self.closed:
            self._mcap.flush()

    # -- closing -------------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        """BagMetadata (v9) of what was written so far."""
        topics = []
        per = self._mcap.channel_counts()
        for cid, info in self._info.items():
            info.message_count = per[cid]
            topics.append(info)
        first, last = self._mcap.time_range()
        total = self._mcap.message_count
        start = first or 0
        files = [FileStats(self.file_name, start, (last - start) if total else 0, total)]
        return metadata_dict(topics, files, ros_distro=self.ros_distro,
                             custom_data=self.custom_data)

    def close(self) -> None:
        """Finish the MCAP file (summary, statistics, indexes) and write ``metadata.yaml``."""
        if self.closed:
            return
        self.closed = True
        meta = self.metadata()
        try:
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": _dump_yaml(meta)})
            self._mcap.finish()
        finally:
            self._stream.close()
        _write_metadata_yaml(self.path, meta)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _write_metadata_yaml(bag_dir: Path, meta: dict[str, Any]) -> None:
    tmp = bag_dir / (METADATA_FILE + ".tmp")
    tmp.write_text(_dump_yaml({"rosbag2_bagfile_information": meta}), encoding="utf-8")
    os.replace(tmp, bag_dir / METADATA_FILE)


# =========================================================================== reader
class BagMessage(NamedTuple):
    """One recorded message: topic, ``pkg/msg/Type``, receive time [ns], CDR bytes."""

    topic: str
    type_name: str
    log_time_ns: int
    data: bytes


@dataclass
class BagInfo:
    """What ``ros2 bag info`` shows, plus the bag's layout."""

    path: Path
    files: list[Path]
    storage_identifier: str
    metadata_version: int | None
    ros_distro: str
    start_ns: int
    end_ns: int
    message_count: int
    size_bytes: int
    compression: str
    topics: list[TopicInfo]
    profile: str = ""
    library: str = ""

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    def topic(self, name: str) -> TopicInfo:
        for t in self.topics:
            if t.name == name:
                return t
        raise KeyError(name)


def _sniff(path: Path) -> None:
    """Raise BagError unless ``path`` starts like an MCAP file."""
    try:
        with open(path, "rb") as f:
            head = f.read(16)
    except FileNotFoundError:
        raise BagError(f"{path}: no such file") from None
    except PermissionError:
        raise BagError(f"{path}: permission denied") from None
    except IsADirectoryError:
        raise BagError(f"{path}: is a directory") from None
    except OSError as exc:
        raise BagError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if not head:
        raise BagError(f"{path}: empty file (not an MCAP bag)")
    if head.startswith(b"SQLite format 3"):
        raise BagError(f"{path}: SQLite3 storage is not supported (only MCAP; convert the bag "
                       "with 'ros2 bag convert' to storage mcap)")
    if head.startswith(b"#ROSBAG"):
        raise BagError(f"{path}: ROS 1 bag, not a ROS 2 MCAP bag")
    if head.startswith(b"\x28\xb5\x2f\xfd"):
        raise BagError(f"{path}: zstd-compressed file; expected an MCAP file")
    if not head.startswith(MCAP_MAGIC):
        raise BagError(f"{path}: unknown format (not an MCAP file)")


def _open_mcap(path: Path) -> BinaryIO:
    """Open one storage file (decompressing ``.mcap.zstd`` file-compressed bags to memory)."""
    if path.name.endswith(".zstd"):
        import zstandard  # noqa: PLC0415

        try:
            with open(path, "rb") as f:
                data = zstandard.ZstdDecompressor().stream_reader(f).read()
        except OSError as exc:
            raise BagError(f"{path}: cannot read ({exc})") from None
        except zstandard.ZstdError as exc:
            raise BagError(f"{path}: corrupt zstd file ({exc})") from None
        if not data.startswith(MCAP_MAGIC):
            raise BagError(f"{path}: decompressed content is not an MCAP file")
        return io.BytesIO(data)
    _sniff(path)
    return open(path, "rb")  # noqa: SIM115 - closed by the caller


def _check_footer(path: Path, f: BinaryIO) -> None:
    f.seek(0, io.SEEK_END)
    size = f.tell()
    if size < 8 + 8 + 29:  # magic + header + footer + magic: at least
        raise BagError(f"{path}: truncated MCAP file ({size} bytes); try "
                       f"'dmp-impedance bag reindex {path.parent}'")
    f.seek(-8, io.SEEK_END)
    if f.read(8) != MCAP_MAGIC:
        raise BagError(f"{path}: truncated or unfinished MCAP file (no footer: the writer did "
                       f"not close it); recover it with 'dmp-impedance bag reindex {path.parent}'")
    f.seek(0)


def _load_metadata(bag_dir: Path) -> dict[str, Any]:
    meta_path = bag_dir / METADATA_FILE
    try:
        text = meta_path.read_text(encoding="utf-8")
    except PermissionError:
        raise BagError(f"{meta_path}: permission denied") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise BagError(f"{meta_path}: cannot read ({exc})") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise BagError(f"{meta_path}: invalid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("rosbag2_bagfile_information"), dict):
        raise BagError(f"{meta_path}: not a rosbag2 metadata file "
                       "(no rosbag2_bagfile_information)")
    m = doc["rosbag2_bagfile_information"]
    for key in ("version", "storage_identifier", "relative_file_paths"):
        if key not in m:
            raise BagError(f"{meta_path}: missing '{key}'")
    return m


def _numbered_files(bag_dir: Path) -> list[Path]:
    found = []
    for p in bag_dir.iterdir():
        m = _FILE_RE.match(p.name)
        if m and p.is_file():
            found.append((int(m.group(2)), p))
    return [p for _, p in sorted(found)]


class _Bag:
    """Resolved bag: directory (or None), storage files, metadata (or None)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        p = Path(path)
        self.path = p
        self.meta: dict[str, Any] | None = None
        if not p.exists():
            raise BagError(f"{p}: no such file or directory")
        if p.is_dir():
            try:
                entries = list(p.iterdir())
            except PermissionError:
                raise BagError(f"{p}: permission denied") from None
            if (p / METADATA_FILE).exists():
                self.meta = _load_metadata(p)
                storage = str(self.meta.get("storage_identifier", ""))
                if storage != "mcap":
                    raise BagError(f"{p / METADATA_FILE}: storage '{storage}' is not supported "
                                   "(only mcap)")
                if str(self.meta.get("compression_mode", "") or "").upper() == "MESSAGE":
                    raise BagError(f"{p / METADATA_FILE}: message-compressed bags are not "
                                   "supported")
                self.files = []
                for rel in self.meta.get("relative_file_paths") or []:
                    cand = p / rel
                    if not cand.exists():  # metadata v1-v3 stored "<bagdir>/<file>"
                        cand = p / Path(rel).name
                    if not cand.exists():
                        raise BagError(f"{p / rel}: listed in metadata.yaml but missing")
                    self.files.append(cand)
                if not self.files:
                    raise BagError(f"{p / METADATA_FILE}: lists no storage files")
            else:
                self.files = _numbered_files(p)
                if not self.files:
                    mcaps = sorted(e for e in entries if e.suffix == ".mcap")
                    if not mcaps:
                        raise BagError(f"{p}: not a bag (no metadata.yaml and no .mcap files)")
                    self.files = mcaps
        else:
            self.files = [p]


def _iter_file(path: Path, topics: set[str] | None) -> Iterator[BagMessage]:
    f = _open_mcap(path)
    try:
        _check_footer(path, f)
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                # no summary section: linear scan (legal, slow)
                f.seek(0)
                for schema, channel, msg in reader.iter_messages(topics=topics):
                    yield BagMessage(channel.topic, schema.name if schema else "",
                                     msg.log_time, msg.data)
                return
            for schema, channel, msg in reader.iter_messages(
                    topics=list(topics) if topics is not None else None, log_time_order=True):
                yield BagMessage(channel.topic, schema.name if schema else "", msg.log_time,
                                 msg.data)
        except BagError:
            raise
        except (McapError, EOFError, ValueError, KeyError, OSError, MemoryError) as exc:
            raise BagError(f"{path}: corrupt MCAP data ({type(exc).__name__}: {exc})") from None
        except Exception as exc:  # zstd/lz4 decompression errors have their own types
            raise BagError(f"{path}: corrupt MCAP data ({type(exc).__name__}: {exc})") from None
    finally:
        f.close()


def read_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None
                  ) -> Iterator[BagMessage]:
    """Yield ``(topic, type_name, log_time_ns, cdr_bytes)`` in receive-time order.

    ``path`` is a bag directory or a single ``.mcap`` file; ``topics`` restricts the topics
    (``None`` = all). Raises :class:`BagError` (naming the file) for unreadable bags; the
    check happens before the first message is produced.
    """
    bag = _Bag(path)
    wanted = set(topics) if topics is not None else None
    for f in bag.files:  # fail early on a broken file, not after half the bag
        fh = _open_mcap(f)
        try:
            _check_footer(f, fh)
        finally:
            fh.close()
    if len(bag.files) == 1:
        yield from _iter_file(bag.files[0], wanted)
        return
    yield from heapq.merge(*(_iter_file(f, wanted) for f in bag.files),
                           key=lambda m: m.log_time_ns)


def _count_channels(topics: dict[str, TopicInfo], summary: Any) -> None:
    """Add the channels of one MCAP summary to ``topics`` (by name) with their message counts."""
    st = summary.statistics
    for cid, ch in summary.channels.items():
        schema = summary.schemas.get(ch.schema_id)
        t = topics.setdefault(ch.topic, TopicInfo(
            ch.topic, schema.name if schema else "", ch.message_encoding,
            parse_qos_profiles(ch.metadata.get("offered_qos_profiles", "")),
            ch.metadata.get("topic_type_hash", "")))
        t.message_count += st.channel_message_counts.get(cid, 0)


def bag_info(path: str | os.PathLike[str]) -> BagInfo:
    """Summary of a bag (times [ns], counts, sizes [B], topics with types, QoS and hashes)."""
    bag = _Bag(path)
    topics: dict[str, TopicInfo] = {}
    start, end, total, size = None, 0, 0, 0
    compressions: set[str] = set()
    profile = library = ""
    for fpath in bag.files:
        size += fpath.stat().st_size
        f = _open_mcap(fpath)
        try:
            _check_footer(fpath, f)
            reader = make_reader(f)
            header = reader.get_header()
            profile, library = header.profile, header.library
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise BagError(f"{fpath}: MCAP file has no summary/statistics")
            st = summary.statistics
            _count_channels(topics, summary)
            if st.message_count:
                start = st.message_start_time if start is None else min(start, st.message_start_time)
                end = max(end, st.message_end_time)
            total += st.message_count
            compressions.update(ci.compression or "none" for ci in summary.chunk_indexes)
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - any parse failure is a broken bag
            raise BagError(f"{fpath}: corrupt MCAP file ({type(exc).__name__}: {exc})") from None
        finally:
            f.close()
    version = None
    distro = ""
    if bag.meta is not None:
        version = int(bag.meta.get("version", 0))
        distro = str(bag.meta.get("ros_distro", "") or "")
        for entry in bag.meta.get("topics_with_message_count") or []:
            tm = entry.get("topic_metadata", {})
            t = topics.get(tm.get("name"))
            if t is None:
                continue
            try:
                profiles = parse_qos_profiles(tm.get("offered_qos_profiles"))
            except (ValueError, yaml.YAMLError, TypeError, AttributeError) as exc:
                raise BagError(f"{bag.path / METADATA_FILE}: bad offered_qos_profiles for "
                               f"{t.name} ({exc})") from None
            if profiles:
                t.offered_qos_profiles = profiles
            if tm.get("type_description_hash") and not t.type_description_hash:
                t.type_description_hash = str(tm["type_description_hash"])
    return BagInfo(
        path=bag.path, files=list(bag.files), storage_identifier="mcap",
        metadata_version=version, ros_distro=distro, start_ns=start or 0, end_ns=end,
        message_count=total, size_bytes=size,
        compression=",".join(sorted(compressions)) if compressions else "none",
        topics=sorted(topics.values(), key=lambda t: t.name), profile=profile, library=library,
    )


# =========================================================================== recovery
@dataclass
class ReindexReport:
    """What :func:`reindex` did, per storage file."""

    bag_dir: Path
    files: list[tuple[str, int, bool]]  # (file name, messages, was it truncated/repaired)
    message_count: int


def _salvage(path: Path) -> tuple[Header | None, list[Schema], list[Channel], list[Message],
                                     list[Metadata], bool]:
    """Every complete record of an MCAP file, in order; flag = reached a clean footer."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    header = None
    clean = False
    with open(path, "rb") as f:
        reader = StreamReader(f, skip_magic=False, emit_chunks=False, validate_crcs=True,
                              record_size_limit=1 << 31)
        it = reader.records
        while True:
            try:
                rec = next(it)
            except StopIteration:
                clean = True
                break
            except Exception:  # noqa: BLE001 - truncated/corrupt tail: stop there
                break
            if isinstance(rec, Header):
                header = rec
            elif isinstance(rec, Schema):
                schemas.setdefault(rec.id, rec)
            elif isinstance(rec, Channel):
                channels.setdefault(rec.id, rec)
            elif isinstance(rec, Message):
                messages.append(rec)
            elif isinstance(rec, Metadata):
                metadata.append(rec)
            elif isinstance(rec, Footer):
                clean = True
    return header, list(schemas.values()), list(channels.values()), messages, metadata, clean


def _file_complete(path: Path) -> bool:
    try:
        f = _open_mcap(path)
    except BagError:
        return False
    try:
        _check_footer(path, f)
        summary = make_reader(f).get_summary()
        return summary is not None and summary.statistics is not None
    except Exception:  # noqa: BLE001
        return False
    finally:
        f.close()


def _rewrite(path: Path, compression: str = "zstd", chunk_size: int = 1 << 20) -> int:
    """Rewrite a truncated MCAP with its salvaged records and a summary; return message count."""
    header, schemas, channels, messages, _, _ = _salvage(path)
    if header is None:
        raise BagError(f"{path}: no MCAP header; nothing to recover")
    backup = path.with_name(path.name + ".truncated")
    # write the repaired file next to the original and swap only when it is complete: a failed
    # rewrite (e.g. the disk is still full) leaves the original untouched for a later retry
    tmp = path.with_name(path.name + ".reindex")
    tmp.unlink(missing_ok=True)
    stream = _UnbufferedFile(tmp)
    try:
        w = McapWriter(stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        w.start(profile=header.profile, library=header.library)
        sid_map = {s.id: w.register_schema(s.name, s.encoding, s.data) for s in schemas}
        cid_map = {}
        for c in channels:
            cid_map[c.id] = w.register_channel(c.topic, c.message_encoding,
                                               sid_map.get(c.schema_id, 0), dict(c.metadata))
        n = 0
        for m in sorted(messages, key=lambda m: m.log_time):
            cid = cid_map.get(m.channel_id)
            if cid is None:
                continue
            w.add_message(cid, log_time=m.log_time, data=m.data, publish_time=m.publish_time,
                          sequence=m.sequence)
            n += 1
        w.finish()
        stream.close()
    except OSError as exc:
        stream.close()
        tmp.unlink(missing_ok=True)
        raise BagError(f"{path}: cannot write the repaired file ({exc.strerror or exc}); the "
                       f"original is unchanged, free space and run reindex again") from None
    os.replace(path, backup)
    os.replace(tmp, path)
    return n


def reindex(path: str | os.PathLike[str], compression: str = "zstd") -> ReindexReport:
    """Repair a bag directory: salvage truncated ``<name>_<N>.mcap`` files, rebuild metadata.

    Like ``ros2 bag reindex`` it (re)writes ``metadata.yaml`` (v9) from the storage files
    matching ``<name>_<N>.mcap``; in addition, a file without footer (writer killed) is
    rewritten with every complete chunk it holds and a proper summary; the original is kept
    next to it as ``<file>.truncated``. Messages of the chunk in progress at the crash are lost.
    """
    bag_dir = Path(path)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: not a bag directory")
    files = _numbered_files(bag_dir)
    if not files:
        raise BagError(f"{bag_dir}: no <name>_<N>.mcap storage files to reindex")
    report_files = []
    topics: dict[str, TopicInfo] = {}
    stats: list[FileStats] = []
    for fpath in files:
        repaired = False
        if not _file_complete(fpath):
            _sniff(fpath)
            _rewrite(fpath, compression=compression)
            repaired = True
        f = open(fpath, "rb")  # noqa: SIM115
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            st = summary.statistics
            _count_channels(topics, summary)
            start = st.message_start_time if st.message_count else 0
            stats.append(FileStats(fpath.name, start,
                                   (st.message_end_time - start) if st.message_count else 0,
                                   st.message_count))
            report_files.append((fpath.name, st.message_count, repaired))
        finally:
            f.close()
    meta = metadata_dict(sorted(topics.values(), key=lambda t: t.name), stats,
                         ros_distro="jazzy")
    _write_metadata_yaml(bag_dir, meta)
    return ReindexReport(bag_dir, report_files, sum(s.message_count for s in stats))


# =========================================================================== rclpy helpers
def message_class(type_name: str) -> type:
    """The rclpy message class of ``pkg/msg/Type`` (imports the generated Python package)."""
    pkg, kind, name = msgdefs.normalize_type_name(type_name).split("/")
    # type names come from bag files and the DDS graph: import only a generated interface package
    # (<pkg>/msg|srv|action/__init__.py found without running anything), never an arbitrary module
    spec = importlib.util.find_spec(pkg) if kind in ("msg", "srv", "action") else None
    if spec is None or not any((Path(loc) / kind / "__init__.py").is_file()
                               for loc in (spec.submodule_search_locations or ())):
        raise BagError(f"message type {type_name} is not installed (no interface package "
                       f"{pkg}/{kind})")
    try:
        return getattr(importlib.import_module(f"{pkg}.{kind}"), name)
    except (ImportError, AttributeError):
        raise BagError(f"message type {type_name} is not installed (no Python module "
                       f"{pkg}.{kind}.{name})") from None


def decode(type_name: str, data: bytes) -> Any:
    """Deserialize CDR ``data`` into an rclpy message object of ``type_name`` (needs rclpy)."""
    from rclpy.serialization import deserialize_message  # noqa: PLC0415

    return deserialize_message(data, message_class(type_name))


def read_decoded(path: str | os.PathLike[str], topics: Iterable[str] | None = None
                 ) -> Iterator[tuple[str, Any, int]]:
    """Like :func:`read_messages` but yields ``(topic, rclpy_message, log_time_ns)``."""
    classes: dict[str, type] = {}
    from rclpy.serialization import deserialize_message  # noqa: PLC0415

    for topic, type_name, t, data in read_messages(path, topics):
        cls = classes.get(type_name)
        if cls is None:
            cls = classes[type_name] = message_class(type_name)
        yield topic, deserialize_message(data, cls), t


def encode(msg: Any, canonical: bool = False) -> bytes:
    """CDR bytes of an rclpy message that every bag reader accepts.

    ``rclpy.serialization.serialize_message`` over-sizes the buffer (junk bytes at the end)
    when a message has empty sequences, e.g. ``JointState`` with ``effort=[]``; ``rosbags``
    rejects such buffers. Messages with an empty sequence anywhere (or every message with
    ``canonical``: zeroed padding, deterministic bytes) are therefore re-encoded by
    :func:`canonical_cdr` (slow path, ~50 us); all others are returned as serialized (fast
    path: the bytes a publisher would send).
    """
    from rclpy.serialization import serialize_message  # noqa: PLC0415

    data = serialize_message(msg)
    if not canonical and not _has_empty_sequence(msg):
        return data
    return canonical_cdr(_rclpy_type_name(msg), data)


def _has_empty_sequence(msg: Any) -> bool:
    """True when any sequence field of an rclpy message (recursively) is empty."""
    fields = msg.get_fields_and_field_types()
    for name, typ in fields.items():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            if _has_empty_sequence(value):
                return True
        elif typ.startswith("sequence<"):
            if len(value) == 0:
                return True
            if "/" in typ and any(_has_empty_sequence(v) for v in value):
                return True
        elif "/" in typ and "[" in typ:  # fixed array of messages
            if any(_has_empty_sequence(v) for v in value):
                return True
    return False


def _rclpy_type_name(msg: Any) -> str:
    mod = type(msg).__module__.split(".")  # e.g. sensor_msgs.msg._joint_state
    return f"{mod[0]}/{mod[1]}/{type(msg).__name__}"


def canonical_cdr(type_name: str, data: bytes) -> bytes:
    """Canonical CDR of the message in ``data``: trailing junk dropped, padding bytes zeroed.

    The message is decoded with the ``rosbags`` Jazzy type store (after cutting up to 8
    trailing bytes if needed) and encoded again, which gives deterministic bytes identical to
    what ``rosbags`` and ``mcap_ros2`` write. Field values are unchanged.
    """
    ts = msgdefs._typestore()
    full = msgdefs.normalize_type_name(type_name)
    for cut in range(0, min(len(data), 8) + 1):
        try:
            obj = ts.deserialize_cdr(data[:len(data) - cut], full)
        except Exception:  # noqa: BLE001 - size mismatch: try a shorter buffer
            continue
        return bytes(ts.serialize_cdr(obj, full))
    raise BagError(f"CDR buffer of {len(data)} bytes is not a valid {full}")

