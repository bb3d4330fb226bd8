"""``metadata.yaml`` (``rosbag2_bagfile_information``, version 9): build, validate, write, load."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import yaml

from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.qos import OfferedQos
from dmp_impedance.bags.rosbag2_yaml import dump_yaml

METADATA_VERSION = 9
METADATA_FILE = "metadata.yaml"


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


def write_metadata_yaml(bag_dir: Path, meta: dict[str, Any]) -> None:
    tmp = bag_dir / (METADATA_FILE + ".tmp")
    tmp.write_text(dump_yaml({"rosbag2_bagfile_information": meta}), encoding="utf-8")
    os.replace(tmp, bag_dir / METADATA_FILE)




def load_metadata(bag_dir: Path) -> dict[str, Any]:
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
