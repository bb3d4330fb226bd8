"""Copying a bag without some of its topics (e.g. raw sEMG before the bag is shared).

:func:`filter_bag` reads a bag with :mod:`.reader` and writes the kept topics with
:class:`~dmp_impedance.bags.writer.BagWriter`: the channels and schemas of the kept topics
only, every kept message byte-identical, in stored order, with its log and publish times and
sequence number; ``metadata.yaml`` recomputed (counts, start, duration) with the topics'
offered QoS and type hashes carried over, and the raw-sEMG ``custom_data`` keys of
:mod:`.privacy` recomputed for the result.
"""
from __future__ import annotations

import contextlib
import fnmatch
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from mcap.reader import make_reader
from mcap.records import Schema

from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.mcap_writer import COMPRESSIONS
from dmp_impedance.bags.privacy import FILTERED_OUT_KEY, semg_custom_data
from dmp_impedance.bags.reader import BagInfo, bag_info, check_footer, open_mcap, read_records
from dmp_impedance.bags.writer import BagWriter


@dataclass
class FilterReport:
    """What :func:`filter_bag` wrote."""

    src: Path
    dst: Path
    kept: dict[str, int]      # topic -> messages written
    removed: dict[str, int]   # topic -> messages left out
    unmatched: list[str]      # "--include 'P'" / "--exclude 'P'": patterns that matched no topic
    message_count: int
    custom_data: dict[str, str]


def _matches(topic: str, pattern: str) -> bool:
    return topic == pattern or fnmatch.fnmatchcase(topic, pattern)


def select_topics(names: Sequence[str], include: Sequence[str] = (),
                  exclude: Sequence[str] = ()) -> tuple[list[str], list[str], list[str]]:
    """``(kept, removed, unmatched)``: ``include`` first (none = every topic), then ``exclude``.

    Patterns are exact names or shell-style (``fnmatch``, case-sensitive; ``*`` also matches
    ``/``, so ``/emg/raw*`` takes ``/emg/raw`` and ``/emg/raw/info``).
    """
    unmatched = [f"--include '{p}'" for p in include if not any(_matches(n, p) for n in names)]
    unmatched += [f"--exclude '{p}'" for p in exclude if not any(_matches(n, p) for n in names)]
    kept = [n for n in names if not include or any(_matches(n, p) for p in include)]
    kept = [n for n in kept if not any(_matches(n, p) for p in exclude)]
    removed = [n for n in names if n not in kept]
    return kept, removed, unmatched


def _check_paths(src: Path, dst: Path) -> None:
    s, d = src.resolve(), dst.resolve()
    if d == s or d.is_relative_to(s):
        raise BagError(f"{dst}: output inside the input bag {src}; choose another path")
    if s.is_relative_to(d):
        raise BagError(f"{dst}: output would contain the input bag {src}; choose another path")


def _channels(info: BagInfo) -> dict[str, tuple[str, Schema | None]]:
    """Topic -> (message encoding, schema), in stored order (first file's channel first)."""
    out: dict[str, tuple[str, Schema | None]] = {}
    for path in info.files:
        f = open_mcap(path)
        try:
            check_footer(path, f)
            summary = make_reader(f).get_summary()
            if summary is None:  # bag_info() has refused such files already
                raise BagError(f"{path}: MCAP file has no summary")
            for cid in sorted(summary.channels):
                ch = summary.channels[cid]
                out.setdefault(ch.topic, (ch.message_encoding, summary.schemas.get(ch.schema_id)))
        finally:
            f.close()
    return out


def _definition(topic: str, schema: Schema | None) -> tuple[str, str]:
    if schema is None:
        return "unknown", ""
    try:
        return schema.encoding, schema.data.decode("utf-8")
    except UnicodeDecodeError:
        raise BagError(f"{topic}: schema {schema.name} is not UTF-8 text") from None


def filter_bag(src: str | os.PathLike[str], dst: str | os.PathLike[str], *,
               include: Sequence[str] = (), exclude: Sequence[str] = (),
               overwrite: bool = False) -> FilterReport:
    """Write the bag ``dst`` with the topics of ``src`` that :func:`select_topics` keeps.

    ``src``: bag directory or ``.mcap``; ``dst``: a new bag directory (an existing bag only
    with ``overwrite``; never inside ``src`` or around it). Chunk compression follows the
    input's (zstd when mixed). On a failure while writing, ``dst`` is removed again.
    """
    src_p, dst_p = Path(src), Path(dst)
    info = bag_info(src_p)  # a missing or broken input fails here, before anything is written
    _check_paths(src_p, dst_p)
    channels = _channels(info)
    kept, removed, unmatched = select_topics(list(channels), include, exclude)
    by_name = {t.name: t for t in info.topics}
    custom = dict(info.custom_data)
    custom.update(semg_custom_data((t, by_name[t].type) for t in kept))
    before = [t for t in custom.get(FILTERED_OUT_KEY, "").split(",") if t]
    custom[FILTERED_OUT_KEY] = ",".join(sorted(set(before) | set(removed)))
    compression = info.compression if info.compression in COMPRESSIONS else "zstd"
    created = not dst_p.exists()
    writer = BagWriter(dst_p, compression=compression, overwrite=overwrite,
                       ros_distro=info.ros_distro or "jazzy", custom_data=custom)
    try:
        cids = {}
        for topic in kept:
            encoding, schema = channels[topic]
            t = by_name[topic]
            try:
                cids[topic] = writer.add_topic(
                    topic, schema.name if schema is not None else t.type,
                    qos_profiles=t.offered_qos_profiles, type_hash=t.type_description_hash,
                    definition=_definition(topic, schema), serialization_format=encoding)
            except ValueError as exc:  # an unparseable type name
                raise BagError(f"{src_p}: {topic}: {exc}") from None
        if kept:
            add = writer.add_message
            for _schema, ch, msg in read_records(src_p, kept, log_time_order=False):
                add(cids[ch.topic], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        writer.close()
    except BaseException:
        with contextlib.suppress(Exception):  # already failing; the output goes anyway
            writer.close()
        for p in dst_p.iterdir():
            p.unlink()
        if created:
            dst_p.rmdir()
        raise
    counts = writer.counts()
    return FilterReport(src_p, dst_p, {t: counts.get(t, 0) for t in kept},
                        {t: by_name[t].message_count for t in removed}, unmatched,
                        writer.message_count, custom)
