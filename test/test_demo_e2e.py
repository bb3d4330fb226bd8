"""End to end: ``dmp-impedance demo`` (demonstration, training from the bag, the three generalised
trials 0.65, 0.8, 0.9 on the hard object) over real ROS processes, and Ctrl-C during a run."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from conftest import ROOT, executable

GOALS = ROOT / "config" / "goals"


def children_on_domain(domain: int) -> list[int]:
    """PIDs of live processes (other than this one) whose environment has ROS_DOMAIN_ID=domain."""
    needle = f"ROS_DOMAIN_ID={domain}".encode()
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            env = (d / "environ").read_bytes()
            stat = (d / "stat").read_text()
        except OSError:
            continue
        if needle in env.split(b"\0") and ") Z " not in stat:  # zombies are already dead
            pids.append(int(d.name))
    return pids


def described(pids: list[int]) -> list[str]:
    """``pid: command line (state, parent)`` of each of ``pids`` still there (for a failure message)."""
    out = []
    for pid in pids:
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            stat = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out.append(f"{pid}: {cmd.strip()} (state {stat[0]}, parent {stat[1]})")
    return out


def test_shortened_demo_outcome_and_artifacts(ros_env: dict, tmp_path: Path) -> None:
    from dmp_impedance.bags.reader import bag_info, read_messages
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP

    out = tmp_path / "demo"
    domain = int(ros_env["ROS_DOMAIN_ID"])
    # --lockstep-priority 0: beside this module run other modules' real-time nodes (docs/LOCKSTEP.md)
    res = subprocess.run([executable("dmp-impedance"), "demo", "--out", str(out), "--domain-id", str(domain),
                          "--json", "--lockstep-priority", "0"], env=ros_env, capture_output=True, text=True,
                         timeout=500)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads(res.stdout) == summary          # --json: the summary alone on stdout
    # not a terminal: plain lines, one per phase, none cut at 80 columns
    lines = res.stderr.splitlines()
    assert any(len(ln) > 80 for ln in lines) and len(lines) == len(set(lines)), res.stderr
    trials = {t["goal_file"]: t for t in summary["trials"]}
    assert set(trials) == {"cut_demo.yaml", "cut_firm.yaml", "cut_hard.yaml"}
    # the paper's outcome: the demonstrated 0.65 and the first generalisation 0.8 stall on the
    # firmer object, 0.9 cuts it through
    assert trials["cut_demo.yaml"]["success"] is False and trials["cut_firm.yaml"]["success"] is False
    assert trials["cut_hard.yaml"]["success"] is True
    assert trials["cut_hard.yaml"]["final_depth_m"] == pytest.approx(trials["cut_hard.yaml"]["thickness_m"])
    d = [trials[f]["final_depth_m"] for f in ("cut_demo.yaml", "cut_firm.yaml", "cut_hard.yaml")]
    assert d[0] < d[1] < d[2] and d[1] < trials["cut_firm.yaml"]["thickness_m"] - 1e-3
    for t in trials.values():
        assert set(t) >= {"goal_stiffness_indicator", "success", "final_depth_m", "peak_force_z_n", "duration_s"}
        assert 2.0 < t["peak_force_z_n"] < 40.0 and t["duration_s"] > 3.0
        # the ROS closed loop and the offline simulation of the same plan agree; in lockstep (the
        # demo's default) every command acts on the step it was computed for, as offline: measured
        # 0.0014-0.0017 mm (real time: 0.03-0.07 mm); the bound leaves a factor of 30
        assert t["offline_success"] == t["success"]
        assert abs(t["offline_final_depth_m"] - t["final_depth_m"]) <= 5e-5, t
    assert "cut through" in res.stderr and "stalled" in res.stderr      # the table (stdout: --json)
    # artifacts: bags readable, model loads, figure a non-empty PNG, parameter files copied
    for bag in ("demonstration", "trial_cut_demo", "trial_cut_hard"):
        info = bag_info(out / "bags" / bag)
        assert info.message_count > 100
        assert sum(1 for _ in read_messages(out / "bags" / bag)) == info.message_count
    demo_topics = {t.name for t in bag_info(out / "bags" / "demonstration").topics}
    assert {"/robot/joint_states", "/emg/raw", "/stiffness/indicator", "/task/state"} <= demo_topics
    skill = ImpedanceDMP.load(out / "model.yaml")
    assert skill.n_joints == 7 and skill.n_stiffness == 1
    assert 0.55 < skill.k_goal[0] < 0.75          # demonstrated terminal indicator ~0.65
    png = (out / summary["figure"]).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert {"cut_demo.yaml", "cut_hard.yaml", "stiffness_mapping.yaml", "hard_object.yaml"} <= \
        {p.name for p in (out / "params").iterdir()}
    left = children_on_domain(domain)
    assert left == [], described(left)


def test_ctrl_c_stops_every_child_and_leaves_a_complete_bag(ros_env: dict, tmp_path: Path) -> None:
    from dmp_impedance.bags.reader import bag_info

    out = tmp_path / "demo"
    domain = int(ros_env["ROS_DOMAIN_ID"])
    proc = subprocess.Popen([executable("dmp-impedance"), "demo", "--out", str(out), "--domain-id", str(domain),
                             "--lockstep-priority", "0"],
                            env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        log = out / "logs" / "demo_emg_publisher.log"
        while time.monotonic() < deadline and not log.exists():   # the demonstration is running
            time.sleep(0.2)
        assert log.exists(), "the demonstration never started"
        # Ctrl-C once the demonstration runs: the sEMG stream reached the teleoperation stand-in
        # (its log line: every node is up and the motion started), the demo and >= 4 children
        # live (their start takes seconds on a busy machine: waited for, bounded)
        teleop = out / "logs" / "demo_teleop.log"
        while time.monotonic() < deadline and proc.poll() is None and \
                "demonstration starts" not in (teleop.read_text(errors="replace") if teleop.exists() else ""):
            time.sleep(0.1)
        while time.monotonic() < deadline and len(children_on_domain(domain)) < 5 and proc.poll() is None:
            time.sleep(0.2)
        assert len(children_on_domain(domain)) >= 5
        proc.send_signal(signal.SIGINT)
        output, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, output[-3000:]
    assert "interrupted" in output
    left = children_on_domain(domain)
    assert left == [], described(left)
    info = bag_info(out / "bags" / "demonstration")      # finalised: metadata + summary readable
    assert info.message_count > 0
