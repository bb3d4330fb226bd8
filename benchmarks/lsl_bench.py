"""Latency from an LSL push to /stiffness/joint: outlet process -> emg_publisher (source:=lsl) ->
stiffness_estimator -> this process, all on this machine (LSL scope machine, isolated DDS domain).

The outlet (``dmp_impedance.testing.lsl_outlet --stamps now``) stamps the last sample of each
20-sample push with ``pylsl.local_clock()`` at the push; emg_publisher maps it to ROS time
(``t_ros = t_lsl + time_correction + (ros_now - lsl_local_clock())``) and stiffness_estimator
stamps /stiffness/joint with the time of its chunk's last sample, i.e. the push. The latency of
one K message is its arrival time here (system clock) minus its stamp.

    .venv/bin/python benchmarks/lsl_bench.py --seconds 30 [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from tempfile import mkdtemp

import numpy as np

from dmp_impedance.nodes.emg_msgs import stamp_ns
from dmp_impedance.nodes.qos import LATCHED_QOS, STREAM_QOS
from dmp_impedance.resources import apply_dds_profile
from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, start_process, stop_process
from dmp_impedance.testing.ros_env import apply_to_process, isolated_env


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="measured span (after a 3 s settling)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import JointState

    apply_dds_profile()
    env = isolated_env()
    apply_to_process(env)
    logs = Path(mkdtemp(prefix="lsl_bench_"))
    name = f"lsl_bench_{os.getpid()}"
    outlet = start_process([sys.executable, "-m", "dmp_impedance.testing.lsl_outlet", "--name", name,
                            "--scope", "machine", "--signal", "semg", "--profile", "0:0.5,1000:0.5",
                            "--stamps", "now", "--duration", str(a.seconds + 30)], env, logs / "outlet.log")
    pub = start_process([executable("emg_publisher"), "--ros-args", "-p", "source:=lsl", "-p", f"lsl_name:={name}",
                         "-p", "lsl_scope:=machine", "-p", "chunk_size:=20"], env, logs / "pub.log")
    est = start_process([executable("stiffness_estimator"), "--ros-args", "-p", "publish_envelope:=false"],
                        env, logs / "est.log")
    lat: list[float] = []
    try:
        with ProbeNode("lsl_bench_probe") as probe:
            k = probe.record(JointState, "/stiffness/joint", STREAM_QOS,
                             convert=lambda m: (time.time_ns(), stamp_ns(m.header.stamp)))
            status = probe.record(DiagnosticStatus, "/stiffness/status", LATCHED_QOS)

            def live() -> bool:
                return bool(status) and {v.key: v.value for v in status[-1].values}.get("state") in ("OK", "DEGRADED")

            if not probe.spin_until(live, 60.0):
                print((logs / "pub.log").read_text()[-2000:], file=sys.stderr)
                return 1
            probe.spin(3.0)
            n0 = len(k)
            probe.spin(a.seconds)
            lat = [(rx - st) / 1e6 for rx, st in k[n0:]]
    finally:
        for p in (est, pub, outlet):
            stop_process(p)
    arr = np.array(lat)
    res = {"messages": int(arr.size), "p50_ms": float(np.percentile(arr, 50)), "p99_ms": float(np.percentile(arr, 99)),
           "max_ms": float(arr.max()), "min_ms": float(arr.min()), "seconds": a.seconds,
           "load": os.getloadavg(), "date": time.strftime("%Y-%m-%d %H:%M"), "machine": os.uname().nodename,
           "cpus": os.cpu_count()}
    if a.json:
        print(json.dumps(res))
    else:
        print(f"LSL push -> /stiffness/joint over {res['messages']} messages: p50 {res['p50_ms']:.2f} ms, "
              f"p99 {res['p99_ms']:.2f} ms, max {res['max_ms']:.2f} ms (load {res['load'][0]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
