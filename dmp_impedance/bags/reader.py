"""Reading bags (this package's and rosbag2's, Humble to Jazzy): messages, info, sanity checks."""
from __future__ import annotations

import heapq
import io
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Iterable, Iterator, NamedTuple

import yaml

from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Message, Schema

from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.mcap_writer import MCAP_MAGIC
from dmp_impedance.bags.metadata import METADATA_FILE, TopicInfo, load_metadata
from dmp_impedance.bags.qos import parse_qos_profiles
from dmp_impedance.wire.message_types import message_class

_FILE_RE = re.compile(r"^(.+)_(\d+)\.mcap$")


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
    #: metadata.yaml ``custom_data`` (for a bare .mcap: that of its embedded rosbag2 record)
    custom_data: dict[str, str] = field(default_factory=dict)

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    def topic(self, name: str) -> TopicInfo:
        for t in self.topics:
            if t.name == name:
                return t
        raise KeyError(name)


def sniff(path: Path) -> None:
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


def open_mcap(path: Path) -> BinaryIO:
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
    sniff(path)
    return open(path, "rb")


def check_footer(path: Path, f: BinaryIO) -> None:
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


def numbered_files(bag_dir: Path) -> list[Path]:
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
                self.meta = load_metadata(p)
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
                self.files = numbered_files(p)
                if not self.files:
                    mcaps = sorted(e for e in entries if e.suffix == ".mcap")
                    if not mcaps:
                        raise BagError(f"{p}: not a bag (no metadata.yaml and no .mcap files)")
                    self.files = mcaps
        else:
            self.files = [p]


def _iter_file(path: Path, topics: set[str] | None, log_time_order: bool = True
               ) -> Iterator[tuple[Schema | None, Channel, Message]]:
    f = open_mcap(path)
    try:
        check_footer(path, f)
        try:
            reader = make_reader(f, validate_crcs=True)
            summary = reader.get_summary()
            if summary is None:
                # no summary section: linear scan (legal, slow)
                f.seek(0)
                yield from reader.iter_messages(topics=topics, log_time_order=log_time_order)
                return
            yield from reader.iter_messages(topics=list(topics) if topics is not None else None,
                                            log_time_order=log_time_order)
        except BagError:
            raise
        except (McapError, EOFError, ValueError, KeyError, OSError, MemoryError) as exc:
            raise BagError(f"{path}: corrupt MCAP data ({type(exc).__name__}: {exc})") from None
        except Exception as exc:  # noqa: BLE001 - zstd/lz4 decompression errors have their own types
            raise BagError(f"{path}: corrupt MCAP data ({type(exc).__name__}: {exc})") from None
    finally:
        f.close()


def read_records(path: str | os.PathLike[str], topics: Iterable[str] | None = None, *,
                 log_time_order: bool = True) -> Iterator[tuple[Schema | None, Channel, Message]]:
    """Yield the MCAP ``(schema, channel, message)`` records of a bag (all fields: publish
    time, sequence), in receive-time order or, with ``log_time_order=False``, in the order
    they are stored (file after file). Same paths and errors as :func:`read_messages`.
    """
    bag = _Bag(path)
    wanted = set(topics) if topics is not None else None
    for f in bag.files:  # fail early on a broken file, not after half the bag
        fh = open_mcap(f)
        try:
            check_footer(f, fh)
        finally:
            fh.close()
    if len(bag.files) == 1 or not log_time_order:
        for f in bag.files:
            yield from _iter_file(f, wanted, log_time_order)
        return
    yield from heapq.merge(*(_iter_file(f, wanted) for f in bag.files),
                           key=lambda r: r[2].log_time)


def read_messages(path: str | os.PathLike[str], topics: Iterable[str] | None = None
                  ) -> Iterator[BagMessage]:
    """Yield ``(topic, type_name, log_time_ns, cdr_bytes)`` in receive-time order.

    ``path`` is a bag directory or a single ``.mcap`` file; ``topics`` restricts the topics
    (``None`` = all). Raises :class:`BagError` (naming the file) for unreadable bags; the
    check happens before the first message is produced.
    """
    for schema, channel, msg in read_records(path, topics):
        yield BagMessage(channel.topic, schema.name if schema else "", msg.log_time, msg.data)


def count_channels(topics: dict[str, TopicInfo], summary: Any) -> None:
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
    custom: dict[str, str] = {}
    compressions: set[str] = set()
    profile = library = ""
    for fpath in bag.files:
        size += fpath.stat().st_size
        f = open_mcap(fpath)
        try:
            check_footer(fpath, f)
            reader = make_reader(f)
            header = reader.get_header()
            profile, library = header.profile, header.library
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise BagError(f"{fpath}: MCAP file has no summary/statistics")
            st = summary.statistics
            count_channels(topics, summary)
            if st.message_count:
                start = st.message_start_time if start is None else min(start, st.message_start_time)
                end = max(end, st.message_end_time)
            total += st.message_count
            compressions.update(ci.compression or "none" for ci in summary.chunk_indexes)
            if bag.meta is None and summary.metadata_indexes:
                embedded = _embedded_custom_data(reader)
                custom = embedded if embedded is not None else custom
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
        if isinstance(bag.meta.get("custom_data"), dict):
            custom = {str(k): str(v) for k, v in bag.meta["custom_data"].items()}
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
        custom_data=custom,
    )


def _embedded_custom_data(reader: Any) -> dict[str, str] | None:
    """``custom_data`` of the last ``rosbag2`` metadata record of an MCAP file (None: none)."""
    found = None
    for rec in reader.iter_metadata():
        if rec.name != "rosbag2" or "serialized_metadata" not in rec.metadata:
            continue
        try:
            doc = yaml.safe_load(rec.metadata["serialized_metadata"])
        except yaml.YAMLError:
            continue
        if isinstance(doc, dict):
            cd = doc.get("custom_data")
            found = {str(k): str(v) for k, v in cd.items()} if isinstance(cd, dict) else {}
    return found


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
