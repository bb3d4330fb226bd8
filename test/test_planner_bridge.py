"""dmp_planner -> impedance_bridge -> fake_baxter over real DDS: the learned skill executed in
torque mode, goal validation at run time, bad input on the setpoint stream, and watchdogs."""
from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from dmp_impedance.nodes.cpu_wakeup import PM_QOS_DEVICE
from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, open_files, start_process

LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]


@pytest.fixture(scope="module")
def model_file(tmp_path_factory) -> Path:
    from dmp_impedance.robot.baxter import LeftArm
    from dmp_impedance.experiment.demonstration import CutDemonstration
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP

    t, q, p = CutDemonstration(duration=4.0, t_rest=0.3).sample(200.0, LeftArm())
    path = tmp_path_factory.mktemp("model") / "model.yaml"
    ImpedanceDMP(7, 1, 30, joint_names=LEFT).fit(t, q, p).save(path)
    return path


class Probe(ProbeNode):
    """The shared probe node on the test's domain, watching the command path."""

    def __init__(self, domain: int) -> None:
        from diagnostic_msgs.msg import DiagnosticStatus
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from dmp_impedance.nodes.qos import LATCHED_QOS, STREAM_QOS

        super().__init__("probe", domain)
        self.states: list[tuple[float, np.ndarray]] = []
        self.commands: list[np.ndarray] = []
        self.setpoints: list[np.ndarray] = []
        self.stiffness: list[np.ndarray] = []
        self.stiffness_t: list[float] = []   # header stamps [s]
        self.node.create_subscription(JointState, "/robot/joint_states", self._on_state, STREAM_QOS)
        self.node.create_subscription(JointState, "/robot/limb/left/joint_command",
                                      lambda m: self.commands.append(np.array(m.effort)), 100)
        self.node.create_subscription(JointTrajectory, "/dmp/setpoint",
                                      lambda m: self.setpoints.append(np.array(m.points[0].positions)), STREAM_QOS)
        self.node.create_subscription(JointState, "/dmp/stiffness", self._on_stiffness, STREAM_QOS)
        #: the planner's newest latched /dmp/status (key -> value)
        self.plan: dict[str, str] = {}
        self.node.create_subscription(DiagnosticStatus, "/dmp/status",
                                      lambda m: setattr(self, "plan", {kv.key: kv.value for kv in m.values}),
                                      LATCHED_QOS)

    def _on_stiffness(self, m) -> None:
        self.stiffness.append(np.array(m.position))
        self.stiffness_t.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)

    def _on_state(self, m) -> None:
        names = list(m.name)
        self.states.append((time.monotonic(), np.array([m.position[names.index(j)] for j in LEFT])))


#: how long the tele test's ignored plan stiffness is on the bridge's reader before the command is judged [s]
IGNORED_S = 2.0


def stop(procs: list[subprocess.Popen]) -> list[int]:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    codes = []
    for p in procs:
        try:
            codes.append(p.wait(timeout=15))
        except subprocess.TimeoutExpired:
            p.kill()
            codes.append(p.wait())
    return codes


