"""``dmp-impedance bag filter`` and the raw-sEMG ``custom_data`` flags of bags.

Judges, as in test_bag.py: the ``rosbags`` Reader + Jazzy type store (strict CDR), the ``mcap``
reader (records, file order, summary) and the package's own reader; plus one short recording
by ``bag_recorder`` over real DDS.
"""
from __future__ import annotations

import shutil
import signal
import subprocess

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.interfaces import QosDurability
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from dmp_impedance import cli
from dmp_impedance.bags.filter import select_topics
from dmp_impedance.bags.metadata import validate_metadata
from dmp_impedance.bags.privacy import (
    FILTERED_OUT_KEY,
    PRIVACY_KEY,
    RAW_SEMG_KEY,
    is_raw_semg,
    semg_custom_data,
)
from dmp_impedance.bags.qos import OfferedQos
from dmp_impedance.bags.reader import bag_info, read_messages
from dmp_impedance.bags.reindex import reindex
from dmp_impedance.bags.writer import BagWriter
from dmp_impedance.testing.processes import executable, load_publisher_command, start_process, stop_process
from dmp_impedance.wire.serialization import encode
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64

TS = get_typestore(Stores.ROS2_JAZZY)
T0 = 1_797_000_000_000_000_000
JS, IMG, DIAG, F64 = ("sensor_msgs/msg/JointState", "sensor_msgs/msg/Image",
                      "diagnostic_msgs/msg/DiagnosticStatus", "std_msgs/msg/Float64")
TOPICS = {"/robot/joint_states": JS, "/emg/raw": IMG, "/emg/raw/info": DIAG,
          "/robot/state": DIAG, "/stiffness/indicator": F64}
RELIABLE = OfferedQos(reliability="reliable")
LATCHED = OfferedQos(reliability="reliable", durability="transient_local")


def _source_messages() -> list[tuple[str, int, int, bytes]]:
    """(topic, log_ns, publish_ns, cdr) in write order; raw sEMG first and last (so filtering
    it changes start and duration), EMG chunks stored after joint states with an earlier
    receive time (stored order != receive-time order), no two equal receive times."""
    rng = np.random.default_rng(7)
    info = DiagnosticStatus(name="emg", values=[KeyValue(key="rate", value="2000")])
    out = [("/emg/raw/info", T0, T0, encode(info))]
    for i in range(300):
        t = T0 + 1_000_000 + i * 1_000_000
        js = JointState(name=[f"j{k}" for k in range(7)], position=[float(i)] * 7,
                        velocity=[0.5] * 7)
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(t, 10**9)
        out.append(("/robot/joint_states", t + 50_000, t, encode(js)))
        if i % 10 == 0:
            img = Image(height=20, width=4, encoding="64FC1", step=32,
                        data=rng.standard_normal((20, 4)).tobytes())
            out.append(("/emg/raw", t + 20_000, t + 1, encode(img)))
            out.append(("/stiffness/indicator", t + 30_000, t + 2, encode(Float64(data=i / 300))))
    st = DiagnosticStatus(name="robot", values=[KeyValue(key="enabled", value="true")])
    out.append(("/robot/state", T0 + 400_000_000, T0 + 400_000_000, encode(st)))
    img = Image(height=20, width=4, encoding="64FC1", step=32, data=bytes(640))
    out.append(("/emg/raw", T0 + 999_000_000, T0 + 999_000_000, encode(img)))
    return out


@pytest.fixture(scope="module")
def src(tmp_path_factory):
    """A bag of the package's BagWriter: 5 topics incl. /emg/raw Image chunks, small chunks."""
    path = tmp_path_factory.mktemp("filter") / "session"
    custom = semg_custom_data(TOPICS.items())
    custom["lab.subject"] = "S01"
    with BagWriter(path, chunk_size=8192, custom_data=custom) as w:
        for topic, type_name in TOPICS.items():
            w.add_topic(topic, type_name, qos_profiles=[
                LATCHED if topic in ("/robot/state", "/emg/raw/info") else RELIABLE])
        for topic, log, pub, data in _source_messages():
            w.write(topic, log, data, pub)
    return path


