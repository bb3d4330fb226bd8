"""The machine's floor for a 1 kHz Python loop: wake-up lateness of a bare loop (issue 18).

The same pacing as the bridge's control thread (:class:`dmp_impedance.nodes.periodic.PeriodicLoop`:
sleep to absolute 1 ms deadlines on ``time.monotonic``), with nothing computed and no ROS, at
SCHED_FIFO ``--priority`` (0: normal scheduling). What it measures is the kernel's and the
hypervisor's part of the lateness, which no node can beat: on a kernel built without full
preemption (``CONFIG_PREEMPT_NONE``, ``uname -v`` says ``PREEMPT_DYNAMIC`` and
``/sys/kernel/debug/sched/preempt`` which mode is live) a FIFO thread waits until the task
running on a core leaves the kernel, however high its priority.

By default the loop holds the CPU wake-up latency request that the bridge holds
(``--cpu-wakeup-latency-us 0``, :mod:`dmp_impedance.nodes.cpu_wakeup`; -1: none), so the floor is
the one the bridge meets. Run beside the full stack (``--seconds`` long) or alone:

    .venv/bin/python benchmarks/wake_bench.py --seconds 30 --priority 50
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np

from dmp_impedance.nodes.cpu_wakeup import CpuWakeupLatency
from dmp_impedance.nodes.periodic import PeriodicLoop, realtime_thread


def measure(seconds: float, priority: int, period: float = 1e-3) -> dict:
    """Lateness p50/p99/p99.9/max [ms] and periods skipped of a bare loop of ``period`` [s]."""
    fifo = realtime_thread(priority)
    n = int(seconds / period)
    late = np.empty(n)
    loop = PeriodicLoop(period)
    loop.anchor()
    for i in range(n):
        loop.wait()
        late[i] = loop.lateness[(loop.wakeups - 1) % len(loop.lateness)]
    ms = late * 1e3
    return {"priority": priority if fifo else 0, "periods": n, "skipped": loop.skipped,
            "lateness_ms": {"p50": round(float(np.percentile(ms, 50)), 3),
                            "p99": round(float(np.percentile(ms, 99)), 3),
                            "p99.9": round(float(np.percentile(ms, 99.9)), 3),
                            "max": round(float(ms.max()), 3)}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority (0: normal)")
    ap.add_argument("--cpu-wakeup-latency-us", type=int, default=0,
                    help="CPU wake-up latency request held meanwhile, as the bridge's (-1: none)")
    args = ap.parse_args()
    with CpuWakeupLatency(args.cpu_wakeup_latency_us) as request:
        held = request.held
        res = measure(args.seconds, args.priority)
    res.update(cpu_wakeup_latency_us=args.cpu_wakeup_latency_us if held else None,
               date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), kernel=platform.version(),
               load_before=round(os.getloadavg()[0], 2))
    print(json.dumps(res))


if __name__ == "__main__":
    main()