def test_skill_executes_in_torque_mode_and_goals_are_validated(ros_env, tmp_path, model_file) -> None:
    import yaml
    from std_srvs.srv import Trigger

    from dmp_impedance.robot.baxter import EFFORT_LIMIT
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
    from dmp_impedance.robot.stiffness_map import load_mapping

    doc = yaml.safe_load(model_file.read_text())
    q0, q_goal = doc["demo_start"]["q"], np.array(doc["demo_goal"]["q"])
    procs = [
        start_process([executable("fake_baxter"), "--ros-args", "-p", f"initial_positions:={q0}"],
                      ros_env, tmp_path / "fake_baxter.log"),
        start_process([executable("impedance_bridge")], ros_env, tmp_path / "bridge.log"),
        start_process([executable("dmp_planner"), "--ros-args", "-p", f"model_path:={model_file}",
                       "--params-file", str(Path(__file__).parent.parent / "config" / "goals" / "cut_hard.yaml")],
                      ros_env, tmp_path / "planner.log"),
    ]
    probe = Probe(int(ros_env["ROS_DOMAIN_ID"]))
    try:
        probe.spin(20.0, until=lambda: len(probe.states) > 20)
        # the goal file was applied (the planner is up); bad run-time goals are rejected with a
        # reason, goal kept
        assert probe.get_params("dmp_planner", "stiffness_goal", "goal_label", timeout=60.0) == [[0.9], "p=0.9"]
        # fake_baxter and the bridge hold the CPU wake-up latency request (default 0) where the
        # device may be written (root, as in CI), the planner none. The joint states only show that
        # fake_baxter is up: the bridge (3-5 s to start on a busy machine) opens the device in its
        # constructor, so wait (bounded) until it is up, seen by its parameter service
        writable = os.access(PM_QOS_DEVICE, os.W_OK)
        assert probe.get_params("impedance_bridge", "cpu_wakeup_latency_us", timeout=60.0) == [0]
        assert [PM_QOS_DEVICE in open_files(p.pid) for p in procs] == [writable, writable, False]
        for bad, word in [({"stiffness_goal": [1.5]}, "bounds"), ({"stiffness_goal": [0.5, 0.5]}, "value"),
                          ({"joint_goal": [0.0] * 6}, "7 values"), ({"joint_goal": [9.0] * 7}, "limits"),
                          ({"tau": -1.0}, "tau"), ({"stiffness_goal": [float("nan")]}, "finite"),
                          ({"tau": float("nan")}, "tau"), ({"setpoint_rate": 0.0}, "setpoint_rate"),
                          ({"lockstep": True}, "read-only"), ({"tau": "slow"}, "type")]:
            res = probe.set_params("dmp_planner", **bad)
            assert not res[0].successful and word in res[0].reason, (bad, res[0].reason)
        assert probe.get_params("dmp_planner", "stiffness_goal") == [[0.9]]
        # every refusal is logged, also those rclpy makes itself (ranges, read-only, types)
        assert (tmp_path / "planner.log").read_text().count("parameter change rejected") == 10
        assert probe.set_params("dmp_planner", tau=5.0)[0].successful
        for _ in range(50):  # the planner may not have matched /robot/joint_states yet
            res = probe.call(Trigger, "/dmp_planner/start", Trigger.Request())
            if res.success or "joint_states" not in res.message:
                break
            probe.spin(0.2)
        assert res.success, res.message
        probe.spin(2.0)
        n_switch = len(probe.stiffness)
        assert probe.set_params("dmp_planner", stiffness_goal=[0.8])[0].successful   # mid-run
        # the arm followed the plan to the demonstrated joint goal: 5.5 s, or less once the plan
        # (tau = 5 s) has ended (its latched status DONE) and the stiffness stream is at the new
        # goal's (judged below); the simulated arm, which a busy machine slows down (its physics
        # skips steps beyond max_lag), may still be on the way: wait for it (bounded)
        mapping = load_mapping()
        k_goal = mapping.stiffness_scalar(0.8)
        probe.spin(5.5, until=lambda: probe.plan.get("state") == "DONE"
                   and np.allclose(probe.stiffness[-1], k_goal, rtol=1e-3, atol=0.0))
        probe.spin(30.0, until=lambda: np.max(np.abs(probe.states[-1][1] - q_goal)) < 0.08)
        for p in procs:
            assert p.poll() is None, f"a node died: see {tmp_path}"
        q_end = probe.states[-1][1]
        assert np.max(np.abs(q_end - q_goal)) < 0.08, q_end - q_goal
        errs = [np.max(np.abs(sp - probe.states[-1][1])) for sp in probe.setpoints[-5:]]
        assert max(errs) < 0.08
        # torque mode: finite, within effort limits; stiffness = mapping(0.9) at the end
        C = np.array(probe.commands)
        assert len(C) > 100 and np.all(np.isfinite(C)) and np.all(np.abs(C) <= EFFORT_LIMIT + 1e-9)
        # the mid-run goal change is reached smoothly: no jump in the stiffness stream
        np.testing.assert_allclose(probe.stiffness[-1], k_goal, rtol=1e-3)
        # per message interval dt (header stamps), a goal change through the first-order goal
        # filter moves K by at most jump * (1 - exp(-dt / T_f)) (x 1.5 for the log encoding and
        # the mapping's curvature); an instant switch would move it by the whole jump. Judged
        # per interval, not per message: a planner stalled by machine load steps a longer dt.
        K = np.array(probe.stiffness)
        tK = np.array(probe.stiffness_t)
        jump = np.abs(mapping.stiffness_scalar(0.9) - mapping.stiffness_scalar(0.8)).max()
        T_f = ImpedanceDMP.load(model_file).dmp.goal_filter_time
        steps = np.abs(np.diff(K[n_switch - 5:], axis=0)).max(axis=1)
        allowed = 1.5 * jump * -np.expm1(-np.diff(tK[n_switch - 5:]) / T_f)
        worst = int(np.argmax(steps - allowed))
        assert np.all(steps <= allowed + 1e-9), (steps[worst], allowed[worst], jump)
        # (no bound on the largest step alone: under load the probe can miss samples, and then
        # one received interval spans a longer time, which the bound above accounts for)
        # watchdog: the planner stops -> the bridge holds the current position (commands go on)
        assert probe.call(Trigger, "/dmp_planner/stop", Trigger.Request()).success
        n_before = len(probe.commands)
        probe.spin(1.5)
        # (1 kHz commands: > 100 of them need not have arrived within 1.5 s on a busy machine)
        assert probe.spin_until(lambda: len(probe.commands) > n_before + 100, 30.0), len(probe.commands) - n_before
        drift = np.max(np.abs(probe.states[-1][1] - q_end))
        assert drift < 0.05, drift
    finally:
        probe.close()
        codes = stop(procs)
    logs = ("fake_baxter.log", "bridge.log", "planner.log")
    assert codes == [0, 0, 0], [(tmp_path / f).read_text()[-2000:] for f in logs]
    assert "holding position with safe stiffness" in (tmp_path / "bridge.log").read_text()


