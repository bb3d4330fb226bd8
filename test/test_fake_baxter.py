"""fake_baxter over real DDS: Baxter's topics, modes, timeout, gravity comp, enable, validation."""
from __future__ import annotations

import math
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty, Float64, UInt16
from std_srvs.srv import Trigger

from dmp_impedance import topics
from dmp_impedance.robot.baxter import NEUTRAL, LeftArm
from dmp_impedance.nodes.qos import COMMAND_QOS, LATCHED_QOS, STREAM_QOS
from dmp_impedance.robot.task import CuttingObject, reference_cut
from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, start_process, stop_process
from dmp_impedance.testing.ros_env import isolated_env

LEFT = list(topics.LEFT_JOINT_NAMES)


def stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


class Probe(ProbeNode):
    """The shared probe node, spun in the background: records what fake_baxter publishes, keeps
    its latest /robot/state, sends commands."""

    def __init__(self, domain: int) -> None:
        super().__init__("fake_baxter_probe", domain)
        self.js = self.record(JointState, topics.JOINT_STATES, STREAM_QOS, keep=3000)
        self.pose = self.record(PoseStamped, topics.LEFT_ENDPOINT_POSE, STREAM_QOS, keep=3000)
        self.twist = self.record(TwistStamped, topics.LEFT_ENDPOINT_TWIST, STREAM_QOS, keep=3000)
        self.wrench = self.record(WrenchStamped, topics.LEFT_ENDPOINT_WRENCH, STREAM_QOS, keep=3000)
        self.grav = self.record(JointState, topics.LEFT_GRAVITY_TORQUES, STREAM_QOS, keep=3000)
        self.task = self.record(JointState, topics.TASK_STATE, STREAM_QOS, keep=3000)
        self.state: dict[str, str] = {}
        n = self.node
        n.create_subscription(DiagnosticStatus, topics.ROBOT_STATE, self._on_state, LATCHED_QOS)
        self.cmd = n.create_publisher(JointState, topics.LEFT_JOINT_COMMAND, COMMAND_QOS)
        self.enable = n.create_publisher(Bool, topics.SET_SUPER_ENABLE, LATCHED_QOS)
        self.suppress = n.create_publisher(Empty, topics.LEFT_SUPPRESS_GRAVITY, COMMAND_QOS)
        self.timeout = n.create_publisher(Float64, topics.LEFT_COMMAND_TIMEOUT, LATCHED_QOS)
        self.reset = n.create_client(Trigger, topics.SIM_RESET)
        self.spin_in_background()

    def _on_state(self, msg: DiagnosticStatus) -> None:
        with self.lock:
            self.state = {kv.key: kv.value for kv in msg.values}

    def latest_left(self) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        with self.lock:
            m = self.js[-1]
        idx = [list(m.name).index(n) for n in LEFT]
        return (stamp_s(m), np.array(m.position)[idx], np.array(m.velocity)[idx], np.array(m.effort)[idx])

    def send(self, names: list[str], position=(), velocity=(), effort=()) -> None:
        m = JointState(name=names)
        m.position, m.velocity, m.effort = list(position), list(velocity), list(effort)
        self.cmd.publish(m)

    def rejected(self, reason: str) -> int:
        with self.lock:
            text = self.state.get("rejected_by_reason", "")
        for part in text.split(","):
            if part.startswith(reason + ":"):
                return int(part.split(":")[1])
        return 0


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory):
    """One fake_baxter (1x real time) + one probe node on a private domain for the module."""
    env = isolated_env()
    log = tmp_path_factory.mktemp("fake_baxter") / "fake_baxter.log"
    params = Path(__file__).resolve().parent.parent / "config" / "fake_baxter.yaml"   # the shipped defaults
    with pytest.MonkeyPatch.context() as mp:
        for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
            mp.setenv(key, env[key])
        proc = start_process([executable("fake_baxter"), "--ros-args", "--params-file", str(params),
                              "-p", "command_timeout:=0.2"], env, log)
        probe = Probe(int(env["ROS_DOMAIN_ID"]))
        try:
            assert probe.spin_until(lambda: len(probe.js) > 5 and probe.state.get("enabled") == "true", 20), \
                log.read_text()
            yield probe, log
        finally:
            stop_process(proc, timeout=5.0)
            probe.close()


def state_float(probe: Probe, key: str) -> float:
    with probe.lock:
        return float(probe.state.get(key, "nan"))


