"""Unit tests of dmp_impedance.bags / wire.msgdefs (no ROS graph; rclpy only as a serializer).

Independent judges: the ``rosbags`` Reader + Jazzy type store and the ``mcap`` Python reader.
"""
from __future__ import annotations

import re
import shutil
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Footer, Message, Metadata, MetadataIndex
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer as McapWriter
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.highlevel import AnyReader
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore

from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.metadata import validate_metadata
from dmp_impedance.bags.qos import INFINITE_NSEC, INFINITE_SEC, OfferedQos
from dmp_impedance.bags.reader import bag_info, read_decoded, read_messages
from dmp_impedance.bags.reindex import reindex
from dmp_impedance.bags.writer import BagWriter
from dmp_impedance.wire.serialization import _rclpy_type_name, decode, encode
from dmp_impedance import cli
from dmp_impedance.wire import msgdefs
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64, Float64MultiArray

TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_797_000_000_000_000_000
JS = "sensor_msgs/msg/JointState"
IMG = "sensor_msgs/msg/Image"
TYPES = [JS, IMG, "diagnostic_msgs/msg/DiagnosticStatus", "geometry_msgs/msg/WrenchStamped",
         "std_msgs/msg/Float64MultiArray", "rcl_interfaces/msg/Log", "std_msgs/msg/Empty",
         "rosgraph_msgs/msg/Clock"]


