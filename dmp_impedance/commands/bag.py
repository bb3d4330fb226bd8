"""``dmp-impedance bag info PATH`` / ``bag reindex PATH`` / ``bag filter IN OUT``.

``info`` stands in for ``ros2 bag info`` (same fields: files, size, storage, duration, start,
end, message count, and per topic the type, count and serialization format), plus whether the
bag holds raw sEMG and its ``custom_data``. ``reindex`` stands in for ``ros2 bag reindex``: it
rebuilds ``metadata.yaml`` and, unlike rosbag2, also repairs storage files cut short by a crash
(every finished chunk is kept). ``filter`` copies a bag without some topics (``--exclude``,
``--include``; e.g. the raw sEMG before the bag is shared), see :mod:`dmp_impedance.bags.filter`.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import sys
from pathlib import Path

from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.metadata import METADATA_FILE
from dmp_impedance.bags.privacy import RAW_SEMG_PATTERN, flagged_raw_semg, raw_semg_topics
from dmp_impedance.bags.reader import BagInfo, bag_info
from dmp_impedance.bags.reindex import reindex


def _size(n: int) -> str:
    units = ["B", "KiB", "MiB", "GiB", "TiB"]
    x = float(n)
    for u in units:
        if x < 1024 or u == units[-1]:
            return f"{x:.0f} {u}" if u == "B" else f"{x:.1f} {u}"
        x /= 1024
    return f"{n} B"  # pragma: no cover


def _stamp(ns: int) -> str:
    t = _dt.datetime.fromtimestamp(ns / 1e9, tz=_dt.timezone.utc)
    return (f"{t.strftime('%b %d %Y %H:%M:%S')}.{(ns // 1_000_000) % 1000:03d} UTC "
            f"({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})")


def format_info(info: BagInfo) -> str:
    """Text in the layout of ``ros2 bag info``."""
    pad = 19
    lines = []
    files = [f.name for f in info.files]
    lines.append("Files:".ljust(pad) + files[0])
    lines.extend(" " * pad + f for f in files[1:])
    lines.append("Bag size:".ljust(pad) + _size(info.size_bytes))
    lines.append("Storage id:".ljust(pad) + info.storage_identifier)
    if info.metadata_version is not None:
        lines.append("Metadata version:".ljust(pad) + str(info.metadata_version))
    lines.append("ROS Distro:".ljust(pad) + (info.ros_distro or "unknown"))
    lines.append("Compression:".ljust(pad) + info.compression)
    d = info.duration_ns
    lines.append("Duration:".ljust(pad) + f"{d // 1_000_000_000}.{d % 1_000_000_000:09d}s")
    if info.message_count:
        lines.append("Start:".ljust(pad) + _stamp(info.start_ns))
        lines.append("End:".ljust(pad) + _stamp(info.end_ns))
    lines.append("Messages:".ljust(pad) + str(info.message_count))
    raw = raw_semg_topics((t.name, t.type) for t in info.topics)
    flag = flagged_raw_semg(info.custom_data)
    if flag is None:
        semg = ("yes (" + ",".join(raw) + "; not flagged in custom_data)") if raw else \
            "no (not flagged in custom_data)"
    else:
        semg = ("yes (" + ",".join(raw) + ")" if raw else "yes") if flag else "no"
    if raw or flag:
        semg += (f"; remove it before sharing: dmp-impedance bag filter IN OUT "
                 f"--exclude '{RAW_SEMG_PATTERN}'")
    lines.append("Raw sEMG:".ljust(pad) + semg)
    for i, (key, value) in enumerate(sorted(info.custom_data.items())):
        lines.append(("Custom data:" if i == 0 else "").ljust(pad) + f"{key}: {value}")
    prefix = "Topic information: "
    if not info.topics:
        lines.append(prefix)
    width = max((len(t.name) for t in info.topics), default=0)
    twidth = max((len(t.type) for t in info.topics), default=0)
    for i, t in enumerate(info.topics):
        lead = prefix if i == 0 else " " * len(prefix)
        lines.append(f"{lead}Topic: {t.name.ljust(width)} | Type: {t.type.ljust(twidth)} | "
                     f"Count: {t.message_count} | Serialization Format: {t.serialization_format}")
    return "\n".join(lines)


def run_info(args: argparse.Namespace) -> int:
    try:
        info = bag_info(args.path)
    except BagError as exc:
        from dmp_impedance.cli import CliError

        raise CliError(str(exc)) from None
    print(format_info(info))
    return 0


def run_reindex(args: argparse.Namespace) -> int:
    try:
        report = reindex(args.path)
    except BagError as exc:
        from dmp_impedance.cli import CliError

        raise CliError(str(exc)) from None
    for name, count, repaired in report.files:
        state = "repaired (original kept as .truncated)" if repaired else "ok"
        print(f"{name}: {count} messages, {state}")
    print(f"wrote {report.bag_dir / METADATA_FILE} ({report.message_count} messages)")
    return 0


def run_filter(args: argparse.Namespace) -> int:
    from dmp_impedance.bags.filter import filter_bag
    from dmp_impedance.cli import CliError

    if not args.include and not args.exclude:
        raise CliError("nothing to filter: give --exclude PATTERN and/or --include PATTERN")
    out = Path(args.output)
    if not args.overwrite and out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise CliError(f"{out}: already exists (--overwrite replaces a bag there)")
    try:
        report = filter_bag(args.input, out, include=args.include, exclude=args.exclude,
                            overwrite=args.overwrite)
    except BagError as exc:
        raise CliError(str(exc)) from None
    for what in report.unmatched:
        print(f"dmp-impedance bag filter: warning: {what} matches no topic of {report.src}",
              file=sys.stderr)
    removed = ", ".join(f"{t} ({n})" for t, n in report.removed.items()) or "nothing"
    semg = report.custom_data.get("dmp_impedance.contains_raw_semg", "false") == "true"
    print(f"wrote {report.dst}: {report.message_count} messages on {len(report.kept)} topics; "
          f"removed {removed}; raw sEMG: {'yes' if semg else 'no'}")
    return 0


def run(args: argparse.Namespace) -> int:
    return int(args.bag_func(args))


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bag", help="inspect, repair and filter rosbag2 MCAP bags",
                              description="Inspect, repair and filter rosbag2-compatible MCAP "
                              "bags.")
    sub = p.add_subparsers(dest="bag_command", metavar="ACTION", required=True)
    info = sub.add_parser("info", help="summary of a bag (like 'ros2 bag info')",
                          description="Print files, size, storage, duration, start, end, "
                          "message count and per-topic type/count of a bag directory or .mcap.")
    info.add_argument("path", help="bag directory or .mcap file")
    info.set_defaults(bag_func=run_info)
    rx = sub.add_parser("reindex", help="rebuild metadata.yaml, repair crashed files "
                        "(like 'ros2 bag reindex')",
                        description="Rebuild metadata.yaml of a bag directory from its "
                        "<name>_<N>.mcap files; files cut short by a crash are rewritten with "
                        "every finished chunk (the original is kept as <file>.truncated).")
    rx.add_argument("path", help="bag directory")
    rx.set_defaults(bag_func=run_reindex)
    fl = sub.add_parser("filter", help="copy a bag without some topics (e.g. raw sEMG before "
                        "sharing it)",
                        description="Write the bag OUT with the topics of IN that remain after "
                        "--include (keep only matching topics; default all) and then --exclude "
                        "(drop matching topics). Patterns are topic names or shell patterns "
                        f"('{RAW_SEMG_PATTERN}' matches /emg/raw and /emg/raw/info). Kept "
                        "messages are copied byte for byte with their times; metadata.yaml "
                        "is recomputed and its custom_data says whether OUT holds raw sEMG "
                        "and which topics were filtered out.")
    fl.add_argument("input", metavar="IN", help="bag directory or .mcap file")
    fl.add_argument("output", metavar="OUT", help="bag directory to create")
    fl.add_argument("--exclude", action="append", default=[], metavar="PATTERN",
                    help="drop topics matching PATTERN (repeatable)")
    fl.add_argument("--include", action="append", default=[], metavar="PATTERN",
                    help="keep only topics matching PATTERN (repeatable; applied before "
                    "--exclude)")
    fl.add_argument("--overwrite", action="store_true", help="replace an existing bag at OUT")
    fl.set_defaults(bag_func=run_filter)
    p.set_defaults(func=run)
