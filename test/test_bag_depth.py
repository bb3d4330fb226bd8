"""bag_recorder's history depth is real: the DDS profiles lift Fast DDS's 5000-sample cap, and a
recorder stalled while more than 5000 samples arrive loses none (issue 18, item 3).

No wall-clock thresholds: counts and limits only.
"""
from __future__ import annotations

import json
import signal
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from dmp_impedance.bags.reader import bag_info
from dmp_impedance.nodes.bag_recorder import BagRecorder
from dmp_impedance.testing.processes import executable, load_publisher_command, start_process, stop_process

ROOT = Path(__file__).resolve().parent.parent
PROFILES = sorted((ROOT / "config" / "dds").glob("*.xml"))
NS = "{http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles}"
FAST_DDS_DEFAULT_MAX_SAMPLES = 5000


def _qos_depth_param() -> tuple[int, int]:
    p = next(p for p in BagRecorder.PARAMS if p.name == "qos_depth")
    return int(p.default), int(p.max)


@pytest.mark.parametrize("profile", PROFILES, ids=lambda p: p.name)
def test_default_histories_hold_the_recorders_largest_depth(profile):
    default, largest = _qos_depth_param()
    assert default > FAST_DDS_DEFAULT_MAX_SAMPLES   # the cap would bite without the profile
    root = ET.parse(profile).getroot()
    for kind in ("data_writer", "data_reader"):
        ep = next(e for e in root.iter(NS + kind) if e.get("is_default_profile") == "true")
        limits = ep.find(f"{NS}topic/{NS}resourceLimitsQos")
        assert limits is not None, f"{profile.name} {kind}: no resourceLimitsQos"
        assert int(limits.findtext(NS + "max_samples")) >= largest
        assert int(limits.findtext(NS + "max_samples_per_instance")) >= largest


def test_recorder_stalled_through_20000_samples_loses_none(tmp_path, ros_env):
    """The recorder is stopped (SIGSTOP) while 20000 JointStates are published, then continued:
    the publisher's history (40000) keeps them unacknowledged, the repair burst lands in the
    recorder's 60000-deep history. (With Fast DDS's default 5000-sample cap this passes too, but
    only because the publisher's writes block once 5000 are unacknowledged: back-pressure on
    the publisher instead of depth.)"""
    bag = tmp_path / "stall"
    rec = start_process([executable("bag_recorder"), "--ros-args", "-p", f"output:={bag}",
                         "-p", "topics:=[/robot/joint_states]"], ros_env, tmp_path / "recorder.log")
    pub = start_process(load_publisher_command("--js-rate", "10000", "--emg-rate", "0", "--duration", "2",
                                               "--depth", "40000", "--ack-timeout", "60"),
                        ros_env, tmp_path / "pub.log")
    try:
        log = tmp_path / "pub.log"
        for _ in range(600):   # until the publisher has matched the recorder and starts
            if "publishing" in log.read_text() or pub.poll() is not None:
                break
            time.sleep(0.05)
        rec.send_signal(signal.SIGSTOP)
        try:
            time.sleep(2.5)   # the whole publishing run
        finally:
            rec.send_signal(signal.SIGCONT)
        assert pub.wait(120) == 0, log.read_text()
    finally:
        stop_process(pub)
        assert stop_process(rec, signal.SIGINT, 30.0) == 0, (tmp_path / "recorder.log").read_text()
    res = json.loads([x for x in (tmp_path / "pub.log").read_text().splitlines() if x.startswith("{")][-1])
    assert res["counts"] == {"js": 20000} and res["acked"]
    counts = {t.name: t.message_count for t in bag_info(bag).topics}
    assert counts == {"/robot/joint_states": 20000}
