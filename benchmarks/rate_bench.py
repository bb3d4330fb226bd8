"""The bridge's control rate and jitter, and every node's CPU, in the real-time demo (issue 18).

One run = ``dmp-impedance demo --realtime`` (demonstration, training, three trials; every node
its own process over Fast DDS) with one code tree first on ``PYTHONPATH``; several trees are
run in alternation (A B A B ...), so that two versions are compared in the same session.
Optionally ``--busy N`` busy loops (``while True: pass`` processes) run beside it.

Per run it reports:

* **bridge rate**: from each trial's impedance_bridge log line ``sent N torque commands;
  control periods skipped M``: rate = N / (N + M) of the nominal 1 kHz (a skipped period is
  one whose deadline had passed when the control loop came round);
* **jitter**: from each trial bag, the ``publish_time`` (DDS source timestamp, taken by the
  writer at publication) of consecutive ``/robot/limb/left/joint_command`` messages: p99 of
  ``|dt - 1 ms|`` over every interval, and the count of intervals > 1.5 ms (the recorder is
  a reliable subscriber; a command it did not get would show as a long interval too);
* **CPU per node**: /proc/<pid>/stat utime + stime of every process the demo starts (sampled
  every 0.2 s; the last sample before the process exits), divided by its lifetime, averaged
  per executable over the run (% of one core).

Run:  .venv/bin/python benchmarks/rate_bench.py --code new=. --code old=/path/to/old/checkout \
          --pairs 3 [--busy 1] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from host_info import cpu_model

CLK_TCK = os.sysconf("SC_CLK_TCK")
COMMAND_TOPIC = "/robot/limb/left/joint_command"
NODES = ("fake_baxter", "impedance_bridge", "dmp_planner", "bag_recorder", "teleop_demonstrator",
         "emg_publisher", "stiffness_estimator", "dmp-impedance")
SENT_RE = re.compile(r"sent (\d+) torque commands; control periods skipped (\d+)"
                     r"(?: \((\d+) after the first command\))?(?:; wake-up lateness p50 ([\d.]+) ms, p99 ([\d.]+) ms)?"
                     r"(?:; work per period p50 ([\d.]+) ms, p99 ([\d.]+) ms)?")


def _stat(pid: int) -> tuple[int, int, float] | None:
    """(ppid, utime + stime [ticks], starttime [s since boot]) of ``pid``."""
    try:
        raw = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = raw[raw.rindex(")") + 2:].split()
    return int(fields[1]), int(fields[11]) + int(fields[12]), int(fields[19]) / CLK_TCK


def _name(pid: int) -> str:
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return ""
    for a in argv[:2]:
        base = a.decode(errors="replace").rsplit("/", 1)[-1]
        if base in NODES:
            return base
    return ""


def _uptime() -> float:
    return float(Path("/proc/uptime").read_text().split()[0])


def run_demo(code: Path, out: Path, busy: int, domain: int) -> dict:
    """One real-time demo with ``code`` first on PYTHONPATH; its figures."""
    env = dict(os.environ, PYTHONPATH=str(code), ROS_DOMAIN_ID=str(domain))
    exe = str(Path(sys.executable).parent / "dmp-impedance")
    busy_procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    load_before = os.getloadavg()[0]
    t0 = time.monotonic()
    demo = subprocess.Popen([exe, "demo", "--realtime", "--out", str(out), "--domain-id", str(domain)],
                            env=env, cwd="/tmp", stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    seen: dict[int, list] = {}          # pid -> [name, ticks, start, last_seen]
    try:
        while demo.poll() is None:
            now = _uptime()
            tree = {demo.pid}
            for d in os.listdir("/proc"):
                if not d.isdigit():
                    continue
                pid = int(d)
                st = _stat(pid)
                if st is None or (st[0] not in tree and pid not in seen):
                    continue
                tree.add(pid)
                entry = seen.setdefault(pid, [_name(pid) if pid != demo.pid else "dmp-impedance", 0, st[2], now])
                entry[1], entry[3] = st[1], now
            time.sleep(0.2)
    finally:
        for b in busy_procs:
            b.kill()
            b.wait()
    wall = time.monotonic() - t0
    text = demo.stdout.read().decode(errors="replace") if demo.stdout else ""
    if demo.returncode != 0:
        raise RuntimeError(f"demo failed ({demo.returncode}):\n{text[-2000:]}")
    cpu: dict[str, list[float]] = {}
    for name, ticks, start, last in seen.values():
        if name and last - start > 1.0:
            cpu.setdefault(name, [0.0, 0.0])
            cpu[name][0] += ticks / CLK_TCK
            cpu[name][1] += last - start
    sent = skipped = skipped_cmd = 0
    late_p99, work_p99 = [], []
    for log in sorted((out / "logs").glob("*impedance_bridge*.log")):
        for m in SENT_RE.finditer(log.read_text(errors="replace")):
            sent += int(m.group(1))
            skipped += int(m.group(2))
            if m.group(3):
                skipped_cmd += int(m.group(3))
            if m.group(5):
                late_p99.append(float(m.group(5)))
            if m.group(7):
                work_p99.append(float(m.group(7)))
    intervals = []
    for bag in sorted((out / "bags").glob("trial_*")):
        intervals.append(command_intervals(bag))
    dt = np.concatenate(intervals) if intervals else np.zeros(0)
    dev = np.abs(dt - 1e-3)
    return {
        "wall_s": round(wall, 1), "load_before": round(load_before, 2), "busy": busy,
        "commands_sent": sent, "periods_skipped": skipped,
        "rate_pct": round(100.0 * sent / max(1, sent + skipped), 2),
        "periods_skipped_commanding": skipped_cmd,
        "rate_commanding_pct": round(100.0 * sent / max(1, sent + skipped_cmd), 2),
        "intervals": int(len(dt)),
        "jitter_p50_ms": round(float(np.percentile(dev, 50)) * 1e3, 3) if len(dt) else None,
        "jitter_p99_ms": round(float(np.percentile(dev, 99)) * 1e3, 3) if len(dt) else None,
        "jitter_max_ms": round(float(dev.max()) * 1e3, 2) if len(dt) else None,
        "gaps_over_1_5ms": int((dt > 1.5e-3).sum()),
        "lateness_p99_ms_per_trial": late_p99,
        "work_p99_ms_per_trial": work_p99,
        "cpu_pct": {n: round(100.0 * t / life, 1) for n, (t, life) in sorted(cpu.items())},
    }


def command_intervals(bag: Path) -> np.ndarray:
    """Intervals [s] between consecutive torque commands' publish times in one trial bag."""
    from mcap.reader import make_reader

    stamps = []
    for f in sorted(bag.glob("*.mcap")):
        with open(f, "rb") as fh:
            for _schema, _channel, message in make_reader(fh).iter_messages(topics=[COMMAND_TOPIC]):
                stamps.append(message.publish_time)
    t = np.sort(np.array(stamps, dtype=np.int64))
    return np.diff(t) * 1e-9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--code", action="append", required=True, metavar="LABEL=DIR",
                    help="a code tree to put first on PYTHONPATH (repeatable; run in alternation)")
    ap.add_argument("--pairs", type=int, default=2, help="rounds of the alternation")
    ap.add_argument("--busy", type=int, default=0, help="busy-loop processes beside each run")
    ap.add_argument("--json", type=Path, help="write every run's figures here")
    args = ap.parse_args()
    codes = [(c.split("=", 1)[0], Path(c.split("=", 1)[1]).resolve()) for c in args.code]
    runs = []
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores; {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}")
    for r in range(args.pairs):
        for label, code in codes:
            out = Path(tempfile.mkdtemp(prefix="rate_bench_"))
            shutil.rmtree(out)
            res = run_demo(code, out, args.busy, 100 + (os.getpid() + len(runs)) % 60)
            res.update(label=label, round=r, date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
            runs.append(res)
            print(json.dumps(res), flush=True)
            shutil.rmtree(out, ignore_errors=True)
    if args.json:
        args.json.write_text(json.dumps({"machine": cpu_model(), "runs": runs}, indent=1))


if __name__ == "__main__":
    main()
