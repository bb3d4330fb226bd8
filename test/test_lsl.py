"""emg_publisher ``source:=lsl`` and ``dmp-impedance calibrate --lsl`` against a REAL LSL outlet in
another process (``python -m dmp_impedance.testing.lsl_outlet``), no mocks; LSL discovery kept
on this machine (``ResolveScope = machine``), one stream name per test."""
from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pylsl = pytest.importorskip("pylsl")
rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import Image, JointState  # noqa: E402

from dmp_impedance.emg.calibration import Calibration  # noqa: E402
from dmp_impedance.emg.lsl_source import ClockMap, configure  # noqa: E402
from dmp_impedance.nodes.emg_msgs import StreamInfo, image_to_chunk, stamp_ns  # noqa: E402
from dmp_impedance.nodes.qos import LATCHED_QOS, STREAM_QOS  # noqa: E402
from dmp_impedance.testing.lsl_outlet import value  # noqa: E402
from dmp_impedance.testing.probe import ProbeNode  # noqa: E402
from dmp_impedance.testing.processes import executable, start_process, stop_process  # noqa: E402

pytestmark = pytest.mark.timeout(120)
configure("machine")
_names = itertools.count()


def unique_name() -> str:
    return f"dmp_lsl_test_{os.getpid()}_{next(_names)}"


def outlet_command(name: str, *args: str) -> list[str]:
    return [sys.executable, "-m", "dmp_impedance.testing.lsl_outlet", "--name", name, "--source-id", f"{name}_sid",
            "--scope", "machine", *args]


