"""Benchmark of the fake Baxter: physics-only real-time factor, and the running node.

    .venv/bin/python benchmarks/baxter_bench.py [--seconds 20] [--out benchmarks/BAXTER_RESULTS.md]

1. physics only (no ROS): mean time per 1 ms step of ArmSimulator in position mode, torque mode,
   and torque mode with the knife in contact (best of 7 runs, the machine is shared) ->
   real-time factor = 1 ms / step time;
2. the fake_baxter node at real_time_factor 1 on a private DDS domain, idle and with a 1 kHz
   torque-command stream (what impedance_bridge sends): joint_states period jitter p99
   (measured inside the node at publication, reported on /robot/state) and the receiver-side
   period jitter, and the node's CPU use (utime + stime from /proc over the window).
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import random
import sys
import threading
import time
from pathlib import Path

import numpy as np

from dmp_impedance.cut_prediction import with_material
from dmp_impedance.robot.baxter import LeftArm
from dmp_impedance.robot.physics import POSITION_MODE, TORQUE_MODE, ArmSimulator
from dmp_impedance.robot.task import CuttingObject, CuttingTask, reference_cut
from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, start_process, stop_process
from dmp_impedance.testing.ros_env import apply_to_process, isolated_env

ROOT = Path(__file__).resolve().parent.parent


def _best(sim: ArmSimulator, n: int, repeats: int) -> float:
    """Best (least disturbed) mean time per step over ``repeats`` runs of ``n`` steps [s]."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        sim.step(n)
        best = min(best, (time.perf_counter() - t0) / n)
    return best


def physics_only(n: int = 4000, repeats: int = 7) -> dict[str, float]:
    arm = LeftArm()
    out = {}
    sim = ArmSimulator(arm)
    sim.speed_ratio = 0.01
    sim.command(POSITION_MODE, sim.q + 1.0)        # reference keeps moving for the whole run
    out["position mode"] = _best(sim, n, repeats)
    sim = ArmSimulator(arm)
    sim.command_timeout = 0.0
    sim.command(TORQUE_MODE, np.full(7, 0.01))
    out["torque mode"] = _best(sim, n, repeats)
    # the edge never cuts (huge toughness): edge contact, kerf wall and flank friction every step
    hard = with_material(CuttingObject.load("hard_object"), toughness=1e9)
    _, q = reference_cut(arm, hard.motion)
    task = CuttingTask(hard, arm)
    tip = arm.fk(q[-1])[:3, 3]
    task.front_z = tip[2] + 0.001                    # 1 mm indentation of the (virtual) block
    task.engaged, task.kerf_y, task.kerf_x0 = True, tip[1], tip[0]
    task.anchor[:] = (tip[0], tip[2])
    sim = ArmSimulator(arm, q0=q[-1], contact=task)
    sim.command_timeout = 0.0
    sim.command(TORQUE_MODE, np.zeros(7))
    out["torque mode + knife in contact"] = _best(sim, n, repeats)
    return out


def _stat_cpu(raw: str) -> tuple[str, float]:
    """(name, utime + stime [s]) from the text of a /proc .../stat file."""
    f = raw.rsplit(")", 1)[1].split()
    return raw[raw.index("(") + 1:raw.rindex(")")], (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int) -> float:
    return _stat_cpu(open(f"/proc/{pid}/stat").read())[1]


def thread_cpu_seconds(pid: int) -> dict[str, float]:
    """CPU seconds (utime + stime) per thread name of process ``pid`` (same names summed)."""
    out: dict[str, float] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            name, secs = _stat_cpu(Path(f"/proc/{pid}/task/{tid}/stat").read_text())
        except OSError:
            continue
        out[name] = out.get(name, 0.0) + secs
    return out