def test_tele_impedance_mode_applies_live_stiffness_exactly(ros_env, tmp_path) -> None:
    """Bridge alone with synthetic joint states: tau = K (q_d - q) with the live /stiffness/joint."""
    from std_msgs.msg import Header
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from dmp_impedance.nodes.qos import STREAM_QOS
    from dmp_impedance.robot.stiffness_map import load_mapping

    mapping = load_mapping()
    bridge = start_process([executable("impedance_bridge"), "--ros-args", "-p", "mode:=tele",
                            "-p", "cpu_wakeup_latency_us:=-1",
                            "-p", "damping:=[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]"], ros_env, tmp_path / "bridge.log")
    probe = Probe(int(ros_env["ROS_DOMAIN_ID"]))
    js = probe.node.create_publisher(JointState, "/robot/joint_states", STREAM_QOS)
    sp = probe.node.create_publisher(JointTrajectory, "/dmp/setpoint", STREAM_QOS)
    tele = probe.node.create_publisher(JointState, "/stiffness/joint", STREAM_QOS)
    plan_k = probe.node.create_publisher(JointState, "/dmp/stiffness", STREAM_QOS)
    q = np.array([0.1, -0.5, 0.2, 0.9, 0.0, 1.0, 0.0])
    dq = np.array([0.1, -0.1, 0.05, -0.05, 0.02, -0.02, 0.01])
    k_live = mapping.k_min + 0.7 * (mapping.k_max - mapping.k_min)
    try:
        expected = k_live * dq

        def tracking() -> bool:   # 50 commands, the newest the law's with the live stiffness
            return len(probe.commands) > 50 and np.allclose(probe.commands[-1], expected, rtol=1e-9, atol=1e-12)
        # the plan stiffness (k_max, which the tele mode ignores) is on the bridge's
        # /dmp/stiffness reader for the whole judged window: from IGNORED_S after our writer
        # matched it (the reader matches ours about then: discovery runs both ways)
        matched: list[float] = []

        def judged() -> bool:
            if not matched and plan_k.get_subscription_count() > 0:
                matched.append(time.monotonic())
            return bool(matched) and time.monotonic() - matched[0] >= IGNORED_S and tracking()
        # feed until (60 s at most) the plan stiffness has been ignored for IGNORED_S and the
        # bridge (3-5 s to start on a busy machine) tracks: a stall of this process beyond the
        # bridge's 0.1 s input timeouts makes it hold (zero torque here) and then ramp the
        # stiffness back, so the newest command may be a hold's when the feed ends at a fixed time
        t_end = time.monotonic() + 60.0
        while time.monotonic() < t_end and not judged():
            hdr = Header(stamp=probe.node.get_clock().now().to_msg())
            js.publish(JointState(header=hdr, name=LEFT, position=q.tolist(), velocity=[0.0] * 7, effort=[0.0] * 7))
            sp.publish(JointTrajectory(header=hdr, joint_names=LEFT, points=[
                JointTrajectoryPoint(positions=(q + dq).tolist(), velocities=[0.0] * 7)]))
            tele.publish(JointState(header=hdr, name=LEFT, position=k_live.tolist()))
            plan_k.publish(JointState(header=hdr, name=LEFT, position=mapping.k_max.tolist()))  # ignored
            probe.spin(0.01)
        assert matched and time.monotonic() - matched[0] >= IGNORED_S, "the bridge never matched /dmp/stiffness"
        assert len(probe.commands) > 50, (tmp_path / "bridge.log").read_text()
        np.testing.assert_allclose(probe.commands[-1], expected, rtol=1e-9, atol=1e-12)
        assert PM_QOS_DEVICE not in open_files(bridge.pid)   # cpu_wakeup_latency_us:=-1: no request
    finally:
        probe.close()
        codes = stop([bridge])
    assert codes == [0]


