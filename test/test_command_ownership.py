"""Command ownership over real DDS, nothing mocked: fake_baxter + impedance_bridge + a legitimate
commander (a publisher process holding the arm at its start pose), then a rogue publisher process
on /dmp/setpoint and /robot/limb/left/joint_command (docs/RELIABILITY.md#command-ownership).

Asserted from states and values: the bridge's /impedance_bridge/status (state, hold_reason,
owner, intruders, the stiffness in use), fake_baxter's /robot/state (mode, command_owner,
hold_reason, intruders), the torque commands against the hold law with k_safe, and the joint
positions, which never follow the rogue's targets (0.3 rad away on every joint).
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, start_process, stop_process

LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
K_COMMANDER = 40.0          # the commander's stiffness [N m/rad]
ROGUE_OFFSET = 0.3          # the rogue's targets: this far from the start pose on every joint [rad]
#: the arm may move this much (hold transitions on a loaded machine), far below ROGUE_OFFSET [rad]
STILL = 0.05
SP_TOPIC = "/dmp/setpoint"
CMD_TOPIC = "/robot/limb/left/joint_command"


def publisher_argv(*args: str) -> list[str]:
    return [sys.executable, "-m", "dmp_impedance.testing.rogue", *args]


class Watch(ProbeNode):
    def __init__(self, domain: int) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        from sensor_msgs.msg import JointState

        from dmp_impedance.nodes.qos import LATCHED_QOS, SENSOR_QOS

        super().__init__("ownership_watch", domain)
        self.bridge: dict[str, str] = {}
        self.robot: dict[str, str] = {}
        self.q = np.full(7, np.nan)
        self.qd = np.zeros(7)
        self.q_seen: list[np.ndarray] = []
        self.tau: np.ndarray | None = None          # newest effort command (the bridge's)
        self.tau_state: tuple[np.ndarray, np.ndarray] | None = None   # joint state when it came
        self.n_tau = 0
        self.node.create_subscription(DiagnosticStatus, "/impedance_bridge/status",
                                      lambda m: setattr(self, "bridge", {kv.key: kv.value for kv in m.values}),
                                      LATCHED_QOS)
        self.node.create_subscription(DiagnosticStatus, "/robot/state",
                                      lambda m: setattr(self, "robot", {kv.key: kv.value for kv in m.values}),
                                      LATCHED_QOS)
        self.node.create_subscription(JointState, "/robot/joint_states", self._on_state, SENSOR_QOS)
        self.node.create_subscription(JointState, CMD_TOPIC, self._on_cmd, SENSOR_QOS)
        self.spin_in_background()

    def _on_state(self, m) -> None:
        names = list(m.name)
        idx = [names.index(j) for j in LEFT]
        self.q = np.asarray(m.position)[idx]
        self.qd = np.asarray(m.velocity)[idx]
        with self.lock:
            self.q_seen.append(self.q.copy())

    def _on_cmd(self, m) -> None:
        if len(m.effort) == 7:
            self.tau = np.asarray(m.effort)
            self.tau_state = (self.q.copy(), self.qd.copy())
            self.n_tau += 1

    def wait(self, timeout: float, **want) -> bool:
        """Until the bridge status (keys) and robot state (keys prefixed ``robot_``) match."""
        def ok() -> bool:
            for k, v in want.items():
                d, key = (self.robot, k[6:]) if k.startswith("robot_") else (self.bridge, k)
                got = d.get(key, "")
                if not (v(got) if callable(v) else got == str(v)):
                    return False
            return True
        return self.spin_until(ok, timeout)

    def excursion(self, since: int, q_ref: np.ndarray) -> np.ndarray:
        """Largest |q - q_ref| per joint over the joint states received since sample ``since``."""
        with self.lock:
            seen = self.q_seen[since:]
        return np.max(np.abs(np.array(seen) - q_ref), axis=0) if seen else np.zeros(7)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    import os

    from dmp_impedance.robot.baxter import NEUTRAL
    from dmp_impedance.testing.ros_env import apply_to_process, isolated_env

    tmp = tmp_path_factory.mktemp("ownership")
    env = isolated_env()
    old = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    apply_to_process(env)
    q0 = [float(x) for x in NEUTRAL]
    procs = {
        "fake_baxter": start_process([executable("fake_baxter"), "--ros-args", "-p", "publish_clock:=false",
                                      "-p", "marker_rate:=0.0"], env, tmp / "fake_baxter.log"),
        # 0.5 s input timeouts as the fault tests: this module is about intruders, not a starved CPU
        "bridge": start_process([executable("impedance_bridge"), "--ros-args", "-p", "setpoint_timeout:=0.5",
                                 "-p", "state_timeout:=0.5"], env, tmp / "bridge.log"),
        "commander": start_process(publisher_argv("--name", "commander", "--offset", "0", "--setpoint",
                                                  "--stiffness", str(K_COMMANDER), "--rate", "200"),
                                   env, tmp / "commander.log"),
    }
    watch = Watch(int(env["ROS_DOMAIN_ID"]))
    try:
        yield {"env": env, "tmp": tmp, "procs": procs, "watch": watch, "q0": np.array(q0)}
    finally:
        watch.close()
        for p in procs.values():
            stop_process(p)
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def start_rogue(stack, n: int) -> subprocess.Popen:
    return start_process(publisher_argv("--setpoint", "--joint-command", "--offset", str(ROGUE_OFFSET),
                                        "--rate", "100"), stack["env"], stack["tmp"] / f"rogue_{n}.log")


def logs(stack) -> str:
    return "\n".join(f"--- {p.name}\n{p.read_text(errors='replace')[-3000:]}"
                     for p in sorted(stack["tmp"].glob("*.log")))


def wait_tracking(w: Watch, timeout: float = 30.0) -> bool:
    """Until the bridge tracks the commander, the robot obeys the bridge, and the watch has a joint
    state (its best-effort subscription can match after the latched statuses on a busy machine:
    the tests copy ``w.q`` next)."""
    return (w.wait(timeout, state="TRACKING", owner="/commander", stiffness_owner="/commander",
                   robot_mode="torque", robot_command_owner="/impedance_bridge", robot_hold_reason="")
            and w.spin_until(lambda: len(w.q_seen) > 0, timeout))


def hold_torque_matches(w: Watch, k_safe: np.ndarray) -> tuple[bool, str]:
    """The newest torque command equals the hold law: k_safe (q_hold - q) - D qd (D of the
    bridge's law at k_safe), within what one joint-state period of motion changes."""
    from dmp_impedance.robot.baxter import EFFORT_LIMIT, LeftArm
    from dmp_impedance.robot.impedance import JointImpedanceLaw
    from dmp_impedance.robot.stiffness_map import load_mapping, mapping_for_joints

    arm = LeftArm()
    law = JointImpedanceLaw(mapping_for_joints(load_mapping(None), LEFT), EFFORT_LIMIT, damping_ratio=0.7,
                            inertia_diag=lambda q: np.diag(arm.mass_matrix(q)))
    law.reset(k_safe)
    q_hold = np.array([float(v) for v in w.bridge["q_hold"].split(",")])
    q, qd = w.tau_state
    expected = law.torque(q, qd, q_hold, np.zeros(7), k_safe, 1e-3)
    err = np.abs(w.tau - expected)
    return bool(np.all(err < 0.5 + 0.05 * np.abs(expected))), f"tau {w.tau}, expected {expected}"


def test_rogue_publisher_causes_a_hold_and_never_moves_the_arm(stack) -> None:
    from dmp_impedance.robot.stiffness_map import load_mapping

    w = stack["watch"]
    k_safe = load_mapping(None).k_safe
    assert wait_tracking(w), (w.bridge, w.robot, logs(stack))
    q_ref = w.q.copy()
    assert np.allclose(q_ref, stack["q0"], atol=0.02), q_ref
    assert w.wait(5.0, k=lambda v: np.allclose([float(x) for x in v.split(",")], K_COMMANDER, rtol=0.01)), w.bridge
    intruders_bridge, intruders_robot = int(w.bridge["intruders"]), int(w.robot["intruders"])
    since = len(w.q_seen)
    rogue = start_rogue(stack, 1)
    try:
        assert w.wait(20.0, state="HOLDING", hold_reason=f"intruder /rogue on {SP_TOPIC}", owner="/commander",
                      intruders=lambda v: int(v) == intruders_bridge + 1), (w.bridge, logs(stack))
        assert w.wait(10.0, robot_hold_reason=f"intruder /rogue on {CMD_TOPIC}", robot_mode="position",
                      robot_command_owner="/impedance_bridge",
                      robot_intruders=lambda v: int(v) == intruders_robot + 1), (w.robot, logs(stack))
        # the hold torques: K ramps to k_safe, tau = k_safe (q_hold - q) - D qd
        assert w.wait(10.0, k=lambda v: np.allclose([float(x) for x in v.split(",")], k_safe, rtol=1e-3)), w.bridge
        n = w.n_tau
        assert w.spin_until(lambda: w.n_tau > n + 50, 10.0), "the bridge stopped commanding while holding"
        ok, why = hold_torque_matches(w, k_safe)
        assert ok, why
        # the rogue's messages are dropped, never applied: the arm stays where it was
        assert w.wait(10.0, foreign_dropped=lambda v: int(v) > 50, robot_foreign_commands=lambda v: int(v) > 50)
        time.sleep(1.0)
        assert w.bridge["state"] == "HOLDING" and w.robot["mode"] == "position"
        assert np.all(w.excursion(since, q_ref) < STILL), w.excursion(since, q_ref)
    finally:
        assert stop_process(rogue, signal.SIGINT) == 0
    # the intruder left the graph: tracking resumes, the robot obeys the bridge again
    assert wait_tracking(w), (w.bridge, w.robot, logs(stack))
    assert w.wait(10.0, k=lambda v: np.allclose([float(x) for x in v.split(",")], K_COMMANDER, rtol=0.01))
    assert np.all(w.excursion(since, q_ref) < STILL), w.excursion(since, q_ref)
    assert int(w.bridge["intruders"]) == intruders_bridge + 1 and int(w.robot["intruders"]) == intruders_robot + 1


def test_release_owner_with_the_rogue_present_rechooses_the_owner_and_keeps_holding(stack) -> None:
    from std_srvs.srv import Trigger

    w = stack["watch"]
    assert wait_tracking(w), (w.bridge, w.robot, logs(stack))
    q_ref = w.q.copy()
    intruders_bridge, intruders_robot = int(w.bridge["intruders"]), int(w.robot["intruders"])
    releases = int(w.bridge["owner_releases"])
    since = len(w.q_seen)
    rogue = start_rogue(stack, 2)
    try:
        assert w.wait(20.0, state="HOLDING", hold_reason=f"intruder /rogue on {SP_TOPIC}",
                      robot_hold_reason=f"intruder /rogue on {CMD_TOPIC}"), (w.bridge, w.robot)
        for node in ("impedance_bridge", "fake_baxter"):
            res = w.call(Trigger, f"/{node}/release_owner", Trigger.Request())
            assert res.success and "released" in res.message, res.message
        # both publishers are still on each topic: the first to send after the release owns it,
        # the other one is an intruder (counted again), so the hold goes on; nothing of the
        # rogue's reaches the arm whichever it is
        assert w.wait(10.0, owner_releases=str(releases + 1), state="HOLDING",
                      owner=lambda v: v in ("/commander", "/rogue"),
                      hold_reason=lambda v: v in (f"intruder /rogue on {SP_TOPIC}",
                                                  f"intruder /commander on {SP_TOPIC}"),
                      intruders=lambda v: int(v) == intruders_bridge + 2), w.bridge
        assert w.wait(10.0, robot_owner_releases="1", robot_mode="position",
                      robot_command_owner=lambda v: v in ("/impedance_bridge", "/rogue"),
                      robot_hold_reason=lambda v: v.startswith("intruder "),
                      robot_intruders=lambda v: int(v) == intruders_robot + 2), w.robot
        time.sleep(1.0)
        assert np.all(w.excursion(since, q_ref) < STILL), w.excursion(since, q_ref)
    finally:
        assert stop_process(rogue, signal.SIGINT) == 0
    # the rogue left (if it had become owner, its ownership lapsed): the legitimate commanders own
    # the inputs again and tracking resumes
    assert wait_tracking(w), (w.bridge, w.robot, logs(stack))
    assert np.all(w.excursion(since, q_ref) < STILL), w.excursion(since, q_ref)
