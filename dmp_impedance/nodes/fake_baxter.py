"""``fake_baxter``: simulated Baxter with left-arm rigid-body dynamics behind Baxter's topics.

Command ownership (docs/RELIABILITY.md#command-ownership): the joint command obeys one owner
(``command_owner``, default the first publisher seen; the DDS graph and each command's publisher
GID); a second publisher makes the arm hold its current position in position mode, every command
ignored, until it leaves or ``~/release_owner`` is called.

Physics (:mod:`dmp_impedance.robot.physics`) runs in its own thread at a fixed 1 kHz step, paced
against the wall clock times ``real_time_factor``; the optional cutting task
(:mod:`dmp_impedance.robot.task`) runs inside that loop. Every outgoing stamp is simulation time
(``epoch + steps * dt``, epoch = wall clock at start), also published on ``/clock`` so nodes
started with ``use_sim_time:=true`` follow the simulation at any real-time factor.

Interface (Baxter's names; common_interfaces types, see the README table):
``/robot/joint_states`` (17 alphabetical names as the real robot, effort = motor torque),
``/robot/limb/left/joint_command`` (JointState: exactly one of position/velocity/effort),
``joint_command_timeout``, ``set_speed_ratio``, ``suppress_gravity_compensation``,
``endpoint_state/{pose,twist,wrench}``, ``gravity_compensation_torques``,
``/robot/set_super_enable|reset|stop``, ``/robot/state``, ``/task/state``, ``/task/info``; and
``/robot/markers`` (visualization_msgs/MarkerArray, frame ``base``: the arm view of
:mod:`dmp_impedance.robot.markers`, at ``marker_rate``).
"""
from __future__ import annotations

import math
import struct
import sys
import threading
import time
from collections import deque
from typing import Any, Sequence

import numpy as np
import pinocchio as pin
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, TwistStamped, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.experimental import EventsExecutor
from rclpy.parameter import Parameter
from rcl_interfaces.msg import ParameterType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Empty, Float64, UInt16
from std_srvs.srv import Trigger
from visualization_msgs.msg import Marker, MarkerArray

from dmp_impedance import topics
from dmp_impedance.lockstep import LOCKSTEP_EPOCH_NS
from dmp_impedance.robot import markers
from dmp_impedance.robot.baxter import NEUTRAL, URDF_DAMPING, LeftArm
from dmp_impedance.wire.cdr import JointStateReader
from dmp_impedance.wire.cdr_writer import diagnostic_status_cdr, marker_array_cdr
from dmp_impedance.nodes.lockstep_link import LockstepInputs, LockstepLink, LockstepNode, lockstep_executor
from dmp_impedance.nodes.params import Param, ParameterError, ParamNode
from dmp_impedance.nodes.cpu_wakeup import CPU_WAKEUP_PARAM, node_cpu_wakeup
from dmp_impedance.nodes.periodic import PeriodicLoop, PeriodWindow, name_native_thread, realtime_thread
from dmp_impedance.nodes.qos import LATCHED_QOS, LOCKSTEP_QOS, SENSOR_QOS, STREAM_QOS
from dmp_impedance.nodes.owned_input import OwnedInput
from dmp_impedance.nodes.raw_take import GID_AVAILABLE, GidTake, take_serialized
from dmp_impedance.nodes.runtime import SPIN_TIMEOUT_S, run_node, spin_until_stopped
from dmp_impedance.wire.templates import joint_state_template, stamped_template
from dmp_impedance.robot.physics import (
    MODE_NAMES,
    TORQUE_MODE,
    ArmSimulator,
    PhysicsParams,
)
from dmp_impedance.robot.joint_command import JointCommandCheck, Rejection, Resolved
from dmp_impedance.robot.task import STATE_FIELDS, CuttingObject, CuttingTask

#: the 17 names of the real robot's /robot/joint_states, alphabetical
ALL_JOINTS = tuple(sorted(("head_nod", "head_pan", "torso_t0") + topics.LEFT_JOINT_NAMES + topics.RIGHT_JOINT_NAMES))
_RIGHT_NEUTRAL = dict(zip(topics.RIGHT_JOINT_NAMES, (0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0)))
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
VOLATILE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
LOCKSTEP_REPORT_S = 0.05       # lockstep: a step that waits this long (wall) is reported in /robot/state
_NAME_CACHE_SIZE = 64          # validated joint-name lists remembered (beyond: validated every time)
_STAMP = struct.Struct("<iI")   # header.stamp (sec, nanosec) right after the 4-byte CDR encapsulation
MARKER_STIFFNESS_LAG_NS = 10_000_000   # lockstep: the ellipsoid uses the stiffness stamped >= 10 ms earlier
#: real time: the joint command subscription (best-effort keep-last 64: every command received
#: between two wake-ups of the physics thread, up to steps_per_wake = 20 of them at 1 kHz, waits
#: in the reader's queue; a lost one is replaced by the next one 1 ms later)
COMMAND_IN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=64, reliability=ReliabilityPolicy.BEST_EFFORT,
                            durability=DurabilityPolicy.VOLATILE)
#: a joint command taken by the physics thread: (reception stamp [ns], CDR bytes, publisher GID)
Taken = tuple[int, bytes, bytes | None]
MARKER_QUEUE = 8               # marker states waiting for the markers thread (beyond: the oldest is dropped)


def _check_marker_rate(value: float) -> str | None:
    """0 (off) or a rate of at least 0.1 Hz (a tiny positive rate would divide by an underflow)."""
    return None if value == 0.0 or value >= 0.1 else f"must be 0 (off) or >= 0.1, got {value}"


def _check_object(value: str) -> str | None:
    if not value:
        return None
    try:
        CuttingObject.load(value)
    except Exception as exc:  # noqa: BLE001 - OSError, YAML errors, ...: a reason, never a crash
        return f"cannot load object '{value[:200]}': {type(exc).__name__}: {str(exc)[:300]}"
    return None


