"""Node tests over real DDS: emg_publisher -> stiffness_estimator, and bad input into the estimator."""
from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest

from dmp_impedance.testing.processes import executable, start_process, stop_process

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from sensor_msgs.msg import Image, JointState  # noqa: E402

from dmp_impedance.emg.calibration import Calibration  # noqa: E402
from dmp_impedance.emg.sources import ActivationProfile, SyntheticEmg  # noqa: E402
from dmp_impedance.nodes.qos import LATCHED_QOS, STREAM_QOS  # noqa: E402
from dmp_impedance.nodes.emg_msgs import StreamInfo, chunk_to_image, stamp_ns  # noqa: E402
from dmp_impedance.robot.stiffness_map import load_mapping  # noqa: E402
from dmp_impedance.testing.probe import ProbeNode  # noqa: E402

pytestmark = pytest.mark.timeout(120)


def accounted(st: dict[str, str]) -> int:
    """The chunks the estimator has taken so far by its status: accepted (``chunks``), dropped
    as duplicates / out of order, rejected for their layout."""
    return sum(int(st.get(key, 0)) for key in ("chunks", "duplicates", "out_of_order", "rejected_layout"))


class Collector(ProbeNode):
    """The shared probe node recording everything the EMG pipeline publishes."""

    def __init__(self) -> None:
        super().__init__("emg_test_collector")
        self.raw: list[Image] = self.record(Image, "/emg/raw", STREAM_QOS)
        self.env: list[Image] = self.record(Image, "/emg/envelope", STREAM_QOS)
        self.p: list[JointState] = self.record(JointState, "/stiffness/indicator", STREAM_QOS)
        self.k: list[JointState] = self.record(JointState, "/stiffness/joint", STREAM_QOS)
        self.status: list[DiagnosticStatus] = self.record(DiagnosticStatus, "/stiffness/status", LATCHED_QOS)
        self.info: list[DiagnosticStatus] = self.record(DiagnosticStatus, "/emg/raw/info", LATCHED_QOS)

    def last_status(self) -> dict[str, str]:
        return {v.key: v.value for v in self.status[-1].values} if self.status else {}


@pytest.fixture
def collector(ros_env):
    c = Collector()
    yield c
    c.close()


def _check_k(mapping, msgs):
    for m in msgs:
        k = np.array(m.position)
        assert list(m.name) == list(mapping.joint_names)
        assert np.all(np.isfinite(k)) and np.all(k >= mapping.k_min - 1e-9) and np.all(k <= mapping.k_max + 1e-9)


def test_publisher_to_estimator_over_dds(ros_env, collector, tmp_path):
    mapping = load_mapping()
    pub = start_process([executable("emg_publisher"), "--ros-args", "-p", "seed:=3",
                         "-p", "profile_times:=[0.0, 1.5, 2.0, 30.0]", "-p", "profile_levels:=[0.05, 0.05, 0.9, 0.9]",
                         "-p", "profile_loop:=false", "-p", "max_burst_chunks:=100000"], ros_env, tmp_path / "pub.log")
    est = start_process([executable("stiffness_estimator")], ros_env, tmp_path / "est.log")
    try:
        c = collector
        ok = c.spin_until(lambda: len(c.p) > 30 and c.p[-1].position[0] > 0.7 and c.last_status().get("state") == "OK"
                          and len(c.raw) > 20, 60.0)
        c.spin(0.3)
        assert ok, (tmp_path / "est.log").read_text()[-2000:]
        assert pub.poll() is None and est.poll() is None
        # the latched stream info may be delivered after the data under load: wait for it too
        assert c.spin_until(lambda: len(c.info) > 0, 20.0), "no latched /emg/raw/info received"
        info = StreamInfo.from_msg(c.info[-1])
        assert info.sample_rate_hz == 2000.0 and info.pairs == "0-1,2-3" and info.units == "mV"
        assert info.channel_names == ["biceps", "triceps", "forearm_flexor", "forearm_extensor"]
        # raw chunks: 20 x 4 float64, stamps on the sample grid, one chunk apart (a starved test process
        # may miss a few chunks: reliable KEEP_LAST 50 overwrites what it did not take in time)
        stamps = np.array([stamp_ns(m.header.stamp) for m in c.raw])
        assert all(m.height == 20 and m.width == 4 and m.encoding == "64FC1" for m in c.raw)
        d = np.diff(stamps)
        assert np.all(d > 0) and np.all(d % 10_000_000 == 0) and np.mean(d == 10_000_000) > 0.9
        # envelope chunks carry the raw chunk's stamp (same grid) and layout
        env_stamps = np.array([stamp_ns(m.header.stamp) for m in c.env])
        assert np.all((env_stamps - stamps[0]) % 10_000_000 == 0) and c.env[-1].height == 20
        # indicator and stiffness: stamped, increasing, in bounds, named
        data_p = [m for m in c.p if len(m.position) == 3]
        assert data_p and list(data_p[-1].name) == ["p", "biceps+triceps", "forearm_flexor+forearm_extensor"]
        ps = np.array([m.position[0] for m in c.p])
        assert np.all((ps >= 0) & (ps <= 1))
        _check_k(mapping, c.k)
        ks = [stamp_ns(m.header.stamp) for m in c.k]
        assert all(b > a for a, b in zip(ks, ks[1:]))
        # the indicator passed 0.7: the (rate-limited) stiffness follows the mapping up there
        assert np.array(c.k[-1].position)[0] > mapping.stiffness(0.65)[0] > 3.0 * mapping.k_min[0]
        # the stiffness of the last sample of a raw chunk is stamped with that sample's time
        last_raw = set((stamps + 19 * 500_000).tolist())
        assert len(last_raw & set(ks)) >= 30
        st = c.last_status()
        assert st["calibrated"] == "false" and int(st["chunks"]) >= 30 and float(st["proc_us_p50"]) > 0
        assert any(s.level == DiagnosticStatus.OK for s in c.status)
    finally:
        assert stop_process(est) == 0
        stop_process(pub)


