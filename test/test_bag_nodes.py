"""Integration tests of bag_recorder / bag_player over real DDS (separate processes, no mocks).

Judges: ``rosbags`` (Reader + Jazzy type store), the ``mcap`` reader, rclpy deserialization.
No wall-clock thresholds: counts, orderings, byte equality and bounds only.
"""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore

from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.metadata import validate_metadata
from dmp_impedance.bags.qos import OfferedQos
from dmp_impedance.bags.reader import bag_info, read_messages
from dmp_impedance.bags.reindex import reindex
from dmp_impedance.bags.writer import BagWriter
from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, load_publisher_command, start_process, stop_process
from dmp_impedance.testing.ros_env import isolated_env
from dmp_impedance.wire.serialization import decode

TS = get_typestore(Stores.ROS2_JAZZY)
JS_TOPIC = "/robot/joint_states"
EMG_TOPIC = "/emg/raw"


class Procs:
    """Child processes of one test; all are stopped (SIGINT, then SIGKILL) at teardown."""

    def __init__(self, tmp: Path, env: dict[str, str]) -> None:
        self.tmp, self.env, self.items = tmp, env, []

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        p = start_process(args, self.env, self.tmp / f"{name}.log")
        p.log = self.tmp / f"{name}.log"  # type: ignore[attr-defined]
        self.items.append(p)
        return p

    def recorder(self, output: Path, *params: str, name: str = "recorder") -> subprocess.Popen:
        args = [executable("bag_recorder"), "--ros-args", "-p", f"output:={output}"]
        for p in params:
            args += ["-p", p]
        return self.start(name, args)

    def publisher(self, *args: str, name: str = "publisher") -> subprocess.Popen:
        """The load publisher (:func:`dmp_impedance.testing.processes.publish_load`)."""
        return self.start(name, load_publisher_command(*args))

    def cleanup(self) -> None:
        for p in self.items:
            if p.poll() is None:
                stop(p, signal.SIGINT, 10.0)


def stop(p: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 20.0) -> int:
    """Send ``sig``; SIGKILL if still running after ``timeout``; return the exit code."""
    return stop_process(p, sig, timeout)


def wait_exit(p: subprocess.Popen, timeout: float) -> int:
    try:
        return p.wait(timeout)
    except subprocess.TimeoutExpired:
        stop(p, signal.SIGKILL)
        pytest.fail(f"{p.args[0]} did not finish; log:\n{p.log.read_text()[-3000:]}")


def publisher_result(p: subprocess.Popen, timeout: float = 60.0) -> dict:
    wait_exit(p, timeout)
    lines = [line for line in p.log.read_text().splitlines() if line.startswith("{")]
    assert lines, p.log.read_text()
    return json.loads(lines[-1])