class FakeBaxter(ParamNode):
    NODE_NAME = "fake_baxter"
    DESCRIPTION = """Simulated Baxter (left arm): rigid-body dynamics (Pinocchio) at a fixed 1 kHz step with
Baxter's joint controller modes (position with speed ratio, velocity, torque), command timeout,
gravity compensation while enabled, torque clipping, joint-limit walls, and an optional cutting
task whose contact force acts on the arm. Publishes /clock (sim time) for use_sim_time nodes."""
    PARAMS = (
        Param("real_time_factor", 1.0, "simulation speed relative to the wall clock", min=0.01, max=100.0),
        Param("joint_state_rate_hz", 100.0, "rate of /robot/joint_states, endpoint_state, gravity torques and "
              "/task/state (sim time; rounded to a whole number of 1 ms steps)", min=1.0, max=1000.0, unit="Hz"),
        Param("state_rate_hz", 10.0, "rate of /robot/state (also sent on every change)", min=0.1, max=100.0,
              unit="Hz"),
        Param("publish_clock", True, "publish rosgraph_msgs/Clock on /clock"),
        Param("clock_period", 0.001, "sim-time period of /clock messages", min=0.001, max=1.0, unit="s"),
        Param("command_timeout", 0.2, "velocity/torque command timeout -> hold position (<= 0 disables); "
              "also set by /robot/limb/left/joint_command_timeout", min=0.0, max=60.0, unit="s", safety=True),
        Param("speed_ratio", 0.3, "position-mode speed as a fraction of the velocity limits; also set by "
              "/robot/limb/left/set_speed_ratio", min=0.0, max=1.0, safety=True),
        Param("suppress_timeout", 0.2, "gravity compensation returns this long after the last suppress message",
              min=0.0, max=10.0, unit="s", safety=True),
        Param("start_enabled", True, "start enabled (the real robot starts disabled: set false to mimic it)",
              safety=True),
        Param("initial_positions", [float(x) for x in NEUTRAL], "initial left-arm joint angles (s0..w2)",
              length=7, unit="rad"),
        Param("gripper", "electric", "end effector model (endpoint left_gripper)", choices=("electric", "none"),
              read_only=True),
        Param("armature", 0.01, "reflected rotor inertia per joint", min=0.0, max=1.0, unit="kg m^2",
              read_only=True),
        Param("damping", [float(x) for x in URDF_DAMPING], "joint viscous damping (URDF 0.7), implicit",
              length=7, min=0.0, max=100.0, unit="N m s/rad", read_only=True),
        Param("position_kp", [1500.0, 1500.0, 1000.0, 1000.0, 300.0, 300.0, 200.0],
              "joint controller stiffness in position/velocity mode", length=7, min=0.0, max=1e5,
              unit="N m/rad", read_only=True),
        Param("position_kd", [120.0, 120.0, 50.0, 50.0, 8.0, 8.0, 3.0],
              "joint controller damping in position/velocity mode", length=7, min=0.0, max=1e4,
              unit="N m s/rad", read_only=True),
        Param("wall_stiffness", 5000.0, "joint-limit wall stiffness", min=0.0, max=1e6, unit="N m/rad",
              read_only=True),
        Param("wall_damping", 20.0, "joint-limit wall damping", min=0.0, max=1e4, unit="N m s/rad",
              read_only=True),
        Param("task_object", "", "cutting object: '' (no task), a name in config/objects/ (demo_object, "
              "hard_object) or a YAML path; changing it at run time puts a fresh block", check=_check_object),
        Param("stall_time", 0.5, "task: 'stalled' after this long in contact without progress", min=0.01,
              max=60.0, unit="s"),
        Param("steps_per_wake", 20, "real time: at most this many physics steps per wake-up of the physics "
              "thread. It wakes at every step that publishes (joint_states rate, /clock while listened to, "
              "/robot/state) and at least every steps_per_wake steps, and replays the joint commands received "
              "since: each acts on the 1 ms step after its reception stamp, as with a wake-up every 1 ms",
              min=1, max=20, read_only=True),
        Param("realtime_priority", 0, "SCHED_FIFO priority of the physics thread (1..99; 0 = normal "
              "scheduling; the demo's lockstep trials run it at 50). Needs CAP_SYS_NICE (root or rtprio "
              "limits); on failure a warning, normal scheduling", min=0, max=99, read_only=True),
        CPU_WAKEUP_PARAM,
        Param("max_lag", 0.1, "if the physics falls this far behind the wall clock it skips ahead "
              "(counted as overruns)", min=0.005, max=10.0, unit="s"),
        Param("lockstep", False, "deterministic lockstep (dmp_impedance.lockstep): a step is computed only "
              "once every peer in lockstep_peers has granted it and its commands have arrived; "
              "/robot/joint_states every step (the ticks; reliable, transient local), /clock at clock_period, sim "
              "time from 1 s; "
              "real_time_factor and max_lag do not apply. Default: real time, asynchronous like Baxter",
              read_only=True),
        Param("lockstep_peers", [], "lockstep: the nodes that command the robot: each step waits for their "
              "grant and the commands it announces, e.g. [impedance_bridge] ([] and no observers: run as "
              "fast as possible)", read_only=True, type=ParameterType.PARAMETER_STRING_ARRAY),
        Param("lockstep_observers", [], "lockstep: nodes whose grant each step also waits for, without "
              "commanding (e.g. [stiffness_estimator])", read_only=True,
              type=ParameterType.PARAMETER_STRING_ARRAY),
        Param("marker_rate", 30.0, "rate of /robot/markers (the arm view, docs/FAKE_BAXTER.md#markers; "
              "rounded to a whole number of joint_states periods; 0 = off, else at least 0.1)", min=0.0,
              max=100.0, unit="Hz", check=_check_marker_rate),
        Param("marker_stiffness_topic", topics.PLAN_STIFFNESS, "joint stiffness (sensor_msgs/JointState, "
              "position = N m/rad by joint name) behind the stiffness ellipsoid in torque mode (position/"
              "velocity mode: the controller's position_kp); '' = none", read_only=True),
        Param("command_owner", "", "the node that may command the arm on /robot/limb/left/joint_command (name or "
              "/ns/name); '' = the first publisher seen (docs/RELIABILITY.md#command-ownership)", read_only=True),
        Param("ownership", True, "obey one commander on the joint command input (docs/RELIABILITY.md#command-"
              "ownership); false: every publisher, as Baxter itself (for input-injection campaigns)",
              safety=True),
        Param("ownership_check_rate", 10.0, "rate of the DDS-graph check of the joint command's publishers",
              min=0.5, max=100.0, unit="Hz", read_only=True),
        Param("lockstep_warn_after", 5.0, "lockstep: a step that waits this long is logged with what it "
              "waits for (the run then only continues when that peer answers)", min=0.1, max=3600.0,
              unit="s"),
    )

    def __init__(self, physics_nodes: Sequence[Node] = ()) -> None:
        """``physics_nodes``: lockstep only, the other nodes of a composed process
        (:mod:`dmp_impedance.nodes.lockstep_loop`) that the physics thread's executor spins, with
        this node itself: every callback of the loop then runs in the physics thread, one step
        after another, with no wake-up of another thread or process in between."""
        super().__init__()
        p = self.params
        self.cpu_wakeup = node_cpu_wakeup(self)
        self._physics_nodes = (self, *physics_nodes) if physics_nodes else ()
        if physics_nodes and not p["lockstep"]:
            raise ParameterError("fake_baxter composed with other nodes (physics_nodes) runs only in lockstep")
        self.arm = LeftArm(p["gripper"], p["armature"])
        phys = PhysicsParams(damping=np.array(p["damping"]), kp=np.array(p["position_kp"]),
                             kd=np.array(p["position_kd"]), wall_stiffness=p["wall_stiffness"],
                             wall_damping=p["wall_damping"], command_timeout=p["command_timeout"],
                             suppress_timeout=p["suppress_timeout"], speed_ratio=p["speed_ratio"])
        self.q0 = np.array(p["initial_positions"], dtype=float)
        self.sim = ArmSimulator(self.arm, phys, q0=self.q0)
        self.sim.set_enabled(bool(p["start_enabled"]))
        self.lock = threading.Lock()
        self.task: CuttingTask | None = None
        self._load_task(p["task_object"])
        self.stopped = False
        self.error = False
        self.lockstep = bool(p["lockstep"])
        self.epoch_ns = LOCKSTEP_EPOCH_NS if self.lockstep else time.time_ns()
        self._cmd_check = JointCommandCheck(topics.LEFT_JOINT_NAMES, cache_size=_NAME_CACHE_SIZE)
        self._cmd_reader = JointStateReader()
        #: (reader layout, mode, (indices, mask)) of the last command read in place and accepted
        self._cmd_plan: tuple[object, int, Resolved] | None = None
        #: the steady torque stream's path (:meth:`_apply_taken`): a torque command naming every
        #: joint, read in place and accepted, as (length, prefix, suffix, offset, count of its
        #: CDR layout (JointStateReader.steady), joint order or None (in order), its resolved
        #: (indices, mask), the finiteness scratch mask and the bytes of an all-True one)
        self._cmd_fast: tuple[int, bytes, bytes, int, int, np.ndarray | None, Resolved, np.ndarray, bytes] | None = None
        self._cmd_full = np.zeros(7)
        self.commands_accepted = 0
        self.overruns = 0
        self.rtf_measured = 0.0
        self._state_dirty = True
        self._n_timeouts = 0
        self._js_periods = PeriodWindow(999)   # wall periods between the last 1000 joint_states publications
        self._t_timeout = math.nan
        # publishers
        # lockstep: joint states and /clock are the ticks peers answer (reliable, transient local:
        # a peer that matches late still gets the tick it must answer)
        tick_qos = LOCKSTEP_QOS if self.lockstep else STREAM_QOS
        self.pub_js = self.create_publisher(JointState, topics.JOINT_STATES, tick_qos)
        # (lockstep: every stream transient local, so a recorder that matched during the wait at the
        # first instant gets the messages of that instant too)
        self.pub_pose = self.create_publisher(PoseStamped, topics.LEFT_ENDPOINT_POSE, tick_qos)
        self.pub_twist = self.create_publisher(TwistStamped, topics.LEFT_ENDPOINT_TWIST, tick_qos)
        self.pub_wrench = self.create_publisher(WrenchStamped, topics.LEFT_ENDPOINT_WRENCH, tick_qos)
        self.pub_grav = self.create_publisher(JointState, topics.LEFT_GRAVITY_TORQUES, tick_qos)
        self.pub_state = self.create_publisher(DiagnosticStatus, topics.ROBOT_STATE, LATCHED_QOS)
        self.pub_enabled = self.create_publisher(Bool, topics.ROBOT_STATE_ENABLED, LATCHED_QOS)
        self.pub_task = self.create_publisher(JointState, topics.TASK_STATE, tick_qos)
        self.pub_task_info = self.create_publisher(DiagnosticStatus, topics.TASK_INFO, LATCHED_QOS)
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK, LOCKSTEP_QOS if self.lockstep else CLOCK_QOS)
        self.pub_markers = self.create_publisher(MarkerArray, topics.ROBOT_MARKERS, tick_qos)
        # subscriptions (latched-style inputs accept volatile and transient-local publishers)
        # The (up to 1 kHz) command stream is not handled by an executor: its subscription lives on
        # a hidden node that is never spun: the physics thread takes the queued commands at each
        # wake-up and applies each before the 1 ms step after its reception stamp (see _loop), so a
        # command costs no executor wake-up. Best-effort (COMMAND_IN_QOS): a lost command is
        # replaced by the next one 1 ms later instead of holding it back until a reliable repair.
        self.command_node = rclpy.create_node("_fake_baxter_command", context=self.context,
                                              start_parameter_services=False, enable_rosout=False)
        # Lockstep: the physics thread spins the hidden node itself (it waits for the grants and
        # commands of the step), commands reliable and transient local (none may be lost).
        self._cmd_newest_ns = 0
        self.lockstep_waiting = ""     # lockstep: what the current step waits for, once reported
        #: composed lockstep: the inputs that the physics thread takes itself after each step:
        #: the other nodes' (their ``polled``: the planner's tick, the bridge's tick, setpoint,
        #: stiffness and grants; in the order of ``physics_nodes``), then the marker stiffness
        #: (_init_markers); None: all through the executor
        self._polled: LockstepInputs | None = None
        if physics_nodes:
            self._polled = LockstepInputs()
            for node in physics_nodes:
                if isinstance(node, LockstepNode) and node.lockstep_inputs is not None:
                    self._polled.extend(node.lockstep_inputs)
        if self.lockstep:
            self._cmd_sub = self.command_node.create_subscription(
                JointState, topics.LEFT_JOINT_COMMAND, self._on_raw_command, LOCKSTEP_QOS, raw=True)
            peers = [n for n in p["lockstep_peers"] if n]
            self.link = LockstepLink(self, peers, observers=[n for n in p["lockstep_observers"] if n],
                                     publish=False, sub_node=self.command_node)
            # the robot obeys one commander: with one peer, its joint command stamped t stands for
            # its grant until t (docs/LOCKSTEP.md: one message per step instead of two)
            self._commander = peers[0] if len(peers) == 1 else None
        else:
            self._cmd_sub = self.command_node.create_subscription(JointState, topics.LEFT_JOINT_COMMAND,
                                                                  self._on_command, COMMAND_IN_QOS)
        # command ownership (dmp_impedance.ownership): the graph at ownership_check_rate, the
        # publisher GID of every command taken by the physics thread
        self._owned = OwnedInput(self, topics.LEFT_JOINT_COMMAND, p["command_owner"], self._cmd_sub,
                                 enabled=bool(p["ownership"]))
        self._gid_take = GidTake(self._cmd_sub) if GID_AVAILABLE and not self.lockstep else None
        self.commands_held = 0           # owner's commands ignored while an intruder is on the topic
        self._cmd_held = False
        self.create_timer(1.0 / p["ownership_check_rate"], self._check_ownership)
        self.create_service(Trigger, "~/release_owner", self._srv_release_owner)
        self._sub_both(Float64, topics.LEFT_COMMAND_TIMEOUT, self._on_timeout)
        self._sub_both(Float64, topics.LEFT_SPEED_RATIO, self._on_speed_ratio)
        self._sub_both(Bool, topics.SET_SUPER_ENABLE, self._on_enable)
        self._sub_both(UInt16, topics.JOINT_STATE_RATE, self._on_rate)
        # best-effort (SENSOR_QOS) command-like inputs: only the newest matters, a lost one must not
        # hold the next back, and a best-effort subscription matches reliable and best-effort publishers
        self.create_subscription(Empty, topics.LEFT_SUPPRESS_GRAVITY, self._on_suppress, SENSOR_QOS)
        self.create_subscription(Empty, topics.LEFT_SUPPRESS_CUFF, lambda _m: None, SENSOR_QOS)
        self.create_subscription(Empty, topics.SET_SUPER_RESET, self._on_reset_robot, VOLATILE_QOS)
        self.create_subscription(Empty, topics.SET_SUPER_STOP, self._on_stop, VOLATILE_QOS)
        self.create_service(Trigger, topics.SIM_RESET, self._srv_sim_reset)
        self.create_service(Trigger, topics.TASK_RESET, self._srv_task_reset)
        # outgoing streams as serialized templates (dmp_impedance.wire.templates): values written in place
        right = np.zeros(len(ALL_JOINTS))
        for n, v in _RIGHT_NEUTRAL.items():
            right[ALL_JOINTS.index(n)] = v
        self._left_idx = np.array([ALL_JOINTS.index(n) for n in topics.LEFT_JOINT_NAMES])
        self._js_out = joint_state_template(ALL_JOINTS, "")
        self._js_out.blocks[0][:] = right
        self._grav_out = joint_state_template(topics.LEFT_JOINT_NAMES, topics.BASE_FRAME)
        self._task_out = joint_state_template(STATE_FIELDS, topics.BASE_FRAME, ("position",))
        self._pose_out = stamped_template(PoseStamped(), ("pose.position", "xyz"), ("pose.orientation", "xyzw"))
        self._twist_out = stamped_template(TwistStamped(), ("twist.linear", "xyz"), ("twist.angular", "xyz"))
        self._wrench_out = stamped_template(WrenchStamped(), ("wrench.force", "xyz"), ("wrench.torque", "xyz"))
        self._clock_out = stamped_template(Clock())
        self._pub_arm = self.arm.copy()
        self._init_markers(p["marker_stiffness_topic"])
        self._set_rates()
        self._publish_enabled()
        self._publish_task_info()
        self._running = True
        self._resync = True
        self._clock_listeners = bool(p["publish_clock"])   # re-checked every 100 steps
        # real time: the side streams are built and published only while a subscription is matched
        # (re-checked every 100 steps with /clock; a volatile message sent to no reader reaches
        # nobody). Lockstep publishes every one (transient local: a late reader gets them too).
        self._side_pubs = (self.pub_pose, self.pub_twist, self.pub_wrench, self.pub_grav, self.pub_task,
                           self.pub_markers)
        self._listened = [True] * len(self._side_pubs)   # until the first check
        self._steps_per_wake = int(self.params["steps_per_wake"])
        self._thread = threading.Thread(target=self._loop_guarded, name="physics", daemon=True)
        self._thread.start()
        # real time: markers are built in their own thread (the main node's EventsExecutor, see
        # _spin, has no guard conditions); lockstep builds them in the physics thread
        self._marker_thread = threading.Thread(target=self._marker_loop, name="markers", daemon=True)
        if not self.lockstep:
            self._marker_thread.start()
        pacing = (f"lockstep with {list(self.link.book.grants) or 'no peers'}" if self.lockstep
                  else f"rtf {p['real_time_factor']}")
        self.get_logger().info(
            f"fake_baxter: left arm {self.arm.total_mass:.2f} kg, 1 kHz physics, {pacing}, "
            f"{'enabled' if self.sim.enabled else 'disabled'}, task: {p['task_object'] or 'none'}")

    # ------------------------------------------------------------------ helpers
    def _sub_both(self, msg_type: Any, topic: str, cb: Any) -> None:
        self.create_subscription(msg_type, topic, cb, LATCHED_QOS)
        self.create_subscription(msg_type, topic, cb, VOLATILE_QOS)

    def _set_rates(self) -> None:
        dt = self.sim.dt
        with self.lock:   # the physics thread's _quiet_until follows them (_advance)
            self._pub_every = max(1, int(round(1.0 / (self.params["joint_state_rate_hz"] * dt))))
            self._state_every = max(1, int(round(1.0 / (self.params["state_rate_hz"] * dt))))
            self._clock_every = max(1, int(round(self.params["clock_period"] / dt)))
            rate = float(self.params["marker_rate"])   # a multiple of the joint_states period: same stamps
            self._marker_every = (0 if rate <= 0.0 else
                                  self._pub_every * max(1, int(round(1.0 / (rate * self._pub_every * dt)))))
            self._quiet_until = 0          # the next step computes it again (_advance)

    def _load_task(self, name: str) -> None:
        if not name:
            self.task = None
        else:
            self.task = CuttingTask(CuttingObject.load(name), self.arm, stall_time=self.params["stall_time"])
        with self.lock:
            self.sim.contact = self.task

    def _stamp(self, steps: int) -> tuple[int, int]:
        """(sec, nanosec) of the sim time after ``steps`` 1 ms steps."""
        return divmod(self.epoch_ns + steps * 1_000_000, 1_000_000_000)

    def sim_time_s(self) -> float:
        return self.sim.t

    # ------------------------------------------------------------------ inputs
    def _on_command(self, msg: JointState) -> None:
        self._command(msg.name, None, msg.position, msg.velocity, msg.effort)

    # ------------------------------------------------------------------ command ownership
    def _check_ownership(self) -> None:
        """The ownership timer: the joint command's publishers from the graph."""
        self._owned.refresh()
        self._sync_hold()

    def _sync_hold(self) -> None:
        """Enter (hold the current position in position mode, Baxter's own controller) or leave
        the intruder hold when the ownership state says so."""
        own = self._owned.own
        held = own.held
        if held == self._cmd_held:
            return
        self._cmd_held = held
        if held:
            with self.lock:
                self.sim.hold_position()
            self.get_logger().warning(f"{own.hold_reason} (owner {own.owner_node or 'none'}): holding "
                                      f"position, every joint command ignored ({own.intruders} intruders so far)")
        else:
            self.get_logger().info(f"no intruder on {own.topic} (owner {own.owner_node or 'none'}): "
                                   "joint commands accepted again")
        self._state_dirty = True

    def _owner_accepts(self, gid: bytes | None) -> bool:
        """Per command: applied only if it comes from the owner (publisher GID ``gid``; None:
        unknown) and no intruder is on the topic."""
        if not self._owned.accept_gid(gid):
            self._sync_hold()
            return False
        if self._cmd_held or self._owned.own.held:
            self._sync_hold()
            self.commands_held += 1
            return False
        return True

    def _srv_release_owner(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        own = self._owned.own
        old = own.owner_node or "none"
        own.release()
        self._owned.refresh()
        self._sync_hold()
        resp.success = True
        resp.message = (f"owner {old} released; owner now {own.owner_node or 'none (the next first publisher)'}"
                        + (f"; still holding: {own.hold_reason}" if own.held else ""))
        self.get_logger().warning(f"release_owner: {resp.message}")
        return resp

    def _command(self, names: Sequence[str], resolved: Resolved | None,
                 position: Sequence[float], velocity: Sequence[float], effort: Sequence[float],
                 ) -> tuple[int, Resolved] | None:
        """Validate (:class:`JointCommandCheck`) and apply one joint command (``resolved``: the
        cached (index, mask) of names already validated, or None to resolve ``names``); the
        applied command's (mode, (index, mask)), None when it was rejected."""
        if self._rejected_disabled():
            return None
        checked = self._cmd_check.check(names, resolved, position, velocity, effort)
        if isinstance(checked, Rejection):
            self.reject(checked.key, checked.reason)
            return None
        mode, resolved, values = checked
        self._apply_command(mode, resolved, values)
        return mode, resolved

    def _rejected_disabled(self) -> bool:
        """Reject (counted) a joint command that comes while the robot is disabled or stopped."""
        if self.sim.enabled and not self.stopped:
            return False
        self.reject("disabled", "joint command while the robot is disabled (publish true on "
                    f"{topics.SET_SUPER_ENABLE})")
        return True

    def _apply_command(self, mode: int, resolved: Resolved, values: np.ndarray) -> None:
        """Apply one validated command: ``values`` [rad, rad/s or N m] for the joints of
        ``resolved`` (indices, mask) in ``mode``."""
        idx_arr, mask = resolved
        full = self._cmd_full
        full[idx_arr] = values
        with self.lock:
            prev = self.sim.mode
            self.sim.command(mode, full, mask)
        self.commands_accepted += 1
        if prev != mode:
            self._state_dirty = True

    def _finite(self, msg: Float64, key: str, what: str) -> float | None:
        """``msg.data``, or None after a counted rejection if it is NaN/inf."""
        v = float(msg.data)
        if not math.isfinite(v):
            self.reject(key, f"{what} must be finite, got {v}")
            return None
        return v

    def _on_timeout(self, msg: Float64) -> None:
        v = self._finite(msg, "timeout", "joint_command_timeout")
        if v is not None:
            with self.lock:
                self.sim.command_timeout = max(0.0, v)

    def _on_speed_ratio(self, msg: Float64) -> None:
        v = self._finite(msg, "speed_ratio", "speed ratio")
        if v is not None:
            with self.lock:
                self.sim.speed_ratio = min(1.0, max(0.0, v))

    def _on_suppress(self, _msg: Empty) -> None:
        with self.lock:
            self.sim.suppress_gravity()

    def _on_enable(self, msg: Bool) -> None:
        want = bool(msg.data)
        if want and self.stopped:
            self.reject("enable_stopped", "enable ignored while stopped (publish on /robot/set_super_reset)")
            return
        with self.lock:
            changed = want != self.sim.enabled
            self.sim.set_enabled(want)
        if changed:
            self.get_logger().info("robot " + ("enabled" if want else "disabled"))
            self._state_dirty = True
            self._publish_enabled()

    def _on_reset_robot(self, _msg: Empty) -> None:
        with self.lock:
            self.stopped = False
            self.error = False
            self.sim.set_enabled(False)
        self._state_dirty = True
        self._publish_enabled()

    def _on_stop(self, _msg: Empty) -> None:
        with self.lock:
            self.stopped = True
            self.sim.set_enabled(False)
        self.get_logger().warning("robot stopped (software e-stop)")
        self._state_dirty = True
        self._publish_enabled()

    def _on_rate(self, msg: UInt16) -> None:
        if msg.data <= 0:
            self.reject("rate", "joint_state_publish_rate must be > 0")
            return
        # through the parameter service's path (validated; on_parameters_changed applies it), so
        # `ros2 param get` reports the rate in use
        result = self.set_parameters([Parameter("joint_state_rate_hz", value=float(min(1000, msg.data)))])[0]
        if not result.successful:
            self.reject("rate", result.reason)

    def _srv_sim_reset(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        with self.lock:
            self.sim.reset(self.q0)
            if self.task is not None:
                self.task.reset()
        resp.success, resp.message = True, "arm at initial_positions, at rest, position mode; fresh block"
        self._state_dirty = True
        return resp

    def _srv_task_reset(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        if self.task is None:
            resp.success, resp.message = False, "no task loaded (parameter task_object)"
            return resp
        with self.lock:
            self.task.reset()
        resp.success, resp.message = True, f"fresh {self.task.obj.name}"
        return resp

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        # (command_timeout, speed_ratio, suppress_timeout are safety bounds, fixed at start;
        # Baxter's own topics still change the timeout and speed ratio in use)
        with self.lock:
            if "initial_positions" in changed:
                self.q0 = np.array(changed["initial_positions"], dtype=float)
            if "stall_time" in changed and self.task is not None:
                self.task.stall_time = float(changed["stall_time"])
        if "task_object" in changed:
            self._load_task(changed["task_object"])
            self._publish_task_info()
        self._set_rates()
        if "publish_clock" in changed and not changed["publish_clock"]:
            self._clock_listeners = False
        if "real_time_factor" in changed:
            self._resync = True

    # ------------------------------------------------------------------ physics thread
    def _loop_guarded(self) -> None:
        """:meth:`_loop`; quiet when SIGINT/SIGTERM shut the context down under a publish."""
        try:
            self._loop_lockstep() if self.lockstep else self._loop()
        except Exception:
            if self._running and self.context.ok():
                raise

    def _loop(self) -> None:
        """Pace ``sim.step`` against the wall clock; publish on sim-time multiples.

        A :class:`PeriodicLoop` of one step's wall time (``dt / real_time_factor``), anchored at
        the step count ``n0``: step ``n`` is due at the deadline of period ``n - n0``. The thread
        wakes only at the steps that publish (:meth:`_next_wake`: joint_states, /clock while
        listened to, /robot/state; at most ``steps_per_wake`` steps apart), so each publication
        leaves at the wall time of its sim stamp. A wake-up computes every step due, one at a time,
        and replays the joint commands received since the last one (:meth:`_take_commands`): a
        command acts on the first step whose deadline is at or after its reception stamp, the
        step a thread woken every 1 ms would have applied it to. A change of the real-time factor
        re-anchors the loop; so does a lag beyond ``max_lag`` (the steps behind are skipped,
        counted in :attr:`overruns`; the commands received meanwhile act on the next step)."""
        pacer = PeriodicLoop(self.sim.dt / float(self.params["real_time_factor"]))
        pacer.enter(self.get_logger(), int(self.params["realtime_priority"]), "physics thread")
        self._resync = True
        n0 = 0
        sim, step, advance, apply = self.sim, self.sim._step, self._advance, self._apply_taken  # noqa: SLF001
        monotonic, monotonic_ns, time_ns = time.monotonic, time.monotonic_ns, time.time_ns
        rtf_t, rtf_n = monotonic(), sim.steps
        held: list[Taken] = []     # commands received after the last step computed
        while self._running:
            if self._resync:
                pacer.anchor(monotonic(), sim.dt / float(self.params["real_time_factor"]))
                n0 = sim.steps
                self._resync = False
            now = monotonic()
            due = n0 + pacer.due(now)
            if (due - sim.steps) * pacer.period > self.params["max_lag"]:
                self.overruns += 1
                pacer.anchor(now)
                n0 = sim.steps
                due = n0
            if sim.steps < due:
                cmds = self._take_commands(held)
                # deadline of step n on the system clock (the reception stamps' clock) [ns]
                base_ns = pacer.t0 * 1e9 + (time_ns() - monotonic_ns()) - n0 * pacer.period * 1e9
                period_ns = pacer.period * 1e9
                i, n_cmds = 0, len(cmds)
                while sim.steps < due and self._running:
                    limit = base_ns + (sim.steps + 1) * period_ns
                    while i < n_cmds and cmds[i][0] <= limit:
                        apply(cmds[i])
                        i += 1
                    advance(step)   # one step at a time so publications keep their sim stamp
                held = cmds[i:]
            if now - rtf_t >= 1.0:
                self.rtf_measured = (sim.steps - rtf_n) * sim.dt / (now - rtf_t)
                rtf_t, rtf_n = now, sim.steps
            pacer.sleep_until(self._next_wake(sim.steps) - n0)

    def _next_wake(self, n: int) -> int:
        """The first step after ``n`` that publishes something on a period (joint_states,
        /clock while listened to, /robot/state), at most ``steps_per_wake`` steps later."""
        return self._next_periodic(n, n + self._steps_per_wake)

    def _take_commands(self, held: list[Taken]) -> list[Taken]:
        """``held`` and every joint command queued now, oldest first, as ``(reception stamp
        [ns, system clock], CDR bytes, publisher GID or None)`` (stamp 0 if the middleware gives
        none: then it acts on the next step)."""
        out = held
        if self._gid_take is not None:
            self._gid_take.drain(out)
        else:
            for raw, info in take_serialized(self._cmd_sub):
                out.append((int(info.get("received_timestamp", 0)), raw, None))
        return out

    def _apply_taken(self, cmd: Taken) -> None:
        """Apply one command of :meth:`_take_commands` if its publisher may command the arm.

        The steady torque stream (``_cmd_fast``: from the owner, nothing held, the CDR layout
        of the last torque command naming every joint read in place and accepted, robot
        enabled, finite values, torque mode) goes straight to :meth:`ArmSimulator.command_torque`:
        the checks and the result of :meth:`_owner_accepts` and :meth:`_apply_raw_command`, in
        one call instead of about ten (1 kHz). Anything else takes that general path."""
        fast = self._cmd_fast
        gid, raw = cmd[2], cmd[1]
        if fast is not None and gid is not None and not self._cmd_held:
            owned = self._owned
            own = owned.own
            if (owned.enabled and own.intruder is None and own.is_owner(gid) and len(raw) == fast[0]
                    and raw.startswith(fast[1], 12) and raw.endswith(fast[2]) and self.sim.enabled
                    and not self.stopped):
                values = np.frombuffer(raw, "<f8", fast[4], fast[3])
                finite = fast[7]
                np.isfinite(values, finite)
                if finite.tobytes() == fast[8]:
                    with self.lock:
                        applied = self.sim.command_torque(values, fast[5])
                    if applied:
                        self.commands_accepted += 1
                        return
                    self._apply_command(TORQUE_MODE, fast[6], values)   # another mode: switch
                    return
        if self._owner_accepts(gid):
            self._apply_raw_command(raw)

    def _advance(self, step: Any) -> None:
        """One physics step (``step``: the simulator's step method) and the publications due at
        its end (in lockstep, joint states and /clock after every step).

        Real time: a step before ``_quiet_until`` (the next one that publishes on a period or
        checks the listeners, :meth:`_next_due`) returns at once unless a status is due; a
        joint_states step with no side stream due writes the joint states under the lock (no
        copy of the state, as lockstep does)."""
        sim = self.sim
        snap = None
        with self.lock:
            step()
            n = sim.steps
            if n < self._quiet_until and not self._state_dirty and sim.timeouts == self._n_timeouts:
                return
            pub = n % self._pub_every == 0
            if pub:
                if self.lockstep or self._side_due(n):
                    snap = self._snapshot()
                else:
                    self._fill_js(n, sim.q, sim.qd, sim.tau_motor)
            elif self.lockstep:   # written under the lock: no copy of the state needed
                self._fill_js(n, sim.q, sim.qd, sim.tau_motor)
        if snap is not None:
            self._publish(n, snap)
        elif pub or self.lockstep:
            self._send_js()
        if n % 100 == 0:   # /clock only while someone listens (checked every 0.1 s sim)
            self._clock_listeners = (self.params["publish_clock"]
                                     and self.pub_clock.get_subscription_count() > 0)
            if not self.lockstep:   # the side streams too (see __init__)
                self._listened = [pub.get_subscription_count() > 0 for pub in self._side_pubs]
        if (self.lockstep or self._clock_listeners) and n % self._clock_every == 0:
            self._publish_clock(n)
        if sim.timeouts != self._n_timeouts:
            self._n_timeouts = sim.timeouts
            self._t_timeout = sim.t
            self._state_dirty = True
        if n % self._state_every == 0 or self._state_dirty:
            self._state_dirty = False
            self._publish_state(n)
        if not self.lockstep:
            with self.lock:   # (the rates change under it, _set_rates)
                self._quiet_until = self._next_due(n)

    def _next_due(self, n: int) -> int:
        """Real time: the first step after ``n`` that publishes on a period (joint_states,
        /robot/state, /clock while listened to; the markers and side streams come with joint
        states) or checks the listeners (every 100 steps)."""
        return self._next_periodic(n, n - n % 100 + 100)

    def _next_periodic(self, n: int, nxt: int) -> int:
        """The first step after ``n`` that publishes joint_states, /robot/state or (while
        listened to) /clock on its period, if before step ``nxt``; else ``nxt``."""
        for every in ((self._pub_every, self._state_every, self._clock_every) if self._clock_listeners
                      else (self._pub_every, self._state_every)):
            nxt = min(nxt, n - n % every + every)
        return nxt

    def _side_due(self, n: int) -> bool:
        """Real time: whether a joint_states step ``n`` also publishes a side stream (one is
        listened to) or markers."""
        on = self._listened
        return (on[0] or on[1] or on[2] or on[3] or on[4]
                or bool(on[5] and self._marker_every and n % self._marker_every == 0))

    def _publish_clock(self, n: int) -> None:
        self._clock_out.set_stamp(*self._stamp(n))
        self.pub_clock.publish(self._clock_out.payload())

    def _loop_lockstep(self) -> None:
        """Lockstep (:mod:`dmp_impedance.lockstep`): the step ``t_n -> t_(n+1)`` is computed once every
        peer has granted ``t_n`` and the commands it announced have been taken; meanwhile this
        thread spins the hidden node, which holds the command and grant subscriptions (composed:
        every node of the process). With ``realtime_priority`` it runs SCHED_FIFO: it is the
        serial chain of every step, and no other thread of the machine then takes its core."""
        name_native_thread()
        realtime_thread(int(self.params["realtime_priority"]), self.get_logger(), "physics thread")
        executor = lockstep_executor(self.context)
        for node in (self.command_node, *self._physics_nodes):
            executor.add_node(node)
        polled = self._polled if self._polled else None
        pending = False     # composed: the inputs were polled since the last spin_once
        sim, step, book = self.sim, self.sim._step, self.link.book  # noqa: SLF001
        received = self._received_command_ns
        with self.lock:
            n = sim.steps
            snap = self._snapshot()
        self._publish(n, snap)        # the state of the first instant: the first tick
        self._publish_clock(n)
        self._publish_state(n)
        waiting_since, warned, reported = time.monotonic(), False, False
        try:
            while self._running:
                t_ns = self.epoch_ns + sim.steps * 1_000_000
                if book.ready(t_ns, received):
                    self._advance(step)
                    waiting_since, warned, pending = time.monotonic(), False, False
                    if reported:
                        reported, self.lockstep_waiting = False, ""
                        self._state_dirty = True
                    continue
                # composed: the planner's and the bridge's inputs of the step in one pass (the
                # bridge's command follows within it), then the executor: the command, and in
                # turn every other event (timers, /clock, services, the recorder's grants). One
                # dispatch per step instead of four (an empty spin_once costs more than one)
                if polled is not None and not pending:
                    pending = True
                    if polled.poll():
                        continue
                pending = False
                executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
                waited = time.monotonic() - waiting_since
                if not reported and waited > LOCKSTEP_REPORT_S:   # tell monitors where it waits
                    reported = True
                    self.lockstep_waiting = ", ".join(book.waiting_for(t_ns, received))
                    self._publish_state(sim.steps)
                if not warned and waited > self.params["lockstep_warn_after"]:
                    warned = True
                    self.overruns += 1
                    self.get_logger().warning(
                        f"lockstep: the step at sim time {t_ns * 1e-9:.3f} s waits for "
                        f"{'; '.join(book.waiting_for(t_ns, received))}")
        finally:
            executor.shutdown()

    def _received_command_ns(self, _peer: str) -> int:
        return self._cmd_newest_ns

    def _on_raw_command(self, raw: bytes) -> None:
        """Lockstep: one serialized joint command (taken by the physics thread's executor; no
        message info there: ownership by the graph and the matched-publisher count). With one
        lockstep peer, a command stamped t is also that peer's grant until t (output t)."""
        if not self._owner_accepts(None):
            return
        self._apply_raw_command(raw)
        if len(raw) >= 12:
            sec, nanosec = _STAMP.unpack_from(raw, 4)
            t_ns = sec * 1_000_000_000 + nanosec
            if t_ns > self._cmd_newest_ns:
                self._cmd_newest_ns = t_ns
                if self._commander is not None:   # the command is its grant until its stamp
                    self.link.book.update(self._commander, t_ns, t_ns)

    def _apply_raw_command(self, raw: bytes) -> None:
        """Validate and apply one serialized joint command.

        Commands are taken as CDR bytes: a message whose name section was validated before is read
        in place by :class:`JointStateReader` (no message object); any other is deserialized by
        rclpy and goes through the full validation, and its name section is remembered if valid.
        A steady stream (every byte but the stamp and the values as in the last command read in
        place and accepted) only has its values checked (``_cmd_plan``).
        """
        reader = self._cmd_reader
        plan = self._cmd_plan
        if plan is not None and plan[0] is reader.layout:
            values = reader.values(raw)
            if values is not None:   # names, mode and lengths as the command the plan came from
                if self._rejected_disabled():
                    return
                bad = self._cmd_check.check_values(plan[1], values)
                if bad is not None:
                    self.reject(bad.key, bad.reason)
                    return
                self._apply_command(plan[1], plan[2], values)
                return
        view = reader.read(raw)
        resolved = None if view is None else self._cmd_check.by_cdr.get(view[0])
        if view is not None and resolved is not None:
            applied = self._command((), resolved, view[1], view[2], view[3])  # type: ignore[arg-type]  # arrays
            if applied is not None:
                # a stream of commands with this CDR layout (JointStateReader.values) has these
                # names, this mode and these lengths: only the values remain to check
                self._cmd_plan = (reader.layout, *applied)
                self._cmd_fast = self._fast_plan(*applied)
            return
        msg = self.deserialize_or_reject(raw, JointState, "malformed", "joint command")
        if msg is None:
            return
        self._on_command(msg)
        if view is not None:
            self._cmd_check.remember_cdr(view[0], msg.name)

    def _fast_plan(self, mode: int, resolved: Resolved
                   ) -> tuple[int, bytes, bytes, int, int, np.ndarray | None, Resolved, np.ndarray, bytes] | None:
        """``_cmd_fast`` for the command just read in place and accepted (mode ``mode``, joints
        ``resolved``): only a torque command naming every joint, with one non-empty array."""
        steady = self._cmd_reader.steady()
        idx, mask = resolved
        n = len(idx)
        if steady is None or mode != TORQUE_MODE or n != len(mask) or not mask.all() or steady[4] != n:
            return None
        order = None if np.array_equal(idx, np.arange(n)) else idx.copy()
        return (*steady, order, resolved, np.zeros(n, dtype=bool), b"\x01" * n)

    def _snapshot(self) -> tuple[Any, ...]:
        s = self.sim
        task = self.task
        tstate = np.array([task.state()[k] for k in STATE_FIELDS]) if task is not None else None
        force = task.force.copy() if task is not None else np.zeros(3)
        return (s.q.copy(), s.qd.copy(), s.tau_motor.copy(), s.tau_gravity.copy(), force, tstate)

    def _publish_js(self, n: int, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> None:
        self._fill_js(n, q, qd, tau)
        self._send_js()

    def _fill_js(self, n: int, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> None:
        """Write step ``n``'s stamp and the left arm's ``q`` [rad], ``qd`` [rad/s], ``tau`` [N m]
        into the joint-state template (:meth:`_send_js` publishes it)."""
        li = self._left_idx
        js = self._js_out
        js.set_stamp(*self._stamp(n))
        js.blocks[0][li] = q
        js.blocks[1][li] = qd
        js.blocks[2][li] = tau

    def _send_js(self) -> None:
        """Publish the joint-state template as written by :meth:`_fill_js`."""
        self.pub_js.publish(self._js_out.payload())
        self._note_js_wall(time.monotonic())

    def _note_js_wall(self, now: float) -> None:
        """Record a joint_states publication at wall time ``now`` [s] (for the jitter p99)."""
        self._js_periods.note(now)

    def _publish(self, n: int, snap: tuple[Any, ...]) -> None:
        q, qd, tau, grav, force, tstate = snap
        sec, nanosec = self._stamp(n)
        self._publish_js(n, q, qd, tau)
        arm = self._pub_arm
        pose_on, twist_on, wrench_on, grav_on, task_on, markers_on = self._listened
        if pose_on:
            # [x y z qx qy qz qw]. Not pin.Quaternion(T[:3, :3]): built from a C-ordered numpy matrix
            # it leaks 80 B per call (eigenpy, pin 4.1.0): 4.8 MB / 10 min at 100 Hz (issue 8 soak)
            xyzquat = pin.SE3ToXYZQUAT(pin.SE3(arm.fk(q)))
            self.pub_pose.publish(self._pose_out.filled(sec, nanosec, xyzquat[:3], xyzquat[3:]))
        if twist_on:
            twist = arm.jacobian(q) @ qd
            self.pub_twist.publish(self._twist_out.filled(sec, nanosec, twist[:3], twist[3:]))
        if wrench_on:
            self.pub_wrench.publish(self._wrench_out.filled(sec, nanosec, force))
        if grav_on:
            self.pub_grav.publish(self._grav_out.filled(sec, nanosec, q, qd, grav))
        if tstate is not None and task_on:
            self.pub_task.publish(self._task_out.filled(sec, nanosec, tstate))
        if self._marker_every and n % self._marker_every == 0 and markers_on:
            self._markers_due(n, q, force, tstate)

    # ------------------------------------------------------------------ /robot/markers
    def _init_markers(self, stiffness_topic: str) -> None:
        self._marker_arm = self.arm.copy()
        self._marker_queue: deque[tuple[Any, ...]] = deque(maxlen=MARKER_QUEUE)   # physics -> markers thread
        self._marker_wake = threading.Event()   # real time: set when a marker state is queued
        self._k_lock = threading.Lock()
        self._k_samples: deque[tuple[int, np.ndarray]] = deque(maxlen=500)   # (stamp ns, K by left joint)
        self._poll_node: Node | None = None
        if stiffness_topic and self.lockstep:
            # lockstep: taken by the physics thread's executor (the 200 Hz stream on the main thread's
            # executor kept the physics thread waiting for the GIL), as CDR bytes read in place;
            # composed: taken with the other polled inputs, from a hidden node no executor spins
            self._k_reader = JointStateReader()
            # name section -> (index of the left joints among its names, its number of names)
            self._k_index: dict[bytes, tuple[np.ndarray, int]] = {}
            if self._polled is not None:
                self._poll_node = rclpy.create_node("_fake_baxter_input", context=self.context,
                                                    start_parameter_services=False, enable_rosout=False)
                self._polled.add(self._poll_node.create_subscription(
                    JointState, stiffness_topic, self._on_stiffness_raw, STREAM_QOS, raw=True), self._on_stiffness_raw)
            else:
                self.command_node.create_subscription(JointState, stiffness_topic, self._on_stiffness_raw, STREAM_QOS,
                                                      raw=True)
        elif stiffness_topic:
            self.create_subscription(JointState, stiffness_topic, self._on_stiffness, STREAM_QOS)

    def _on_stiffness(self, msg: JointState) -> None:
        names = list(msg.name)
        try:
            k = np.array([msg.position[names.index(j)] for j in topics.LEFT_JOINT_NAMES], dtype=float)
        except (ValueError, IndexError):
            return                      # not every left joint: not a joint stiffness of this arm
        with self._k_lock:
            self._k_samples.append((msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, k))

    def _on_stiffness_raw(self, raw: bytes) -> None:
        """Lockstep: a joint stiffness as CDR bytes; a name list seen before is read in place
        (:class:`JointStateReader`: the same float64 values as the message's), any other through
        the message (:meth:`_on_stiffness`)."""
        view = self._k_reader.read(raw)
        known = None if view is None else self._k_index.get(view[0])
        if view is None or known is None or len(view[1]) != known[1]:
            msg = self.deserialize_or_reject(raw, JointState, "stiffness", "joint stiffness")
            if msg is None:
                return
            self._on_stiffness(msg)
            names = list(msg.name)
            if (view is not None and view[0] not in self._k_index and len(msg.position) == len(names)
                    and all(j in names for j in topics.LEFT_JOINT_NAMES)):
                if len(self._k_index) >= 16:
                    self._k_index.clear()
                self._k_index[view[0]] = (np.array([names.index(j) for j in topics.LEFT_JOINT_NAMES]), len(names))
            return
        sec, nanosec = _STAMP.unpack_from(raw, 4)
        k = view[1][known[0]]   # (a copy: fancy indexing)
        with self._k_lock:
            self._k_samples.append((sec * 1_000_000_000 + nanosec, k))

    def _marker_stiffness(self, n: int) -> np.ndarray | None:
        """Joint stiffness behind the ellipsoid at step ``n``: the controller gains in position/
        velocity mode; in torque mode the newest stiffness received (lockstep: the newest stamped at
        least 10 ms of sim time before the step, so that the choice does not depend on delivery)."""
        if self.sim.mode != TORQUE_MODE:
            return np.asarray(self.sim.p.kp, dtype=float)
        with self._k_lock:
            if not self._k_samples:
                return None
            if not self.lockstep:
                return self._k_samples[-1][1]
            limit = self.epoch_ns + n * 1_000_000 - MARKER_STIFFNESS_LAG_NS
            return next((k for stamp, k in reversed(self._k_samples) if stamp <= limit), None)

    def _markers_due(self, n: int, q: np.ndarray, force: np.ndarray, tstate: np.ndarray | None) -> None:
        """Markers of step ``n``: built and published here in lockstep (deterministic: every
        one, in order), else queued for the markers thread (up to MARKER_QUEUE; when it falls
        further behind the oldest is dropped), so the ~1 ms of message building stays out of the
        1 kHz loop."""
        item = (n, q, force, tstate, self._marker_stiffness(n))
        if self.lockstep:
            self._publish_markers(*item)
        else:
            self._marker_queue.append(item)
            self._marker_wake.set()

    def _marker_loop(self) -> None:
        """Real time: publish the queued marker states whenever the physics thread queues one."""
        name_native_thread()
        try:
            while self._running:
                self._marker_wake.wait()
                self._marker_wake.clear()
                if self._running:
                    self._on_marker_due()
        except Exception:
            if self._running and self.context.ok():
                raise

    def _on_marker_due(self) -> None:
        queue = self._marker_queue
        while queue:
            self._publish_markers(*queue.popleft())

    def _publish_markers(self, n: int, q: np.ndarray, force: np.ndarray, tstate: np.ndarray | None,
                         k_joint: np.ndarray | None) -> None:
        task = self.task
        state = dict(zip(STATE_FIELDS, tstate.tolist())) if tstate is not None else None
        shapes = markers.arm_scene(self._marker_arm, q, obj=task.obj if task is not None else None,
                                   state=state, force=force, k_joint=k_joint)
        # serialized directly (dmp_impedance.wire.cdr_writer): rclpy's conversion of the message
        # object costs ~15x more
        self.pub_markers.publish(marker_array_cdr(*self._stamp(n), topics.BASE_FRAME, markers.LAYOUT, shapes,
                                                  Marker.ADD, Marker.DELETE))

    def _publish_state(self, n: int) -> None:
        s = self.sim
        enabled = s.enabled
        vals = {
            "ready": enabled, "enabled": enabled, "stopped": self.stopped, "error": self.error,
            "estop_button": 0, "estop_source": 4 if self.stopped else 0,
            "mode": MODE_NAMES[s.mode], "gravity_compensation": "suppressed" if s.gravity_suppressed else "on",
            "command_timeout_s": s.command_timeout, "speed_ratio": s.speed_ratio,
            "last_command_sim_time_s": round(s.t_last_cmd, 6),
            "last_timeout_sim_time_s": round(self._t_timeout, 6),
            "command_timeouts": s.timeouts, "commands_accepted": self.commands_accepted,
            "commands_rejected": sum(self.rejections.values()),
            "rejected_by_reason": ",".join(f"{k}:{v}" for k, v in sorted(self.rejections.items())),
            "sim_time_s": round(s.t, 6), "real_time_factor": self.params["real_time_factor"],
            "real_time_factor_measured": round(self.rtf_measured, 3), "overruns": self.overruns,
            "joint_states_jitter_p99_ms": round(self.joint_states_jitter_p99() * 1e3, 3),
            "effort_saturations": s.saturations, "joint_limit_steps": s.wall_hits,
            "stamp_s": "{}.{:09d}".format(*self._stamp(n)),   # header stamp of this step's messages
            "lockstep": self.lockstep, "lockstep_waiting_for": self.lockstep_waiting,
            "command_owner": self._owned.own.owner_node, "intruders": self._owned.own.intruders,
            "hold_reason": self._owned.own.hold_reason, "foreign_commands": self._owned.own.dropped,
            "commands_held": self.commands_held, "owner_releases": self._owned.own.releases,
        }
        # serialized directly (dmp_impedance.wire.cdr_writer): ~6x cheaper than rclpy's conversion
        self.pub_state.publish(diagnostic_status_cdr(
            (DiagnosticStatus.WARN if self.stopped else DiagnosticStatus.OK)[0], "robot",
            "stopped" if self.stopped else ("enabled" if enabled else "disabled"), "fake_baxter",
            [(k, str(v).lower() if isinstance(v, bool) else str(v)) for k, v in vals.items()]))

    def joint_states_jitter_p99(self) -> float:
        """p99 of |wall period - nominal period| of the last <= 1000 joint_states publications [s]."""
        if self._js_periods.count < 3:
            return math.nan
        nominal = self._pub_every * self.sim.dt / float(self.params["real_time_factor"])
        # np.percentile's value, read from the ends of the sorted periods (PeriodWindow): the
        # physics thread computes it for every /robot/state
        return self._js_periods.deviation_percentile(99.0, nominal)

    def _publish_enabled(self) -> None:
        self.pub_enabled.publish(Bool(data=bool(self.sim.enabled)))

    def _publish_task_info(self) -> None:
        st = DiagnosticStatus(name="task", hardware_id="fake_baxter")
        if self.task is None:
            st.message = "none"
        else:
            o = self.task.obj
            st.message = o.name
            vals = {"object": o.name, "source": o.source, "description": o.description,
                    "center_xy": ",".join(str(v) for v in o.block.center_xy),
                    "size_xy": ",".join(str(v) for v in o.block.size_xy),
                    "bottom_z": o.block.bottom_z, "top_z": o.block.top_z, "thickness": o.block.thickness,
                    **{f"material.{k}": v for k, v in vars(o.material).items()},
                    "state_fields": ",".join(STATE_FIELDS)}
            st.values = [KeyValue(key=k, value=str(v)) for k, v in vals.items()]
        self.pub_task_info.publish(st)

    def close(self) -> None:
        self._running = False
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._marker_wake.set()
        if self._marker_thread.is_alive():
            self._marker_thread.join(timeout=2.0)
        # nothing is published any more: every recorded stream complete in the recorder's history
        # before the publishers go (docs/LOCKSTEP.md, "Starting and ending")
        self.wait_for_acks()
        if self._gid_take is not None:
            self._gid_take.close()
        if self._poll_node is not None:
            self._poll_node.destroy_node()
        self.command_node.destroy_node()
        self.cpu_wakeup.close()


def physics_alive(node: FakeBaxter) -> bool:
    """Whether ``node``'s physics thread runs (a composed process ends when it died)."""
    return node._thread.is_alive()  # noqa: SLF001


def _spin(node: FakeBaxter) -> None:
    """Main node's executor in the main thread; physics (and the command taking) in its own.

    Real time: rclpy's EventsExecutor (C++ event queue). The SingleThreadedExecutor rebuilds its
    wait set of every entity in Python at each wake-up (~1 ms here for this node's ~40
    subscriptions, services, timers and their QoS events), at ~40 wake-ups/s (markers 30 Hz,
    ownership check 10 Hz): about 5 % of a core. Lockstep: the SingleThreadedExecutor as before."""
    sys.setswitchinterval(1e-3)   # the physics thread waits at most ~1 ms for the GIL
    executor: Any = (SingleThreadedExecutor(context=node.context) if node.lockstep
                     else EventsExecutor(context=node.context))
    executor.add_node(node)
    try:
        spin_until_stopped(node, executor)
    finally:
        executor.shutdown()


def main() -> None:
    sys.exit(run_node(FakeBaxter, spin=_spin, graceful=True))


if __name__ == "__main__":
    main()