def wait_ready(log: Path, proc: subprocess.Popen, timeout: float = 20.0) -> dict:
    """The outlet's first stdout line (JSON, ``ready``)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for line in log.read_text().splitlines() if log.exists() else []:
            if line.startswith("{") and '"ready"' in line:
                return json.loads(line)
        assert proc.poll() is None, log.read_text()
        time.sleep(0.02)
    raise AssertionError(f"outlet not ready: {log.read_text()}")


def publisher(name: str, env: dict, log: Path, *params: str) -> subprocess.Popen:
    args = [executable("emg_publisher"), "--ros-args", "-p", "source:=lsl", "-p", f"lsl_name:={name}",
            "-p", "lsl_scope:=machine", "-p", "lsl_timeout_s:=0.5"]
    for p in params:
        args += ["-p", p]
    return start_process(args, env, log)


def state_of(msg: DiagnosticStatus) -> str:
    return {v.key: v.value for v in msg.values}.get("state", "")


def test_samples_one_for_one_and_stamps_within_1ms(ros_env, tmp_path):
    name = unique_name()
    out = start_process(outlet_command(name, "--duration", "40"), ros_env, tmp_path / "outlet.log")
    pub = publisher(name, ros_env, tmp_path / "pub.log", "lsl_channels:=[3, 1, 0, 2]")
    try:
        ready = wait_ready(tmp_path / "outlet.log", out)
        with ProbeNode("lsl_probe") as probe:
            raw = probe.record(Image, "/emg/raw", STREAM_QOS,
                               convert=lambda m: (stamp_ns(m.header.stamp), image_to_chunk(m).copy()))
            info = probe.record(DiagnosticStatus, "/emg/raw/info", LATCHED_QOS)
            ok = probe.spin_until(lambda: len(raw) >= 150 and len(info) > 0, 40.0)
            offset_ns = ClockMap(time.time_ns, pylsl.local_clock).offset_ns   # ROS (system) - LSL clock, here
        assert ok, (tmp_path / "pub.log").read_text()[-3000:]
        # the stream's layout, adopted and announced
        si = StreamInfo.from_msg(info[-1])
        assert si.sample_rate_hz == 2000.0 and si.channel_names == ["IN4", "IN2", "IN1", "IN3"]
        assert si.extra["lsl_channels"] == "3,1,0,2" and si.extra["lsl_name"] == name and si.units == "microvolts"
        assert si.pairs == "0-1,2-3" and si.chunk_size == 20
        # (1) every sample identical, one for one, after reordering; chunks contiguous
        order = np.array([3, 1, 0, 2])
        k0s = []
        for _, data in raw:
            assert data.shape == (20, 4)
            k0 = int(data[0, 2]) // 16          # output column 2 = stream channel 0 = k * 16
            k0s.append(k0)
            expect = value(k0 + np.arange(20)[:, None], order[None, :])
            assert np.array_equal(data, expect), (k0, data[:3], expect[:3])
        assert np.all(np.diff(k0s) == 20), "chunks not contiguous"
        # (2) stamps: the outlet's explicit LSL stamp of each chunk's first sample, mapped with
        # t_ros = t_lsl + correction (~0 here: same machine) + (ros_now - lsl_local_clock())
        t_lsl = ready["t0"] + (np.array(k0s) - ready["start_index"]) / ready["rate"]
        expected_ns = np.round(t_lsl * 1e9).astype(np.int64) + offset_ns
        err_ns = np.array([s for s, _ in raw], dtype=np.int64) - expected_ns
        assert np.max(np.abs(err_ns)) < 1_000_000, f"stamp errors up to {np.max(np.abs(err_ns)) / 1e6:.3f} ms"
    finally:
        assert stop_process(pub) == 0, (tmp_path / "pub.log").read_text()[-3000:]
        stop_process(out)


def test_disconnect_goes_stale_and_reconnects(ros_env, tmp_path):
    name = unique_name()
    semg = ("--signal", "semg", "--profile", "0:0.5,1000:0.5", "--duration", "60")
    out = start_process(outlet_command(name, *semg), ros_env, tmp_path / "outlet1.log")
    pub = publisher(name, ros_env, tmp_path / "pub.log", "lsl_channel_labels:=[IN2, IN1, IN4, IN3]",
                    "channel_names:=biceps,triceps,forearm_flexor,forearm_extensor")
    est = start_process([executable("stiffness_estimator")], ros_env, tmp_path / "est.log")
    live = ("OK", "DEGRADED")
    try:
        wait_ready(tmp_path / "outlet1.log", out)
        with ProbeNode("lsl_probe") as probe:
            raw = probe.record(Image, "/emg/raw", STREAM_QOS, convert=lambda m: stamp_ns(m.header.stamp))
            k = probe.record(JointState, "/stiffness/joint", STREAM_QOS)
            status = probe.record(DiagnosticStatus, "/stiffness/status", LATCHED_QOS)
            assert probe.spin_until(lambda: status and state_of(status[-1]) in live and len(raw) > 30, 40.0), \
                (tmp_path / "pub.log").read_text()[-2000:] + (tmp_path / "est.log").read_text()[-2000:]
            # the device disappears: the estimator's stale watchdog reports STALE
            stop_process(out, signal.SIGKILL)
            assert probe.spin_until(lambda: state_of(status[-1]) == "STALE", 20.0), [state_of(s) for s in status]
            n_raw, last_stamp = len(raw), raw[-1]
            # the device returns: the publisher resolves it again, data and the estimator resume
            out = start_process(outlet_command(name, *semg), ros_env, tmp_path / "outlet2.log")
            wait_ready(tmp_path / "outlet2.log", out)
            n_k = len(k)
            assert probe.spin_until(lambda: len(raw) > n_raw + 30 and state_of(status[-1]) in live, 40.0), \
                (tmp_path / "pub.log").read_text()[-2000:]
            assert raw[-1] > last_stamp and len(k) > n_k
        log = (tmp_path / "pub.log").read_text()
        assert log.count("publishing channels [1, 0, 3, 2]") == 2, log      # connected twice
        assert log.count(" lost ") == 1, log                                  # one line per state change
        assert pub.poll() is None and est.poll() is None
    finally:
        assert stop_process(est) == 0
        assert stop_process(pub) == 0, (tmp_path / "pub.log").read_text()[-3000:]
        stop_process(out)


class LiveCalibration:
    """test_calibrate_live_from_lsl's run: an outlet and ``dmp-impedance calibrate --lsl`` on it,
    started with the test before (its phases count samples, not wall time: the test beside it
    changes none of its results), by a thread that plays the subject as the test did: it reads
    calibrate's prompts and sets the outlet's activation."""

    def __init__(self, tmp: Path, env: dict[str, str]) -> None:
        import threading

        self.tmp, self.env = tmp, env
        self.name = unique_name()
        self.lines: list[str] = []
        self.returncode: int | None = None
        self.error: BaseException | None = None
        self.out: subprocess.Popen | None = None
        self.cal: subprocess.Popen | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        tmp_path, name = self.tmp, self.name
        try:
            with open(tmp_path / "outlet.log", "wb") as olog:
                self.out = out = subprocess.Popen(
                    outlet_command(name, "--signal", "semg", "--levels-from-stdin", "--duration", "60", "--seed", "4"),
                    env=self.env, stdin=subprocess.PIPE, stdout=olog, stderr=subprocess.STDOUT, text=True)
            try:
                wait_ready(tmp_path / "outlet.log", out)
                self.cal = cal = subprocess.Popen(
                    [executable("dmp-impedance"), "calibrate", "--lsl", name, "--lsl-scope", "machine",
                     "--lsl-channels", "1,0,3,2", "--channel-names", "a,b,c,d",
                     "--rest-s", "1.5", "--mvc-s", "0.8", "--mvc-reps", "2", "--break-s", "0.3",
                     "--skip", "0.3",
                     "--out", str(tmp_path / "calib.yaml"), "--save-recording", str(tmp_path / "rec.npz")],
                    env=self.env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
                assert cal.stdout is not None and out.stdin is not None
                for line in cal.stdout:
                    self.lines.append(line.rstrip())
                    if line.startswith("phase ") and not line.rstrip().endswith(" done"):
                        out.stdin.write("1.0\n" if line.startswith("phase contraction") else "0.02\n")
                        out.stdin.flush()
                self.returncode = cal.wait(60)
            finally:
                out.kill()
                out.wait(10)
        except BaseException as exc:  # noqa: BLE001 - re-raised by result()
            self.error = exc

    def result(self) -> tuple[list[str], int | None]:
        """calibrate's output lines and exit code, once it has ended."""
        self.thread.join(120.0)
        assert not self.thread.is_alive(), "calibrate did not end: " + "\n".join(self.lines)
        if self.error is not None:
            raise self.error
        return self.lines, self.returncode

    def stop(self) -> None:
        for p in (self.cal, self.out):
            if p is not None and p.poll() is None:
                p.kill()
                p.wait(10)
        self.thread.join(10.0)


