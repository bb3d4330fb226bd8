"""Benchmark of the bag writer and of the bag_recorder node (issue 3, item 6).

1. Write speed: the same pre-serialized messages (7-joint JointState at 1 kHz interleaved with
   20x4 EMG chunks at 100 Hz, clean CDR) written by :class:`dmp_impedance.bags.writer.BagWriter` and by
   ``rosbags``' Writer (MCAP storage, v9), uncompressed and zstd; median of ``--repeat`` runs.
2. Recorder throughput: the load publisher (``dmp_impedance.testing.processes.publish_load``,
   the bag tests' publisher; RELIABLE, KEEP_LAST ``--pub-depth``) sends
   JointState at a given rate plus EMG chunks at 100 Hz to a ``bag_recorder`` process for
   ``--step-duration`` seconds per rate; a rate passes when every message published (and
   acknowledged) is in the bag. The highest passing rate is then run once for ``--sustain``
   seconds. Recorder CPU time is read from /proc, the load publishers' (all together, whole
   processes) from their resource usage once they have exited. ``--publishers N`` splits the JointState
   rate over N publisher processes (one topic each; one rclpy process reaches about 30 kHz at
   90 % of a core); ``--code DIR`` measures another checkout's recorder and DDS profile (e.g.
   previous main) with this checkout's publishers. Both sides use the checkout's DDS profile.

Usage: ``python benchmarks/bag_bench.py [--rates 2000,5000,8000] [--sustain 60] [--out FILE]``.
Writes a markdown report (default ``benchmarks/BAG_RESULTS.md``).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import random
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from importlib import metadata
from pathlib import Path

import numpy as np
from host_info import cpu_model

from dmp_impedance.testing.processes import executable, load_publisher_command, start_process, stop_process
from dmp_impedance.testing.ros_env import isolated_env

ROOT = Path(__file__).resolve().parent.parent


def _messages(n: int) -> list[tuple[str, str, int, int, bytes]]:
    from sensor_msgs.msg import Image, JointState

    from dmp_impedance.wire.serialization import encode

    names = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
    t0 = time.time_ns()
    rng = np.random.default_rng(0)
    out = []
    i = 0
    while len(out) < n:
        js = JointState(name=names, position=rng.standard_normal(7).tolist(),
                        velocity=rng.standard_normal(7).tolist(),
                        effort=rng.standard_normal(7).tolist())
        js.header.stamp.sec, js.header.stamp.nanosec = divmod(t0 + i * 1_000_000, 10**9)
        out.append(("/robot/joint_states", "sensor_msgs/msg/JointState", t0 + i * 1_000_000,
                    t0 + i * 1_000_000, encode(js)))
        if i % 10 == 0 and len(out) < n:
            img = Image(height=20, width=4, encoding="64FC1", step=32,
                        data=rng.standard_normal((20, 4)).tobytes())
            out.append(("/emg/raw", "sensor_msgs/msg/Image", t0 + i * 1_000_000 + 1,
                        t0 + i * 1_000_000 + 1, encode(img)))
        i += 1
    return out


def bench_write(n: int, repeat: int) -> list[dict]:
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin
    from rosbags.rosbag2 import Writer as RosbagsWriter
    from rosbags.typesys import Stores, get_typestore

    from dmp_impedance.bags.qos import OfferedQos

    from dmp_impedance.bags.writer import BagWriter

    msgs = _messages(n)
    ts = get_typestore(Stores.ROS2_JAZZY)
    tmp = Path(tempfile.mkdtemp(prefix="bagbench_"))
    results = []

    def ours(compression: str) -> tuple[float, int]:
        path = tmp / f"ours_{compression}"
        t = time.perf_counter()
        with BagWriter(path, compression=compression) as w:
            ids = {}
            for topic, type_name, *_ in msgs[:2]:
                ids[topic] = w.add_topic(topic, type_name, qos_profiles=[OfferedQos()])
            write = w.write_id
            for topic, _t, log, pub, data in msgs:
                write(ids[topic], log, data, pub)
        dt = time.perf_counter() - t
        size = sum(p.stat().st_size for p in path.iterdir())
        shutil.rmtree(path)
        return dt, size

    def theirs(compression: str) -> tuple[float, int]:
        path = tmp / f"rosbags_{compression}"
        t = time.perf_counter()
        w = RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compression == "zstd":
            w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        with w:
            conns = {}
            for topic, type_name, *_ in msgs[:2]:
                conns[topic] = w.add_connection(topic, type_name, typestore=ts)
            write = w.write
            for topic, _t, log, _pub, data in msgs:
                write(conns[topic], log, data)
        dt = time.perf_counter() - t
        size = sum(p.stat().st_size for p in path.rglob("*") if p.is_file())
        shutil.rmtree(path)
        return dt, size

    def plain_mcap(compression: str) -> tuple[float, int]:
        from mcap.writer import CompressionType, Writer

        path = tmp / f"mcap_{compression}.mcap"
        t = time.perf_counter()
        with open(path, "wb") as f:
            w = Writer(f, compression=CompressionType.ZSTD if compression == "zstd"
                       else CompressionType.NONE)
            w.start(profile="ros2", library="bench")
            ids = {}
            for topic, type_name, *_ in msgs[:2]:
                sid = w.register_schema(type_name, "ros2msg", b"")
                ids[topic] = w.register_channel(topic, "cdr", sid, {})
            add = w.add_message
            for topic, _t, log, pub, data in msgs:
                add(ids[topic], log_time=log, data=data, publish_time=pub)
            w.finish()
        dt = time.perf_counter() - t
        size = path.stat().st_size
        path.unlink()
        return dt, size

    for name, fn, comp in (("mcap Writer (reference)", plain_mcap, "none"),
                           ("dmp_impedance BagWriter", ours, "none"),
                           ("rosbags Writer (mcap, v9)", theirs, "none"),
                           ("dmp_impedance BagWriter", ours, "zstd"),
                           ("rosbags Writer (mcap, v9)", theirs, "zstd")):
        runs = [fn(comp) for _ in range(repeat)]
        dt = statistics.median(r[0] for r in runs)
        results.append({"writer": name, "compression": comp, "seconds": dt,
                        "rate": n / dt, "size": runs[0][1], "runs": [r[0] for r in runs]})
        print(f"  write {name:28s} {comp:5s} {dt:.3f} s  {n / dt:,.0f} msg/s", flush=True)
    shutil.rmtree(tmp, ignore_errors=True)
    return results


def _cpu_seconds(pid: int) -> float:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def run_recorder(js_rate: float, duration: float, workdir: Path, domain: int,
                 pub_depth: int = 0, publishers: int = 1, code: str = "") -> dict:
    """One recorder run: ``publishers`` load publisher processes share ``js_rate`` (topics
    /robot/joint_states, /robot/joint_states_1, ...; EMG from the first), KEEP_LAST ``pub_depth``
    (0: 2 s of each one's rate). ``code``: a checkout whose bag_recorder and DDS profile are used
    (default: this one); the publishers always run this checkout's load publisher."""
    env = isolated_env(domain)
    profile = Path(code or ROOT) / "config" / "dds" / "dmp_impedance.xml"
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = env["FASTDDS_DEFAULT_PROFILES_FILE"] = str(profile)
    rec_env = dict(env, PYTHONPATH=code) if code else env
    per_rate = js_rate / publishers
    depth = pub_depth or max(1000, int(2.0 * per_rate))
    out = workdir / f"rec_{int(js_rate)}_{int(duration)}"
    rec = start_process([executable("bag_recorder"), "--ros-args", "-p", f"output:={out}", "-p",
                         "topics:=[/robot/joint_states*, /emg/raw]"], rec_env, out.with_name(out.name + ".log"))
    pubs = []
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)   # the publishers' CPU, once reaped
    try:
        for k in range(publishers):
            topic = "/robot/joint_states" + (f"_{k}" if k else "")
            pubs.append(subprocess.Popen(
                load_publisher_command("--js-topic", topic, "--js-rate", str(per_rate), "--emg-rate",
                                       "100" if k == 0 else "0", "--duration", str(duration),
                                       "--depth", str(depth)),
                env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
        outs = [p.communicate(timeout=duration + 120) for p in pubs]
        cpu = _cpu_seconds(rec.pid)
        children1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    finally:
        for p in pubs:
            if p.poll() is None:
                p.kill()
        stop_process(rec, signal.SIGINT, 60.0)
    results = []
    for stdout, stderr in outs:
        line = [x for x in stdout.splitlines() if x.startswith("{")]
        results.append(json.loads(line[-1]) if line else {"error": stderr[-500:]})
    from dmp_impedance.bags.reader import bag_info

    info = bag_info(out)
    counts = {t.name: t.message_count for t in info.topics}
    sent = {"js": sum(r.get("counts", {}).get("js", 0) for r in results),
            "emg": sum(r.get("counts", {}).get("emg", 0) for r in results)}
    ok = all("counts" in r for r in results)
    recorded = {"js": sum(n for t, n in counts.items() if t.startswith("/robot/joint_states")),
                "emg": counts.get("/emg/raw", 0)}
    total = sum(sent.values())
    elapsed = max((r.get("elapsed", duration) for r in results), default=duration)
    shutil.rmtree(out, ignore_errors=True)
    return {"js_rate": js_rate, "duration": duration, "sent": sent, "recorded": recorded,
            "pub_depth": depth, "publishers": publishers, "load": os.getloadavg()[0],
            "acked": all(r.get("acked") for r in results), "zero_loss": ok and total > 0 and recorded == sent,
            "aggregate_rate": total / elapsed if elapsed else 0.0, "elapsed": elapsed,
            "max_late": max((r.get("max_late") or 0 for r in results), default=0),
            "recorder_cpu_s": cpu,
            "recorder_cpu_pct": 100.0 * cpu / elapsed if elapsed else float("nan"),
            # all load publishers together, whole process lifetimes (start-up and the ack wait too)
            "publishers_cpu_s": (children1.ru_utime + children1.ru_stime
                                 - children0.ru_utime - children0.ru_stime),
            "error": next((r["error"] for r in results if "error" in r), None)}


def machine() -> dict:
    cpu = cpu_model() or "unknown"
    vers = {}
    for pkg in ("mcap", "rosbags", "zstandard", "ros-jazzy-rclpy"):
        try:
            vers[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            vers[pkg] = "?"
    return {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "cpu": cpu,
            "cores": os.cpu_count(), "kernel": platform.release(),
            "python": platform.python_version(), "versions": vers,
            "load": os.getloadavg()}


def report(m: dict, writes: list[dict], steps: list[dict], sustained: list[dict],
           n: int) -> str:
    lines = ["# bag benchmark results (issue 3, item 6)", "",
             f"Generated by `benchmarks/bag_bench.py` on {m['date']}.", "",
             f"Machine: {m['cpu']}, {m['cores']} cores, Linux {m['kernel']}, Python {m['python']}; "
             + ", ".join(f"{k} {v}" for k, v in m["versions"].items())
             + f". Load average at start: {m['load'][0]:.2f} / {m['load'][1]:.2f} / "
             f"{m['load'][2]:.2f} (other test sessions shared the machine).", "",
             f"## Write speed: {n:,} pre-serialized messages (JointState 1 kHz + EMG chunk 100 Hz)",
             "", "| writer | chunk compression | median time (s) | msg/s | file size (MB) | runs (s) |",
             "|---|---|---|---|---|---|"]
    for r in writes:
        lines.append(f"| {r['writer']} | {r['compression']} | {r['seconds']:.3f} | "
                     f"{r['rate']:,.0f} | {r['size'] / 1e6:.2f} | "
                     + ", ".join(f"{x:.3f}" for x in r["runs"]) + " |")
    lines += ["", "## Recorder: zero-loss throughput (bag_recorder with default parameters)",
              "", "JointState at the given rate (shared by 'pubs' rclpy publisher processes, one "
              "topic each) plus 100 Hz EMG chunks (RELIABLE, KEEP_LAST = pub depth, each); the "
              "recorder subscribes RELIABLE, KEEP_LAST(qos_depth, default 60000). Pass = every "
              "published message is in the bag. "
              "'aggregate sent' is what the publisher achieved (sent / its loop time); "
              "'max lateness' is the publisher's worst delay against its schedule (it then "
              "catches up in a burst). Load = 1-min load average after the run.", "",
              "| JointState rate (Hz) | duration (s) | aggregate sent (msg/s) | sent js/emg | "
              "recorded js/emg | zero loss | recorder CPU (%) | pubs | publishers' CPU (s) | pub depth | "
              "publisher max lateness (ms) | load |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for s in steps + sustained:
        sent = s["sent"]
        lines.append(
            f"| {s['js_rate']:.0f} | {s['duration']:.0f} | {s['aggregate_rate']:,.0f} | "
            f"{sent.get('js', 0)}/{sent.get('emg', 0)} | {s['recorded']['js']}/{s['recorded']['emg']} | "
            f"{'yes' if s['zero_loss'] else 'NO'} | {s['recorder_cpu_pct']:.0f} | "
            f"{s['publishers']} | {s['publishers_cpu_s']:.1f} | {s['pub_depth']} | "
            f"{1000 * (s['max_late'] or 0):.1f} | {s['load']:.1f} |")
    for s in sustained:
        lines += ["", f"**Sustained {s['duration']:.0f} s run at {s['js_rate']:.0f} Hz "
                  f"JointState + 100 Hz EMG:** {s['aggregate_rate']:,.0f} msg/s aggregate, "
                  f"{'zero loss' if s['zero_loss'] else 'LOSS'} "
                  f"({sum(s['recorded'].values())} of {sum(s['sent'].values())} "
                  "messages recorded)."]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=100_000, help="messages for the write benchmark")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--rates", default="2000,5000,8000,12000",
                    help="JointState rates [Hz] to try (ascending)")
    ap.add_argument("--step-duration", type=float, default=10.0)
    ap.add_argument("--sustain", type=float, default=60.0, help="0 = skip the sustained run")
    ap.add_argument("--sustain-rates", default="",
                    help="JointState rates [Hz] for the sustained run, descending; the first "
                    "with zero loss ends the search (default: the best step rate)")
    ap.add_argument("--pub-depth", type=int, default=0,
                    help="publisher KEEP_LAST depth (0: 2 s of each publisher's rate)")
    ap.add_argument("--publishers", type=int, default=1,
                    help="load publisher processes sharing the JointState rate (one topic each)")
    ap.add_argument("--code", default="", help="checkout whose bag_recorder and DDS profile are "
                    "measured (e.g. previous main); the load publishers are this checkout's")
    ap.add_argument("--skip-write", action="store_true", help="only the recorder runs")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "BAG_RESULTS.md"))
    args = ap.parse_args()
    m = machine()
    print(f"machine: {m}", flush=True)
    writes = [] if args.skip_write else bench_write(args.n, args.repeat)
    workdir = Path(tempfile.mkdtemp(prefix="bagbench_rec_"))
    domain = random.randrange(200, 230)
    steps = []
    best = None
    for rate in [float(r) for r in args.rates.split(",") if r]:
        s = run_recorder(rate, args.step_duration, workdir, domain, args.pub_depth, args.publishers, args.code)
        steps.append(s)
        print(f"  recorder {rate:.0f} Hz: {s}", flush=True)
        if s["zero_loss"]:
            best = rate
        else:
            break
    sustained = []
    if args.sustain > 0:
        if args.sustain_rates:
            candidates = [float(r) for r in args.sustain_rates.split(",") if r]
        else:
            candidates = [best] if best is not None else []
        for rate in candidates:  # descending: stop at the first rate with zero loss
            s = run_recorder(rate, args.sustain, workdir, domain, args.pub_depth, args.publishers, args.code)
            sustained.append(s)
            print(f"  sustained {rate:.0f} Hz: {s}", flush=True)
            if s["zero_loss"]:
                break
    text = report(m, writes, steps, sustained, args.n)
    Path(args.out).write_text(text)
    print(text)
    shutil.rmtree(workdir, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