def _strip(text: str) -> list[str]:
    """Normalized form of a ros2msg text: no comments, no blank lines (as rosbags writes it)."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].rstrip() if not line.startswith("MSG:") else line
        if line.strip():
            line = re.sub(r"\s+", " ", line.strip())
            if not line.startswith("MSG:"):  # rosbags qualifies same-package field types
                line = re.sub(r"^[a-zA-Z0-9_]+/(?:msg/)?", "", line)
            out.append(line)
    return out


def _messages(n: int = 400) -> list[tuple[str, str, int, int, bytes, object]]:
    """(topic, type, log_ns, pub_ns, cdr, rclpy msg): joint states with empty effort, EMG chunks."""
    rng = np.random.default_rng(1)
    out = []
    for i in range(n):
        js = JointState(name=[f"j{k}" for k in range(7)], position=[float(i)] * 7,
                        velocity=[0.5] * 7)  # effort=[]: the padding trap
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(T0 + i * 1_000_000, 10**9)
        out.append(("/robot/joint_states", JS, T0 + i * 1_000_000 + 50_000, T0 + i * 1_000_000,
                    encode(js), js))
        if i % 10 == 0:
            arr = rng.standard_normal((20, 4))
            img = Image(height=20, width=4, encoding="64FC1", step=32, data=arr.tobytes())
            img.header.frame_id = "emg"
            out.append(("/emg/raw", IMG, T0 + i * 1_000_000 + 70_000, T0 + i * 1_000_000 + 1,
                        encode(img), img))
    st = DiagnosticStatus(name="robot", values=[KeyValue(key="enabled", value="true")])
    out.append(("/robot/state", "diagnostic_msgs/msg/DiagnosticStatus", T0 + 10**9,
                T0 + 10**9, encode(st), st))
    return out


def _write(path: Path, msgs, **kw) -> Path:
    reliable = OfferedQos(reliability="reliable")
    latched = OfferedQos(reliability="reliable", durability="transient_local")
    with BagWriter(path, **kw) as w:
        for topic, type_name, *_ in msgs:
            w.add_topic(topic, type_name,
                        qos_profiles=[latched if topic == "/robot/state" else reliable])
        for topic, _t, log, pub, data, _m in msgs:
            w.write(topic, log, data, pub)
    return path


@pytest.fixture(scope="module")
def msgs():
    return _messages()


@pytest.fixture
def demo_bag(tmp_path, msgs) -> Path:
    return _write(tmp_path / "demo", msgs)


# --------------------------------------------------------------------------- schemas
@pytest.mark.parametrize("type_name", TYPES)
def test_schema_is_rosbag2_layout_and_matches_rosbags(type_name):
    enc, text = msgdefs.message_definition(type_name)
    assert enc == "ros2msg"
    root = msgdefs.find_interface_file(type_name)
    assert root is not None and text.startswith(root.read_text())  # root .msg verbatim
    for block in text.split("\n" + "=" * 80 + "\n")[1:]:
        name = block.split("\n", 1)[0]
        assert name.startswith("MSG: ") and "/msg/" not in name
    ref, _ = TS.generate_msgdef(type_name, ros_version=2)
    sep = "=" * 80

    def blocks(t: str) -> dict[str, list[str]]:  # rosbags orders dependencies differently
        parts = [p for p in (_strip(b) for b in t.split(sep)) if p]
        return {("" if i == 0 else b[0]): (b if i == 0 else b[1:]) for i, b in enumerate(parts)}

    assert blocks(text) == blocks(ref)
    assert msgdefs.type_hash(type_name) == TS.hash_rihs01(type_name)


def test_schema_dependency_order_is_depth_first_sorted_once():
    _, text = msgdefs.message_definition("geometry_msgs/msg/WrenchStamped")
    heads = re.findall(r"^MSG: (\S+)$", text, flags=re.M)
    # WrenchStamped -> {geometry_msgs/Wrench, std_msgs/Header} sorted; Wrench -> Vector3;
    # Header -> builtin_interfaces/Time
    assert heads == ["geometry_msgs/Wrench", "geometry_msgs/Vector3", "std_msgs/Header",
                     "builtin_interfaces/Time"]
    assert "\n\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" in text


# --------------------------------------------------------------------------- CDR
def test_encode_trims_rclpy_padding_and_rosbags_accepts():
    js = JointState(name=["a", "b"], position=[1.0, 2.0], velocity=[0.0, 0.0])
    raw = serialize_message(js)
    clean = encode(js)
    assert len(raw) == len(clean) + 4  # trailing junk after the empty effort[]
    assert clean == encode(js) == bytes(TS.serialize_cdr(TS.deserialize_cdr(clean, JS), JS))
    with pytest.raises(Exception):  # noqa: B017 - any error of the strict reader will do
        TS.deserialize_cdr(raw, JS)
    back = TS.deserialize_cdr(clean, JS)
    assert list(back.position) == [1.0, 2.0] and len(back.effort) == 0
    assert deserialize_message(clean, JointState) == js
    full = Float64(data=3.5)
    assert encode(full) == serialize_message(full)
    for m in (Float64MultiArray(), JointState(position=[1.0], velocity=[], effort=[2.0]),
              WrenchStamped(), DiagnosticStatus(), Image(data=b"")):
        data = encode(m)  # every reader accepts it and it decodes to the same message
        ty = _rclpy_type_name(m)
        TS.deserialize_cdr(data, ty)
        assert deserialize_message(data, type(m)) == m
    for mask in range(16):  # every empty/non-empty combination of JointState's sequences
        f = [bool(mask & (1 << k)) for k in range(4)]
        m = JointState(name=["a"] * f[0], position=[1.0] * f[1], velocity=[2.0] * f[2],
                       effort=[3.0] * f[3])
        TS.deserialize_cdr(encode(m), JS)
        assert deserialize_message(encode(m), JointState) == m


# --------------------------------------------------------------------------- writer/readers
def test_bag_layout_and_mcap_records(demo_bag, msgs):
    files = sorted(p.name for p in demo_bag.iterdir())
    assert files == ["demo_0.mcap", "metadata.yaml"]
    with open(demo_bag / "demo_0.mcap", "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        s = r.get_summary()
        assert s.statistics.message_count == len(msgs)
        assert {sc.name for sc in s.schemas.values()} == {t for _, t, *_ in msgs}
        assert all(sc.encoding == "ros2msg" for sc in s.schemas.values())
        for ch in s.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            schema = s.schemas[ch.schema_id]
            assert ch.metadata["topic_type_hash"] == TS.hash_rihs01(schema.name)
            q = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert q[0]["reliability"] == "reliable" and q[0]["history"] == "unknown"
        assert s.chunk_indexes and all(c.compression == "zstd" for c in s.chunk_indexes)
        got = [(ch.topic, m.log_time, m.publish_time, m.data) for _, ch, m in r.iter_messages()]
        meta = [m for m in r.iter_metadata() if m.name == "rosbag2"]
    assert got == [(t, log, pub, data) for t, _, log, pub, data, _ in msgs]
    assert len(meta) == 1
    with open(demo_bag / "demo_0.mcap", "rb") as f:  # linear pass, every CRC checked
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(isinstance(r, Message) for r in records) == len(msgs)
    assert isinstance(records[-1], Footer) and records[-1].summary_crc != 0
    embedded = yaml.safe_load(meta[0].metadata["serialized_metadata"])
    assert validate_metadata({"rosbag2_bagfile_information": embedded}) == []


def test_rosbags_reader_and_typestore_read_every_message(demo_bag, msgs):
    n = 0
    with RosbagsReader(demo_bag) as r:
        assert r.message_count == len(msgs)
        conns = {c.topic: c for c in r.connections}
        assert conns["/robot/state"].ext.offered_qos_profiles[0].durability == \
            QosDurability.TRANSIENT_LOCAL
        for (conn, t, data), (topic, type_name, log, _pub, cdr, orig) in zip(r.messages(), msgs):
            assert (conn.topic, conn.msgtype, t, bytes(data)) == (topic, type_name, log, cdr)
            obj = TS.deserialize_cdr(data, conn.msgtype)
            if type_name == JS:
                assert list(obj.position) == list(orig.position)
            elif type_name == IMG:
                assert np.array_equal(np.frombuffer(obj.data, np.float64),
                                      np.frombuffer(bytes(orig.data), np.float64))
            n += 1
    assert n == len(msgs)
    with AnyReader([demo_bag], default_typestore=TS) as ar:
        assert sum(1 for c, t, d in ar.messages() if ar.deserialize(d, c.msgtype) is not None) \
            == len(msgs)


def test_read_messages_and_decode(demo_bag, msgs):
    got = list(read_messages(demo_bag))
    assert [tuple(m) for m in got] == [(t, ty, log, d) for t, ty, log, _p, d, _ in msgs]
    only = list(read_messages(demo_bag, topics=["/emg/raw"]))
    assert len(only) == sum(1 for m in msgs if m[0] == "/emg/raw")
    topic, ty, _t, data = only[3]
    img = decode(ty, data)
    assert isinstance(img, Image) and (img.height, img.width, img.encoding) == (20, 4, "64FC1")
    assert np.frombuffer(bytes(img.data), np.float64).reshape(20, 4).shape == (20, 4)
    decoded = list(read_decoded(demo_bag / "demo_0.mcap", topics=["/robot/joint_states"]))
    assert [m.position[0] for _, m, _ in decoded] == [float(i) for i in range(len(decoded))]


def test_metadata_yaml_has_what_rosbag2_needs(demo_bag, msgs):
    doc = yaml.safe_load((demo_bag / "metadata.yaml").read_text())
    assert validate_metadata(doc) == []
    m = doc["rosbag2_bagfile_information"]
    assert m["version"] == 9 and m["storage_identifier"] == "mcap"
    assert m["relative_file_paths"] == ["demo_0.mcap"]
    assert re.match(r".+_(\d+)\.mcap$", m["relative_file_paths"][0])  # ros2 bag reindex pattern
    assert m["message_count"] == len(msgs)
    logs = [x[2] for x in msgs]
    assert m["starting_time"]["nanoseconds_since_epoch"] == min(logs)
    assert m["duration"]["nanoseconds"] == max(logs) - min(logs)
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in m["topics_with_message_count"]}
    assert counts == {"/robot/joint_states": 400, "/emg/raw": 40, "/robot/state": 1}
    for t in m["topics_with_message_count"]:
        tm = t["topic_metadata"]
        assert tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"].startswith("RIHS01_")
        assert isinstance(tm["offered_qos_profiles"], list)  # v9: a real list, string enums
        assert tm["offered_qos_profiles"][0]["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert m["files"][0]["message_count"] == len(msgs) and m["ros_distro"] == "jazzy"
    assert "custom_data" in m and "&" not in (demo_bag / "metadata.yaml").read_text()
    # the checker itself catches what rosbag2's decoder rejects
    bad = yaml.safe_load((demo_bag / "metadata.yaml").read_text())
    del bad["rosbag2_bagfile_information"]["files"]
    bad["rosbag2_bagfile_information"]["topics_with_message_count"][0]["topic_metadata"][
        "offered_qos_profiles"] = "- history: 3"
    problems = validate_metadata(bad)
    assert any("files" in p for p in problems) and any("offered_qos" in p for p in problems)


@pytest.mark.parametrize("compression", ["none", "lz4"])
def test_other_compressions_and_small_chunks(tmp_path, msgs, compression):
    path = _write(tmp_path / "c", msgs, compression=compression, chunk_size=4096)
    with open(path / "c_0.mcap", "rb") as f:
        s = make_reader(f).get_summary()
    assert len(s.chunk_indexes) > 3
    assert {c.compression for c in s.chunk_indexes} == {"" if compression == "none" else "lz4"}
    with RosbagsReader(path) as r:
        assert sum(1 for c, _, d in r.messages() if TS.deserialize_cdr(d, c.msgtype)) == len(msgs)


def test_background_writer_thread_gives_the_same_bag(tmp_path, msgs):
    fg = _write(tmp_path / "fg", msgs, chunk_size=4096)
    bg = _write(tmp_path / "bg", msgs, chunk_size=4096, background=True)
    def records(path):
        with open(path, "rb") as f:
            return [r for r in StreamReader(f, validate_crcs=True).records
                    if not isinstance(r, (Footer, Metadata, MetadataIndex))]

    a, b = records(fg / "fg_0.mcap"), records(bg / "bg_0.mcap")
    assert a == b and sum(isinstance(r, Message) for r in b) == len(msgs)


def test_writer_refuses_to_overwrite(tmp_path, msgs):
    path = _write(tmp_path / "b", msgs[:5])
    before = (path / "b_0.mcap").read_bytes()
    with pytest.raises(BagError, match="already exists"):
        BagWriter(path)
    assert (path / "b_0.mcap").read_bytes() == before
    _write(path, msgs[:2], overwrite=True)
    assert len(list(read_messages(path))) == 2
    other = tmp_path / "notabag"
    other.mkdir()
    (other / "precious.txt").write_text("x")
    with pytest.raises(BagError, match="not a bag directory"):
        BagWriter(other, overwrite=True)
    assert (other / "precious.txt").exists()
    with pytest.raises(BagError, match="parent directory"):
        BagWriter(tmp_path / "missing" / "bag")


# --------------------------------------------------------------------------- other writers
def _qos_int_yaml() -> str:
    return ("- history: 3\n  depth: 0\n  reliability: 1\n  durability: 2\n"
            "  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n"
            "  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n"
            "  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n"
            "  avoid_ros_namespace_conventions: false")


def _humble_bag(path: Path, msgs, version: int) -> Path:
    """A bag as rosbag2 Humble (v5) / Iron (v7) / rolling (v8) wrote it: integer QoS enums."""
    path.mkdir()
    name = f"{path.name}_0.mcap"
    with open(path / name, "wb") as f:
        w = McapWriter(f, compression=CompressionType.NONE)
        w.start(profile="ros2", library="libmcap 0.8.0")
        sids, cids, counts = {}, {}, {}
        for topic, type_name, *_ in msgs:
            if type_name not in sids:
                sids[type_name] = w.register_schema(type_name, "ros2msg",
                                                    msgdefs.message_definition(type_name)[1].encode())
            if topic not in cids:
                md = {"offered_qos_profiles": _qos_int_yaml()}
                if version >= 7:
                    md["topic_type_hash"] = TS.hash_rihs01(type_name)
                cids[topic] = w.register_channel(topic, "cdr", sids[type_name], md)
                counts[topic] = (type_name, 0)
        for topic, type_name, log, _pub, data, _ in msgs:
            w.add_message(cids[topic], log_time=log, publish_time=log, data=data)
            counts[topic] = (type_name, counts[topic][1] + 1)
        w.add_metadata("rosbag2", {"ROS_DISTRO": "humble"})
        w.finish()
    logs = [m[2] for m in msgs]
    topics = []
    for topic, (type_name, n) in counts.items():
        tm = {"name": topic, "type": type_name, "serialization_format": "cdr",
              "offered_qos_profiles": _qos_int_yaml()}
        if version >= 7:
            tm["type_description_hash"] = TS.hash_rihs01(type_name)
        topics.append({"topic_metadata": tm, "message_count": n})
    meta = {"version": version, "storage_identifier": "mcap",
            "duration": {"nanoseconds": max(logs) - min(logs)},
            "starting_time": {"nanoseconds_since_epoch": min(logs)},
            "message_count": len(msgs), "topics_with_message_count": topics,
            "compression_format": "", "compression_mode": "", "relative_file_paths": [name],
            "files": [{"path": name, "starting_time": {"nanoseconds_since_epoch": min(logs)},
                       "duration": {"nanoseconds": max(logs) - min(logs)},
                       "message_count": len(msgs)}], "custom_data": None}
    if version >= 8:
        meta["ros_distro"] = "rolling"
    (path / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": meta},
                                                       sort_keys=False))
    return path


@pytest.mark.parametrize("version", [5, 6, 7, 8])
def test_reads_older_rosbag2_bags(tmp_path, msgs, version):
    path = _humble_bag(tmp_path / f"old{version}", msgs, version)
    assert validate_metadata(yaml.safe_load((path / "metadata.yaml").read_text())) == []
    got = list(read_messages(path))
    assert [m.data for m in got] == [m[4] for m in msgs]
    info = bag_info(path)
    assert info.metadata_version == version and info.message_count == len(msgs)
    q = info.topic("/robot/joint_states").offered_qos_profiles[0]
    assert (q.history, q.reliability, q.durability) == ("unknown", "reliable", "volatile")
    assert q.deadline == (INFINITE_SEC, INFINITE_NSEC)  # Foxy-style infinity mapped


def test_reads_rosbags_written_bags_v8_and_v9(tmp_path, msgs):
    qos = Qos(QosHistory.KEEP_LAST, 10, QosReliability.RELIABLE, QosDurability.VOLATILE,
              QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False)
    for version in (8, 9):
        path = tmp_path / f"rb{version}"
        with RosbagsWriter(path, version=version, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {}
            for topic, type_name, log, _p, data, _ in msgs:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, type_name, typestore=TS,
                                                    offered_qos_profiles=[qos])
                w.write(conns[topic], log, data)
        assert [m.data for m in read_messages(path)] == [m[4] for m in msgs]
        info = bag_info(path)
        assert info.metadata_version == version
        assert info.topic("/emg/raw").offered_qos_profiles[0].history == "keep_last"
        assert [m.data for m in read_messages(info.files[0])] == [m[4] for m in msgs]  # bare


def test_reads_file_compressed_bag(tmp_path, msgs):
    """rosbag2 --compression-mode file: <name>_0.mcap.zstd listed in metadata.yaml."""
    import zstandard

    path = _humble_bag(tmp_path / "fz", msgs, 5)
    raw = (path / "fz_0.mcap").read_bytes()
    (path / "fz_0.mcap.zstd").write_bytes(zstandard.ZstdCompressor().compress(raw))
    (path / "fz_0.mcap").unlink()
    meta = yaml.safe_load((path / "metadata.yaml").read_text())
    m = meta["rosbag2_bagfile_information"]
    m["relative_file_paths"] = ["fz_0.mcap.zstd"]
    m["compression_format"], m["compression_mode"] = "zstd", "FILE"
    (path / "metadata.yaml").write_text(yaml.safe_dump(meta))
    assert [x.data for x in read_messages(path)] == [x[4] for x in msgs]
    assert bag_info(path).message_count == len(msgs)


def test_bare_mcap_and_directory_without_metadata(demo_bag, msgs, tmp_path):
    bare = tmp_path / "bare.mcap"
    shutil.copy(demo_bag / "demo_0.mcap", bare)
    assert len(list(read_messages(bare))) == len(msgs)
    info = bag_info(bare)
    assert info.metadata_version is None and info.message_count == len(msgs)
    (demo_bag / "metadata.yaml").unlink()
    assert len(list(read_messages(demo_bag))) == len(msgs)


def test_split_bag_is_merged_in_time_order(tmp_path, msgs):
    a = _write(tmp_path / "a", msgs[0::2])
    b = _write(tmp_path / "b", msgs[1::2])
    split = tmp_path / "split"
    split.mkdir()
    shutil.copy(a / "a_0.mcap", split / "split_0.mcap")
    shutil.copy(b / "b_0.mcap", split / "split_1.mcap")
    assert [m.data for m in read_messages(split)] == [m[4] for m in msgs]
    report = reindex(split)
    assert report.message_count == len(msgs) and not any(r for _, _, r in report.files)
    assert bag_info(split).metadata_version == 9
    assert validate_metadata(yaml.safe_load((split / "metadata.yaml").read_text())) == []


# --------------------------------------------------------------------------- errors
def test_unreadable_paths_and_formats_name_the_file(tmp_path, demo_bag):
    cases = {}
    cases["missing"] = (tmp_path / "nope", "no such file")
    (tmp_path / "empty.mcap").write_bytes(b"")
    cases["empty"] = (tmp_path / "empty.mcap", "empty file")
    (tmp_path / "text.mcap").write_text("hello world, not a bag\n")
    cases["text"] = (tmp_path / "text.mcap", "unknown format")
    db = tmp_path / "x.db3"
    sqlite3.connect(db).execute("create table t (x int)").connection.commit()
    cases["sqlite"] = (db, "SQLite3")
    (tmp_path / "ros1.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(100))
    cases["ros1"] = (tmp_path / "ros1.bag", "ROS 1")
    (tmp_path / "emptydir").mkdir()
    cases["dir"] = (tmp_path / "emptydir", "not a bag")
    broken = tmp_path / "broken"
    shutil.copytree(demo_bag, broken)
    (broken / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    cases["yaml"] = (broken, "invalid YAML")
    sq = tmp_path / "sq"
    shutil.copytree(demo_bag, sq)
    (sq / "metadata.yaml").write_text((sq / "metadata.yaml").read_text().replace(
        "storage_identifier: mcap", "storage_identifier: sqlite3"))
    cases["storage"] = (sq, "storage 'sqlite3'")
    gone = tmp_path / "gone"
    shutil.copytree(demo_bag, gone)
    (gone / "demo_0.mcap").unlink()
    shutil.copy(demo_bag / "demo_0.mcap", gone / "other.mcap")
    cases["listed"] = (gone, "listed in metadata.yaml but missing")
    for key, (path, needle) in cases.items():
        for fn in (lambda p: list(read_messages(p)), bag_info):
            with pytest.raises(BagError) as exc:
                fn(path)
            text = str(exc.value)
            assert needle in text, (key, text)
            assert path.name in text, (key, text)
            assert "\n" not in text


def test_truncated_and_corrupt_files(tmp_path, msgs):
    path = _write(tmp_path / "t", msgs, chunk_size=4096)
    data = (path / "t_0.mcap").read_bytes()
    cut = tmp_path / "cut"
    shutil.copytree(path, cut)
    (cut / "t_0.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(BagError, match=r"t_0\.mcap: truncated.*bag reindex"):
        list(read_messages(cut))
    with pytest.raises(BagError, match="truncated"):
        bag_info(cut)
    bad = tmp_path / "bad"
    shutil.copytree(path, bad)
    raw = bytearray(data)
    with open(path / "t_0.mcap", "rb") as f:
        first_chunk = make_reader(f).get_summary().chunk_indexes[1]
    mid = first_chunk.chunk_start_offset + first_chunk.chunk_length // 2
    raw[mid: mid + 64] = bytes(64)
    (bad / "t_0.mcap").write_bytes(bytes(raw))
    with pytest.raises(BagError, match=r"t_0\.mcap: corrupt"):
        list(read_messages(bad))


def test_reindex_recovers_every_finished_chunk(tmp_path, msgs):
    """A copy cut at an arbitrary byte (what SIGKILL + page cache leaves) is salvaged."""
    path = _write(tmp_path / "k", msgs, chunk_size=8192)
    with open(path / "k_0.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    data = (path / "k_0.mcap").read_bytes()
    target = chunks[3]
    cut_at = target.chunk_start_offset + target.chunk_length + target.message_index_length + 17
    (path / "metadata.yaml").unlink()
    (path / "k_0.mcap").write_bytes(data[:cut_at])
    report = reindex(path)
    assert report.files == [("k_0.mcap", report.message_count, True)]
    with open(tmp_path / "k" / "k_0.mcap.truncated", "rb") as f:
        assert f.read() == data[:cut_at]
    got = list(read_messages(path))
    # the messages of the chunks finished before the cut, in order, nothing else
    with open(tmp_path / "k" / "k_0.mcap", "rb") as f:
        n_expected = make_reader(f).get_summary().statistics.message_count
    assert len(got) == n_expected == report.message_count
    assert [m.data for m in got] == [m[4] for m in msgs[: len(got)]]
    assert sum(c.message_index_offsets != {} for c in chunks[:4]) == 4
    assert 4 <= len(got) < len(msgs)
    with RosbagsReader(path) as r:  # the repaired bag is a normal bag
        assert sum(1 for c, _, d in r.messages() if TS.deserialize_cdr(d, c.msgtype)) == len(got)


# --------------------------------------------------------------------------- CLI
@pytest.fixture
def bag_cli(monkeypatch):
    monkeypatch.setattr(cli, "SUBCOMMANDS", ("dmp_impedance.commands.bag",))
    return cli.main


def test_cli_bag_info(bag_cli, demo_bag, msgs, capsys):
    assert bag_cli(["bag", "info", str(demo_bag)]) == 0
    out = capsys.readouterr().out
    assert "Files:             demo_0.mcap" in out
    assert "Storage id:        mcap" in out
    assert f"Messages:          {len(msgs)}" in out
    assert re.search(r"Duration:\s+0\.999950000s", out)
    assert re.search(r"Topic: /robot/joint_states\s+\| Type: sensor_msgs/msg/JointState\s+\| "
                     r"Count: 400 \| Serialization Format: cdr", out)
    for key in ("Bag size:", "Start:", "End:", "ROS Distro:"):
        assert key in out


def test_cli_bag_errors_are_one_line(bag_cli, tmp_path, capsys):
    (tmp_path / "junk.mcap").write_bytes(b"garbage" * 10)
    for args in (["bag", "info", str(tmp_path / "nope")], ["bag", "info", str(tmp_path / "junk.mcap")],
                 ["bag", "reindex", str(tmp_path / "nope")]):
        assert bag_cli(args) == 1
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "Traceback" not in err and "error:" in err


def test_dmp_impedance_executable_bag_info(demo_bag, tmp_path):
    import subprocess

    from conftest import executable

    ok = subprocess.run([executable("dmp-impedance"), "bag", "info", str(demo_bag)],
                        capture_output=True, text=True, timeout=60)
    assert ok.returncode == 0 and "Messages:          441" in ok.stdout, ok.stderr


def test_cli_bag_reindex(bag_cli, demo_bag, capsys):
    (demo_bag / "metadata.yaml").unlink()
    assert bag_cli(["bag", "reindex", str(demo_bag)]) == 0
    assert "demo_0.mcap: 441 messages, ok" in capsys.readouterr().out
    assert bag_info(demo_bag).metadata_version == 9