def test_estimator_bad_input_over_dds(ros_env, collector, tmp_path):
    mapping = load_mapping()
    names = ["a", "b", "c", "d"]
    calib = Calibration(names, rest=np.full(4, 0.0075), mvc=np.full(4, 0.78), rest_std=np.full(4, 0.01),
                        sample_rate_hz=2000.0)
    calib.save(tmp_path / "calib.yaml")
    est = start_process([executable("stiffness_estimator"), "--ros-args", "-p", "sample_rate_hz:=2000.0",
                         "-p", "channel_names:=a,b,c,d", "-p", f"calibration_file:={tmp_path / 'calib.yaml'}"],
                        ros_env, tmp_path / "est.log")
    c = collector
    raw_pub = c.node.create_publisher(Image, "/emg/raw", STREAM_QOS)
    gen = SyntheticEmg(2000.0, 4, ActivationProfile([0.0], [0.8]), seed=5)
    t0 = time.time_ns()
    k_idx = [0]
    sent = [0]

    def send(n_chunks: int, mutate=None, stamp_shift: int = 0) -> None:
        for _ in range(n_chunks):
            # flow control: /emg/raw is reliable keep-last 50, so a test more than 50 chunks ahead of
            # an estimator that a busy machine starves would overwrite chunks not yet delivered
            if sent[0] - accounted(c.last_status()) >= 40:
                assert c.spin_until(lambda: sent[0] - accounted(c.last_status()) < 20, 30.0), c.last_status()
            x = gen.generate(20)
            msg = chunk_to_image(x, t0 + k_idx[0] * 10_000_000 + stamp_shift)
            if mutate:
                msg = mutate(msg, x)
            raw_pub.publish(msg)
            k_idx[0] += 1
            sent[0] += 1
            c.spin(0.01)

    try:
        assert c.spin_until(lambda: raw_pub.get_subscription_count() > 0 and c.status, 30.0)
        send(120)
        # (a busy machine may keep the estimator behind the test's publishing: wait for its status
        # to count every chunk sent, bounded, before judging it)
        c.spin_until(lambda: accounted(c.last_status()) >= k_idx[0], 20.0)
        states = [{v.key: v.value for v in s.values}.get("state") for s in c.status]
        assert "OK" in states, states
        assert c.last_status()["calibrated"] == "true"

        def wrong_width(msg, x):
            return chunk_to_image(x[:, :3], stamp_ns(msg.header.stamp))

        def wrong_encoding(msg, x):
            msg.encoding = "32FC1"
            return msg

        def truncated(msg, x):
            msg.data = bytes(msg.data)[:-8]
            return msg

        def all_nan(msg, x):
            return chunk_to_image(np.full_like(x, np.nan), stamp_ns(msg.header.stamp))

        send(3, wrong_width)
        send(2, wrong_encoding)
        send(2, truncated)
        send(30)
        k_idx[0] -= 1
        send(1)  # duplicate stamp of the previous chunk
        send(30, all_nan)
        send(30)
        n_sent = 120 + 3 + 2 + 2 + 30 + 1 + 30 + 30
        assert c.spin_until(lambda: accounted(c.last_status()) >= n_sent, 20.0), c.last_status()
        st = c.last_status()
        assert accounted(st) == n_sent and int(st["chunks"]) == n_sent - 7 - 1, st
        assert int(st["rejected_layout"]) == 7, st
        assert int(st["duplicates"]) == 1 and int(st["nonfinite_samples"]) == 30 * 80, st
        _check_k(mapping, c.k)
        assert np.all(np.isfinite([m.position[0] for m in c.p]))
        # stale: no data -> STALE, K ramps down to k_safe
        k_live = np.array(c.k[-1].position)
        assert c.spin_until(lambda: c.last_status().get("state") == "STALE", 5.0)
        # within 1.5 s (ending when it has)
        c.spin(1.5, until=lambda: np.all(np.array(c.k[-1].position) < k_live))
        k_stale = np.array(c.k[-1].position)
        assert np.all(k_stale < k_live) and np.all(k_stale >= mapping.k_safe)
        assert c.status[-1].level == DiagnosticStatus.STALE
        # resume after the gap: reset + warm-up, then OK again
        n_status = len(c.status)
        k_idx[0] += 200
        send(100)
        # every chunk taken and the stream silent again (STALE), bounded
        assert c.spin_until(lambda: accounted(c.last_status()) >= n_sent + 100
                            and c.last_status().get("state") == "STALE", 20.0), c.last_status()
        states = [{v.key: v.value for v in s.values}["state"] for s in c.status[n_status:]]
        assert "WARMUP" in states
        after = states[states.index("WARMUP"):]
        assert any(s in ("OK", "DEGRADED") for s in after), states
        assert after[-1] == "STALE"  # the test stopped sending again
        assert int(c.last_status()["gap_resets"]) >= 1
        _check_k(mapping, c.k)
        assert est.poll() is None
    finally:
        assert stop_process(est) == 0