def reset_arm(probe: Probe) -> None:
    """Arm back at initial_positions (neutral), at rest, and joint_states already showing it."""
    assert probe.reset.wait_for_service(5.0)
    fut = probe.reset.call_async(Trigger.Request())
    assert probe.spin_until(fut.done, 10.0) and fut.result().success
    assert probe.spin_until(lambda: np.abs(probe.latest_left()[1] - NEUTRAL).max() < 1e-6
                      and np.abs(probe.latest_left()[2]).max() < 1e-6, 10.0)


def test_streams_names_rates_and_shared_stamps(robot) -> None:
    probe, _ = robot
    n0 = len(probe.js)
    assert probe.spin_until(lambda: len(probe.js) >= n0 + 50, 15)
    with probe.lock:
        js = list(probe.js[-40:])
        poses = {stamp_s(m): m for m in probe.pose}
        twists = {stamp_s(m) for m in probe.twist}
        wrenches = {stamp_s(m) for m in probe.wrench}
        gravs = {stamp_s(m): m for m in probe.grav}
    m = js[-1]
    assert list(m.name) == sorted(m.name) and len(m.name) == 17          # the real robot's list
    assert set(LEFT) <= set(m.name)
    periods = np.diff([stamp_s(x) for x in js])
    np.testing.assert_allclose(periods, 0.01, atol=1e-6)                 # 100 Hz in sim time, exact
    s = stamp_s(js[-10])
    assert s in poses and s in twists and s in wrenches and s in gravs   # one stamp per state
    assert poses[s].header.frame_id == topics.BASE_FRAME
    # pose = model FK, gravity torques = model g(q)
    idx = [list(js[-10].name).index(n) for n in LEFT]
    q = np.array(js[-10].position)[idx]
    arm = LeftArm()
    np.testing.assert_allclose([poses[s].pose.position.x, poses[s].pose.position.y, poses[s].pose.position.z],
                               arm.fk(q)[:3, 3], atol=1e-9)
    np.testing.assert_allclose(gravs[s].effort, arm.gravity(q), atol=1e-6)
    assert list(gravs[s].name) == LEFT


def test_joint_state_rate_topic_changes_the_parameter(robot) -> None:
    """/robot/joint_state_publish_rate goes through set_parameters: `ros2 param get` reads the new
    rate back, and the joint states follow it (stamps 20 ms apart in sim time at 50 Hz)."""
    probe, _ = robot
    pub = probe.node.create_publisher(UInt16, topics.JOINT_STATE_RATE, COMMAND_QOS)

    def rate_param() -> float:
        return probe.get_params("fake_baxter", "joint_state_rate_hz", timeout=10.0)[0]

    def periods() -> np.ndarray:
        with probe.lock:
            return np.diff([stamp_s(x) for x in probe.js[-6:]])

    try:
        assert rate_param() == 100.0
        assert probe.spin_until(lambda: pub.get_subscription_count() > 0, 10.0)
        pub.publish(UInt16(data=50))
        assert probe.spin_until(lambda: rate_param() == 50.0, 10.0)
        assert probe.spin_until(lambda: np.allclose(periods(), 0.02, atol=1e-6), 10.0), periods()
    finally:
        pub.publish(UInt16(data=100))
        assert probe.spin_until(lambda: rate_param() == 100.0, 10.0)
        assert probe.spin_until(lambda: np.allclose(periods(), 0.01, atol=1e-6), 10.0), periods()
        probe.node.destroy_publisher(pub)


def test_torque_mode_timeout_falls_back_to_position_hold(robot) -> None:
    probe, _ = robot
    reset_arm(probe)
    tau = [0.0] * 7
    tau[4] = 0.3                                       # w0 accelerates under +0.3 N m
    n_to = int(probe.state.get("command_timeouts", "0"))
    for _ in range(30):
        probe.send(LEFT, effort=tau)
        time.sleep(0.01)
    assert probe.spin_until(lambda: int(probe.state.get("command_timeouts", "0")) > n_to
                      and probe.state.get("mode") == "position", 10)
    t_last = float(probe.state["last_command_sim_time_s"])
    t_to = float(probe.state["last_timeout_sim_time_s"])
    assert 0.2 - 1.5e-3 <= t_to - t_last <= 0.2 + 0.01  # 0.2 s (+ one 1 ms step, + <= one 10 ms period)
    # holding: after the fallback the joint comes to rest where it was: 0.5 s and 0.8 s of sim
    # time after the last timeout (a wall-clock sleep holds less sim time on a busy machine, whose
    # physics skips steps; and a test process stalled > 0.2 s among the commands above may have
    # seen an earlier timeout, so the wait is from the newest one, in the newest state)

    def held_since(dt: float) -> bool:
        return (probe.state.get("mode") == "position"
                and state_float(probe, "sim_time_s") - state_float(probe, "last_timeout_sim_time_s") >= dt)
    assert probe.spin_until(lambda: held_since(0.5), 30), probe.state
    _, q1, v1, _ = probe.latest_left()
    assert probe.spin_until(lambda: held_since(0.8), 30), probe.state
    _, q2, v2, _ = probe.latest_left()
    assert np.abs(v2).max() < 0.01 and np.abs(q2 - q1).max() < 0.005


