"""The composed lockstep loop (:mod:`dmp_impedance.nodes.lockstep_loop`): fake_baxter,
impedance_bridge and dmp_planner in one process give the trial of three separate processes bit
for bit, and the process starts, reports and stops like the nodes' own executables.

The judge of the strong test is the separate-process run of the same trial (the demo's layout
before composition, still ``--separate-processes``): the trial result and every recorded data
message, compared per header stamp by ``benchmarks/lockstep_compare.py``.
"""
# ruff: noqa: F811 - the fixture offline_model is imported, and the tests take it as an argument
from __future__ import annotations

import json
import signal
import struct
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any, Sequence

import pytest

from conftest import ROOT
from test_launch_files import model as offline_model  # noqa: F401 - a fixture: a skill learned offline
from dmp_impedance.experiment.config import composed_ros_args
from dmp_impedance.testing.processes import start_process, stop_process

GOAL = ROOT / "config" / "goals" / "cut_demo.yaml"
LOOP = [sys.executable, "-m", "dmp_impedance.nodes.lockstep_loop"]
#: the lockstep streams of a trial bag (a header stamp each; the status topics and the markers aside)
STREAMS = ["/robot/joint_states", "/task/state", "/robot/limb/left/joint_command", "/dmp/setpoint",
           "/dmp/stiffness", "/dmp/stiffness_indicator", "/dmp/progress",
           "/robot/limb/left/endpoint_state/pose", "/robot/limb/left/endpoint_state/wrench"]


def last_stamps_ns(bag: Path) -> dict[str, int]:
    """topic -> the newest header stamp [ns] of that stream in ``bag``."""
    from dmp_impedance.bags.reader import read_messages

    last: dict[str, int] = {}
    for topic, _, _, data in read_messages(bag, STREAMS):
        sec, nanosec = struct.unpack_from("<iI", data, 4)
        last[topic] = max(last.get(topic, -1), sec * 1_000_000_000 + nanosec)
    return last


def window_end_ns(bag: Path, settle_s: float) -> int:
    """The end of a trial's analysis window (:func:`~dmp_impedance.experiment.analysis.analyse_trial`):
    the first /dmp/progress of 1, plus ``settle_s`` [ns]."""
    from dmp_impedance.experiment.analysis import bag_series

    tg, _, prog = bag_series(bag, "/dmp/progress", ["progress"])
    done = tg[prog[:, 0] >= 1.0]
    assert len(done), f"{bag}: the plan never ended"
    return round((float(done[0]) + settle_s) * 1e9)


# --------------------------------------------------------------------------- arguments (no ROS)
def test_composed_arguments_are_qualified_by_node(tmp_path: Path) -> None:
    """Every rule names its node; a parameter file becomes the rules of the node it was given to,
    its ``/**`` section included (it must not reach the other nodes of the process)."""
    params = tmp_path / "goal.yaml"
    params.write_text("/**:\n  ros__parameters:\n    tau: 2.5\ndmp_planner:\n  ros__parameters:\n"
                      "    goal_label: \"1.0\"\n    stiffness_goal: [0.8]\n    joint_goal: []\n")
    args = composed_ros_args({"fake_baxter": ["-p", "lockstep:=true", "-p", "lockstep_peers:=[impedance_bridge]"],
                              "dmp_planner": ["-p", "model_path:=/m.yaml", "--params-file", str(params)]})
    assert args == ["--ros-args", "-p", "fake_baxter:lockstep:=true",
                    "-p", "fake_baxter:lockstep_peers:=[impedance_bridge]", "-p", "dmp_planner:model_path:=/m.yaml",
                    "-p", "dmp_planner:tau:=2.5", "-p", "dmp_planner:goal_label:='1.0'",
                    "-p", "dmp_planner:stiffness_goal:=[0.8]"]
    with pytest.raises(ValueError, match="--remap"):
        composed_ros_args({"fake_baxter": ["--remap", "a:=b"]})