def wait_for_line(p: subprocess.Popen, text: str, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if text in p.log.read_text():
            return
        if p.poll() is not None:
            break
        time.sleep(0.05)
    pytest.fail(f"no '{text}' from {p.args}; log:\n{p.log.read_text()[-3000:]}")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The recording of :func:`recorded`, started (on its own domain) when the module's first test
    with processes starts: its 10 s run beside the other tests, whose results do not depend on it
    (their own domains), and the tests that judge it last in the module."""
    tmp = tmp_path_factory.mktemp("recorded")
    ps = Procs(tmp, isolated_env())
    # test_max_duration_shuts_down_and_finalizes's recorder (a fixed 1.5 s, idle: /rosout of a
    # domain of its own), started now beside the others and judged by its test
    timed = Procs(tmp, isolated_env())
    # and test_sigkill_then_reindex_recovers_up_to_last_chunk's run (KilledRecording)
    killed = Procs(tmp, isolated_env())
    run: KilledRecording | None = None
    try:
        rec = ps.recorder(tmp / "demo", f"topics:=[{JS_TOPIC}, {EMG_TOPIC}]")
        pub = ps.publisher("--duration", "10")
        timed_rec = timed.recorder(tmp / "timed", "max_duration:=1.5", "topics:=[/rosout]", name="timed")
        run = KilledRecording(killed, tmp / "killed", after=pub)
        yield {"bag": tmp / "demo", "rec": rec, "pub": pub, "procs": ps, "timed": (tmp / "timed", timed_rec),
               "killed": run}
    finally:
        if run is not None:
            run.thread.join(60.0)   # (its processes started before they are stopped)
        ps.cleanup()
        timed.cleanup()
        killed.cleanup()


class KilledRecording:
    """test_sigkill_then_reindex_recovers_up_to_last_chunk's run (on a domain of its own), started
    by a thread of its own once the module's recording publishes (``after``: its start-up not
    beside theirs): a recorder SIGKILLed 2 s into a 4 s publication (the same times from the
    publisher's start as in the test itself)."""

    def __init__(self, ps: Procs, out: Path, after: subprocess.Popen) -> None:
        import threading

        self.ps, self.out, self.after = ps, out, after
        self.pub: subprocess.Popen | None = None
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._kill, daemon=True)
        self.thread.start()

    def _kill(self) -> None:
        try:
            wait_for_line(self.after, "publishing")
            rec = self.ps.recorder(self.out, f"topics:=[{JS_TOPIC}]", "flush_period:=0.25", name="killed_recorder")
            self.pub = self.ps.publisher("--duration", "4", "--emg-rate", "0", "--ack-timeout", "1",
                                         name="killed_publisher")
            wait_for_line(self.pub, "publishing")
            time.sleep(2.0)
            stop(rec, signal.SIGKILL)
        except BaseException as exc:  # noqa: BLE001 - pytest.fail too; re-raised by result()
            self.error = exc

    def result(self) -> dict:
        """The publisher's result, once the recorder was killed."""
        self.thread.join(60.0)
        assert not self.thread.is_alive(), "the recorder was never killed"
        if self.error is not None:
            raise self.error
        assert self.pub is not None
        return publisher_result(self.pub)


@pytest.fixture
def procs(tmp_path, ros_env, recording):
    ps = Procs(tmp_path, ros_env)
    try:
        yield ps
    finally:
        ps.cleanup()


@pytest.fixture(scope="module")
def recorded(recording):
    """10 s of 1 kHz JointState + 100 Hz EMG chunks recorded by bag_recorder, stopped by SIGINT."""
    rec = recording["rec"]
    result = publisher_result(recording["pub"], 90.0)
    rc = stop(rec, signal.SIGINT)
    return {"bag": recording["bag"], "result": result, "rc": rc, "log": rec.log.read_text(),
            "procs": recording["procs"]}


# --------------------------------------------------------------------------- recording
def test_sigterm_finalizes(procs, tmp_path):
    rec = procs.recorder(tmp_path / "term", f"topics:=[{JS_TOPIC}]")
    res = publisher_result(procs.publisher("--duration", "1", "--js-rate", "500",
                                           "--emg-rate", "0"))
    assert res["acked"]
    assert stop(rec, signal.SIGTERM) == 0, rec.log.read_text()
    assert (tmp_path / "term" / "metadata.yaml").exists()
    assert bag_info(tmp_path / "term").topic(JS_TOPIC).message_count == res["counts"]["js"] == 500


def test_max_duration_shuts_down_and_finalizes(recording):
    out, rec = recording["timed"]   # started with the module's recording
    assert wait_exit(rec, 30.0) == 0, rec.log.read_text()
    info = bag_info(out)
    assert info.metadata_version == 9
    assert [t.name for t in info.topics] in ([], ["/rosout"])


def test_recorder_refuses_to_overwrite(procs, tmp_path):
    out = tmp_path / "exists"
    with BagWriter(out) as w:
        w.add_topic("/x", "std_msgs/msg/Float64")
        w.write("/x", 1, bytes([0, 1, 0, 0]) + bytes(8))
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    rec = procs.recorder(out)
    assert wait_exit(rec, 30.0) == 2
    err = rec.log.read_text().strip()
    assert "already exists" in err and str(out) in err and "Traceback" not in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