def test_gravity_suppression_lapses_after_0_2_s(robot) -> None:
    probe, _ = robot
    reset_arm(probe)
    _, q0, _, _ = probe.latest_left()
    # torque mode, zero torque, gravity suppressed: for 0.6 s and until the arm has fallen and the
    # state says suppressed (bounded: on a busy machine the simulation runs slower than the wall
    # clock, and a stall of this process beyond the 0.2 s lapses makes it start over)
    t_min, t_end = time.monotonic() + 0.6, time.monotonic() + 20.0
    while time.monotonic() < t_end:
        probe.suppress.publish(Empty())
        probe.send(LEFT, effort=[0.0] * 7)
        time.sleep(0.02)
        if time.monotonic() >= t_min and probe.state.get("gravity_compensation") == "suppressed" \
                and probe.latest_left()[1][1] - q0[1] > 0.02:
            break
    with probe.lock:
        g_supp = np.array(probe.grav[-1].effort)
        state = dict(probe.state)
    _, q1, _, _ = probe.latest_left()
    assert state["gravity_compensation"] == "suppressed"
    assert not g_supp.any()                           # gravity torques all zero while suppressed
    assert q1[1] - q0[1] > 0.02                       # s1 fell (positive s1 = down)
    # no more suppress messages: it lapses by itself. The lapse time (0.2 s) is in sim time, so
    # it is asserted in test_baxter_physics, not here against the wall clock (a physics thread
    # catching up after a stall on a loaded machine shortens it in wall time)
    assert probe.spin_until(lambda: probe.state.get("gravity_compensation") == "on", 10)
    assert probe.spin_until(lambda: np.abs(np.array(probe.grav[-1].effort)).max() > 1.0, 5)
    reset_arm(probe)


def test_position_and_velocity_modes(robot) -> None:
    probe, _ = robot
    reset_arm(probe)
    _, q0, _, _ = probe.latest_left()
    probe.send(["left_w1", "left_e1"], position=[q0[5] + 0.2, q0[3] - 0.1])   # any subset, any order
    target = q0.copy()
    target[5] += 0.2
    target[3] -= 0.1
    assert probe.spin_until(lambda: np.abs(probe.latest_left()[1] - target).max() < 2e-3, 15), probe.latest_left()
    vel = [0.0] * 7
    vel[4] = 0.4
    probe.timeout.publish(Float64(data=5.0))          # a loaded machine may pause the stream
    assert probe.spin_until(lambda: state_float(probe, "command_timeout_s") == 5.0, 10), probe.state
    # velocity commands for 0.4 s of sim time (the joint states' stamps; 40 commands at least):
    # the speed of w0 in the last 0.15 s of them
    t_first = probe.latest_left()[0]
    n = 0
    t_end = time.monotonic() + 30.0
    while time.monotonic() < t_end and (n < 40 or probe.latest_left()[0] < t_first + 0.4):
        probe.send(LEFT, velocity=vel)
        n += 1
        time.sleep(0.01)
    with probe.lock:
        t_last = stamp_s(probe.js[-1])
        speeds = [np.array(m.velocity)[list(m.name).index("left_w0")] for m in probe.js
                  if t_last - 0.15 <= stamp_s(m) <= t_last]
    assert len(speeds) >= 5 and t_last >= t_first + 0.4, (len(speeds), t_last - t_first)
    assert np.median(speeds) == pytest.approx(0.4, abs=0.03)
    probe.timeout.publish(Float64(data=0.2))
    reset_arm(probe)


BAD_COMMANDS = {
    "unknown_joint": (["left_s0", "right_s0"], dict(position=[0.1, 0.1])),
    "non_finite": (["left_s0"], dict(position=[math.nan])),
    "mode": (["left_s0"], dict(position=[0.1], effort=[1.0])),
    "length": (["left_s0", "left_s1"], dict(position=[0.1])),
    "duplicate_joint": (["left_s0", "left_s0"], dict(effort=[0.1, 0.2])),
    "no_names": ([], dict(effort=[])),
}


