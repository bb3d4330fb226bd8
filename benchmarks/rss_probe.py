"""RSS / tracemalloc probe of ``fake_baxter`` alone (issue 8: soak RSS growth < 1 MB / 10 min).

Two processes only: this probe and one fake_baxter child, on their own domain (default 150) with
localhost discovery. The probe optionally streams TORQUE commands at 1 kHz on
/robot/limb/left/joint_command, optionally subscribes (raw, no deserialisation) to the node's
streams (and /clock), and samples /proc/PID/status (VmRSS, RssAnon, RssFile, RssShmem) every
``--every`` s. With ``--tracemalloc`` the child runs under tracemalloc and writes the top
allocation growth sites versus a baseline taken after the warm-up to ``OUT/tracemalloc.txt``.
At the end the child is sent SIGUSR1 (it calls glibc ``malloc_trim(0)`` and logs RSS before and
after: freed-but-cached heap shows up as a drop) and then SIGINT.

    .venv/bin/python benchmarks/rss_probe.py run --minutes 10 --torque --subscribe --out /tmp/rss_ts
    .venv/bin/python benchmarks/rss_probe.py run --minutes 10 --out /tmp/rss_idle       # node alone
    .venv/bin/python benchmarks/rss_probe.py run --minutes 10 --torque --tracemalloc --out /tmp/rss_tm

Extra environment for the child (e.g. ``MALLOC_ARENA_MAX=2``) is passed with ``--env K=V``.
Output: ``OUT/rss.csv`` (t_s, vmrss, anon, file, shmem in MB), ``OUT/summary.json``, the child's
log ``OUT/fake_baxter.log``.
"""
from __future__ import annotations

import argparse
import ctypes
import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

FIELDS = ("VmRSS", "RssAnon", "RssFile", "RssShmem")


def status_mb(pid: int | str = "self") -> dict[str, float]:
    out = {k: math.nan for k in FIELDS}
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            k, _, v = line.partition(":")
            if k in out:
                out[k] = int(v.split()[0]) / 1024.0
    except OSError:
        pass
    return out


# --------------------------------------------------------------------------- child: the node
def child(args: argparse.Namespace) -> None:
    import tracemalloc

    out = Path(args.out)
    if args.tracemalloc:
        tracemalloc.start(args.frames)
    from dmp_impedance.nodes import fake_baxter

    libc = ctypes.CDLL("libc.so.6")

    def trim(_signum, _frame) -> None:
        before = status_mb()
        libc.malloc_trim(0)
        after = status_mb()
        print(f"[rss_probe] malloc_trim(0): VmRSS {before['VmRSS']:.2f} -> {after['VmRSS']:.2f} MB, "
              f"RssAnon {before['RssAnon']:.2f} -> {after['RssAnon']:.2f} MB", flush=True)

    if args.tracemalloc:
        def dumper() -> None:
            time.sleep(args.baseline)
            base = tracemalloc.take_snapshot()
            flt = (tracemalloc.Filter(False, tracemalloc.__file__),
                   tracemalloc.Filter(False, "<frozen importlib._bootstrap>"))
            base = base.filter_traces(flt)
            t0 = time.monotonic()
            with open(out / "tracemalloc.txt", "w") as f:
                traced = tracemalloc.get_traced_memory()[0] / 1e6
                f.write(f"baseline at {args.baseline:.0f} s: traced {traced:.3f} MB\n")
                f.flush()
                while True:
                    time.sleep(args.trace_every)
                    snap = tracemalloc.take_snapshot().filter_traces(flt)
                    cur, peak = tracemalloc.get_traced_memory()
                    st = status_mb()
                    f.write(f"\n=== +{time.monotonic() - t0:.0f} s after baseline: traced {cur / 1e6:.3f} MB "
                            f"(peak {peak / 1e6:.3f}), VmRSS {st['VmRSS']:.2f} RssAnon {st['RssAnon']:.2f} "
                            f"RssShmem {st['RssShmem']:.2f} MB\n")
                    diff = snap.compare_to(base, "lineno")
                    tot = sum(d.size_diff for d in diff)
                    f.write(f"sum of size_diff: {tot / 1e3:+.1f} kB\n")
                    for d in diff[:12]:
                        f.write(f"  {d}\n")
                    for d in snap.compare_to(base, "traceback")[:3]:
                        f.write(f"  -- {d.size_diff / 1e3:+.1f} kB, {d.count_diff:+d} blocks:\n")
                        for line in d.traceback.format()[-2 * args.frames:]:
                            f.write(f"     {line}\n")
                    f.flush()

        threading.Thread(target=dumper, name="tracemalloc-dump", daemon=True).start()
    signal.signal(signal.SIGUSR1, trim)   # run_node installs SIGINT/SIGTERM only
    sys.argv = ["fake_baxter"]
    fake_baxter.main()