def node_run(seconds: float, commands: bool, extra: tuple[str, ...] = ()) -> dict[str, float]:
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import JointState

    from dmp_impedance import topics
    from dmp_impedance.nodes.qos import COMMAND_QOS, LATCHED_QOS, STREAM_QOS

    env = isolated_env(random.randrange(200, 232))
    apply_to_process(env)
    proc = start_process([executable("fake_baxter"), "--ros-args", "-p", "command_timeout:=0.5", *extra], env,
                         Path(os.devnull))
    probe = ProbeNode("baxter_bench")
    recv = probe.record(JointState, topics.JOINT_STATES, STREAM_QOS, lambda _m: time.monotonic())
    state: dict[str, str] = {}
    probe.node.create_subscription(DiagnosticStatus, topics.ROBOT_STATE,
                                   lambda m: state.update({kv.key: kv.value for kv in m.values}), LATCHED_QOS)
    pub = probe.node.create_publisher(JointState, topics.LEFT_JOINT_COMMAND, COMMAND_QOS)
    probe.spin_in_background()
    stop = threading.Event()

    def command_stream() -> None:
        msg = JointState(name=list(topics.LEFT_JOINT_NAMES), effort=[0.0] * 7)
        nxt = time.monotonic()
        while not stop.is_set():
            pub.publish(msg)
            nxt += 0.001
            d = nxt - time.monotonic()
            if d > 0:
                time.sleep(d)
    try:
        probe.spin_until(lambda: len(recv) >= 50, 20)
        cmd_thread = threading.Thread(target=command_stream, daemon=True)
        if commands:
            cmd_thread.start()
        time.sleep(2.0)
        c0, w0, i0 = cpu_seconds(proc.pid), time.monotonic(), len(recv)
        th0 = thread_cpu_seconds(proc.pid)
        acc0 = int(state.get("commands_accepted", "0"))
        time.sleep(seconds)
        c1, w1 = cpu_seconds(proc.pid), time.monotonic()
        th1 = thread_cpu_seconds(proc.pid)
        per_thread = {k: 100.0 * (v - th0.get(k, 0.0)) / (w1 - w0) for k, v in th1.items()}
        r = np.diff(np.array(recv[i0:]))
        return {
            "cpu_percent_of_one_core": 100.0 * (c1 - c0) / (w1 - w0),
            "node_jitter_p99_ms": float(state.get("joint_states_jitter_p99_ms", "nan")),
            "recv_period_p50_ms": 1e3 * float(np.median(r)),
            "recv_jitter_p99_ms": 1e3 * float(np.percentile(np.abs(r - 0.01), 99)),
            "rtf_measured": float(state.get("real_time_factor_measured", "nan")),
            "overruns": float(state.get("overruns", "nan")),
            "commands_per_s": (int(state.get("commands_accepted", "0")) - acc0) / (w1 - w0),
            "threads": ", ".join(f"{k} {v:.1f}" for k, v in sorted(per_thread.items(), key=lambda kv: -kv[1])
                                 if v >= 0.05),
        }
    finally:
        stop.set()
        stop_process(proc, timeout=5.0)
        probe.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=20.0, help="measurement window per node run [s]")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "BAXTER_RESULTS.md"),
                    help="markdown file to (over)write with this run's tables")
    ap.add_argument("--busy-only", action="store_true",
                    help="only the node with the 1 kHz torque stream (print it, write nothing)")
    args = ap.parse_args()
    if args.busy_only:
        print(node_run(args.seconds, commands=True))
        return 0
    phys = physics_only()
    idle = node_run(args.seconds, commands=False)
    busy = node_run(args.seconds, commands=True)
    busy_rt = node_run(args.seconds, commands=True, extra=("-p", "realtime_priority:=50"))
    load = os.getloadavg()
    lines = [
        "# fake_baxter benchmark results", "",
        f"- date: {dt.datetime.now(dt.timezone.utc):%Y-%m-%d %H:%M} UTC",
        f"- machine: {platform.node()}, {platform.platform()}, {os.cpu_count()} CPUs, "
        f"{platform.processor() or platform.machine()}, Python {platform.python_version()}",
        f"- load average at the end: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} "
        "(other sessions share the machine: node figures are upper bounds)",
        f"- command: `.venv/bin/python benchmarks/baxter_bench.py --seconds {args.seconds:g}`", "",
        "## Physics only (ArmSimulator, dt = 1 ms, one thread; best of 7 runs of 4000 steps)", "",
        "| case | time per step (us) | real-time factor |", "|---|---|---|",
    ]
    for k, v in phys.items():
        lines.append(f"| {k} | {v * 1e6:.1f} | {1e-3 / v:.0f}x |")
    lines += ["", "Target: >= 30x real time.", "",
              "## fake_baxter node at real_time_factor 1 (joint_states 100 Hz, /clock every 1 ms)", "",
              "| run | CPU (% of one core) | jitter p99 in node (ms) | jitter p99 at receiver (ms) | "
              "receive period p50 (ms) | measured RTF | overruns | commands/s |",
              "|---|---|---|---|---|---|---|---|"]
    for name, r in (("idle", idle), ("1 kHz torque commands", busy),
                    ("1 kHz torque commands, realtime_priority 50", busy_rt)):
        lines.append(f"| {name} | {r['cpu_percent_of_one_core']:.1f} | {r['node_jitter_p99_ms']:.2f} | "
                     f"{r['recv_jitter_p99_ms']:.2f} | {r['recv_period_p50_ms']:.2f} | {r['rtf_measured']:.3f} | "
                     f"{r['overruns']:.0f} | {r['commands_per_s']:.0f} |")
    lines += ["", "CPU by thread (% of one core; `physics` = physics + command thread, `fake_baxter` = the "
              "executor's main thread, the rest are Fast DDS's):", ""]
    for name, r in (("idle", idle), ("1 kHz torque commands", busy)):
        lines.append(f"- {name}: {r['threads']}")
    lines += ["", "Targets: joint_states period jitter p99 <= 2 ms, CPU <= 25 % of one core at 1x.",
              "Jitter in node = |wall period between publications - 10 ms|, last 1000 publications.", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