# --------------------------------------------------------------------------- playing
def _small_bag(path: Path, t0: int = 1_797_000_000_000_000_000) -> Path:
    """/a and /c std_msgs/Float64 (data = i) every 10 ms for 1 s from ``t0`` [ns], without ROS."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import Float64

    with BagWriter(path) as w:
        for topic in ("/a", "/c"):
            w.add_topic(topic, "std_msgs/msg/Float64",
                        qos_profiles=[OfferedQos(reliability="reliable")])
        for i in range(100):
            for topic in ("/a", "/c"):
                w.write(topic, t0 + i * 10_000_000, serialize_message(Float64(data=float(i))))
    return path


@pytest.fixture
def listener(ros_env):
    """The shared probe node collecting /b, /a, /c values and /clock stamps."""
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import Float64

    with ProbeNode("bag_test_listener") as probe:
        got = {t: probe.record(Float64, t, 1000, lambda m: m.data) for t in ("/a", "/b", "/c")}
        got["/clock"] = probe.record(Clock, "/clock", 1000, lambda m: m.clock.sec * 1_000_000_000 + m.clock.nanosec)

        def spin_until(cond, timeout: float) -> None:
            probe.spin_until(cond, timeout)
            probe.spin(0.2)  # drain what is queued

        yield got, spin_until


def test_player_remap_offset_selection_and_clock(procs, tmp_path, listener):
    got, spin_until = listener
    bag = _small_bag(tmp_path / "small")
    player = procs.start("player", [
        executable("bag_player"), "--ros-args", "-p", f"bag:={bag}", "-p", "topics:=[/a]",
        "-p", "remap:=/a:=/b", "-p", "start_offset:=0.5", "-p", "clock:=100.0",
        "-p", "rate:=2.0", "-p", "wait_for_subscribers:=1"])
    # (the player exits once the probe's reader acknowledged every message; the probe may still
    # have to take them from its queue: a busy machine's 0.2 s drain may not be enough)
    spin_until(lambda: player.poll() is not None and len(got["/b"]) >= 50, 30.0)
    assert player.wait(10) == 0, player.log.read_text()
    assert got["/b"] == [float(i) for i in range(50, 100)]  # offset 0.5 s of the 1 s bag
    assert got["/a"] == [] and got["/c"] == []  # remapped away / not selected
    clock = got["/clock"]
    t0 = 1_797_000_000_000_000_000
    assert len(clock) >= 1 and clock == sorted(clock)
    assert t0 + 500_000_000 <= clock[0] and clock[-1] <= t0 + 990_000_000 + 200_000_000


def test_recorder_with_use_sim_time_follows_the_player_clock(procs, tmp_path):
    t0 = 1_600_000_000_000_000_000  # 2020: far from the wall clock
    bag = _small_bag(tmp_path / "small", t0)
    out = tmp_path / "sim"
    rec = procs.recorder(out, "topics:=[/a]", "use_sim_time:=true")
    player = procs.start("player", [
        executable("bag_player"), "--ros-args", "-p", f"bag:={bag}", "-p", "topics:=[/a]",
        "-p", "clock:=100.0", "-p", "wait_for_subscribers:=1", "-p", "delay:=0.5"])
    assert wait_exit(player, 30.0) == 0, player.log.read_text()
    assert stop(rec, signal.SIGINT) == 0, rec.log.read_text()
    logs = [m.log_time_ns for m in read_messages(out)]
    assert len(logs) == 100
    assert t0 - 1_000_000_000 <= logs[0] and logs[-1] <= t0 + 2_000_000_000  # bag time


def test_player_loop_until_sigint(procs, tmp_path, listener):
    got, spin_until = listener
    bag = _small_bag(tmp_path / "small")
    player = procs.start("player", [
        executable("bag_player"), "--ros-args", "-p", f"bag:={bag}", "-p", "loop:=true",
        "-p", "rate:=10.0", "-p", "topics:=[/c]", "-p", "wait_for_subscribers:=1"])
    spin_until(lambda: len(got["/c"]) >= 250, 30.0)
    assert stop(player, signal.SIGINT) == 0, player.log.read_text()
    c = got["/c"]
    assert len(c) >= 250 and c[:200] == [float(i % 100) for i in range(200)]
    assert got["/a"] == []


def test_player_rejects_bad_bags(procs, tmp_path):
    (tmp_path / "junk.mcap").write_text("not a bag")
    cases = [(tmp_path / "nope", "no such file"), (tmp_path / "junk.mcap", "unknown format")]
    players = [procs.start(f"p{i}", [executable("bag_player"), "--ros-args", "-p", f"bag:={path}"])
               for i, (path, _) in enumerate(cases)]
    for p, (path, needle) in zip(players, cases):
        assert wait_exit(p, 30.0) == 2
        err = p.log.read_text().strip()
        assert needle in err and str(path) in err and "Traceback" not in err
        assert err.count("\n") == 0


def test_config_files_load(procs, tmp_path, listener):
    from dmp_impedance.resources import config_path

    got, spin_until = listener
    # the recorder (a fixed 1 s) and the player together, the recorder on a domain of its own (it
    # records every topic: the player, which waits for one subscriber, must find the listener)
    rec_procs = Procs(tmp_path, isolated_env())
    try:
        rec = rec_procs.start("rec_cfg", [executable("bag_recorder"), "--ros-args", "--params-file",
                                          str(config_path("bag_recorder.yaml")), "-p",
                                          f"output:={tmp_path / 'cfg'}", "-p", "max_duration:=1.0"])
        bag = _small_bag(tmp_path / "small")
        player = procs.start("player_cfg", [
            executable("bag_player"), "--ros-args", "--params-file", str(config_path("bag_player.yaml")),
            "-p", f"bag:={bag}", "-p", "rate:=5.0", "-p", "wait_for_subscribers:=1"])
        spin_until(lambda: player.poll() is not None and len(got["/a"]) >= 100 and len(got["/c"]) >= 100, 30.0)
        assert player.wait(10) == 0, player.log.read_text()
        assert got["/a"] == got["/c"] == [float(i) for i in range(100)]
        assert wait_exit(rec, 30.0) == 0, rec.log.read_text()
        assert bag_info(tmp_path / "cfg").metadata_version == 9
    finally:
        rec_procs.cleanup()


def test_reading_needs_no_rclpy(tmp_path):
    bag = _small_bag(tmp_path / "small")
    code = ("import sys; from dmp_impedance.bags.reader import bag_info, read_messages; "
            f"n = sum(1 for _ in read_messages({str(bag)!r})); "
            "info = bag_info(" + repr(str(bag)) + "); "
            "print(n, info.message_count, 'rclpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["200", "200", "False"], out.stderr


def test_sigkill_then_reindex_recovers_up_to_last_chunk(recording):
    killed = recording["killed"]   # started with the module's recording (late in the module: it has run meanwhile)
    out = killed.out
    res = killed.result()
    assert not (out / "metadata.yaml").exists()
    with pytest.raises(BagError, match="reindex"):
        list(read_messages(out))
    report = reindex(out)
    assert report.files[0][2] is True  # repaired
    got = [decode(t, d).position[0] for _, t, _, d in read_messages(out)]
    assert 0 < len(got) < res["counts"]["js"]
    assert got == [float(i) for i in range(len(got))]  # a clean prefix: nothing lost inside
    with RosbagsReader(out) as r:
        assert sum(1 for c, _, d in r.messages() if TS.deserialize_cdr(d, c.msgtype)) == len(got)


# --------------------------------------------------------------------------- the 10 s recording
# (last: it has run beside the tests above, see `recording`)
def test_zero_loss_1khz_joint_states_and_emg_chunks(recorded):
    res = recorded["result"]
    assert res["acked"] and res["counts"] == {"js": 10000, "emg": 1000}
    assert recorded["rc"] == 0, recorded["log"]  # SIGINT finalizes cleanly
    bag = recorded["bag"]
    counts = {}
    positions, emg_means = [], []
    for topic, type_name, _log_ns, data in read_messages(bag):
        counts[topic] = counts.get(topic, 0) + 1
        msg = decode(type_name, data)
        if topic == JS_TOPIC:
            positions.append(msg.position[0])
        else:
            arr = np.frombuffer(bytes(msg.data), np.float64).reshape(msg.height, msg.width)
            assert arr.shape == (20, 4) and msg.encoding == "64FC1"
            emg_means.append(arr.mean())
    assert counts == {JS_TOPIC: 10000, EMG_TOPIC: 1000}
    assert positions == [float(i) for i in range(10000)]  # no loss, no duplicate, in order
    assert np.all(np.abs(np.array(emg_means) - np.arange(1000)) < 1.0)


def test_recorded_bag_is_read_by_rosbags_and_mcap(recorded):
    bag = recorded["bag"]
    assert sorted(p.name for p in bag.iterdir()) == ["demo_0.mcap", "metadata.yaml"]
    n = 0
    with RosbagsReader(bag) as r:
        assert r.message_count == 11000
        for conn in r.connections:
            assert conn.ext.serialization_format == "cdr"
            q = conn.ext.offered_qos_profiles[0]
            assert q.reliability.name == "RELIABLE" and q.durability.name == "VOLATILE"
        for conn, _t, data in r.messages():
            TS.deserialize_cdr(data, conn.msgtype)  # strict: rejects junk padding
            n += 1
    assert n == 11000
    with open(bag / "demo_0.mcap", "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert schema.encoding == "ros2msg" and ch.message_encoding == "cdr"
            assert ch.metadata["topic_type_hash"] == TS.hash_rihs01(schema.name)
            assert yaml.safe_load(ch.metadata["offered_qos_profiles"])[0]["reliability"] == "reliable"
        m = 0
        for _schema, _ch, msg in reader.iter_messages():
            assert msg.publish_time <= msg.log_time  # source time, then receive time
            m += 1
    assert m == 11000
    doc = yaml.safe_load((bag / "metadata.yaml").read_text())
    assert validate_metadata(doc) == []
    info = doc["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["message_count"] == 11000
    assert info["relative_file_paths"] == ["demo_0.mcap"]
    assert info["custom_data"]["dmp_impedance.contains_raw_semg"] == "true"  # /emg/raw recorded


def test_play_then_record_again_gives_identical_payloads(recorded, procs, tmp_path):
    again = tmp_path / "again"
    rec = procs.recorder(again, f"topics:=[{JS_TOPIC}, {EMG_TOPIC}]", name="recorder2")
    player = procs.start("player", [executable("bag_player"), "--ros-args",
                                    "-p", f"bag:={recorded['bag']}", "-p", "rate:=4.0",
                                    "-p", "wait_for_subscribers:=1",
                                    # keep-last: with the default 1000 a recorder that a busy machine
                                    # stalls for > 0.25 s (4000 messages/s) loses the oldest unacknowledged
                                    # sample (seen once: 9999 of 10000); deeper than the bag's 10000
                                    # joint states, the replay is lossless whatever the stall
                                    "-p", "qos_depth:=20000"])
    assert wait_exit(player, 60.0) == 0, player.log.read_text()
    assert stop(rec, signal.SIGINT) == 0, rec.log.read_text()
    first = list(read_messages(recorded["bag"]))
    second = list(read_messages(again))
    for topic in (JS_TOPIC, EMG_TOPIC):
        a = [m.data for m in first if m.topic == topic]
        b = [m.data for m in second if m.topic == topic]
        assert len(a) == len(b) and a == b, topic
    info = bag_info(again)
    assert {t.name: t.type for t in info.topics} == {
        JS_TOPIC: "sensor_msgs/msg/JointState", EMG_TOPIC: "sensor_msgs/msg/Image"}