# --------------------------------------------------------------------------- probe side
def run(args: argparse.Namespace) -> dict:
    import numpy as np
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
    from sensor_msgs.msg import JointState

    from dmp_impedance import topics
    from dmp_impedance.nodes.qos import COMMAND_QOS, LATCHED_QOS, STREAM_QOS

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, ROS_DOMAIN_ID=str(args.domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    for kv in args.env:
        k, _, v = kv.partition("=")
        env[k] = v
    os.environ["ROS_DOMAIN_ID"] = str(args.domain)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    cmd = [sys.executable, __file__, "child", "--out", str(out), "--baseline", str(args.baseline),
           "--trace-every", str(args.trace_every), "--frames", str(args.frames)]
    if args.tracemalloc:
        cmd.append("--tracemalloc")
    log = open(out / "fake_baxter.log", "w")  # noqa: SIM115 - the child's log, open while it runs
    proc = subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)
    rclpy.init(domain_id=args.domain)
    node = rclpy.create_node("rss_probe")
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    counts = {}
    if args.subscribe:
        subs = [(JointState, topics.JOINT_STATES, STREAM_QOS), (PoseStamped, topics.LEFT_ENDPOINT_POSE, STREAM_QOS),
                (TwistStamped, topics.LEFT_ENDPOINT_TWIST, STREAM_QOS),
                (WrenchStamped, topics.LEFT_ENDPOINT_WRENCH, STREAM_QOS),
                (JointState, topics.LEFT_GRAVITY_TORQUES, STREAM_QOS),
                (DiagnosticStatus, topics.ROBOT_STATE, LATCHED_QOS)]
        if args.clock:
            subs.append((Clock, topics.CLOCK, QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                                         reliability=ReliabilityPolicy.RELIABLE,
                                                         durability=DurabilityPolicy.VOLATILE)))
        for typ, name, qos in subs:
            counts[name] = 0

            def cb(_m, name=name) -> None:
                counts[name] += 1
            node.create_subscription(typ, name, cb, qos, raw=True)
    running = True
    n_cmd = [0]

    def streamer() -> None:
        pub = node.create_publisher(JointState, topics.LEFT_JOINT_COMMAND, COMMAND_QOS)
        m = JointState()
        m.name = list(topics.LEFT_JOINT_NAMES)
        t0 = time.monotonic()
        k = 0
        while running:
            k += 1
            s = 0.3 * math.sin(2 * math.pi * 0.5 * k * 1e-3)
            m.effort = [s, -s, s, -s, 0.1 * s, -0.1 * s, 0.1 * s]
            pub.publish(m)
            n_cmd[0] += 1
            d = t0 + k * 1e-3 - time.monotonic()
            if d > 0:
                time.sleep(d)
            elif d < -0.1:        # starved: do not burst
                t0, k = time.monotonic(), 0

    th = threading.Thread(target=streamer, daemon=True) if args.torque else None
    rows = []
    t_start = time.monotonic()
    try:
        while time.monotonic() - t_start < 2.0:
            ex.spin_once(timeout_sec=0.05)
        if th is not None:
            th.start()
        nxt = time.monotonic()
        while time.monotonic() - t_start < args.minutes * 60.0:
            if proc.poll() is not None:
                raise SystemExit(f"fake_baxter exited with {proc.returncode}; see {out / 'fake_baxter.log'}")
            ex.spin_once(timeout_sec=0.05)
            if time.monotonic() >= nxt:
                nxt += args.every
                st = status_mb(proc.pid)
                rows.append((time.monotonic() - t_start, *(st[k] for k in FIELDS)))
                with open(out / "rss.csv", "w") as f:
                    f.write("t_s,vmrss_mb,anon_mb,file_mb,shmem_mb\n")
                    f.writelines(",".join(f"{x:.3f}" for x in r) + "\n" for r in rows)
        proc.send_signal(signal.SIGUSR1)
        t = time.monotonic()
        while time.monotonic() - t < 1.5:
            ex.spin_once(timeout_sec=0.05)
        st = status_mb(proc.pid)
        after_trim = st["VmRSS"]
    finally:
        running = False
        if th is not None and th.is_alive():
            th.join(1.0)
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        log.close()
    arr = np.array(rows)
    res: dict = {"config": {"torque": args.torque, "subscribe": args.subscribe, "clock": args.clock,
                            "tracemalloc": args.tracemalloc, "env": args.env, "minutes": args.minutes},
                 "commands_sent": n_cmd[0], "messages_received": counts,
                 "vmrss_after_malloc_trim_mb": after_trim}
    at = {}
    for m in (1, 2, 5, 10, 15, 20, 30):
        i = np.searchsorted(arr[:, 0], m * 60.0 - args.every / 2)
        if i < len(arr):
            at[f"{m} min"] = {k: round(float(arr[i, j + 1]), 2) for j, k in enumerate(FIELDS)}
    res["rss_at"] = at

    def slope(a: np.ndarray, col: int) -> float:
        return float(np.polyfit(a[:, 0], a[:, col], 1)[0] * 600.0) if len(a) >= 4 else math.nan
    half = arr[len(arr) // 2:]
    late = arr[arr[:, 0] >= 300.0]
    res["slope_mb_per_10min"] = {
        "second_half": {k: round(slope(half, j + 1), 3) for j, k in enumerate(FIELDS)},
        "after_5_min": {k: round(slope(late, j + 1), 3) for j, k in enumerate(FIELDS)},
        "first_5_min": {k: round(slope(arr[arr[:, 0] < 300.0], j + 1), 3) for j, k in enumerate(FIELDS)},
    }
    (out / "summary.json").write_text(json.dumps(res, indent=1))
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("role", choices=("run", "child"))
    ap.add_argument("--out", default="/tmp/rss_probe")
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--every", type=float, default=10.0, help="RSS sampling period [s]")
    ap.add_argument("--torque", action="store_true", help="stream TORQUE commands at 1 kHz")
    ap.add_argument("--subscribe", action="store_true", help="subscribe to the node's streams (raw)")
    ap.add_argument("--clock", action="store_true", help="with --subscribe: also /clock (1 kHz)")
    ap.add_argument("--tracemalloc", action="store_true")
    ap.add_argument("--frames", type=int, default=4, help="tracemalloc traceback depth")
    ap.add_argument("--baseline", type=float, default=60.0, help="tracemalloc baseline after this long [s]")
    ap.add_argument("--trace-every", type=float, default=120.0, help="tracemalloc diff period [s]")
    ap.add_argument("--domain", type=int, default=150)
    ap.add_argument("--env", action="append", default=[], help="K=V for the child's environment")
    args = ap.parse_args()
    if args.role == "child":
        child(args)
    else:
        print(json.dumps(run(args), indent=1))


if __name__ == "__main__":
    main()