@pytest.fixture
def bag_cli(monkeypatch):
    monkeypatch.setattr(cli, "SUBCOMMANDS", ("dmp_impedance.commands.bag",))
    return cli.main


def _mcap(path):
    """(summary, [(topic, log, publish, sequence, data)] in stored order, the same in
    receive-time order, embedded rosbag2 metadata) of a bag's only storage file."""
    with open(next(path.glob("*.mcap")), "rb") as f:
        r = make_reader(f)
        summary = r.get_summary()
        stored = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                  for _, c, m in r.iter_messages(log_time_order=False)]
        timed = [(c.topic, m.log_time, m.publish_time, m.sequence, m.data)
                 for _, c, m in r.iter_messages()]
        embedded = [m for m in r.iter_metadata() if m.name == "rosbag2"]
    return summary, stored, timed, embedded


def _rosbags(path):
    with RosbagsReader(path) as r:
        conns = {c.topic: c for c in r.connections}
        msgs = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
        for c, _t, d in r.messages():
            TS.deserialize_cdr(d, c.msgtype)  # strict: a broken copy would fail here
        return r.message_count, conns, msgs


def _meta(path):
    doc = yaml.safe_load((path / "metadata.yaml").read_text())
    assert validate_metadata(doc) == []
    return doc["rosbag2_bagfile_information"]


def _check_copy(src, out, kept):
    """Every kept message of ``src`` is in ``out``, byte-identical, in order; nothing else."""
    s_sum, s_stored, s_timed, _ = _mcap(src)
    o_sum, o_stored, o_timed, embedded = _mcap(out)
    assert sorted(c.topic for c in o_sum.channels.values()) == sorted(kept)
    assert sorted(s.name for s in o_sum.schemas.values()) == sorted({TOPICS[t] for t in kept})
    s_ch = {c.topic: c for c in s_sum.channels.values()}
    for c in o_sum.channels.values():  # QoS, type hash and schema text carried over
        assert c.metadata == s_ch[c.topic].metadata and c.message_encoding == "cdr"
        assert o_sum.schemas[c.schema_id].data == s_sum.schemas[s_ch[c.topic].schema_id].data
    assert o_stored == [m for m in s_stored if m[0] in kept]
    assert o_timed == [m for m in s_timed if m[0] in kept]
    assert s_stored != s_timed  # the source really is stored out of receive-time order
    n, conns, msgs = _rosbags(out)
    _n, _c, s_msgs = _rosbags(src)
    assert n == len(o_stored) and sorted(conns) == sorted(kept)
    assert msgs == [m for m in s_msgs if m[0] in kept]
    assert list(read_messages(out)) == [m for m in read_messages(src) if m.topic in kept]
    m = _meta(out)
    logs = [x[1] for x in o_stored]
    assert m["message_count"] == len(o_stored) == o_sum.statistics.message_count
    assert m["starting_time"]["nanoseconds_since_epoch"] == min(logs)
    assert m["duration"]["nanoseconds"] == max(logs) - min(logs)
    assert m["relative_file_paths"] == [f"{out.name}_0.mcap"]
    s_topics = {t["topic_metadata"]["name"]: t for t in _meta(src)["topics_with_message_count"]}
    for t in m["topics_with_message_count"]:
        name = t["topic_metadata"]["name"]
        assert t["message_count"] == sum(1 for x in o_stored if x[0] == name)
        assert t["topic_metadata"] == s_topics[name]["topic_metadata"]  # QoS list, hash, type
    assert yaml.safe_load(embedded[-1].metadata["serialized_metadata"]) == m
    return m


