"""Safety bounds fixed at start (issue [6/7], deliverable 3; docs/SECURITY.md).

The parameters that bound what the arm may do carry ``Param(safety=True)``, which implies
``read_only``: the table of this test is derived from those flags (one place). Statically: every
flagged parameter is read-only in its descriptor, and every parameter whose name says it is a
bound (timeouts, effort, extrapolation, stiffness mapping, speed ratio, damping, ...) is flagged
or listed here with the reason it is not. As processes (started once for the module): for every
node with safety parameters, a run-time change of each one (to a value that would otherwise be
valid) is refused, the value stays, and the node logs the refusal with the reason; so is
``use_sim_time`` (the clock source); an ordinary run-time parameter still changes.
"""
from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import pytest

from conftest import ROOT
from test_docs import node_class

from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, start_process, stop_processes
from dmp_impedance.testing.ros_env import isolated_env

pytestmark = pytest.mark.timeout(300)

#: every node executable of the package (setup.py's console scripts minus the CLI)
NODES = ("fake_baxter", "emg_publisher", "stiffness_estimator", "dmp_planner", "impedance_bridge",
         "bag_recorder", "bag_player", "teleop_demonstrator")
#: node -> its safety parameters, from the flags
SAFETY = {n: [p for p in node_class(n).PARAMS if p.safety] for n in NODES}
SAFETY = {n: ps for n, ps in SAFETY.items() if ps}
#: names that look like a bound, and why these are not one
BOUND_NAME = re.compile(r"timeout|effort|extrapolation|mapping_file|speed_ratio|damping|stale|limit|clamp|"
                        r"k_min|k_max|k_safe|max_|margin|phase_stop")
NOT_A_BOUND = {
    ("fake_baxter", "damping"): "the simulated arm's physical joint friction (URDF), not a chosen bound; read-only",
    ("fake_baxter", "wall_damping"): "physics of the simulated joint-limit wall; read-only",
    ("fake_baxter", "max_lag"): "how far the simulation may lag the wall clock before it skips ahead",
    ("bag_recorder", "max_duration"): "recording length",
    ("bag_recorder", "max_drain"): "recorder batching",
    ("emg_publisher", "max_amplitude"): "synthetic signal amplitude",
    ("emg_publisher", "lsl_timeout_s"): "how long to wait for an LSL stream before it counts as lost (the "
                                        "estimator's stale_s bounds what reaches the robot)",
    ("emg_publisher", "max_burst_chunks"): "sensor stream catch-up after a stall",
    ("bag_player", "wait_timeout"): "waiting for subscribers before playback",
    ("bag_player", "ack_timeout"): "waiting for acknowledgements at the end",
}


def test_the_safety_flag_implies_read_only_and_covers_every_bound() -> None:
    assert sum(len(ps) for ps in SAFETY.values()) >= 15
    for node, params in SAFETY.items():
        for p in params:
            assert p.read_only and p.descriptor().read_only, f"{node}.{p.name}"
            assert "safety bound" in p.describe()
    for node in NODES:
        for p in node_class(node).PARAMS:
            if BOUND_NAME.search(p.name) and not p.safety:
                assert (node, p.name) in NOT_A_BOUND, (
                    f"{node}.{p.name} looks like a safety bound: flag it Param(safety=True) or say why not here")
    assert {p.name for p in SAFETY["impedance_bridge"]} >= {
        "effort_scale", "max_extrapolation", "setpoint_timeout", "state_timeout", "mapping_file", "mode"}


def another_valid_value(node: str, p: Any) -> Any:
    """A value ``p`` would accept at start-up, different from its default."""
    from rcl_interfaces.msg import ParameterType as T

    if p.name == "mapping_file":
        return str(ROOT / "config" / "stiffness_mapping.yaml")
    if p.ptype == T.PARAMETER_BOOL:
        return not p.default
    if p.ptype == T.PARAMETER_STRING and p.choices:
        return next(c for c in p.choices if c != p.default)
    if p.ptype == T.PARAMETER_DOUBLE_ARRAY:
        return [1.0] * 7
    if p.ptype == T.PARAMETER_DOUBLE:
        lo = p.min if p.min is not None else 0.0
        hi = p.max if p.max is not None else 2 * p.default + 1.0
        for v in ((lo + p.default) / 2, (hi + p.default) / 2, p.default * 0.5):
            if v != p.default and p.validate(v) is None:
                return float(v)
    raise AssertionError(f"no other value for {node}.{p.name}")


