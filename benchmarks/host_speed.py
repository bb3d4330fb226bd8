"""How fast this host runs a fixed piece of work right now: the yardstick of the benchmark series.

The figures of the real-time benchmarks and the suite are CPU-bound on two cores, and this VM's
host has spells in which the same code costs 10-25 % more CPU time (REALTIME_RESULTS.md, sessions
13-14). To tell such a spell from a change of the code, every series runs this probe beside its
runs. It times (in CPU seconds of this process, ``time.process_time``: what the work cost, not how
long it waited for a core) a fixed workload of the kind the nodes do:

* ``python``: an interpreter loop (2,000,000 iterations of integer and float arithmetic and a
  dict update): the node's per-message Python work;
* ``numpy``: 20,000 small-array operations (8-element matrix-vector products, the size of one
  joint vector), where the cost is numpy's per-call overhead;
* ``memory``: copying a 64 MiB array 8 times (memory bandwidth and caches shared with the host's
  other guests).

Each part runs ``--repeat`` times; the median is reported with the host's steal time over the
probe (``/proc/stat``: CPU time the hypervisor gave to others while this VM wanted it). The
deterministic parts mean the same code on the same machine gives the same figures: a figure 20 %
above the quiet host's is the host, not the code.

    .venv/bin/python benchmarks/host_speed.py --repeat 5
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable

import numpy as np


def _python_loop(n: int = 2_000_000) -> float:
    acc, x, d = 0, 0.5, {}
    for i in range(n):
        acc += i * 3 ^ (i >> 2)
        x = x * 0.999 + 0.001
        d[i & 63] = x
    return acc + x


def _numpy_small(n: int = 20_000) -> float:
    a = np.linspace(0.1, 1.0, 64).reshape(8, 8)
    v = np.ones(8)
    for _ in range(n):
        v = a @ v
        v = v / (np.abs(v).max() + 1.0)
    return float(v.sum())


def _memory(n: int = 8) -> float:
    src = np.ones(8 * 1024 * 1024)   # 64 MiB of float64
    dst = np.empty_like(src)
    for _ in range(n):
        np.copyto(dst, src)
    return float(dst[-1])


PARTS: dict[str, Callable[[], float]] = {"python": _python_loop, "numpy": _numpy_small, "memory": _memory}


def _steal_jiffies() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs from /proc/stat ((0, 0) where it is missing)."""
    try:
        with open("/proc/stat", encoding="ascii") as f:
            fields = [int(v) for v in f.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def measure(repeat: int = 5) -> dict:
    """Median CPU milliseconds of each part over ``repeat`` runs, and the steal share [%] meanwhile."""
    s0, t0 = _steal_jiffies()
    res: dict = {}
    for name, fn in PARTS.items():
        fn()   # warm: first-touch pages, caches
        runs = []
        for _ in range(repeat):
            c0 = time.process_time()
            fn()
            runs.append((time.process_time() - c0) * 1e3)
        res[f"{name}_ms"] = round(statistics.median(runs), 1)
    s1, t1 = _steal_jiffies()
    res["steal_pct"] = round(100.0 * (s1 - s0) / (t1 - t0), 2) if t1 > t0 else None
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs of each part (the median is reported)")
    args = ap.parse_args()
    if args.repeat < 1:
        ap.error("--repeat must be >= 1")
    res = measure(args.repeat)
    res.update(date=time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime()),
               load_before=round(os.getloadavg()[0], 2))
    print(json.dumps(res))


if __name__ == "__main__":
    main()
