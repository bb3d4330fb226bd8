"""Speed of a lockstep trial (issue 18, item 4): wall time per simulated second, per-process CPU.

    python benchmarks/lockstep_bench.py MODEL_YAML [--goal config/goals/cut_demo.yaml] [--runs 1]
        [--out /tmp/lockstep_bench] [--separate-processes]

Runs the demo's trial (:meth:`dmp_impedance.experiment.run.Experiment.trial`: fake_baxter,
impedance_bridge, dmp_planner and bag_recorder in lockstep; all four composed in one process,
``lockstep_loop``, as the demo runs them, or with ``--separate-processes`` one process each) with a
trained model (e.g. the ``model.yaml`` of a ``dmp-impedance demo`` output) and reports, for the
execution phase (from the plan's start to the end of its analysis window, as sim time reported
by fake_baxter): its wall time, its sim time, their ratio, each process's CPU over that phase
[% of one core] and each thread's CPU per simulated step [us] (``thread_cpu_us_per_step``,
``process/thread name``; the physics thread is the critical path). ``--profile`` samples every
process's Python stacks with py-spy (non-blocking, every thread). The trial bag stays in ``--out`` (compare two with
``benchmarks/lockstep_compare.py``-style per-stamp checks).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from dmp_impedance.experiment.config import ExperimentConfig
from dmp_impedance.experiment.observer import Observer
from dmp_impedance.experiment.run import Experiment
from dmp_impedance.experiment.supervisor import Supervisor

_TICK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """User + system CPU time of process ``pid`` [s] (0 when it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / _TICK


def thread_cpu_s(pid: int) -> dict[str, float]:
    """User + system CPU time of each thread of process ``pid`` [s], by thread name (threads of
    one name summed; {} when the process is gone)."""
    out: dict[str, float] = {}
    for task in Path(f"/proc/{pid}/task").glob("*"):
        try:
            text = (task / "stat").read_text()
        except OSError:
            continue
        name = text[text.index("(") + 1:text.rindex(")")]
        fields = text.rsplit(")", 1)[1].split()
        out[name] = out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / _TICK
    return out


def py_spy() -> str:
    """The py-spy executable: the venv's, else the first on PATH."""
    beside = Path(sys.executable).parent / "py-spy"
    return str(beside) if beside.exists() else (shutil.which("py-spy") or str(beside))


def run_trial(model: Path, goal: Path, out: Path, profile: Path | None = None,
              separate_processes: bool = False) -> dict[str, object]:
    cfg = ExperimentConfig(out=out, goal_files=[goal], lockstep=True, separate_processes=separate_processes)
    marks: list[tuple[float, float, dict[str, float]]] = []   # (wall, sim, CPU by node): first, newest
    threads: list[dict[str, float]] = []   # CPU by process/thread: first, newest
    box: list[Any] = []   # the supervisor and the experiment, once there
    spies: list[subprocess.Popen] = []

    def progress(_phase: str, _done: float, _total: float) -> None:
        sup, ex = box
        sim = ex.obs.sim_time()
        if sim != sim:   # no task state yet
            return
        mark = (time.monotonic(), sim, {c.name.split("_", 2)[-1]: cpu_s(c.proc.pid)
                                        for c in sup.children if c.proc.poll() is None})
        first = not marks
        marks[1:] = [mark]
        threads[1:] = [{f"{c.name.split('_', 2)[-1]}/{t}": v for c in sup.children if c.proc.poll() is None
                        for t, v in thread_cpu_s(c.proc.pid).items()}]
        if first and profile is not None:   # sample every node's Python stacks over the phase
            profile.mkdir(parents=True, exist_ok=True)
            for c in sup.children:
                spies.append(subprocess.Popen(
                    [py_spy(), "record", "--nonblocking", "--threads", "-r", "500",
                     "-d", "3", "-f", "raw", "-o", str(profile / f"{c.name.split('_', 2)[-1]}.txt"),
                     "-p", str(c.proc.pid)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))

    exp = Experiment(cfg, report=lambda m: print(f"[bench] {m}", flush=True), progress=progress)
    exp.obs = Observer(exp.domain)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    exp.bags.mkdir(parents=True, exist_ok=True)
    try:
        with Supervisor(exp.logs, exp.env) as sup:
            box.extend((sup, exp))
            exp.sup = sup
            result = exp.trial(sup, exp.obs, model, goal)
    finally:
        exp.obs.close()
        for spy in spies:
            spy.wait()
    (t0, s0, c0), (t1, s1, c1) = marks
    wall, sim = t1 - t0, s1 - s0
    cpu = {k: round(100.0 * (c1[k] - c0[k]) / wall, 1) for k in c0 if k in c1}
    # CPU per simulated 1 ms step of each thread that used any [us] (clock-tick resolution: 10 ms
    # over the phase)
    th0, th1 = threads
    per_step = {k: round(1e6 * (th1[k] - th0[k]) / (sim * 1000.0), 1) for k in th0
                if k in th1 and th1[k] > th0[k]}
    return {"wall_s": round(wall, 3), "sim_s": round(sim, 3), "wall_per_sim": round(wall / sim, 3),
            "ms_per_step": round(1e3 * wall / (sim * 1000.0), 4), "cpu_percent": cpu,
            "thread_cpu_us_per_step": dict(sorted(per_step.items(), key=lambda kv: -kv[1])),
            "final_depth_mm": round(1e3 * result.final_depth_m, 4), "uptime": os.getloadavg()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("model", type=Path)
    ap.add_argument("--goal", type=Path, default=Path(__file__).resolve().parent.parent / "config" / "goals"
                    / "cut_demo.yaml")
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--profile", type=Path, default=None,
                    help="directory for py-spy stacks of every node (5 s from the plan start; needs py-spy)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/lockstep_bench"))
    ap.add_argument("--separate-processes", action="store_true",
                    help="the loop's three nodes as separate processes (default: composed in one, as the demo)")
    args = ap.parse_args()
    for i in range(args.runs):
        out = args.out / f"run{i}"
        print(json.dumps(run_trial(args.model.resolve(), args.goal.resolve(), out,
                                   args.profile / f"run{i}" if args.profile else None,
                                   args.separate_processes)), flush=True)


if __name__ == "__main__":
    main()
