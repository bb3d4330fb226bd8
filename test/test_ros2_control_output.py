"""impedance_bridge with ``output: ros2_control`` against the contract of ros2_control's forward
effort controller (no controller manager here, see shared/reference/ecosystem.md sec. 2):
exactly ``len(controller_joints)`` finite doubles in the controller's joint order on
``/<controller>/commands``, the values of the package's law within its clamps, the same hold on
a stale setpoint as for Baxter, one zero-effort command when commanding stops (stale joint
states, shutdown), and a bad ``controller_joints`` refused at start with one line."""
from __future__ import annotations

import subprocess
import time
import tracemalloc

import numpy as np
import pytest

from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, start_process, stop_process

LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
#: the controller's joints parameter: a permutation of the bridge's joints
CONTROLLER_JOINTS = ["left_w2", "left_s1", "left_e1", "left_s0", "left_w0", "left_e0", "left_w1"]
#: the joint_state_broadcaster's own order (neither the bridge's nor the controller's)
STATE_ORDER = sorted(LEFT)
TO_CONTROLLER = [LEFT.index(j) for j in CONTROLLER_JOINTS]


# --------------------------------------------------------------------------- without ROS processes
def test_float64_array_template_is_what_rclpy_serializes() -> None:
    from rclpy.serialization import deserialize_message, serialize_message
    from std_msgs.msg import Float64MultiArray

    from dmp_impedance.wire.serialization import encode
    from dmp_impedance.wire.templates import float64_array_template

    for n in (1, 3, 7):
        t = float64_array_template(n)
        assert deserialize_message(t.payload(), Float64MultiArray).data.tolist() == [0.0] * n
        values = np.random.default_rng(n).normal(size=n)
        t.blocks[0][:] = values
        msg = Float64MultiArray(data=values.tolist())
        assert t.payload() == encode(msg, canonical=True)   # (rmw leaves padding bytes arbitrary)
        assert deserialize_message(serialize_message(msg), Float64MultiArray) == msg
        assert deserialize_message(t.payload(), Float64MultiArray) == msg
    with pytest.raises(ValueError):
        float64_array_template(0)


def test_ros2_control_output_maps_by_name_in_place_and_releases_with_zero() -> None:
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import Float64MultiArray

    from dmp_impedance.nodes.torque_output import BaxterOutput, Ros2ControlOutput

    out = Ros2ControlOutput(LEFT, "arm/effort_controller", CONTROLLER_JOINTS)
    assert out.topic == "/arm/effort_controller/commands" and not out.stamped
    tau = np.arange(1.0, 8.0)
    msg = deserialize_message(out.command(tau), Float64MultiArray)
    assert msg.data.tolist() == [tau[LEFT.index(j)] for j in CONTROLLER_JOINTS]
    assert list(msg.layout.dim) == [] and msg.layout.data_offset == 0
    assert deserialize_message(out.release(), Float64MultiArray).data.tolist() == [0.0] * 7
    sub = Ros2ControlOutput(LEFT, "effort_controller", ["left_e1", "left_s0"])   # a subset of the joints
    assert deserialize_message(sub.command(tau), Float64MultiArray).data.tolist() == [4.0, 1.0]
    assert BaxterOutput(LEFT).release() is None      # Baxter's own command timeout holds position
    # the 1 kHz path writes into the serialized template: nothing accumulates, no temporaries
    # beyond the bytes handed to the publisher
    for _ in range(100):
        out.command(tau)
    tracemalloc.start()
    try:
        before = tracemalloc.get_traced_memory()[0]
        for i in range(5000):
            tau[0] = i
            out.command(tau)
        current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert current - before < 512 and peak - before < 2048, (before, current, peak)