@pytest.mark.parametrize("reason", sorted(BAD_COMMANDS))
def test_invalid_command_rejected_counted_and_ignored(robot, reason: str) -> None:
    probe, log = robot
    time.sleep(0.1)
    _, q0, _, _ = probe.latest_left()
    mode0 = probe.state["mode"]
    before = probe.rejected(reason)
    names, fields = BAD_COMMANDS[reason]
    probe.send(names, **fields)
    assert probe.spin_until(lambda: probe.rejected(reason) >= before + 1, 10), probe.state
    time.sleep(0.2)
    _, q1, _, _ = probe.latest_left()
    assert np.abs(q1 - q0).max() < 1e-4 and probe.state["mode"] == mode0   # last safe behaviour kept
    assert f"rejected ({reason}" in log.read_text()                        # the reason is logged


def test_inf_velocity_rejected(robot) -> None:
    probe, _ = robot
    before = probe.rejected("non_finite")
    probe.send(["left_w0"], velocity=[math.inf])
    assert probe.spin_until(lambda: probe.rejected("non_finite") >= before + 1, 10)


def test_commands_read_in_place_are_checked_like_the_first(robot) -> None:
    """Once a name list is validated, its commands are read from the CDR bytes (dmp_impedance.wire.cdr):
    the same names with NaN, a wrong length or two modes must still be refused, valid ones applied."""
    probe, _ = robot
    reset_arm(probe)

    def accepted() -> int:
        return int(probe.state.get("commands_accepted", "0"))
    a0 = accepted()
    probe.send(LEFT, effort=[0.0] * 7)
    assert probe.spin_until(lambda: accepted() >= a0 + 1, 10)
    for reason, fields in (("non_finite", dict(effort=[0.0] * 6 + [math.nan])),
                           ("length", dict(effort=[0.0] * 6)),
                           ("mode", dict(effort=[0.0] * 7, position=[0.0] * 7))):
        before = probe.rejected(reason)
        probe.send(LEFT, **fields)
        assert probe.spin_until(lambda r=reason, b=before: probe.rejected(r) >= b + 1, 10), (reason, probe.state)
    a1 = accepted()
    assert a1 == a0 + 1
    probe.send(LEFT, effort=[0.0] * 7)
    assert probe.spin_until(lambda: accepted() >= a1 + 1, 10)
    assert probe.spin_until(lambda: probe.state.get("mode") == "position", 10)    # the 0.2 s timeout, then hold
    reset_arm(probe)


def test_disable_freezes_rejects_commands_and_enable_holds(robot) -> None:
    probe, _ = robot
    reset_arm(probe)
    before = probe.rejected("disabled")
    probe.enable.publish(Bool(data=False))
    assert probe.spin_until(lambda: probe.state.get("enabled") == "false", 10)
    probe.send(LEFT, effort=[5.0] * 7)
    assert probe.spin_until(lambda: probe.rejected("disabled") >= before + 1, 10)
    # frozen, no torque applied (wait for joint_states stamped after the disable)
    assert probe.spin_until(lambda: not probe.latest_left()[2].any() and not probe.latest_left()[3].any(), 10)
    time.sleep(0.3)
    _, qd, vd, effd = probe.latest_left()
    assert not vd.any() and not effd.any()
    with probe.lock:
        assert not np.array(probe.grav[-1].effort).any()   # no gravity compensation while disabled
    probe.enable.publish(Bool(data=True))
    assert probe.spin_until(lambda: probe.state.get("enabled") == "true" and probe.state.get("mode") == "position", 10)
    time.sleep(0.3)
    _, q2, _, _ = probe.latest_left()
    assert np.abs(q2 - qd).max() < 1e-4                 # enabled again: holds where it was