def test_bridge_rejects_bad_setpoints_and_never_commands_nan(ros_env, tmp_path) -> None:
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Header
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from dmp_impedance.robot.baxter import EFFORT_LIMIT, NEUTRAL
    from dmp_impedance.nodes.qos import STREAM_QOS
    from dmp_impedance.robot.stiffness_map import load_mapping

    procs = [
        start_process([executable("fake_baxter")], ros_env, tmp_path / "fake_baxter.log"),
        start_process([executable("impedance_bridge"), "--ros-args", "-p", "setpoint_timeout:=0.3"],
                      ros_env, tmp_path / "bridge.log"),
    ]
    probe = Probe(int(ros_env["ROS_DOMAIN_ID"]))
    sp_pub = probe.node.create_publisher(JointTrajectory, "/dmp/setpoint", STREAM_QOS)
    k_pub = probe.node.create_publisher(JointState, "/dmp/stiffness", STREAM_QOS)
    try:
        probe.spin(20.0, until=lambda: len(probe.states) > 20)
        # the bridge must have matched our publishers before the bad input is sent
        probe.spin(20.0, until=lambda: sp_pub.get_subscription_count() > 0 and k_pub.get_subscription_count() > 0)
        probe.spin(1.0)
        assert probe.commands == []          # no setpoint yet -> no command
        good = NEUTRAL + 0.05
        cases = [
            (LEFT, [float("nan")] + list(good[1:])),      # NaN
            (LEFT, [float("inf")] * 7),                    # inf
            (LEFT, list(good[:5])),                        # wrong length
            (["left_s0", "bogus"] + LEFT[2:], list(good)),  # unknown joint
            (LEFT, [1e9] * 7),                             # far outside the limits: clamped
        ]
        # the bridge's best-effort reader may match our writer later than our writer matched it
        # (samples sent before are dropped): send the first bad case until its status counts it
        from diagnostic_msgs.msg import DiagnosticStatus

        from dmp_impedance.nodes.qos import LATCHED_QOS
        bridge: dict = {}
        probe.node.create_subscription(DiagnosticStatus, "/impedance_bridge/status",
                                       lambda m: bridge.update({kv.key: kv.value for kv in m.values}), LATCHED_QOS)

        def rejected() -> bool:
            hdr = Header(stamp=probe.node.get_clock().now().to_msg())
            sp_pub.publish(JointTrajectory(header=hdr, joint_names=cases[0][0],
                                           points=[JointTrajectoryPoint(positions=cases[0][1])]))
            return int(bridge.get("rejected", 0)) > 0
        probe.spin(20.0, until=rejected)
        assert int(bridge.get("rejected", 0)) > 0, bridge
        for names, pos in cases * 3:
            hdr = Header(stamp=probe.node.get_clock().now().to_msg())
            sp_pub.publish(JointTrajectory(header=hdr, joint_names=names,
                                           points=[JointTrajectoryPoint(positions=pos)]))
            k_pub.publish(JointState(header=hdr, name=LEFT, position=[float("nan")] * 7))
            probe.spin(0.05)
        # good input (100 messages, or fewer once the bridge tracks it with the clamped k_max and
        # the arm is near it)
        k_max = load_mapping().k_max

        def took_good() -> bool:
            k = bridge.get("k", "")
            return (bridge.get("state") == "TRACKING" and bool(k) and bool(probe.states)
                    and np.allclose([float(v) for v in k.split(",")], k_max, rtol=1e-3)
                    and np.max(np.abs(probe.states[-1][1] - good)) < 0.1)
        for _ in range(100):
            hdr = Header(stamp=probe.node.get_clock().now().to_msg())
            sp_pub.publish(JointTrajectory(header=hdr, joint_names=LEFT,
                                           points=[JointTrajectoryPoint(positions=list(good), velocities=[0.0] * 7)]))
            k_pub.publish(JointState(header=hdr, name=LEFT, position=[1e6] * 7))   # clamped to k_max
            probe.spin(0.05)
            if took_good():
                break
        probe.spin(1.0)
        assert probe.commands, "the bridge never commanded"
        C = np.array(probe.commands)
        assert np.all(np.isfinite(C)) and np.all(np.abs(C) <= EFFORT_LIMIT + 1e-9)
        assert np.max(np.abs(probe.states[-1][1] - good)) < 0.1
    finally:
        probe.close()
        codes = stop(procs)
    log = (tmp_path / "bridge.log").read_text()
    assert codes == [0, 0], log[-2000:]
    assert "non-finite setpoint" in log and "lacks joints" in log and "clamped" in log