@pytest.mark.parametrize("joints, word", [
    (["left_s0", "bogus"], "'bogus', which the bridge does not control"),
    (["left_s0", "left_s1", "left_s0"], "left_s0 more than once"),
    ([], "empty"),
])
def test_controller_joints_problems(joints, word) -> None:
    from dmp_impedance.nodes.torque_output import Ros2ControlOutput, controller_joints_problem

    assert word in (controller_joints_problem(joints, LEFT) or "")
    with pytest.raises(ValueError, match="controller_joints"):
        Ros2ControlOutput(LEFT, "effort_controller", joints)
    assert controller_joints_problem(CONTROLLER_JOINTS, LEFT) is None


# --------------------------------------------------------------------------- the bridge as a process
@pytest.mark.parametrize("args, word", [
    (["-p", "controller_joints:=[left_s0, left_e2]"], "'left_e2', which the bridge does not control"),
    (["-p", "controller_joints:=[left_s0, left_s0]"], "more than once"),
])
def test_bad_controller_joints_is_one_error_line_and_exit_2(ros_env, args, word) -> None:
    res = subprocess.run([executable("impedance_bridge"), "--ros-args", "-p", "output:=ros2_control", *args],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = (res.stdout + res.stderr).strip().splitlines()
    assert len(lines) == 1 and "error" in lines[0] and "controller_joints" in lines[0] and word in lines[0], lines


class Inputs:
    """The synthetic robot side of the test: joint states on /joint_states (broadcaster order),
    setpoint and plan stiffness, each stream switchable."""

    def __init__(self, probe: ProbeNode) -> None:
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from dmp_impedance.nodes.qos import STREAM_QOS

        self.probe = probe
        self.js = probe.node.create_publisher(JointState, "/joint_states", STREAM_QOS)
        self.sp = probe.node.create_publisher(JointTrajectory, "/dmp/setpoint", STREAM_QOS)
        self.k_pub = probe.node.create_publisher(JointState, "/dmp/stiffness", STREAM_QOS)
        self.q = self.qd = self.q_d = self.qd_d = self.k = np.zeros(7)
        self.states = self.setpoint = self.stiffness = True

    def feed(self, seconds: float, until=None) -> bool:
        """Publish the enabled streams at ~100 Hz for ``seconds`` or until ``until()``."""
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Header
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        order = [LEFT.index(j) for j in STATE_ORDER]
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            hdr = Header(stamp=self.probe.node.get_clock().now().to_msg())
            if self.states:
                self.js.publish(JointState(header=hdr, name=STATE_ORDER, position=self.q[order].tolist(),
                                           velocity=self.qd[order].tolist(), effort=[0.0] * 7))
            if self.setpoint:
                self.sp.publish(JointTrajectory(header=hdr, joint_names=LEFT, points=[JointTrajectoryPoint(
                    positions=self.q_d.tolist(), velocities=self.qd_d.tolist())]))
            if self.stiffness:
                self.k_pub.publish(JointState(header=hdr, name=LEFT, position=self.k.tolist()))
            self.probe.spin(0.01)
            if until is not None and until():
                return True
        return until is None


def test_ros2_control_output_order_values_clamp_hold_and_release(ros_env, tmp_path) -> None:
    """One bridge, output:=ros2_control with a permuted controller_joints, joint states on
    /joint_states in yet another order: tracking values = the law's, clamped extremes, the hold on
    a stale setpoint, one zero command on stale joint states, tracking again, zero on shutdown."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from dmp_impedance.nodes.qos import LATCHED_QOS
    from dmp_impedance.robot.baxter import EFFORT_LIMIT, POSITION_LOWER, POSITION_UPPER, LeftArm
    from dmp_impedance.robot.impedance import JointImpedanceLaw
    from dmp_impedance.robot.stiffness_map import load_mapping

    mapping = load_mapping()
    arm = LeftArm()
    # setpoint_timeout and state_timeout: longer than the default 0.1 s so that this test's own
    # publisher, starved on a loaded machine, rarely trips a watchdog where the test expects none
    timeout = 0.5

    def law_torque(q, qd, q_d, qd_d, k) -> np.ndarray:
        """The package's law in the bridge's configuration, settled at stiffness k, in the
        controller's joint order."""
        law = JointImpedanceLaw(mapping, EFFORT_LIMIT, damping_ratio=0.7,
                                inertia_diag=lambda x: np.diag(arm.mass_matrix(x)), max_extrapolation=0.0)
        law.reset(k)
        tau = law.torque(q, qd, q_d, qd_d, k, 1e-3)
        assert tau is not None
        return tau[TO_CONTROLLER].copy()

    bridge = start_process([executable("impedance_bridge"), "--ros-args", "-p", "output:=ros2_control",
                            "-p", "controller_name:=arm_effort_controller",
                            "-p", f"controller_joints:=[{', '.join(CONTROLLER_JOINTS)}]",
                            "-p", "joint_states_topic:=/joint_states", "-p", "max_extrapolation:=0.0",
                            "-p", f"setpoint_timeout:={timeout}", "-p", f"state_timeout:={timeout}"],
                           ros_env, tmp_path / "bridge.log")
    probe = ProbeNode("probe", int(ros_env["ROS_DOMAIN_ID"]))
    cmds = probe.record(Float64MultiArray, "/arm_effort_controller/commands", 100,
                        convert=lambda m: (time.monotonic(), np.array(m.data)), keep=30000)
    status: dict = {}
    probe.node.create_subscription(DiagnosticStatus, "/impedance_bridge/status",
                                   lambda m: status.update({kv.key: kv.value for kv in m.values}), LATCHED_QOS)
    baxter = probe.record(JointState, "/robot/limb/left/joint_command", 100)
    inputs = Inputs(probe)

    def last_is(expected: np.ndarray) -> bool:
        return bool(cmds) and np.allclose(cmds[-1][1], expected, rtol=1e-9, atol=1e-9)

    def log() -> str:
        return (tmp_path / "bridge.log").read_text()[-3000:]

    try:
        # 1. a known input: tau = K (q_d - q) + D (qd_d - qd), no clamp active, controller order
        inputs.q = np.array([0.1, -0.5, 0.2, 0.9, 0.0, 1.0, 0.0])
        inputs.qd = np.array([0.05, -0.1, 0.08, -0.05, 0.1, -0.08, 0.06])
        inputs.q_d = inputs.q + np.array([0.05, -0.04, 0.03, -0.02, 0.06, -0.05, 0.04])
        inputs.qd_d = np.array([0.1, 0.05, -0.1, 0.2, -0.05, 0.1, -0.2])
        inputs.k = mapping.k_min + 0.5 * (mapping.k_max - mapping.k_min)
        known = law_torque(inputs.q, inputs.qd, inputs.q_d, inputs.qd_d, inputs.k)
        assert np.all(np.abs(known) < EFFORT_LIMIT[TO_CONTROLLER])       # within the clamps
        assert not np.allclose(known, known[np.argsort(TO_CONTROLLER)])  # the order is visible
        assert inputs.feed(40.0, until=lambda: last_is(known)), (cmds[-1:], log())
        assert all(len(c) == 7 and np.isfinite(c).all() for _, c in cmds)
        assert status.get("output") == "ros2_control"

        # 2. an extreme input: setpoint at the far joint limit, stiffness 1e6 (clamped to k_max):
        # every torque at its effort limit, never beyond it
        far = np.where(POSITION_UPPER - inputs.q > inputs.q - POSITION_LOWER, POSITION_UPPER, POSITION_LOWER)
        inputs.q_d, inputs.k = far, np.full(7, 1e6)
        extreme = law_torque(inputs.q, inputs.qd, inputs.q_d, inputs.qd_d, inputs.k)
        np.testing.assert_allclose(np.abs(extreme), EFFORT_LIMIT[TO_CONTROLLER])
        n0 = len(cmds)
        assert inputs.feed(20.0, until=lambda: last_is(extreme)), (cmds[-1:], log())
        C = np.array([c for _, c in cmds[n0:]])
        assert np.all(np.abs(C) <= EFFORT_LIMIT[TO_CONTROLLER] + 1e-9)
        inputs.feed(0.3)
        holds_before = int(status["holds"])

        # 3. the setpoint stream stops: within setpoint_timeout the bridge holds the measured
        # position with zero velocity and k_safe (commands go on): tau = -D(k_safe) qd
        hold = law_torque(inputs.q, inputs.qd, inputs.q, np.zeros(7), mapping.k_safe)
        inputs.setpoint = False
        t_stop, n0 = time.monotonic(), len(cmds)
        assert inputs.feed(20.0, until=lambda: last_is(hold) and status.get("state") == "HOLDING"), \
            (cmds[-1:], status, log())
        assert status["reason"] == "setpoint" and int(status["holds"]) >= holds_before + 1
        switch = next(t for t, c in cmds[n0:] if not np.allclose(c, extreme, rtol=1e-9, atol=1e-9))
        assert switch - t_stop < timeout + 3.0, switch - t_stop     # loose: the machine may be loaded
        C = np.array([c for _, c in cmds[n0:]])
        assert np.all(np.abs(C) <= EFFORT_LIMIT[TO_CONTROLLER] + 1e-9)
        n_hold = len(cmds)
        inputs.feed(0.5)
        # holding is commanding (10 more commands: waited for, a starved test process may
        # publish and take fewer than 20 per second)
        assert inputs.feed(20.0, until=lambda: len(cmds) > n_hold + 10), (len(cmds) - n_hold, log())
        assert last_is(hold), (cmds[-1:], status)

        # 4. the joint states stop too: one zero-effort command, then nothing (a forward
        # controller has no timeout: the last torque would stay applied)
        # (a loaded machine may have tripped it before: each episode ends in one zero as well)
        releases_before = int(status["releases"])
        inputs.states = inputs.stiffness = False
        n0 = len(cmds)
        assert inputs.feed(30.0, until=lambda: status.get("state") == "NO_STATE" and len(cmds) > n0
                           and not cmds[-1][1].any()), (status, cmds[-1:], log())
        inputs.feed(1.0)
        assert len(cmds[-1][1]) == 7 and not cmds[-1][1].any(), cmds[-1]   # the last command: zero
        assert int(status["releases"]) >= releases_before + 1, status
        n_quiet = len(cmds)
        inputs.feed(0.5)
        assert len(cmds) == n_quiet                                  # then nothing: not commanding

        # 5. every input back: tracking again; then SIGINT while tracking: one zero on shutdown
        inputs.states = inputs.setpoint = inputs.stiffness = True
        inputs.q_d = inputs.q + np.array([0.05, -0.04, 0.03, -0.02, 0.06, -0.05, 0.04])
        inputs.k = mapping.k_min + 0.5 * (mapping.k_max - mapping.k_min)
        assert inputs.feed(20.0, until=lambda: last_is(known) and status.get("state") == "TRACKING"), \
            (cmds[-1:], status, log())
        bridge.send_signal(2)
        inputs.feed(20.0, until=lambda: bridge.poll() is not None)
        # the zero it sends on shutdown is acknowledged before it exits; this process may still have
        # to take it from its queue (bounded), then whatever else came (none may follow it)
        probe.spin_until(lambda: bool(cmds) and not cmds[-1][1].any(), 10.0)
        probe.spin(0.5)
        assert bridge.poll() == 0, log()
        assert len(cmds[-1][1]) == 7 and not cmds[-1][1].any(), cmds[-1]   # the last command: zero
        assert cmds[-2][1].any()              # after a torque (a release is never repeated)
        assert baxter == []                                          # nothing on the Baxter topic
    finally:
        probe.close()
        stop_process(bridge)
