#!/usr/bin/env python3
"""Fuzz campaign over the real nodes (the command line); the parts are in
``dmp_impedance.testing.fuzz`` (see its docstring for what the campaign does).

Run: ``.venv/bin/python benchmarks/fuzz_campaign.py --seed 1 --duration 600 --out /tmp/fuzz``
(JSON summary in ``--out``). ``test/test_fuzz.py`` runs a short version of the same campaign.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


from dmp_impedance.testing.fuzz.report import machine, render_report
from dmp_impedance.testing.processes import executable, start_process
from dmp_impedance.testing.ros_env import apply_to_process, isolated_env
from dmp_impedance.testing.fuzz.harness import Harness
from dmp_impedance.testing.fuzz.setup import startup_cases


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=600.0, help="topic fuzz duration [s]")
    ap.add_argument("--rate", type=float, default=400.0, help="fuzz messages per second")
    ap.add_argument("--param-rounds", type=int, default=3, help="sweeps over every parameter")
    ap.add_argument("--random-values", type=int, default=4, help="random values per parameter and sweep")
    ap.add_argument("--dwell", type=float, default=0.2, help="s the last fuzzed value of a parameter stays")
    ap.add_argument("--no-startup", action="store_true", help="skip the bad start-up parameter cases")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: 200 + seed % 30)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/fuzz_campaign"))
    ap.add_argument("--report", type=Path, default=None,
                    help="only render the markdown tables of an existing summary.json and exit")
    a = ap.parse_args(argv)
    if a.report is not None:
        print(render_report(json.loads(a.report.read_text())))
        return 0
    a.out.mkdir(parents=True, exist_ok=True)
    env = isolated_env(a.domain if a.domain is not None else 200 + a.seed % 30)
    apply_to_process(env)
    t0 = time.time()
    h = Harness(env, a.out, start_process, executable, seed=a.seed)
    h.start_nodes()
    try:
        h.open()
        h.wait_ready()
        print("nodes up, plan started; regression cases:", h.regressions(), flush=True)
        h.run(a.duration, a.rate, a.random_values, a.dwell, a.param_rounds,
              progress=lambda s: print(f"[{time.time() - t0:6.0f} s] {s}", flush=True))
    finally:
        try:
            h.close()
        finally:
            h.stop_nodes()
    if not a.no_startup:
        print("start-up parameter cases", flush=True)
        h.run_startup_cases(startup_cases(h.model, h.files, a.out))
    h.final_checks()
    summary = {"seed": a.seed, "duration_s": a.duration, "rate_hz": a.rate, "wall_s": round(time.time() - t0, 1),
               "args": f"--param-rounds {a.param_rounds} --random-values {a.random_values} --dwell {a.dwell:g}",
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine(),
               **h.stats.summary()}
    (a.out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    print(json.dumps({k: summary[k] for k in ("topic_cases_total", "param_cases_total", "params_fuzzed",
                                              "startup_cases_total", "monitored", "recovery", "exit_codes")},
                     indent=1, default=str))
    print(f"violations: {len(h.stats.violations)}")
    for v in h.stats.violations:
        print("  " + v)
    print(f"summary: {a.out / 'summary.json'}")
    return 1 if h.stats.violations else 0


if __name__ == "__main__":
    sys.exit(main())