def test_bad_parameter_is_one_error_line_exit_2() -> None:
    r = subprocess.run([executable("fake_baxter"), "--ros-args", "-p", "real_time_factor:=-1.0"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "real_time_factor" in r.stderr and "Traceback" not in r.stderr


def test_position_mode_cut_contact_wrench_and_task_state(ros_env, tmp_path: Path) -> None:
    """The stiff position controller cuts the demo object; the contact force shows up in
    endpoint_state/wrench with the same stamp and value as /task/state force_z."""
    arm = LeftArm()
    obj = CuttingObject.load("demo_object")
    _, q = reference_cut(arm, obj.motion)
    proc = start_process([executable("fake_baxter"), "--ros-args", "-p", "real_time_factor:=3.0",
                          "-p", "task_object:=demo_object", "-p", f"initial_positions:={q[0].tolist()}",
                          "-p", "speed_ratio:=0.1"], ros_env, tmp_path / "fb.log")
    try:
        with ProbeNode("cut_probe") as probe:
            task = probe.record(JointState, topics.TASK_STATE, STREAM_QOS)
            wrenches = probe.record(WrenchStamped, topics.LEFT_ENDPOINT_WRENCH, STREAM_QOS,
                                    lambda m: (stamp_s(m), m.wrench.force.z))
            pub = probe.node.create_publisher(JointState, topics.LEFT_JOINT_COMMAND, COMMAND_QOS)
            # fake_baxter's command reader matched (a command sent before is lost), bounded
            assert probe.spin_until(lambda: len(task) >= 10 and pub.get_subscription_count() > 0, 60), \
                (tmp_path / "fb.log").read_text()
            pub.publish(JointState(name=LEFT, position=q[-1].tolist()))
            assert probe.spin_until(lambda: bool(task) and task[-1].position[2] > 0.5, 120), task[-1:]
            probe.spin(0.2)
        wrench = dict(wrenches)
        names = list(task[-1].name)
        col = {n: i for i, n in enumerate(names)}
        assert task[-1].position[col["success"]] == 1.0
        assert task[-1].position[col["depth"]] == pytest.approx(obj.block.thickness)
        forces = [(stamp_s(m), m.position[col["force_z"]]) for m in task]
        touching = [(s, f) for s, f in forces if f > 0.0]
        assert touching, "the knife never touched the block"
        peak = max(f for _, f in touching)
        assert peak >= obj.fracture_force()              # it had to exceed the fracture force G_c w to cut
        matched = [(f, wrench[s]) for s, f in touching if s in wrench]
        assert matched and all(abs(f - w) < 1e-9 for f, w in matched)
    finally:
        stop_process(proc, timeout=5.0)


def test_clock_use_sim_time_and_task_state(ros_env, tmp_path: Path) -> None:
    proc = start_process([executable("fake_baxter"), "--ros-args", "-p", "real_time_factor:=4.0",
                          "-p", "task_object:=hard_object", "-p", "clock_period:=0.01"], ros_env, tmp_path / "fb.log")
    try:
        with ProbeNode("clock_probe", use_sim_time=True) as probe:
            clock = probe.record(Clock, topics.CLOCK, 10, lambda m: m.clock.sec * 10**9 + m.clock.nanosec)
            task = probe.record(JointState, topics.TASK_STATE, STREAM_QOS)
            end = time.monotonic() + 20
            probe.spin_until(lambda: len(clock) >= 20, 20)
            n0 = len(clock)
            probe.spin_until(lambda: len(clock) >= n0 + 20, end - time.monotonic())
            # /clock: strictly increasing, whole multiples of clock_period (the real-time factor itself
            # is a wall-clock figure: benchmarks/baxter_bench.py measures it)
            gaps = np.diff(np.array(clock, dtype=np.int64))
            assert np.all(gaps > 0) and np.all(gaps % 10_000_000 == 0)
            now = probe.node.get_clock().now().nanoseconds
            assert abs(now - clock[-1]) < 200_000_000     # a use_sim_time node follows the simulation
            assert task and list(task[-1].name)[:3] == ["depth", "progress", "success"]
            assert task[-1].position[2] == 0.0        # the arm at neutral does not touch the block
    finally:
        stop_process(proc, timeout=5.0)


def test_sigabrt_writes_every_threads_stack_to_the_nodes_log(ros_env, tmp_path: Path) -> None:
    """The package's nodes enable faulthandler: the demo's Supervisor and the tests' stop_process
    send SIGABRT to a node that did not end within its SIGINT/SIGTERM grace, before SIGKILL, and
    the node's log then shows where each of its threads was."""
    log = tmp_path / "fb.log"
    proc = start_process([executable("fake_baxter"), "--ros-args", "-p", "publish_clock:=false"], ros_env, log)
    try:
        with ProbeNode("abort_probe") as probe:
            js = probe.record(JointState, topics.JOINT_STATES, STREAM_QOS)
            assert probe.spin_until(lambda: len(js) > 0, 60), log.read_text()
        proc.send_signal(signal.SIGABRT)
        assert proc.wait(30) == -signal.SIGABRT
    finally:
        stop_process(proc, timeout=5.0)
    text = log.read_text(errors="replace")
    assert "Fatal Python error: Aborted" in text, text[-3000:]
    assert text.count("Thread 0x") + text.count("Current thread 0x") >= 2, text[-3000:]   # every thread
    assert "dmp_impedance/nodes/" in text, text[-3000:]