def test_help_lists_every_composed_node() -> None:
    res = subprocess.run([*LOOP, "--help"], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    for node, param in (("fake_baxter", "lockstep_peers"), ("impedance_bridge", "lockstep_upstream"),
                        ("dmp_planner", "model_path")):
        assert node in res.stdout and param in res.stdout


# --------------------------------------------------------------------------- the process
def test_real_time_is_refused_and_parameters_are_per_node(ros_env: dict, offline_model: Path) -> None:
    """Composed only in lockstep: one error line, exit code 2; an unqualified rule reaches every
    node (here one the bridge does not have: its error names it)."""
    lock = ["-p", "impedance_bridge:lockstep:=true", "-p", "dmp_planner:lockstep:=true",
            "-p", f"dmp_planner:model_path:={offline_model}"]
    res = subprocess.run([*LOOP, "--ros-args", *lock], env=ros_env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "only in lockstep" in res.stderr and "Traceback" not in res.stderr, res.stderr
    res = subprocess.run([*LOOP, "--ros-args", *lock, "-p", f"model_path:={offline_model}"], env=ros_env,
                         capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "unknown parameter 'model_path' for impedance_bridge" in res.stderr, res.stderr


def test_sigint_stops_the_loop_with_the_nodes_exit_summaries(ros_env: dict, offline_model: Path,
                                                             tmp_path: Path) -> None:
    """Waiting at the first instant (no planner start): SIGINT ends the process with code 0, each
    node closed (the bridge's summary line) and no callback failing on a context that is gone."""
    args = composed_ros_args({
        "fake_baxter": ["-p", "lockstep:=true", "-p", "use_sim_time:=true",
                        "-p", "lockstep_peers:=[impedance_bridge]"],
        "impedance_bridge": ["-p", "lockstep:=true", "-p", "use_sim_time:=true",
                             "-p", "lockstep_upstream:=[dmp_planner]"],
        "dmp_planner": ["-p", "lockstep:=true", "-p", "use_sim_time:=true", "-p", f"model_path:={offline_model}"]})
    log = tmp_path / "loop.log"
    proc = start_process([*LOOP, *args], ros_env, log)
    try:
        deadline = time.monotonic() + 60.0
        while "fake_baxter: left arm" not in log.read_text(errors="replace"):
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text(errors="replace")
            time.sleep(0.2)
        time.sleep(1.0)
    finally:
        code = stop_process(proc, signal.SIGINT, timeout=20.0)
    text = log.read_text(errors="replace")
    assert code == 0, text
    assert "[impedance_bridge] sent 0 torque commands" in text, text
    assert "Traceback" not in text and "FATAL" not in text, text


def test_composed_trial_is_the_separate_processes_trial_bit_for_bit(ros_env: dict, offline_model: Path,
                                                                    tmp_path: Path) -> None:
    """One trial of the demo (robot, bridge, planner, recorder in lockstep) with the loop composed
    (the demo's default) and as three processes: the same result, the same recorded messages; in
    each bag every stream reaches the end of the analysis window."""
    from dmp_impedance.experiment.config import ExperimentConfig
    from dmp_impedance.experiment.observer import Observer
    from dmp_impedance.experiment.run import Experiment
    from dmp_impedance.experiment.supervisor import Supervisor

    class ArgvSupervisor(Supervisor):
        """A Supervisor that keeps each child's command line (stop_all forgets its children)."""

        def __init__(self, *args: Any) -> None:
            super().__init__(*args)
            self.argvs: list[list[str]] = []

        def start(self, name: str, argv: Sequence[str], **kw: Any) -> Any:
            self.argvs.append(list(argv))
            return super().start(name, argv, **kw)

    outs = {}
    for layout, separate in (("composed", False), ("separate", True)):
        out = tmp_path / layout
        # normal scheduling (the demo's --lockstep-priority 0): beside this module run other
        # modules' real-time nodes, which a SCHED_FIFO thread that computes as fast as it can starves
        cfg = ExperimentConfig(out=out, goal_files=[GOAL], lockstep=True, separate_processes=separate,
                               domain_id=int(ros_env["ROS_DOMAIN_ID"]), lockstep_priority=0)
        exp = Experiment(cfg, report=lambda _m: None)
        exp.obs = Observer(exp.domain)
        exp.bags.mkdir(parents=True)
        try:
            with ArgvSupervisor(exp.logs, exp.env) as sup:
                result = exp.trial(sup, exp.obs, offline_model, GOAL)
            argv = [a for args in sup.argvs for a in args]
        finally:
            exp.obs.close()
        logs = sorted(p.name for p in exp.logs.iterdir())
        # composed: the recorder too is in the loop's process (one log)
        loop = ["cut_demo_lockstep_loop.log"] if not separate else \
            ["cut_demo_bag_recorder.log", "cut_demo_dmp_planner.log", "cut_demo_fake_baxter.log",
             "cut_demo_impedance_bridge.log"]
        assert logs == sorted(loop)
        rec_log = (exp.logs / ("cut_demo_bag_recorder.log" if separate else "cut_demo_lockstep_loop.log")).read_text()
        assert "bag_recorder" in rec_log and "trial_cut_demo closed:" in rec_log, rec_log[-2000:]
        # the trial's physics thread gets the configured priority (0: normal scheduling, no
        # SCHED_FIFO line), and every child has the lockstep DDS profile
        fb_log = (exp.logs / ("cut_demo_fake_baxter.log" if separate else "cut_demo_lockstep_loop.log")).read_text()
        assert sum(a.endswith("realtime_priority:=0") for a in argv) == 1, argv
        assert "SCHED_FIFO" not in fb_log and "not applied" not in fb_log, fb_log[-2000:]
        assert exp.env["FASTRTPS_DEFAULT_PROFILES_FILE"].endswith("dmp_impedance_lockstep.xml")
        (out / "summary.json").write_text(json.dumps(asdict(result)))   # the series included
        # every stream complete up to the window's end, not only the ticks the recorder's grants
        # count: the loop's publishers had every sample acknowledged before they went
        bag = exp.bags / "trial_cut_demo"
        end = window_end_ns(bag, cfg.settle)
        last = last_stamps_ns(bag)
        assert sorted(last) == sorted(STREAMS), (layout, sorted(last))
        short = {t: (ns - end) * 1e-9 for t, ns in last.items() if ns < end}
        assert not short, f"{layout}: streams ending before the window (s before its end): {short}"
        outs[layout] = out
    assert json.loads((outs["composed"] / "summary.json").read_text())["duration_s"] > 3.0
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "lockstep_compare.py"),
                          str(outs["composed"]), str(outs["separate"])], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "summary.json: identical" in res.stdout and "/robot/joint_states" in res.stdout, res.stdout
