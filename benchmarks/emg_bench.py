"""sEMG pipeline benchmark: offline throughput, per-chunk cost in the node, DDS latency, pacing drift.

Usage::

    .venv/bin/python benchmarks/emg_bench.py [--seconds 60] [--latency-seconds 20]
        [--pacing-seconds 600] [--out benchmarks/EMG_RESULTS.md]

1. Offline: 8 channels x 2 kHz x ``--seconds`` of synthetic sEMG through ``EnvelopeFilter`` (whole
   array and 20-sample chunks) and the full ``StiffnessEstimator`` (health checks, p, K) in chunks;
   throughput as a multiple of real time, cost per 20-sample chunk.
2. Node + DDS: this script publishes 8-channel 20-sample chunks at 100 Hz to a
   ``stiffness_estimator`` process and measures publish -> ``/stiffness/joint`` receive latency
   (p50 / p99 / max), and reads the node's own per-chunk processing time from ``/stiffness/status``.
3. Pacing: runs ``emg_publisher`` for ``--pacing-seconds`` and compares the samples received with
   the wall-clock time elapsed (drift) and the worst lag.
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

from host_info import cpu_model

from dmp_impedance.emg.estimator import StiffnessEstimator
from dmp_impedance.emg.filters import EnvelopeFilter
from dmp_impedance.emg.sources import ActivationProfile, SyntheticEmg
from dmp_impedance.robot.stiffness_map import load_mapping
from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, start_process, stop_process
from dmp_impedance.testing.ros_env import apply_to_process, isolated_env

ROOT = Path(__file__).resolve().parent.parent

FS = 2000.0
CH = 8
CHUNK = 20


def synth(seconds: float) -> np.ndarray:
    prof = ActivationProfile([0, 2, 4, 6, 8], [0.05, 0.8, 0.3, 1.0, 0.05])
    return SyntheticEmg(FS, CH, prof, seed=0).generate(int(seconds * FS))


def best_of(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), float(min(times))


def offline(seconds: float) -> dict[str, float]:
    x = synth(seconds)
    mapping = load_mapping()
    names = [f"ch{i}" for i in range(CH)]
    n_chunks = x.shape[0] // CHUNK
    chunks = [np.ascontiguousarray(x[i * CHUNK:(i + 1) * CHUNK]) for i in range(n_chunks)]

    def whole():
        EnvelopeFilter(FS, CH).process(x)

    def chunked():
        f = EnvelopeFilter(FS, CH)
        for c in chunks:
            f.process(c)

    def estimator():
        e = StiffnessEstimator(FS, names, mapping, groups="0-1,2-3,4-5,6-7")
        for k, c in enumerate(chunks):
            e.process_chunk(10**9 + k * 10_000_000, c)

    res = {}
    for name, fn, reps in (("whole", whole, 5), ("chunked", chunked, 3), ("estimator", estimator, 3)):
        med, best = best_of(fn, reps)
        res[f"{name}_s"] = med
        res[f"{name}_x_realtime"] = seconds / med
        res[f"{name}_us_per_chunk"] = med / n_chunks * 1e6
        res[f"{name}_best_us_per_chunk"] = best / n_chunks * 1e6
    res["seconds"] = seconds
    return res


def ros_env(domain: int) -> dict[str, str]:
    """A child environment on ``domain``, applied to this process too (its probe node)."""
    env = isolated_env(domain)
    apply_to_process(env)
    return env


def node_latency(seconds: float, domain: int) -> dict[str, float]:
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import Image, JointState

    from dmp_impedance.nodes.qos import LATCHED_QOS, STREAM_QOS
    from dmp_impedance.nodes.emg_msgs import StreamInfo, chunk_to_image, stamp_ns

    proc = start_process([executable("stiffness_estimator")], ros_env(domain), Path(os.devnull))
    probe = ProbeNode("emg_bench")
    node, ex = probe.node, probe.ex
    names = [f"ch{i}" for i in range(CH)]
    info_pub = node.create_publisher(DiagnosticStatus, "/emg/raw/info", LATCHED_QOS)
    raw_pub = node.create_publisher(Image, "/emg/raw", STREAM_QOS)
    sent: dict[int, int] = {}
    lat: list[float] = []

    def on_k(msg: JointState) -> None:
        t = time.time_ns()
        s = stamp_ns(msg.header.stamp)
        if s in sent:
            lat.append((t - sent.pop(s)) / 1e6)

    node.create_subscription(JointState, "/stiffness/joint", on_k, STREAM_QOS)
    status = probe.record(DiagnosticStatus, "/stiffness/status", LATCHED_QOS)
    info_pub.publish(StreamInfo(FS, names, "0-1,2-3,4-5,6-7", "mV", CHUNK, 0.0, "emg_bench").to_msg("emg_bench"))
    gen = SyntheticEmg(FS, CH, ActivationProfile([0, 2, 4], [0.1, 0.9, 0.1]), seed=1)
    t_end = time.monotonic() + 30
    while time.monotonic() < t_end and not (raw_pub.get_subscription_count() and status):
        ex.spin_once(timeout_sec=0.05)
    time.sleep(1.0)
    period = CHUNK / FS
    n = int(seconds / period)
    start = time.monotonic()
    t0 = time.time_ns()
    for k in range(n):
        x = gen.generate(CHUNK)
        first = t0 + k * 10_000_000
        msg = chunk_to_image(x, first)
        sent[first + (CHUNK - 1) * 500_000] = time.time_ns()
        raw_pub.publish(msg)
        deadline = start + (k + 1) * period
        while True:
            rem = deadline - time.monotonic()
            if rem <= 0:
                break
            ex.spin_once(timeout_sec=rem)
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.05)
    kv = {v.key: v.value for v in status[-1].values} if status else {}
    probe.close()
    stop_process(proc)
    arr = np.array(lat)
    return {"chunks": n, "received": arr.size, "lat_p50_ms": float(np.percentile(arr, 50)),
            "lat_p99_ms": float(np.percentile(arr, 99)), "lat_max_ms": float(arr.max()),
            "proc_us_p50": float(kv.get("proc_us_p50", "nan")), "proc_us_p99": float(kv.get("proc_us_p99", "nan")),
            "proc_us_max": float(kv.get("proc_us_max", "nan")), "state": kv.get("state", "?")}


def pacing(seconds: float, domain: int) -> dict[str, float]:
    from sensor_msgs.msg import Image

    from dmp_impedance.nodes.qos import STREAM_QOS
    from dmp_impedance.nodes.emg_msgs import stamp_ns

    proc = start_process([executable("emg_publisher"), "--ros-args", "-p", "wait_for_subscribers:=1"],
                         ros_env(domain), Path(os.devnull))
    probe = ProbeNode("emg_pacing_bench")
    # (receive ns, first stamp ns, samples)
    rx = probe.record(Image, "/emg/raw", STREAM_QOS, lambda m: (time.time_ns(), stamp_ns(m.header.stamp), m.height))
    t_first = None
    while True:
        probe.ex.spin_once(timeout_sec=0.05)
        if rx and t_first is None:
            t_first = time.monotonic()
        if t_first is not None and time.monotonic() - t_first >= seconds:
            break
    probe.close()
    stop_process(proc)
    recv = np.array([r[0] for r in rx], dtype=np.int64)
    first = np.array([r[1] for r in rx], dtype=np.int64)
    samples = np.cumsum([r[2] for r in rx])
    t0 = first[0]
    # streamed time (end of the last received sample) vs wall-clock time at receipt
    streamed = samples / FS
    wall = (recv - t0) / 1e9
    lag = wall - streamed
    gaps = int(np.sum(np.diff(first) != 10_000_000))
    return {"seconds": float(wall[-1]), "chunks": len(rx), "lag_mean_ms": float(lag.mean() * 1e3),
            "lag_p99_ms": float(np.percentile(lag, 99) * 1e3), "lag_max_ms": float(lag.max() * 1e3),
            "lag_min_ms": float(lag.min() * 1e3),
            "drift_ms": float((lag[-len(lag) // 10:].mean() - lag[: len(lag) // 10].mean()) * 1e3),
            "stamp_gaps": gaps}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--latency-seconds", type=float, default=20.0)
    ap.add_argument("--pacing-seconds", type=float, default=600.0)
    ap.add_argument("--domain", type=int, default=211)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "EMG_RESULTS.md"))
    args = ap.parse_args()
    when = dt.datetime.now(dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load0 = os.getloadavg()
    off = offline(args.seconds)
    print("offline", off, flush=True)
    lat = node_latency(args.latency_seconds, args.domain)
    print("latency", lat, flush=True)
    pac = pacing(args.pacing_seconds, args.domain + 1) if args.pacing_seconds > 0 else None
    print("pacing", pac, flush=True)
    load1 = os.getloadavg()
    cpu = cpu_model() or "unknown"
    lines = [
        "# sEMG pipeline benchmark (`benchmarks/emg_bench.py`)", "",
        f"- date: {when}; machine: {platform.node()}, {os.cpu_count()} cores, {cpu}; "
        f"Python {platform.python_version()}, numpy {np.__version__}",
        f"- load average at start / end: {load0[0]:.2f} / {load1[0]:.2f} (the machine is shared with other jobs)",
        "- workload: synthetic sEMG, 8 channels x 2 kHz, 20-sample chunks (100 Hz); default filter chain "
        "(band-pass 20-450 Hz order 4, 50 Hz notch, |x|, 50 ms moving average, 2 Hz low-pass order 2)", "",
        "## Offline throughput", "",
        f"| path | time for {off['seconds']:.0f} s of data | x real time | per 20-sample chunk (median / best run) "
        "| target |",
        "|---|---|---|---|---|",
        f"| `EnvelopeFilter.process`, whole array | {off['whole_s'] * 1e3:.1f} ms | {off['whole_x_realtime']:.0f}x | "
        f"- | >= 200x |",
        f"| `EnvelopeFilter.process`, 20-sample chunks | {off['chunked_s'] * 1e3:.0f} ms | "
        f"{off['chunked_x_realtime']:.0f}x | {off['chunked_us_per_chunk']:.1f} / "
        f"{off['chunked_best_us_per_chunk']:.1f} us "
        f"| <= 100 us |",
        f"| `StiffnessEstimator.process_chunk` (filter + health checks + p + K) | {off['estimator_s'] * 1e3:.0f} ms | "
        f"{off['estimator_x_realtime']:.0f}x | {off['estimator_us_per_chunk']:.1f} / "
        f"{off['estimator_best_us_per_chunk']:.1f} us | - |",
        "", "## Node over DDS (bench publisher -> `stiffness_estimator` -> bench subscriber)", "",
        f"- {lat['chunks']} chunks of 8 x 20 samples at 100 Hz, {lat['received']} matched `/stiffness/joint` outputs, "
        f"final state {lat['state']}",
        f"- latency publish -> `/stiffness/joint` received: p50 {lat['lat_p50_ms']:.2f} ms, "
        f"p99 {lat['lat_p99_ms']:.2f} ms, "
        f"max {lat['lat_max_ms']:.2f} ms (target p99 <= 5 ms)",
        f"- per-chunk processing in the node callback (unpack, estimator, publish envelope + p + K), last 2000 "
        f"chunks: p50 {lat['proc_us_p50']:.0f} us, p99 {lat['proc_us_p99']:.0f} us, max {lat['proc_us_max']:.0f} us",
    ]
    if pac:
        lines += ["", "## Publisher pacing (`emg_publisher`, defaults: 4 ch, 2 kHz, 20-sample chunks)", "",
                  f"- {pac['seconds']:.0f} s, {pac['chunks']} chunks received, {pac['stamp_gaps']} stamp gaps",
                  f"- wall-clock time minus streamed time at each receipt: mean {pac['lag_mean_ms']:.2f} ms, "
                  f"min {pac['lag_min_ms']:.2f} ms, p99 {pac['lag_p99_ms']:.2f} ms, max {pac['lag_max_ms']:.2f} ms "
                  f"(one chunk = 10 ms)",
                  f"- drift (last 10 % minus first 10 % of the run): {pac['drift_ms']:.3f} ms"]
    Path(args.out).write_text("\n".join(lines) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