def test_estimator_outputs_are_the_algorithms_bit_for_bit_over_dds(ros_env, collector, tmp_path):
    """A fixed chunk sequence into the node process gives exactly the stiffness, indicator, group
    indices and envelope of :class:`StiffnessEstimator` run here on the same chunks: the node's
    codec (chunks read from their bytes, big-endian ones through rclpy; outputs written into
    serialized templates) changes no value."""
    from dmp_impedance.emg.estimator import HealthConfig, StiffnessEstimator
    from dmp_impedance.nodes.stiffness_estimator import (HEALTH_PARAMS, StiffnessEstimatorNode,
                                                          filter_kwargs)

    mapping = load_mapping()
    names = ["a", "b", "c", "d"]
    est = start_process([executable("stiffness_estimator"), "--ros-args", "-p", "sample_rate_hz:=2000.0",
                         "-p", "channel_names:=a,b,c,d", "-p", "stale_s:=10.0"], ros_env, tmp_path / "est.log")
    defaults = {p.name: p.default for p in StiffnessEstimatorNode.PARAMS}
    ref = StiffnessEstimator(2000.0, names, mapping, default_rest=defaults["default_rest_level"],
                             default_mvc=defaults["default_mvc_level"], filter_kwargs=filter_kwargs(defaults),
                             health=HealthConfig(full_scale=0.0, **{k: defaults[k] for k in HEALTH_PARAMS}))
    c = collector
    raw_pub = c.node.create_publisher(Image, "/emg/raw", STREAM_QOS)
    gen = SyntheticEmg(2000.0, 4, ActivationProfile([0.0, 0.6, 1.2], [0.1, 0.9, 0.4]), seed=11)
    t0 = time.time_ns() + 5_000_000_000
    expected = {}   # stiffness stamp -> (k, [p, group indices], envelope bytes)
    try:
        assert c.spin_until(lambda: raw_pub.get_subscription_count() > 0 and c.status, 30.0)
        # our writer matched the node's reader; the node's reader may not have matched our writer
        # yet (discovery runs both ways, each in its own process), and a sample it receives before
        # is lost. A chunk of a wrong layout (rejected before the estimator: no state) until the
        # node counts one: from then on its reader takes what we publish
        probe_chunk = chunk_to_image(np.zeros((20, 4)), t0 - 1_000_000_000)
        probe_chunk.encoding = "32FC1"

        def probed() -> bool:
            raw_pub.publish(probe_chunk)
            return c.spin_until(lambda: int(c.last_status().get("rejected_layout", 0)) > 0, 0.2)
        assert c.spin_until(probed, 30.0), c.last_status()
        assert c.spin_until(lambda: accounted(c.last_status()) == int(c.last_status()["rejected_layout"]), 5.0)
        probes = int(c.last_status()["rejected_layout"])
        for i in range(160):
            x = gen.generate(20)
            if 100 <= i < 104:
                x[3:9, 0] = np.nan                 # sanitised (and the channel excluded: > 5 %)
            ns = t0 + i * 10_000_000
            msg = chunk_to_image(x, ns)
            if i % 40 == 7:                        # big-endian chunks: rclpy's message object path
                msg.is_bigendian = 1
                msg.data = x.astype(">f8").tobytes()
            raw_pub.publish(msg)
            out = ref.process_chunk(ns, x)
            assert out is not None
            expected[out.stamp_ns] = (out.k.tolist(), [out.p, *out.group_indices.tolist()],
                                      np.ascontiguousarray(out.envelope, dtype="<f8").tobytes())
            if i == 120:
                raw_pub.publish(msg)               # a duplicate: dropped by both
                bad = chunk_to_image(x, ns + 1)
                bad.encoding = "32FC1"             # rejected (layout)
                raw_pub.publish(bad)
            c.spin(0.01)
        last = max(expected)
        assert c.spin_until(lambda: any(stamp_ns(m.header.stamp) == last for m in c.k), 20.0), \
            (tmp_path / "est.log").read_text()[-2000:]
        # the status that counts every chunk sent (160, a duplicate, a bad layout), bounded
        assert c.spin_until(lambda: accounted(c.last_status()) >= 162 + probes, 20.0), c.last_status()
        c.spin(0.3)
        got_k = {stamp_ns(m.header.stamp): m for m in c.k if stamp_ns(m.header.stamp) in expected}
        got_p = {stamp_ns(m.header.stamp): m for m in c.p if stamp_ns(m.header.stamp) in expected}
        got_env = {stamp_ns(m.header.stamp) + 19 * 500_000: m for m in c.env}
        # a starved test process may miss a few (keep-last 50): most, and every one received, equal
        assert len(got_k) >= 120 and len(got_p) >= 120 and len(set(got_env) & set(expected)) >= 120
        for ns, m in got_k.items():
            assert list(m.name) == list(mapping.joint_names)
            assert list(m.position) == expected[ns][0], ns
            assert len(m.velocity) == 0 and len(m.effort) == 0 and m.header.frame_id == ""
        for ns, m in got_p.items():
            assert list(m.name) == ["p", "a+b", "c+d"]
            assert list(m.position) == expected[ns][1], ns
        for ns, m in got_env.items():
            if ns in expected:
                assert (m.height, m.width, m.step, m.encoding, m.is_bigendian) == (20, 4, 32, "64FC1", 0)
                assert m.header.frame_id == "emg" and bytes(m.data) == expected[ns][2], ns
        # the stiffness moved (past warm-up) and a channel was excluded on the way
        assert len({tuple(v[0]) for v in expected.values()}) > 50
        st = c.last_status()
        assert int(st["duplicates"]) == 1 and int(st["rejected_layout"]) == 1 + probes, st
        assert int(st["nonfinite_samples"]) == 4 * 6 and int(st["chunks"]) == 160, st
    finally:
        assert stop_process(est) == 0


