"""fake_baxter over real DDS: Baxter's topics, modes, timeout, gravity comp, enable, validation."""
from __future__ import annotations

import math
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import rclpy
import rclpy.parameter
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty, Float64, UInt16
from std_srvs.srv import Trigger

from conftest import _next_domain, executable, start_process
from dmp_impedance import topics
from dmp_impedance.robot.baxter import NEUTRAL, LeftArm
from dmp_impedance.nodes.qos import COMMAND_QOS, LATCHED_QOS, STREAM_QOS
from dmp_impedance.robot.task import CuttingObject, reference_cut

LEFT = list(topics.LEFT_JOINT_NAMES)


def stamp_s(msg: Any) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


class Probe(Node):
    """Test-side node: records what fake_baxter publishes, sends commands."""

    def __init__(self) -> None:
        super().__init__("fake_baxter_probe")
        self.lock = threading.Lock()
        self.js: list[JointState] = []
        self.pose: list[PoseStamped] = []
        self.twist: list[TwistStamped] = []
        self.wrench: list[WrenchStamped] = []
        self.grav: list[JointState] = []
        self.task: list[JointState] = []
        self.clock: list[float] = []
        self.state: dict[str, str] = {}
        for typ, topic, store in ((JointState, topics.JOINT_STATES, self.js),
                                  (PoseStamped, topics.LEFT_ENDPOINT_POSE, self.pose),
                                  (TwistStamped, topics.LEFT_ENDPOINT_TWIST, self.twist),
                                  (WrenchStamped, topics.LEFT_ENDPOINT_WRENCH, self.wrench),
                                  (JointState, topics.LEFT_GRAVITY_TORQUES, self.grav),
                                  (JointState, topics.TASK_STATE, self.task)):
            self.create_subscription(typ, topic, lambda m, s=store: self._add(s, m), STREAM_QOS)
        self.create_subscription(DiagnosticStatus, topics.ROBOT_STATE, self._on_state, LATCHED_QOS)
        self.create_subscription(Clock, topics.CLOCK, lambda m: self.clock.append(m.clock.sec + m.clock.nanosec * 1e-9),
                                 10)
        self.cmd = self.create_publisher(JointState, topics.LEFT_JOINT_COMMAND, COMMAND_QOS)
        self.enable = self.create_publisher(Bool, topics.SET_SUPER_ENABLE, LATCHED_QOS)
        self.suppress = self.create_publisher(Empty, topics.LEFT_SUPPRESS_GRAVITY, COMMAND_QOS)
        self.timeout = self.create_publisher(Float64, topics.LEFT_COMMAND_TIMEOUT, LATCHED_QOS)
        self.reset = self.create_client(Trigger, topics.SIM_RESET)

    def _add(self, store: list, msg: Any) -> None:
        with self.lock:
            store.append(msg)
            if len(store) > 3000:
                del store[:1000]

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

    def wait(self, cond: Callable[[], bool], timeout: float = 10.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if cond():
                return True
            time.sleep(0.01)
        return False

    def rejected(self, reason: str) -> int:
        with self.lock:
            text = self.state.get("rejected_by_reason", "")
        for part in text.split(","):
            if part.startswith(reason + ":"):
                return int(part.split(":")[1])
        return 0


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory):
    """One fake_baxter (1x real time) + one probe node on a private domain for the module."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(_next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    saved = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ.update({k: env[k] for k in saved})
    log = tmp_path_factory.mktemp("fake_baxter") / "fake_baxter.log"
    params = Path(__file__).resolve().parent.parent / "config" / "fake_baxter.yaml"   # the shipped defaults
    proc = start_process([executable("fake_baxter"), "--ros-args", "--params-file", str(params),
                          "-p", "command_timeout:=0.2"], env, log)
    rclpy.init()
    probe = Probe()
    ex = SingleThreadedExecutor()
    ex.add_node(probe)
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    try:
        assert probe.wait(lambda: len(probe.js) > 5 and probe.state.get("enabled") == "true", 20), log.read_text()
        yield probe, log
    finally:
        stop(proc)
        ex.shutdown()
        probe.destroy_node()
        rclpy.try_shutdown()
        th.join(timeout=2)
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def reset_arm(probe: Probe) -> None:
    """Arm back at initial_positions (neutral), at rest, and joint_states already showing it."""
    assert probe.reset.wait_for_service(5.0)
    fut = probe.reset.call_async(Trigger.Request())
    assert probe.wait(fut.done, 10.0) and fut.result().success
    assert probe.wait(lambda: np.abs(probe.latest_left()[1] - NEUTRAL).max() < 1e-6
                      and np.abs(probe.latest_left()[2]).max() < 1e-6, 10.0)


def test_streams_names_rates_and_shared_stamps(robot) -> None:
    probe, _ = robot
    n0 = len(probe.js)
    assert probe.wait(lambda: len(probe.js) >= n0 + 50, 15)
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
    from rcl_interfaces.srv import GetParameters

    probe, _ = robot
    client = probe.create_client(GetParameters, "/fake_baxter/get_parameters")
    pub = probe.create_publisher(UInt16, topics.JOINT_STATE_RATE, COMMAND_QOS)

    def rate_param() -> float:
        fut = client.call_async(GetParameters.Request(names=["joint_state_rate_hz"]))
        assert probe.wait(fut.done, 10.0)
        return rclpy.parameter.parameter_value_to_python(fut.result().values[0])

    def periods() -> np.ndarray:
        with probe.lock:
            return np.diff([stamp_s(x) for x in probe.js[-6:]])

    try:
        assert client.wait_for_service(timeout_sec=10.0)
        assert rate_param() == 100.0
        assert probe.wait(lambda: pub.get_subscription_count() > 0, 10.0)
        pub.publish(UInt16(data=50))
        assert probe.wait(lambda: rate_param() == 50.0, 10.0)
        assert probe.wait(lambda: np.allclose(periods(), 0.02, atol=1e-6), 10.0), periods()
    finally:
        pub.publish(UInt16(data=100))
        assert probe.wait(lambda: rate_param() == 100.0, 10.0)
        assert probe.wait(lambda: np.allclose(periods(), 0.01, atol=1e-6), 10.0), periods()
        probe.destroy_publisher(pub)
        probe.destroy_client(client)


def test_torque_mode_timeout_falls_back_to_position_hold(robot) -> None:
    probe, _ = robot
    reset_arm(probe)
    tau = [0.0] * 7
    tau[4] = 0.3                                       # w0 accelerates under +0.3 N m
    n_to = int(probe.state.get("command_timeouts", "0"))
    for _ in range(30):
        probe.send(LEFT, effort=tau)
        time.sleep(0.01)
    assert probe.wait(lambda: int(probe.state.get("command_timeouts", "0")) > n_to
                      and probe.state.get("mode") == "position", 10)
    t_last = float(probe.state["last_command_sim_time_s"])
    t_to = float(probe.state["last_timeout_sim_time_s"])
    assert 0.2 - 1.5e-3 <= t_to - t_last <= 0.2 + 0.01  # 0.2 s (+ one 1 ms step, + <= one 10 ms period)
    # holding: after the fallback the joint comes to rest where it was
    time.sleep(0.5)
    _, q1, v1, _ = probe.latest_left()
    time.sleep(0.3)
    _, q2, v2, _ = probe.latest_left()
    assert np.abs(v2).max() < 0.01 and np.abs(q2 - q1).max() < 0.005


def test_gravity_suppression_lapses_after_0_2_s(robot) -> None:
    probe, _ = robot
    reset_arm(probe)
    _, q0, _, _ = probe.latest_left()
    t_end = time.monotonic() + 0.6
    while time.monotonic() < t_end:                   # torque mode, zero torque, gravity suppressed
        probe.suppress.publish(Empty())
        probe.send(LEFT, effort=[0.0] * 7)
        time.sleep(0.02)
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
    assert probe.wait(lambda: probe.state.get("gravity_compensation") == "on", 10)
    assert probe.wait(lambda: np.abs(np.array(probe.grav[-1].effort)).max() > 1.0, 5)
    reset_arm(probe)


def test_position_and_velocity_modes(robot) -> None:
    probe, _ = robot
    reset_arm(probe)
    _, q0, _, _ = probe.latest_left()
    probe.send(["left_w1", "left_e1"], position=[q0[5] + 0.2, q0[3] - 0.1])   # any subset, any order
    target = q0.copy()
    target[5] += 0.2
    target[3] -= 0.1
    assert probe.wait(lambda: np.abs(probe.latest_left()[1] - target).max() < 2e-3, 15), probe.latest_left()
    vel = [0.0] * 7
    vel[4] = 0.4
    probe.timeout.publish(Float64(data=5.0))          # a loaded machine may pause the stream
    time.sleep(0.3)
    speeds = []
    for _ in range(40):
        probe.send(LEFT, velocity=vel)
        time.sleep(0.01)
        speeds.append(probe.latest_left()[2][4])
    assert np.median(speeds[-15:]) == pytest.approx(0.4, abs=0.03)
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
    assert probe.wait(lambda: probe.rejected(reason) >= before + 1, 10), probe.state
    time.sleep(0.2)
    _, q1, _, _ = probe.latest_left()
    assert np.abs(q1 - q0).max() < 1e-4 and probe.state["mode"] == mode0   # last safe behaviour kept
    assert f"rejected ({reason}" in log.read_text()                        # the reason is logged


def test_inf_velocity_rejected(robot) -> None:
    probe, _ = robot
    before = probe.rejected("non_finite")
    probe.send(["left_w0"], velocity=[math.inf])
    assert probe.wait(lambda: probe.rejected("non_finite") >= before + 1, 10)


def test_commands_read_in_place_are_checked_like_the_first(robot) -> None:
    """Once a name list is validated, its commands are read from the CDR bytes (dmp_impedance.wire.cdr):
    the same names with NaN, a wrong length or two modes must still be refused, valid ones applied."""
    probe, _ = robot
    reset_arm(probe)

    def accepted() -> int:
        return int(probe.state.get("commands_accepted", "0"))
    a0 = accepted()
    probe.send(LEFT, effort=[0.0] * 7)
    assert probe.wait(lambda: accepted() >= a0 + 1, 10)
    for reason, fields in (("non_finite", dict(effort=[0.0] * 6 + [math.nan])),
                           ("length", dict(effort=[0.0] * 6)),
                           ("mode", dict(effort=[0.0] * 7, position=[0.0] * 7))):
        before = probe.rejected(reason)
        probe.send(LEFT, **fields)
        assert probe.wait(lambda r=reason, b=before: probe.rejected(r) >= b + 1, 10), (reason, probe.state)
    a1 = accepted()
    assert a1 == a0 + 1
    probe.send(LEFT, effort=[0.0] * 7)
    assert probe.wait(lambda: accepted() >= a1 + 1, 10)
    assert probe.wait(lambda: probe.state.get("mode") == "position", 10)    # the 0.2 s timeout, then hold
    reset_arm(probe)


def test_disable_freezes_rejects_commands_and_enable_holds(robot) -> None:
    probe, _ = robot
    reset_arm(probe)
    before = probe.rejected("disabled")
    probe.enable.publish(Bool(data=False))
    assert probe.wait(lambda: probe.state.get("enabled") == "false", 10)
    probe.send(LEFT, effort=[5.0] * 7)
    assert probe.wait(lambda: probe.rejected("disabled") >= before + 1, 10)
    # frozen, no torque applied (wait for joint_states stamped after the disable)
    assert probe.wait(lambda: not probe.latest_left()[2].any() and not probe.latest_left()[3].any(), 10)
    time.sleep(0.3)
    _, qd, vd, effd = probe.latest_left()
    assert not vd.any() and not effd.any()
    with probe.lock:
        assert not np.array(probe.grav[-1].effort).any()   # no gravity compensation while disabled
    probe.enable.publish(Bool(data=True))
    assert probe.wait(lambda: probe.state.get("enabled") == "true" and probe.state.get("mode") == "position", 10)
    time.sleep(0.3)
    _, q2, _, _ = probe.latest_left()
    assert np.abs(q2 - qd).max() < 1e-4                 # enabled again: holds where it was


def test_bad_parameter_is_one_error_line_exit_2() -> None:
    r = subprocess.run([executable("fake_baxter"), "--ros-args", "-p", "real_time_factor:=-1.0"],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert "real_time_factor" in r.stderr and "Traceback" not in r.stderr


def test_position_mode_cut_contact_wrench_and_task_state(tmp_path: Path) -> None:
    """The stiff position controller cuts the demo object; the contact force shows up in
    endpoint_state/wrench with the same stamp and value as /task/state force_z."""
    arm = LeftArm()
    obj = CuttingObject.load("demo_object")
    _, q = reference_cut(arm, obj.motion)
    env = dict(os.environ, ROS_DOMAIN_ID=str(_next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = start_process([executable("fake_baxter"), "--ros-args", "-p", "real_time_factor:=3.0",
                          "-p", "task_object:=demo_object", "-p", f"initial_positions:={q[0].tolist()}",
                          "-p", "speed_ratio:=0.1"], env, tmp_path / "fb.log")
    ctx = rclpy.Context()
    saved = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    try:
        rclpy.init(context=ctx)
        node = rclpy.create_node("cut_probe", context=ctx)
        task: list[JointState] = []
        wrench: dict[float, float] = {}
        node.create_subscription(JointState, topics.TASK_STATE, task.append, STREAM_QOS)
        node.create_subscription(WrenchStamped, topics.LEFT_ENDPOINT_WRENCH,
                                 lambda m: wrench.__setitem__(stamp_s(m), m.wrench.force.z), STREAM_QOS)
        pub = node.create_publisher(JointState, topics.LEFT_JOINT_COMMAND, COMMAND_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + 20
        while time.monotonic() < end and len(task) < 10:
            ex.spin_once(timeout_sec=0.05)
        pub.publish(JointState(name=LEFT, position=q[-1].tolist()))
        end = time.monotonic() + 40
        while time.monotonic() < end and not (task and task[-1].position[2] > 0.5):
            ex.spin_once(timeout_sec=0.05)
        for _ in range(10):
            ex.spin_once(timeout_sec=0.02)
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
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        if saved is not None:
            os.environ["ROS_DOMAIN_ID"] = saved
        stop(proc)


def test_clock_use_sim_time_and_task_state(tmp_path: Path) -> None:
    env = dict(os.environ, ROS_DOMAIN_ID=str(_next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = start_process([executable("fake_baxter"), "--ros-args", "-p", "real_time_factor:=4.0",
                          "-p", "task_object:=hard_object", "-p", "clock_period:=0.01"], env, tmp_path / "fb.log")
    ctx = rclpy.Context()
    saved = os.environ.get("ROS_DOMAIN_ID")
    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    try:
        rclpy.init(context=ctx)
        node = rclpy.create_node("clock_probe", context=ctx,
                                 parameter_overrides=[rclpy.parameter.Parameter("use_sim_time", value=True)])
        clock: list[int] = []
        task: list[JointState] = []
        node.create_subscription(Clock, topics.CLOCK, lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), 10)
        node.create_subscription(JointState, topics.TASK_STATE, task.append, STREAM_QOS)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        end = time.monotonic() + 20
        while time.monotonic() < end and len(clock) < 20:
            ex.spin_once(timeout_sec=0.05)
        n0 = len(clock)
        while time.monotonic() < end and len(clock) < n0 + 20:
            ex.spin_once(timeout_sec=0.05)
        # /clock: strictly increasing, whole multiples of clock_period (the real-time factor itself
        # is a wall-clock figure: benchmarks/baxter_bench.py measures it)
        gaps = np.diff(np.array(clock, dtype=np.int64))
        assert np.all(gaps > 0) and np.all(gaps % 10_000_000 == 0)
        now = node.get_clock().now().nanoseconds
        assert abs(now - clock[-1]) < 200_000_000     # a use_sim_time node follows the simulation
        assert task and list(task[-1].name)[:3] == ["depth", "progress", "success"]
        assert task[-1].position[2] == 0.0        # the arm at neutral does not touch the block
        ex.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
        if saved is not None:
            os.environ["ROS_DOMAIN_ID"] = saved
        stop(proc)
