"""Whole-process workloads of the library, runnable against this checkout or an older one.

    python benchmarks/regression_bench.py {dmp|emg|cut|bag}
    PYTHONPATH=/path/to/old/checkout python benchmarks/regression_bench.py dmp   # the old code

With PYTHONPATH set, the finder of an editable install of the package is dropped first:
otherwise it would serve the new layout's subpackages (dmp_impedance.robot, ...) to the old
checkout's ``dmp_impedance`` and time a mix of both.

Each workload uses only what both the flat layout (before issue 14's restructuring, e.g.
a2c84a8) and the subpackages provide, importing from whichever exists, so the same command times
both versions of the code side by side (pair the two commands in alternation with any
whole-process timer, e.g. ``/usr/bin/time -v`` in a loop, A B A B ...):

* ``dmp``: learn the built-in demonstration (7 joints + indicator, 50 basis functions), plan it
  open loop at 1 ms, and step it online 10 000 times at 1 ms;
* ``emg``: 20 s of 4-channel synthetic sEMG at 2 kHz through the stiffness estimator, in 20-sample
  chunks (the node's chunking);
* ``cut``: the offline 1 kHz closed-loop cut of the p = 0.9 plan on the trial object (physics,
  contact mechanics, the bridge's impedance law);
* ``bag``: write 20 000 JointState messages to an MCAP bag (zstd) and read them back.
Prints one line with the workload's result, so that two versions can be checked to agree.
"""
from __future__ import annotations

import importlib
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


if os.environ.get("PYTHONPATH"):
    sys.meta_path[:] = [f for f in sys.meta_path if "__editable__" not in getattr(f, "__module__", "")]


def _first(*names: str) -> Any:
    """The first module of ``names`` that exists (new layout first, then the flat one)."""
    for name in names:
        try:
            return importlib.import_module(name)
        except ModuleNotFoundError:
            continue
    raise ModuleNotFoundError(names[-1])


def dmp() -> str:
    cut = _first("dmp_impedance.cut_prediction")
    skill = cut.offline_skill()
    plan = skill.rollout(dt=0.001)
    skill.reset()
    out = None
    for _ in range(10_000):
        out = skill.step(0.001, 0.0)
    return f"dmp: plan {len(plan.t)} samples, q_end {plan.q[-1, 0]:.9f}, step q {out.q[0]:.9f}"


def emg() -> str:
    est_mod = _first("dmp_impedance.emg.estimator", "dmp_impedance.emg")
    src_mod = _first("dmp_impedance.emg.sources", "dmp_impedance.emg_source")
    maps = _first("dmp_impedance.robot.stiffness_map", "dmp_impedance.stiffness_map")
    fs, chunk = 2000.0, 20
    profile = src_mod.ActivationProfile([0.0, 7.0, 14.0, 20.0], [0.05, 0.7, 0.3, 0.05], loop=False)
    src = src_mod.SyntheticEmg(fs, 4, profile, src_mod.SyntheticConfig(), seed=1)
    est = est_mod.StiffnessEstimator(fs, src_mod.default_channel_names(4), maps.load_mapping())
    data = src.generate(int(20 * fs))
    p = 0.0
    for i in range(0, len(data), chunk):
        o = est.process_chunk(int(i / fs * 1e9), data[i:i + chunk])
        p = o.p if o is not None else p
    return f"emg: {len(data) // chunk} chunks, final p {p:.9f}"


def cut() -> str:
    cutp = _first("dmp_impedance.cut_prediction")
    task = _first("dmp_impedance.robot.task", "dmp_impedance.task")
    maps = _first("dmp_impedance.robot.stiffness_map", "dmp_impedance.stiffness_map")
    mapping = maps.load_mapping()
    t, q, K = cutp.plan_cut(cutp.offline_skill(), mapping, 0.9, hold=1.0)
    res = cutp.simulate_impedance_cut(task.CuttingObject.load("hard_object"), k_profile=K, trajectory=(t, q),
                                      mapping=mapping, hold=0.0)
    return f"cut: success {res['success']}, depth {res['depth']:.9f}"


def bag() -> str:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    writer_mod = _first("dmp_impedance.bags.writer", "dmp_impedance.bag")
    reader_mod = _first("dmp_impedance.bags.reader", "dmp_impedance.bag")
    msg = JointState(name=[f"j{i}" for i in range(7)], position=[0.1] * 7, velocity=[0.2] * 7, effort=[0.3] * 7)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "bag"
        w = writer_mod.BagWriter(path)
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for i in range(20_000):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i * 1_000_000, 1_000_000_000)
            w.write("/joint_states", i * 1_000_000, serialize_message(msg))
        w.close()
        n = sum(1 for _ in reader_mod.read_messages(path))
    return f"bag: {n} messages read back"


if __name__ == "__main__":
    work = {"dmp": dmp, "emg": emg, "cut": cut, "bag": bag}
    if len(sys.argv) != 2 or sys.argv[1] not in work:
        sys.exit(f"usage: {sys.argv[0]} {{{'|'.join(work)}}}")
    np.seterr(all="ignore")
    print(work[sys.argv[1]]())