def test_help_and_bad_parameters(ros_env, tmp_path):
    (tmp_path / "m.yaml").write_text("version: 1\njoint_names: [a]\nk_min: [2.0]\nk_max: [1.0]\n")
    (tmp_path / "bad.yaml").write_text("stiffness_estimator: [\n")
    (tmp_path / "flat.yaml").write_text("stiffness_estimator:\n  sample_rate_hz: 100.0\n")
    (tmp_path / "typo.yaml").write_text("stiffness_estimator:\n  ros__parameters:\n    sample_ratehz: 100.0\n")
    (tmp_path / "other.yaml").write_text("dmp_planner:\n  ros__parameters:\n    stiffness_goall: [0.8]\n")
    est = ["stiffness_estimator", "--ros-args"]
    cases = [  # (args, exit code, text expected in the output; one error line, no traceback)
        (["stiffness_estimator", "--help"], 0, "parameters:"),
        (["emg_publisher", "--ros-args", "-p", "chunk_size:=0"], 2, "chunk_size"),
        ([*est, "-p", f"mapping_file:={tmp_path / 'm.yaml'}"], 2, "k_max"),
        ([*est, "--params-file", str(tmp_path / "bad.yaml")], 2, "bad.yaml: not valid YAML"),
        ([*est, "--params-file", str(tmp_path / "missing.yaml")], 2, "cannot read parameter file"),
        ([*est, "--params-file", str(tmp_path / "flat.yaml")], 2, "must hold 'ros__parameters:'"),
        ([*est, "--params-file", str(tmp_path / "typo.yaml")], 2, "'sample_ratehz' for stiffness_estimator "
                                                                 "(did you mean sample_rate_hz?)"),
        ([*est, "-p", "sample_ratehz:=100.0"], 2, "did you mean sample_rate_hz?"),
        ([*est, "-p", "sample_rate_hz"], 2, "Couldn't parse parameter override rule"),
        # a section for another node is not this node's business (shared parameter files)
        ([*est, "--params-file", str(tmp_path / "other.yaml"), "-p", "stale_s:=-1.0"], 2, "stale_s"),
    ]
    procs = [subprocess.Popen([executable(a[0]), *a[1:]], env=ros_env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for a, _, _ in cases]
    try:
        for proc, (args, code, text) in zip(procs, cases):
            out, err = proc.communicate(timeout=90)
            assert proc.returncode == code, (args, err)
            assert text in (out if code == 0 else err) and "Traceback" not in err, (args, err)
            if code:
                assert len(err.strip().splitlines()) == 1, (args, err)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5)