def test_exclude_raw_semg_all_readers_agree(src, tmp_path, bag_cli, capsys):
    out = tmp_path / "shared"
    assert bag_cli(["bag", "filter", str(src), str(out), "--exclude", "/emg/raw*"]) == 0
    o = capsys.readouterr()
    assert o.err == "" and "removed /emg/raw (31), /emg/raw/info (1); raw sEMG: no" in o.out
    kept = ["/robot/joint_states", "/robot/state", "/stiffness/indicator"]
    m = _check_copy(src, out, kept)
    assert m["duration"]["nanoseconds"] < _meta(src)["duration"]["nanoseconds"]
    cd = m["custom_data"]
    assert cd[RAW_SEMG_KEY] == "false" and cd[FILTERED_OUT_KEY] == "/emg/raw,/emg/raw/info"
    assert "no raw sEMG" in cd[PRIVACY_KEY] and cd["lab.subject"] == "S01"
    assert _meta(src)["custom_data"][RAW_SEMG_KEY] == "true"
    with RosbagsReader(out) as r:
        assert {c.topic: c.ext.offered_qos_profiles[0].durability for c in r.connections}[
            "/robot/state"] == QosDurability.TRANSIENT_LOCAL
    assert bag_cli(["bag", "info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Raw sEMG:          no\n" in text
    assert "dmp_impedance.filtered_out: /emg/raw,/emg/raw/info" in text
    assert bag_cli(["bag", "info", str(src)]) == 0
    assert "Raw sEMG:          yes (/emg/raw); remove it before sharing" in capsys.readouterr().out


def test_include_then_exclude_and_filtering_again(src, tmp_path, bag_cli, capsys):
    out = tmp_path / "emg_and_joints"
    assert bag_cli(["bag", "filter", str(src), str(out), "--include", "/emg/*",
                    "--include", "/robot/joint_states", "--exclude", "/emg/raw/info"]) == 0
    capsys.readouterr()
    m = _check_copy(src, out, ["/robot/joint_states", "/emg/raw"])
    cd = m["custom_data"]
    assert cd[RAW_SEMG_KEY] == "true" and "/emg/raw" in cd[PRIVACY_KEY]
    assert cd[FILTERED_OUT_KEY] == "/emg/raw/info,/robot/state,/stiffness/indicator"
    # a bare .mcap in, a second filter: what was removed before is still listed
    again = tmp_path / "joints"
    assert bag_cli(["bag", "filter", str(out / "emg_and_joints_0.mcap"), str(again),
                    "--exclude", "/emg/raw"]) == 0
    m2 = _check_copy(out, again, ["/robot/joint_states"])
    assert m2["custom_data"][RAW_SEMG_KEY] == "false"
    assert m2["custom_data"][FILTERED_OUT_KEY] == \
        "/emg/raw,/emg/raw/info,/robot/state,/stiffness/indicator"
    assert bag_info(out / "emg_and_joints_0.mcap").custom_data[RAW_SEMG_KEY] == "true"


def test_errors_are_one_line_and_write_nothing(src, tmp_path, bag_cli, capsys):
    def fails(*args: str, text: str) -> None:
        assert bag_cli(["bag", "filter", *args]) == 1
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and "Traceback" not in err and text in err, err

    out = tmp_path / "out"
    fails(str(tmp_path / "nope"), str(out), "--exclude", "/x", text="no such file")
    fails(str(src), str(out), text="nothing to filter")
    fails(str(src), str(src / "inner"), "--exclude", "/x", text="inside the input bag")
    fails(str(src), str(src), "--exclude", "/x", "--overwrite", text="inside the input bag")
    fails(str(src / "session_0.mcap"), str(src), "--exclude", "/x", "--overwrite",
          text="would contain the input bag")
    fails(str(src), str(tmp_path / "no" / "out"), "--exclude", "/x", text="does not exist")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((src / "session_0.mcap").read_bytes()[:5000])
    fails(str(cut), str(out), "--exclude", "/x", text="reindex")
    assert not out.exists()
    assert sorted(p.name for p in src.iterdir()) == ["metadata.yaml", "session_0.mcap"]
    # a pattern that matches nothing: a warning, the bag is still written
    assert bag_cli(["bag", "filter", str(src), str(out), "--exclude", "/nothing*"]) == 0
    o = capsys.readouterr()
    assert o.err.strip() == (f"dmp-impedance bag filter: warning: --exclude '/nothing*' "
                             f"matches no topic of {src}")
    assert _meta(out)["custom_data"][FILTERED_OUT_KEY] == ""
    before = (out / "out_0.mcap").read_bytes()
    fails(str(src), str(out), "--exclude", "/emg/raw*", text="already exists (--overwrite")
    assert (out / "out_0.mcap").read_bytes() == before
    assert bag_cli(["bag", "filter", str(src), str(out), "--exclude", "/emg/raw*",
                    "--overwrite"]) == 0
    assert _meta(out)["custom_data"][RAW_SEMG_KEY] == "false"
    # the installed executable: exit codes and stderr as a user sees them
    run = subprocess.run([executable("dmp-impedance"), "bag", "filter", str(src), str(out),
                          "--exclude", "/emg/raw*"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1 and run.stderr.count("\n") == 1 and "already exists" in run.stderr


def test_reindex_recomputes_the_flag_and_keeps_custom_data(src, tmp_path):
    bag = tmp_path / "session"
    shutil.copytree(src, bag)
    reindex(bag)  # metadata.yaml still there: its other custom_data stays
    assert _meta(bag)["custom_data"]["lab.subject"] == "S01"
    (bag / "metadata.yaml").unlink()  # as after a SIGKILL
    reindex(bag)
    assert _meta(bag)["custom_data"][RAW_SEMG_KEY] == "true"


def test_topic_selection_and_raw_semg_rule():
    names = ["/emg/raw", "/emg/raw/info", "/emg/envelope", "/robot/joint_states"]
    assert select_topics(names, exclude=["/emg/raw*"]) == (
        ["/emg/envelope", "/robot/joint_states"], ["/emg/raw", "/emg/raw/info"], [])
    assert select_topics(names, include=["/emg/*", "/nope"], exclude=["/emg/raw/info"]) == (
        ["/emg/raw", "/emg/envelope"], ["/emg/raw/info", "/robot/joint_states"],
        ["--include '/nope'"])
    assert select_topics(names, include=["/Emg/*"])[0] == []  # case-sensitive, as ROS names
    assert is_raw_semg("/emg/raw", "std_msgs/msg/Float64MultiArray")
    assert is_raw_semg("/robot1/emg/raw", IMG)
    assert is_raw_semg("/emg/raw_left", IMG) and is_raw_semg("/emg/raw_left", "sensor_msgs/Image")
    assert not is_raw_semg("/emg/raw/info", DIAG) and not is_raw_semg("/emg/envelope", IMG)
    assert semg_custom_data([("/emg/envelope", IMG)])[RAW_SEMG_KEY] == "false"


def test_bag_recorder_flags_raw_semg(tmp_path, ros_env):
    """A bag recorded with /emg/raw says so; its filtered copy says it does not."""
    bag = tmp_path / "rec"
    rec = start_process([executable("bag_recorder"), "--ros-args", "-p", f"output:={bag}",
                         "-p", "topics:=[/robot/joint_states, /emg/raw]"], ros_env,
                        tmp_path / "recorder.log")
    pub = start_process(load_publisher_command("--duration", "0.5", "--js-rate", "100",
                                               "--emg-rate", "20"), ros_env, tmp_path / "pub.log")
    try:
        assert pub.wait(60) == 0, (tmp_path / "pub.log").read_text()
    finally:
        stop_process(pub)
        assert stop_process(rec, signal.SIGINT, 20.0) == 0, (tmp_path / "recorder.log").read_text()
    m = _meta(bag)
    assert {t["topic_metadata"]["name"]: t["message_count"]
            for t in m["topics_with_message_count"]} == {"/robot/joint_states": 50, "/emg/raw": 10}
    assert m["custom_data"][RAW_SEMG_KEY] == "true" and "/emg/raw" in m["custom_data"][PRIVACY_KEY]
    _, _, _, embedded = _mcap(bag)
    assert yaml.safe_load(embedded[-1].metadata["serialized_metadata"])["custom_data"] == \
        m["custom_data"]
    out = tmp_path / "shared"
    assert cli.main(["bag", "filter", str(bag), str(out), "--exclude", "/emg/raw*"]) == 0
    assert [x.topic for x in read_messages(out)] == [
        x.topic for x in read_messages(bag) if x.topic != "/emg/raw"]
    assert _meta(out)["custom_data"][RAW_SEMG_KEY] == "false"