@pytest.fixture(scope="module")
def running(tmp_path_factory: pytest.TempPathFactory, model_file: Path):
    """Every node with safety parameters, started once, and a probe node on their domain."""
    env = isolated_env()
    logs = tmp_path_factory.mktemp("safety")
    extra = {"dmp_planner": ["--ros-args", "-p", f"model_path:={model_file}"],
             "teleop_demonstrator": ["--ros-args", "-p", "start_topic:=/safety_test/never"]}
    procs = {n: start_process([executable(n), *extra.get(n, [])], env, logs / f"{n}.log") for n in SAFETY}
    probe = ProbeNode("safety_probe", int(env["ROS_DOMAIN_ID"]))
    try:
        for n, proc in procs.items():   # every node's parameter services answer
            assert probe.get_params(n, "use_sim_time", timeout=60.0) == [False], (logs / f"{n}.log").read_text()
            assert proc.poll() is None, (logs / f"{n}.log").read_text()
        yield probe, procs, logs
    finally:
        probe.close()
        codes, killed = stop_processes(procs)
    assert not killed and all(c == 0 for c in codes.values()), (codes, killed, logs)


@pytest.fixture(scope="module")
def model_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
    from dmp_impedance.experiment.demonstration import CutDemonstration
    from dmp_impedance.robot.baxter import LeftArm

    arm = LeftArm()
    t, q, p = CutDemonstration(duration=4.0, t_rest=0.3).sample(200.0, arm)
    path = tmp_path_factory.mktemp("model") / "model.yaml"
    ImpedanceDMP(7, 1, 20, joint_names=list(arm.joint_names)).fit(t, q, p).save(path)
    return path


@pytest.mark.parametrize("node", list(SAFETY))
def test_a_run_time_change_of_each_safety_parameter_is_refused(node: str, running) -> None:
    probe, procs, logs = running
    for p in SAFETY[node]:
        before = probe.get_params(node, p.name)
        res = probe.set_params(node, **{p.name: another_valid_value(node, p)})
        assert len(res) == 1 and not res[0].successful, f"{node}.{p.name} was changed at run time"
        assert "read-only" in res[0].reason, res[0].reason
        assert probe.get_params(node, p.name) == before, f"{node}.{p.name} changed"
    assert procs[node].poll() is None
    # every refusal is logged by the node with the reason (ParamNode's pre-set hook)
    deadline = time.monotonic() + 10.0
    while True:
        text = (logs / f"{node}.log").read_text()
        logged = {p.name for p in SAFETY[node]
                  if f"parameter '{p.name}' is read-only: it bounds safety and is fixed once the node has started"
                  in text}
        if logged == {p.name for p in SAFETY[node]} or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert logged == {p.name for p in SAFETY[node]}, text[-2000:]


def test_the_clock_source_is_fixed_and_ordinary_parameters_still_change(running) -> None:
    probe, procs, logs = running
    for node in ("impedance_bridge", "dmp_planner"):
        res = probe.set_params(node, use_sim_time=True)
        assert not res[0].successful and "clock source" in res[0].reason, res[0].reason
        assert probe.get_params(node, "use_sim_time") == [False]
        assert probe.set_params(node, use_sim_time=False)[0].successful   # the value in use: no change
    res = probe.set_params("impedance_bridge", gap_log_threshold=0.07)
    assert res[0].successful, res[0].reason
    assert probe.get_params("impedance_bridge", "gap_log_threshold") == [0.07]
    res = probe.set_params("dmp_planner", tau=5.0)
    assert res[0].successful, res[0].reason
    assert all(p.poll() is None for p in procs.values())