def test_file_source_replay(ros_env, collector, tmp_path):
    from dmp_impedance.emg.sources import save_recording

    x = np.random.default_rng(0).standard_normal((1000, 2))
    save_recording(tmp_path / "rec.npz", x, 1000.0, ["flexor", "extensor"])
    pub = start_process([executable("emg_publisher"), "--ros-args", "-p", "source:=file",
                         "-p", f"file_path:={tmp_path / 'rec.npz'}", "-p", "chunk_size:=50",
                         "-p", "file_loop:=false", "-p", "wait_for_subscribers:=1"], ros_env, tmp_path / "pub.log")
    try:
        c = collector
        assert c.spin_until(lambda: sum(m.height for m in c.raw) >= 1000, 30.0)
        c.spin(0.3)
        # the latched stream info may be delivered after the data under load: wait for it too
        assert c.spin_until(lambda: len(c.info) > 0, 20.0), "no latched /emg/raw/info received"
        info = StreamInfo.from_msg(c.info[-1])
        assert info.sample_rate_hz == 1000.0 and info.channel_names == ["flexor", "extensor"]
        got = np.vstack([np.frombuffer(bytes(m.data), "<f8").reshape(m.height, m.width) for m in c.raw])
        np.testing.assert_array_equal(got, x[: got.shape[0]])
        assert got.shape[0] == 1000  # whole file, then it stops (file_loop false)
    finally:
        stop_process(pub)


def test_parameter_files_match_declarations():
    import yaml

    from dmp_impedance.nodes.emg_publisher import EmgPublisher
    from dmp_impedance.nodes.stiffness_estimator import StiffnessEstimatorNode
    from dmp_impedance.resources import share_dir

    for cls in (EmgPublisher, StiffnessEstimatorNode):
        doc = yaml.safe_load((share_dir() / "config" / f"{cls.NODE_NAME}.yaml").read_text())
        params = doc[cls.NODE_NAME]["ros__parameters"]
        assert set(params) == {p.name for p in cls.PARAMS}
        for p in cls.PARAMS:
            assert params[p.name] == p.default, p.name
            assert p.validate(params[p.name]) is None
