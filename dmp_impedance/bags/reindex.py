"""Repairing a bag whose writer was killed: salvage every complete record, rewrite with a summary."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.mcap_writer import McapWriter, UnbufferedFile
from dmp_impedance.bags.metadata import (
    METADATA_FILE,
    FileStats,
    TopicInfo,
    load_metadata,
    metadata_dict,
    write_metadata_yaml,
)
from dmp_impedance.bags.privacy import semg_custom_data
from dmp_impedance.bags.reader import check_footer, count_channels, numbered_files, open_mcap, sniff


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
        f = open_mcap(path)
    except BagError:
        return False
    try:
        check_footer(path, f)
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
    stream = UnbufferedFile(tmp)
    try:
        w = McapWriter(stream, chunk_size=chunk_size, compression=compression,
                       profile=header.profile, library=header.library)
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
    ``custom_data`` of a readable old ``metadata.yaml`` is kept; the raw-sEMG keys of
    :mod:`.privacy` are recomputed from the topics.
    """
    bag_dir = Path(path)
    if not bag_dir.is_dir():
        raise BagError(f"{bag_dir}: not a bag directory")
    files = numbered_files(bag_dir)
    if not files:
        raise BagError(f"{bag_dir}: no <name>_<N>.mcap storage files to reindex")
    report_files = []
    topics: dict[str, TopicInfo] = {}
    stats: list[FileStats] = []
    for fpath in files:
        repaired = False
        if not _file_complete(fpath):
            sniff(fpath)
            _rewrite(fpath, compression=compression)
            repaired = True
        f = open(fpath, "rb")  # noqa: SIM115
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            # _file_complete() (or else _rewrite()) saw to a summary with statistics
            assert summary is not None and summary.statistics is not None
            st = summary.statistics
            count_channels(topics, summary)
            start = st.message_start_time if st.message_count else 0
            stats.append(FileStats(fpath.name, start,
                                   (st.message_end_time - start) if st.message_count else 0,
                                   st.message_count))
            report_files.append((fpath.name, st.message_count, repaired))
        finally:
            f.close()
    custom: dict[str, str] = {}
    if (bag_dir / METADATA_FILE).exists():  # keep the old custom_data when it is readable
        try:
            old = load_metadata(bag_dir).get("custom_data")
            custom = {str(k): str(v) for k, v in old.items()} if isinstance(old, dict) else {}
        except BagError:
            pass
    custom.update(semg_custom_data((t.name, t.type) for t in topics.values()))
    meta = metadata_dict(sorted(topics.values(), key=lambda t: t.name), stats,
                         ros_distro="jazzy", custom_data=custom)
    write_metadata_yaml(bag_dir, meta)
    return ReindexReport(bag_dir, report_files, sum(s.message_count for s in stats))
