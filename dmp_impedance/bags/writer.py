"""Writing a bag directory (``metadata.yaml`` + ``<name>_0.mcap``) from serialized CDR messages."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Sequence

from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.mcap_writer import COMPRESSIONS, LIBRARY, McapWriter, UnbufferedFile
from dmp_impedance.bags.metadata import METADATA_FILE, FileStats, TopicInfo, metadata_dict, write_metadata_yaml
from dmp_impedance.bags.qos import OfferedQos, as_offered_qos, qos_profiles_yaml
from dmp_impedance.bags.rosbag2_yaml import dump_yaml
from dmp_impedance.wire import msgdefs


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
        if compression not in COMPRESSIONS:
            raise BagError(f"unknown compression '{compression}' (zstd, lz4 or none)")
        if chunk_size < 1:
            raise BagError(f"chunk_size must be positive, got {chunk_size}")
        self.path = prepare_bag_dir(path, overwrite)
        self.file_name = f"{self.path.name}_0.mcap"
        self.file_path = self.path / self.file_name
        self.ros_distro = ros_distro
        self.custom_data = dict(custom_data or {})
        self._stream = UnbufferedFile(self.file_path)
        self._mcap = McapWriter(self._stream, chunk_size=int(chunk_size),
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

    @property
    def topic_types(self) -> dict[str, str]:
        """Topic name -> ``pkg/msg/Type``."""
        return {info.name: info.type for info in self._info.values()}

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
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": dump_yaml(meta)})
            self._mcap.finish()
        finally:
            self._stream.close()
        write_metadata_yaml(self.path, meta)

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