@pytest.fixture(scope="module")
def live_calibration(tmp_path_factory: pytest.TempPathFactory):
    """The :class:`LiveCalibration` run, started by :func:`calibrate_beside_the_disconnect`, or
    by its test if that did not."""
    from dmp_impedance.testing.ros_env import isolated_env

    run = LiveCalibration(tmp_path_factory.mktemp("calibrate"), isolated_env())
    try:
        yield run
    finally:
        run.stop()


@pytest.fixture(autouse=True)
def calibrate_beside_the_disconnect(request: pytest.FixtureRequest) -> None:
    """The live calibration runs beside test_disconnect_goes_stale_and_reconnects (when its test
    is to run), not beside test_samples_one_for_one_and_stamps_within_1ms: its 1 ms stamp bound
    rests on LSL's clock offsets, which a loaded machine measures less well (seen once: the
    stamps 2.5-7.5 ms off with the calibration beside it)."""
    if (request.node.name == "test_disconnect_goes_stale_and_reconnects"
            and any(item.name == "test_calibrate_live_from_lsl" for item in request.session.items)):
        request.getfixturevalue("live_calibration")


def test_calibrate_live_from_lsl(live_calibration):
    """The test plays the subject (:class:`LiveCalibration`, started with the module)."""
    lines, code = live_calibration.result()
    tmp_path = live_calibration.tmp
    assert code == 0, "\n".join(lines)
    text = "\n".join(lines)
    assert "phase rest: relax" in text and "phase contraction 2/2" in text and "phase break" in text
    assert "  1 s left" in text and "wrote" in text      # the countdown of the 1.5 s rest
    calib = Calibration.load(tmp_path / "calib.yaml")
    assert calib.channel_names == ["a", "b", "c", "d"] and calib.sample_rate_hz == 2000.0
    assert np.all(calib.mvc > 10 * calib.rest), (calib.rest, calib.mvc)
    seg = calib.segments
    assert seg["rest"] == [0.0, 1.5] and len(seg["mvc"]) == 2 and not seg["detected"]
    # phases are counted in samples, not in wall time: each segment is exactly its length in
    # samples, and they follow in protocol order. A phase ends with the pull that completes it,
    # and one pull returns every sample queued since the last (several chunks under load), so
    # the recording is at least, not exactly, the protocol's 3.4 s (the excess lies between
    # segments and belongs to none)
    (a0, a1), (b0, b1) = (np.rint(np.asarray(s) * 2000.0).astype(int) for s in seg["mvc"])
    assert a1 - a0 == 1600 and b1 - b0 == 1600, seg
    assert a0 >= 3000 and a1 + 600 <= b0, seg
    with np.load(tmp_path / "rec.npz") as z:
        n = z["data"].shape[0]
        assert z["data"].shape[1] == 4 and n >= 6800 and n >= b1, (n, seg)
