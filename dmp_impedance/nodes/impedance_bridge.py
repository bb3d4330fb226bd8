"""``impedance_bridge``: joint impedance law -> Baxter torque-mode or ros2_control effort commands.

At ``control_rate`` (default 1 kHz, as Baxter's torque examples) it computes, from the latest
joint states (``joint_states_topic``, default ``/robot/joint_states``) and setpoint,
``tau = K (q_d - q) + D (qd_d - qd)`` (see :mod:`dmp_impedance.robot.impedance`: stiffness
clamped to the mapping's ``[k_min, k_max]`` and rate-limited, ``D = 2 zeta sqrt(K M_jj)``, torque
clamped to the effort limits) and publishes it (:mod:`dmp_impedance.nodes.torque_output`), with
``output: baxter`` on ``/robot/limb/left/joint_command`` as a JointState with only ``effort``
filled (TORQUE mode), with ``output: ros2_control`` as a std_msgs/Float64MultiArray on
``/<controller_name>/commands`` in the order of ``controller_joints`` (a forward effort
controller). Gravity is not in the law: the robot must compensate it (Baxter does in torque mode).

Inputs: ``/dmp/setpoint`` (trajectory_msgs/JointTrajectory, first point's positions and
velocities) and, in ``mode: plan``, ``/dmp/stiffness`` (JointState, stiffness per joint in
``position``) paired by stamp; in ``mode: tele`` (tele-impedance) the live ``/stiffness/joint``
of ``stiffness_estimator`` replaces the plan's stiffness. Setpoints outside the joint limits are
clamped to them (counted); non-finite, wrongly sized or unknown-joint messages are rejected
with a throttled log line and counted.

Watchdogs (documented behaviour):
* until joint states, a setpoint and a stiffness have all arrived once: no command (the robot
  keeps its own position hold), state WAITING;
* setpoint (or stiffness) older than ``setpoint_timeout``: hold the position measured at that
  moment with zero velocity, stiffness ramping to the mapping's ``k_safe``;
* joint states older than ``state_timeout``: stop commanding; Baxter (and ``fake_baxter``) falls
  back to holding position after its own command timeout (0.2 s); a ros2_control forward
  controller has no timeout and would apply the last torque for good: it is sent one all-zero
  command first (also when the bridge stops), see docs/ROS_INTERFACE.md.

Status: ``/impedance_bridge/status`` (diagnostic_msgs/DiagnosticStatus, latched; on every change
of state and at ``status_rate``): ``message`` = state, WAITING (no setpoint / joint states yet),
TRACKING, HOLDING (setpoint or stiffness stale) or NO_STATE (joint states stale); values: state,
reason (the stale inputs), hold/no-state episode counters, commands sent, output, releases
(zero-effort commands of ``output: ros2_control``), control periods skipped, the control
loop's wake-up lateness and work time (p50 and p99 over its newest 4096 periods [ms]: time
from a period's deadline to its start, and from its start to the end of what it did: inputs,
law, command and a slice of the status or the graph read), rejected inputs
and, per input, its age [s], message count, gap count and longest gap [s]. Every receive gap
longer than ``gap_log_threshold`` is logged when the message that ends it arrives, with the
stamps of that message and of the one before it (see :mod:`dmp_impedance.inputs`: tells a
publisher that sent nothing from a late delivery).

Command ownership (docs/RELIABILITY.md#command-ownership, :mod:`dmp_impedance.ownership`): the
setpoint and the stiffness input each obey one owner (``setpoint_owner`` / ``stiffness_owner``,
default the first publisher seen), told apart by the DDS graph (``ownership_check_rate``) and
each message's publisher GID; a second publisher on either means HOLDING (measured position,
``k_safe``) with reason ``intruder <node> on <topic>`` until it leaves or ``~/release_owner``;
messages from a non-owner are never applied.

QoS: the inputs are subscribed best-effort, keep-last (sensor data: only the newest sample
matters, and a lost one must not hold back the next, as a reliable stream does until the
repair); the torque commands are published reliable, keep-last 1 (see docs/QOS.md).

Lockstep (``lockstep: true``, with ``fake_baxter`` in lockstep; :mod:`dmp_impedance.lockstep`):
no control thread; each joint state is a tick: once the ``lockstep_upstream`` peers (e.g. the
planner) have granted its instant and their announced setpoint and stiffness have arrived, the
command for that instant is computed (stamped with it) and published, then granted. Every time
in the law and the watchdogs is then sim time from message stamps, so a run is deterministic.
"""
from __future__ import annotations

import functools
import math
import struct
import sys
import threading
import time
from typing import Any, Callable, Iterator

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from dmp_impedance import topics
from dmp_impedance.robot.baxter import EFFORT_LIMIT, JOINT_NAMES, POSITION_LOWER, POSITION_UPPER, LeftArm
from dmp_impedance.robot.impedance import JointImpedanceLaw
from dmp_impedance.inputs import HOLDING, NO_STATE, TRACKING, WAITING, InputWatch, bridge_state
from dmp_impedance.nodes.lockstep_link import LockstepLink, LockstepNode, lockstep_executor
from dmp_impedance.nodes.owned_input import OwnedInput
from dmp_impedance.nodes.params import Param, ParameterError
from dmp_impedance.nodes.cpu_wakeup import CPU_WAKEUP_PARAM, node_cpu_wakeup
from dmp_impedance.nodes.periodic import PeriodicLoop
from dmp_impedance.nodes.qos import COMMAND_QOS, LATCHED_QOS, LOCKSTEP_QOS, SENSOR_QOS
from dmp_impedance.nodes.polled_inputs import PolledInputs
from dmp_impedance.nodes.runtime import run_node
from dmp_impedance.nodes.torque_output import (
    OUTPUTS, BaxterOutput, Ros2ControlOutput, TorqueOutput, controller_joints_problem, controller_topic,
    topic_problem)
from dmp_impedance.wire.cdr import JointStateReader, JointTrajectoryReader
from dmp_impedance.wire.cdr_writer import diagnostic_status_cdr
from dmp_impedance.robot.stiffness_map import load_mapping, mapping_for_joints
from rcl_interfaces.msg import ParameterType
from std_srvs.srv import Trigger

_STAMP = struct.Struct("<iI")   # header.stamp (sec, nanosec) right after the 4-byte CDR encapsulation
# the input checks run for every message (lockstep: several per step): ufunc reductions without
# ndarray.all()/np.any()'s Python-level wrappers (~1-3 us each here), bounds computed once
_all = np.logical_and.reduce
_any = np.logical_or.reduce
_STATE_LOWER = POSITION_LOWER - 1.0     # rad: a joint state beyond the limits by more is implausible
_STATE_UPPER = POSITION_UPPER + 1.0


class ImpedanceBridge(LockstepNode):
    NODE_NAME = "impedance_bridge"
    DESCRIPTION = __doc__ or ""
    PARAMS = (
        Param("control_rate", 1000.0, "torque command rate", min=10.0, max=5000.0, unit="Hz", read_only=True),
        Param("mode", "plan", "stiffness source: plan (/dmp/stiffness) or tele (/stiffness/joint)",
              choices=("plan", "tele"), safety=True),
        Param("damping_ratio", 0.7, "zeta in D = 2 zeta sqrt(K M_jj)", min=0.0, max=5.0, safety=True),
        Param("damping", [], "fixed per-joint damping (7 values) instead of damping_ratio; [] = ratio",
              type=ParameterType.PARAMETER_DOUBLE_ARRAY, min=0.0, max=1000.0, unit="N m s/rad",
              check=lambda v: None if len(v) in (0, 7) else "needs 0 or 7 values", safety=True),
        Param("setpoint_timeout", 0.1, "setpoint/stiffness age that triggers position hold", min=0.001,
              max=10.0, unit="s", safety=True),
        Param("state_timeout", 0.1, "joint-state age after which commanding stops", min=0.001, max=10.0,
              unit="s", safety=True),
        Param("max_extrapolation", 0.02, "setpoint advanced along qd_d by at most this", min=0.0, max=0.5,
              unit="s", safety=True),
        Param("effort_scale", 1.0, "torque limit as a fraction of Baxter's effort limits", min=0.01, max=1.0,
              safety=True),
        Param("mapping_file", "", "indicator -> stiffness mapping ('' = config/stiffness_mapping.yaml)",
              safety=True),
        Param("command_stamp", "now", "header.stamp of torque commands (output baxter): now (time of "
              "computation) or input (stamp of the newest stiffness input used: end-to-end latency tracing)",
              choices=("now", "input")),
        Param("output", "baxter", "torque command: baxter (JointState effort on /robot/limb/left/joint_command, "
              "TORQUE mode) or ros2_control (Float64MultiArray on /<controller_name>/commands for a forward "
              "effort controller)", choices=OUTPUTS, read_only=True),
        Param("controller_name", "effort_controller", "output ros2_control: the controller's name; commands go "
              "to /<controller_name>/commands (ns/name for a controller manager in namespace ns)", read_only=True),
        Param("controller_joints", list(JOINT_NAMES), "output ros2_control: the controller's joints parameter, "
              "in its order (data[i] = torque of joint i, mapped by name); each a joint the bridge controls",
              read_only=True),
        Param("joint_states_topic", topics.JOINT_STATES, "measured joint states (sensor_msgs/JointState with "
              "position and velocity, any joint order; ros2_control's joint_state_broadcaster: /joint_states)",
              read_only=True),
        Param("realtime_priority", 50, "1..99: the control thread runs SCHED_FIFO at this priority (as "
              "ros2_control_node's loop; needs CAP_SYS_NICE or an rtprio limit, else a warning and normal "
              "scheduling); 0 = normal scheduling", min=0, max=99, read_only=True),
        CPU_WAKEUP_PARAM,
        Param("status_rate", 10.0, "rate of /impedance_bridge/status (also sent on every state change)",
              min=0.1, max=100.0, unit="Hz", read_only=True),
        Param("gap_log_threshold", 0.05, "an input receive gap longer than this is logged and counted",
              min=0.001, max=10.0, unit="s"),
        Param("lockstep", False, "deterministic lockstep with fake_baxter (lockstep: true): one command per "
              "joint state, computed once the lockstep_upstream peers granted its instant; control_rate "
              "then is the physics rate", read_only=True),
        Param("setpoint_owner", "", "the node whose /dmp/setpoint is obeyed (name or /ns/name); '' = the first "
              "publisher seen (docs/RELIABILITY.md#command-ownership)", read_only=True),
        Param("stiffness_owner", "", "the node whose stiffness (/dmp/stiffness, mode tele: /stiffness/joint) is "
              "obeyed; '' = the first publisher seen", read_only=True),
        Param("ownership", True, "obey one commander per command input (setpoints, stiffness; docs/RELIABILITY.md"
              "#command-ownership); false: every publisher (for input-injection campaigns)", safety=True),
        Param("ownership_check_rate", 10.0, "rate of the DDS-graph check of the inputs' publishers", min=0.5,
              max=100.0, unit="Hz", read_only=True),
        Param("lockstep_upstream", [], "lockstep: peers whose setpoint/stiffness each tick waits for, e.g. "
              "[dmp_planner]", type=ParameterType.PARAMETER_STRING_ARRAY, read_only=True),
    )

    def check_parameters(self, params: dict[str, Any]) -> str | None:
        problem = topic_problem(params["joint_states_topic"])
        if problem:
            return f"parameter 'joint_states_topic' is not an absolute topic name: {problem}"
        if params["output"] != "ros2_control":
            return None
        topic = controller_topic(params["controller_name"])
        problem = topic_problem(topic)
        if problem:
            return f"parameter 'controller_name' gives no valid topic {topic}: {problem}"
        problem = controller_joints_problem(params["controller_joints"], JOINT_NAMES)
        if problem:
            return f"parameter 'controller_joints' {problem}"
        if params["lockstep"]:
            return "lockstep needs output baxter (fake_baxter in lockstep reads the Baxter joint command)"
        return None

    def __init__(self, *, polled: bool = False) -> None:
        """``polled``: lockstep only, in the composed loop (:mod:`dmp_impedance.nodes.lockstep_loop`):
        the joint states, setpoint, stiffness and the upstream grants are taken by fake_baxter's
        physics thread (:class:`~dmp_impedance.nodes.lockstep_link.LockstepInputs`), not dispatched
        by its executor; the same subscriptions and handlers."""
        super().__init__(polled=polled)
        self.cpu_wakeup = node_cpu_wakeup(self)
        self.names = list(JOINT_NAMES)
        try:
            self.mapping = mapping_for_joints(load_mapping(self.params["mapping_file"] or None), self.names)
        except (OSError, ValueError) as exc:
            raise ParameterError(str(exc)) from None
        self.arm = LeftArm()
        self.law = self._make_law()
        n = len(self.names)
        self.q = np.zeros(n)
        self.qd = np.zeros(n)
        self.t_state = -math.inf
        self._state_index: tuple[tuple[str, ...], list[int]] | None = None
        self.q_d = np.zeros(n)
        self.qd_d = np.zeros(n)
        self.t_sp_stamp = 0.0
        self.t_sp_rx = -math.inf
        self.k_cmd = self.mapping.k_safe.copy()
        self.t_k_rx = -math.inf
        self.k_stamp: tuple[int, int] | None = None   # (sec, nanosec) of the newest stiffness
        self.have_setpoint = False
        self.holding = False
        self.q_hold = np.zeros(n)
        self.zero = np.zeros(n)
        self.commands_sent = 0
        self.periods_skipped_commanding = 0   # periods skipped after the first command (real time)
        self.releases = 0             # release commands sent (output ros2_control: zero effort)
        self._commanding = False      # a torque was sent since the last release
        gap = self.params["gap_log_threshold"]
        js_topic = self.params["joint_states_topic"]
        self.watch = {key: InputWatch(topic, gap) for key, topic in (
            ("joint_states", js_topic), ("setpoint", topics.PLAN_SETPOINT),
            ("stiffness", topics.STIFFNESS_JOINT if self.params["mode"] == "tele" else topics.PLAN_STIFFNESS))}
        self.state, self.reason = WAITING, "joint_states,setpoint,stiffness"
        self.holds = 0                # hold episodes entered (setpoint/stiffness stale)
        self.no_state_episodes = 0    # episodes of stale joint states after the first setpoint
        self._pending_ns: int | None = None
        self._sp_newest_ns = self._k_newest_ns = self._cmd_out_ns = 0
        in_qos = LOCKSTEP_QOS if self.lockstep else SENSOR_QOS
        # joint states read in place (dmp_impedance.wire.cdr), no message object
        self._js_reader = JointStateReader()
        # real time: the setpoint and the stiffness read in place too (rclpy's deserialization
        # of the two cost ~0.25 ms of every 5th period at 200 Hz, measured: the commands of
        # those periods went out that much later)
        self._sp_reader = JointTrajectoryReader()
        self._k_reader = JointStateReader()
        # name section (dmp_impedance.wire.cdr) -> (index into the message's names, n names),
        # filled when a message with those names was accepted through rclpy's deserializer
        self._name_index: dict[bytes, tuple[np.ndarray, int]] = {}
        # Real time: the inputs are not handled by an executor. Their subscriptions live on a
        # hidden node that is never spun, and the control thread takes what has arrived at the
        # start of every period (PolledInputs): one thread owns the hot path, so no callback
        # holds the GIL when a period is due and no message costs an executor wake-up.
        # Lockstep: the EventsExecutor calls them (each joint state is a tick).
        self.input_node = None if self.lockstep else rclpy.create_node(
            "_impedance_bridge_input", context=self.context, start_parameter_services=False, enable_rosout=False)
        sub_node: Any = self if self.input_node is None else self.input_node
        js_sub = (self.lockstep_subscription(JointState, js_topic, self._on_state_raw, in_qos) if self.lockstep
                  else sub_node.create_subscription(JointState, js_topic, self._on_state_raw, in_qos, raw=True))
        # command ownership (dmp_impedance.ownership): one owner per input, from the DDS graph (at
        # ownership_check_rate) and the publisher GID of each message (GidTake's takes)
        self.owned: dict[str, OwnedInput] = {}
        subs: dict[str, Any] = {}
        for key, msg_type, topic, cb, raw_cb, owner in (
                ("setpoint", JointTrajectory, topics.PLAN_SETPOINT, self._on_setpoint, self._on_setpoint_raw,
                 "setpoint_owner"),
                ("plan_stiffness", JointState, topics.PLAN_STIFFNESS,
                 functools.partial(self._on_stiffness, "plan_stiffness"),
                 functools.partial(self._on_stiffness_raw, "plan_stiffness"), "stiffness_owner"),
                ("tele_stiffness", JointState, topics.STIFFNESS_JOINT,
                 functools.partial(self._on_stiffness, "tele_stiffness"),
                 functools.partial(self._on_stiffness_raw, "tele_stiffness"), "stiffness_owner")):
            if self.lockstep:
                # as CDR bytes, read in place as in real time (rclpy's conversion of the setpoint
                # and the stiffness cost ~15 us each per message here); rclpy 7.1.6's
                # EventsExecutor fails on callbacks that take the message info ("SystemError:
                # null argument to internal routine"): none there
                subs[key] = self.lockstep_subscription(msg_type, topic, _without_info(raw_cb), in_qos)
            else:   # (taken as bytes by PolledInputs; the callback is never called by an executor)
                subs[key] = sub_node.create_subscription(msg_type, topic, cb, in_qos)
            self.owned[key] = OwnedInput(self, topic, self.params[owner], subs[key],
                                         enabled=bool(self.params["ownership"]))
        stiffness_key = "tele_stiffness" if self.params["mode"] == "tele" else "plan_stiffness"
        self.inputs = None if self.lockstep else PolledInputs(
            raw=[(js_sub, self._on_state_raw)],
            owned_raw=[(subs["setpoint"], self._on_setpoint_raw),
                       (subs[stiffness_key], functools.partial(self._on_stiffness_raw, stiffness_key))])
        if self.lockstep:   # real time: the control thread refreshes ownership (see _control_loop)
            self.create_timer(1.0 / self.params["ownership_check_rate"], self._check_ownership)
        self.create_service(Trigger, "~/release_owner", self._srv_release_owner)
        self.output: TorqueOutput = (
            Ros2ControlOutput(self.names, self.params["controller_name"], self.params["controller_joints"])
            if self.params["output"] == "ros2_control" else BaxterOutput(self.names))
        self.pub = self.create_publisher(self.output.msg_type, self.output.topic,
                                         LOCKSTEP_QOS if self.lockstep else COMMAND_QOS)
        self.pub_status = self.create_publisher(DiagnosticStatus, topics.BRIDGE_STATUS, LATCHED_QOS)
        self._fqn = self.get_fully_qualified_name()   # the status's hardware_id
        self._status_lock = threading.Lock()     # the control thread and the service both publish it
        self.dt = 1.0 / self.params["control_rate"]
        self._periodic = PeriodicLoop(self.dt)   # wall-clock pacing of the control loop
        # The control loop runs in its own thread on absolute wall-clock deadlines: an rclpy
        # timer at 1 kHz fires irregularly (median 3 ms, gaps of tens of ms measured here),
        # and a torque held that long destabilises the damping term. The same thread takes the
        # inputs (PolledInputs) and, after each period's command, one slice of its chores: the
        # status (status_rate, and on every change) and the ownership graph read
        # (ownership_check_rate), each cut into steps of ~0.1 ms (see _control_loop). No
        # second Python thread: one would take the GIL from the control thread every switch
        # interval while it runs (measured: wake-up lateness p99 up). Lockstep: timers on sim time.
        self._status_every = max(1, round(self.params["control_rate"] / self.params["status_rate"]))
        self._ownership_every = max(1, round(self.params["control_rate"] / self.params["ownership_check_rate"]))
        self._ownership_phase = self._ownership_every // 2   # half-way between two status periods
        if self.lockstep:
            self.create_timer(1.0 / self.params["status_rate"], self._publish_status)
        # the state shared with the executor thread (status, ~/release_owner): re-entrant, as
        # the input handlers take it inside the control thread's period
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._control_loop, name="impedance_control", daemon=True)
        # real time: the chore in progress (a generator, one step per period) and those waiting
        self._chore: Iterator[None] | None = None
        self._want_status = False
        self._want_graph = False
        if self.lockstep:
            self.link = LockstepLink(self, [n for n in self.params["lockstep_upstream"] if n],
                                     on_grant=self._lockstep_try, sub_node=self.poll_node,
                                     inputs=self.lockstep_inputs)
        else:
            sys.setswitchinterval(1e-4)  # the control thread waits at most ~0.1 ms for the GIL (default 5 ms)
            self._thread.start()
        self.get_logger().info(
            f"mode {self.params['mode']}, commands on {self.output.topic}, "
            f"{'lockstep' if self.lockstep else f'{self.dt * 1e3:.3g} ms'} "
            f"control period, K in "
            f"[{self.mapping.k_min.min():.1f}, {self.mapping.k_max.max():.1f}] N m/rad")

    def make_executor(self) -> Any:
        """rclpy's EventsExecutor in both modes. In real time it serves only services and
        parameters (the control thread takes the inputs), and it waits in C++: the
        SingleThreadedExecutor rebuilt its wait set in Python at every wake-up (the shutdown
        check every 0.1 s included), holding the GIL when a control period fell due."""
        return lockstep_executor()

    def _make_law(self) -> JointImpedanceLaw:
        p = self.params
        return JointImpedanceLaw(
            self.mapping, EFFORT_LIMIT * p["effort_scale"], damping_ratio=p["damping_ratio"],
            damping=np.asarray(p["damping"]) if p["damping"] else None,
            inertia_diag=lambda q: np.diag(self.arm.mass_matrix(q)),
            max_extrapolation=p["max_extrapolation"])

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if "gap_log_threshold" in changed:
            for w in self.watch.values():
                w.gap_threshold_s = float(changed["gap_log_threshold"])
        # (the law's parameters are safety bounds, fixed at start: no law to rebuild here)

    # ------------------------------------------------------------------ lockstep
    def _upstream_received(self, _peer: str) -> int:
        """Stamp up to which both the setpoint and the stiffness stream have arrived [ns]."""
        return min(self._sp_newest_ns, self._k_newest_ns)

    def _lockstep_try(self) -> None:
        """Process the pending tick if the upstream peers granted it (see the module docstring)."""
        t = self._pending_ns
        if t is None:
            return
        if not self.link.book.ready(t, self._upstream_received):
            if self.state == WAITING:   # the status shows what is there (readiness checks)
                reason = self.reason
                self.state, self.reason = bridge_state(
                    t * 1e-9 - self.t_state, t * 1e-9 - self.t_sp_rx, t * 1e-9 - self.t_k_rx,
                    self.params["state_timeout"], self.params["setpoint_timeout"], self._intrusion())
                if self.reason != reason:   # (the status timer runs on sim time, which waits too)
                    self._publish_status()
            return
        self._pending_ns = None
        self._tick_ns = t
        with self._lock:
            payload, changed = self._on_timer()
        if payload is not None:   # the command stamped t is the grant until t (fake_baxter's one peer)
            self.pub.publish(payload)
            self.commands_sent += 1
            self._cmd_out_ns = t
        if changed:
            self._log_transition()
            self._publish_status()
        if payload is None:
            self.link.grant(t, self._cmd_out_ns)

    # ------------------------------------------------------------------ command ownership
    def _owned_inputs(self) -> tuple[OwnedInput, OwnedInput]:
        """The setpoint input and the stiffness input of the current mode."""
        return self.owned["setpoint"], self.owned["tele_stiffness" if self.params["mode"] == "tele"
                                                  else "plan_stiffness"]

    def _intrusion(self) -> str:
        """``intruder <node> on <topic>`` of the first owned input with an intruder, else ""."""
        for o in self._owned_inputs():
            if o.own.held:
                return o.own.hold_reason
        return ""

    def _check_ownership(self) -> None:
        """The ownership check (lockstep: its timer; real time: the graph chore): the inputs'
        publishers from the graph; a status on a change (real time: a status chore, in steps)."""
        changed = False
        # no bridge lock: Ownership is thread-safe itself (the service thread refreshes it too)
        for o in self._owned_inputs():
            changed = o.refresh() or changed
        if changed:
            for o in self._owned_inputs():
                if o.own.held:
                    self.get_logger().warning(f"{o.own.hold_reason} (owner {o.own.owner_node or 'none'}, "
                                              f"{o.own.intruders} intruders so far): its messages are ignored")
            if self.lockstep:
                self._publish_status()
            else:
                self._want_status = True

    def _from_owner(self, key: str, info: Any) -> bool:
        """Per message: whether it comes from the owner of input ``key`` (else dropped)."""
        return self.owned[key].accept(info)

    def _srv_release_owner(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        parts = []
        with self._lock:   # the control thread checks each message against the owner
            for key, o in self.owned.items():
                old = o.own.owner_node or "none"
                o.own.release()
                o.refresh()
                parts.append(f"{key}: {old} -> {o.own.owner_node or 'none (next first publisher)'}")
        resp.success = True
        resp.message = "owners released; " + "; ".join(parts)
        reason = self._intrusion()
        if reason:
            resp.message += f"; still holding: {reason}"
        self.get_logger().warning(f"release_owner: {resp.message}")
        self._publish_status()
        return resp

    # ------------------------------------------------------------------ inputs
    def _indices(self, names: Any, key: str) -> list[int] | None:
        try:
            return [list(names).index(n) for n in self.names]
        except ValueError:
            missing = [n for n in self.names if n not in names]
            self.reject(f"{key}_names", f"message lacks joints {missing}")
            return None

    def _on_state(self, msg: JointState, info: Any) -> None:
        names = tuple(msg.name)
        if self._state_index is None or self._state_index[0] != names:
            idx = self._indices(names, "joint_states")
            if idx is None:
                return
            self._state_index = (names, idx)
        idx = self._state_index[1]
        if len(msg.position) != len(names) or len(msg.velocity) != len(names):
            self.reject("joint_states", "position/velocity lengths differ from name length")
            return
        self._accept_state(np.asarray(msg.position)[idx], np.asarray(msg.velocity)[idx], msg.header.stamp.sec,
                           msg.header.stamp.nanosec, info)

    def _on_state_raw(self, raw: bytes, info: Any = None) -> None:
        """A joint state as CDR bytes (``info``: its message info, None in lockstep); a name
        list seen before is not parsed again."""
        view = self._js_reader.read(raw)
        known = None if view is None else self._name_index.get(view[0])
        if view is None or known is None or len(view[1]) != known[1] or len(view[2]) != known[1]:
            msg = self.deserialize_or_reject(raw, JointState, "joint_states", "joint state")
            if msg is None:
                return
            self._on_state(msg, info)
            if view is not None:
                self._known_names(view[0], msg.name)
            return
        sec, nanosec = _STAMP.unpack_from(raw, 4)
        self._accept_state(view[1][known[0]], view[2][known[0]], sec, nanosec, info)

    def _accept_state(self, q: np.ndarray, qd: np.ndarray, sec: int, nanosec: int, info: Any) -> None:
        """Validate and record one joint state (joint order of the bridge)."""
        if not (_all(np.isfinite(q)) and _all(np.isfinite(qd))):
            self.reject("joint_states", "non-finite joint state")
            return
        # huge finite states would overflow K e + D ed to inf - inf = NaN: implausible -> rejected
        if _any(q < _STATE_LOWER) or _any(q > _STATE_UPPER) or _any(np.abs(qd) > 100.0):
            self.reject("joint_states_range", "joint state > 1 rad beyond the joint limits or |qd| > 100 rad/s")
            return
        stamp = sec + 1e-9 * nanosec
        if self.lockstep:
            t_ns = sec * 1_000_000_000 + nanosec
            if t_ns <= max(self._tick_ns, self._pending_ns or -1):
                return  # not newer than the tick in hand
            if self._pending_ns is not None:
                self.reject("lockstep", "a joint state arrived before the previous tick was processed")
            self._pending_ns = t_ns
        now = stamp if self.lockstep else self._now()
        with self._lock:
            self.q[:] = q
            self.qd[:] = qd
            self.t_state = now
            gap = self.watch["joint_states"].received(now, stamp, *_info_times(info))
        self._log_gap(gap)
        if self.lockstep:
            self._lockstep_try()

    def _known_names(self, section: bytes, names: Any) -> None:
        """Remember the index of the bridge's joints in ``names`` for the name section."""
        if section not in self._name_index and all(n in names for n in self.names):
            if len(self._name_index) >= 16:
                self._name_index.clear()
            self._name_index[section] = (np.array([list(names).index(n) for n in self.names]), len(names))

    def _on_setpoint(self, msg: JointTrajectory, info: Any) -> None:
        if self._from_owner("setpoint", info):
            self._setpoint(msg, info)

    def _on_setpoint_raw(self, raw: bytes, info: Any) -> None:
        """A setpoint as CDR bytes with its message info (real time): read in place
        (:class:`~dmp_impedance.wire.cdr.JointTrajectoryReader`) once its joint names were
        seen, else through rclpy."""
        if not self._from_owner("setpoint", info):
            return
        view = self._sp_reader.read(raw)
        known = None if view is None or not view[3] else self._name_index.get(view[0])
        if view is None or known is None:
            msg = self.deserialize_or_reject(raw, JointTrajectory, "malformed", "setpoint")
            if msg is not None:
                self._setpoint(msg, info)
                if view is not None:
                    self._known_names(view[0], msg.joint_names)
            return
        sec, nanosec = _STAMP.unpack_from(raw, 4)
        self._accept_setpoint(known[0], known[1], view[1], view[2], sec, nanosec, info)

    def _setpoint(self, msg: JointTrajectory, info: Any) -> None:
        """A setpoint message (lockstep, and a real-time message not read in place)."""
        if not msg.points:
            self.reject("setpoint", "trajectory without points")
            return
        idx = self._indices(msg.joint_names, "setpoint")
        if idx is None:
            return
        pt = msg.points[0]
        self._accept_setpoint(np.array(idx), len(msg.joint_names), np.asarray(pt.positions),
                              np.asarray(pt.velocities), msg.header.stamp.sec, msg.header.stamp.nanosec, info)

    def _accept_setpoint(self, idx: np.ndarray, n: int, positions: np.ndarray, velocities: np.ndarray,
                         sec: int, nanosec: int, info: Any) -> None:
        """Validate and record the first point of a setpoint (``idx``: the bridge's joints among
        the ``n`` of the message)."""
        if len(positions) != n or len(velocities) not in (0, n):
            self.reject("setpoint_size", f"positions/velocities must have {n} values")
            return
        q = positions[idx]
        qd = velocities[idx] if len(velocities) else np.zeros(len(idx))
        if not (_all(np.isfinite(q)) and _all(np.isfinite(qd))):
            self.reject("setpoint", "non-finite setpoint")
            return
        if _any(q < POSITION_LOWER) or _any(q > POSITION_UPPER):
            self.reject("setpoint_limits", "setpoint outside the joint limits: clamped")
            np.clip(q, POSITION_LOWER, POSITION_UPPER, out=q)
        stamp = sec + 1e-9 * nanosec
        now = stamp if self.lockstep else self._now()
        with self._lock:
            self.q_d[:] = q
            self.qd_d[:] = qd
            self.t_sp_stamp = stamp
            self.t_sp_rx = now
            self.have_setpoint = True
            gap = self.watch["setpoint"].received(now, stamp, *_info_times(info))
        self._log_gap(gap)
        if self.lockstep:
            self._sp_newest_ns = sec * 1_000_000_000 + nanosec
            self._lockstep_try()

    def _stiffness(self, msg: JointState, key: str, info: Any) -> None:
        """A stiffness message (lockstep, and a real-time message not read in place)."""
        idx = self._indices(msg.name, key)
        if idx is not None:
            self._accept_stiffness(key, np.array(idx), len(msg.name), np.asarray(msg.position),
                                   msg.header.stamp.sec, msg.header.stamp.nanosec, info)

    def _stiffness_raw(self, raw: bytes, key: str, info: Any) -> None:
        """A stiffness as CDR bytes (real time): read in place once its joint names were seen."""
        view = self._k_reader.read(raw)
        known = None if view is None else self._name_index.get(view[0])
        if view is None or known is None:
            msg = self.deserialize_or_reject(raw, JointState, "malformed", "stiffness")
            if msg is not None:
                self._stiffness(msg, key, info)
                if view is not None:
                    self._known_names(view[0], msg.name)
            return
        sec, nanosec = _STAMP.unpack_from(raw, 4)
        self._accept_stiffness(key, known[0], known[1], view[1], sec, nanosec, info)

    def _accept_stiffness(self, key: str, idx: np.ndarray, n: int, values: np.ndarray, sec: int, nanosec: int,
                          info: Any) -> None:
        """Validate and record a stiffness (``idx``: the bridge's joints among the ``n`` names)."""
        if len(values) != n:
            self.reject(key, "stiffness values must match the names")
            return
        k = values[idx]
        if not _all(np.isfinite(k)):
            self.reject(key, "non-finite stiffness")
            return
        stamp = sec + 1e-9 * nanosec
        now = stamp if self.lockstep else self._now()
        with self._lock:
            self.k_cmd[:] = k  # clamped and rate-limited by the law
            self.t_k_rx = now
            self.k_stamp = (sec, nanosec)
            gap = self.watch["stiffness"].received(now, stamp, *_info_times(info))
        self._log_gap(gap)
        if self.lockstep:
            self._k_newest_ns = sec * 1_000_000_000 + nanosec
            self._lockstep_try()

    def _log_gap(self, gap: Any) -> None:
        if gap is not None:
            self.get_logger().warning(gap.describe())

    def _stiffness_in_mode(self, key: str, info: Any) -> bool:
        """Whether a stiffness on input ``key`` (plan_stiffness / tele_stiffness) is used: from
        its owner, and the input of the current mode."""
        return self._from_owner(key, info) and self.params["mode"] == key.split("_", 1)[0]

    def _on_stiffness(self, key: str, msg: JointState, info: Any) -> None:
        if self._stiffness_in_mode(key, info):
            self._stiffness(msg, key, info)

    def _on_stiffness_raw(self, key: str, raw: bytes, info: Any) -> None:
        if self._stiffness_in_mode(key, info):
            self._stiffness_raw(raw, key, info)

    # ------------------------------------------------------------------ control loop
    @property
    def periods_skipped(self) -> int:
        """Control periods the loop fell behind by (not run)."""
        return self._periodic.skipped

    def _control_loop(self) -> None:
        """Real time: one period per wake-up: take the inputs that arrived, compute and publish
        the command; after it, one step of a chore (:meth:`_next_chore_step`): the status
        (every ``_status_every`` periods and on a change of state) or the ownership graph read
        (every ``_ownership_every``, half-way between two status periods)."""
        loop = self._periodic
        # the inputs' delivery too: Fast DDS's receive threads just below the loop
        loop.enter(self.get_logger(), int(self.params["realtime_priority"]), "control thread", middleware=True)
        loop.anchor()
        inputs = self.inputs
        assert inputs is not None
        k = 0
        while not self._stop.is_set() and self.context.ok():
            try:
                with self._lock:
                    inputs.poll()
                    payload, changed = self._on_timer()
                # publish outside the lock: a publish that blocks in the middleware must never
                # keep the service thread from reading the status
                if payload is not None:
                    self.pub.publish(payload)
                    self.commands_sent += 1
                k += 1
                if changed:
                    self._log_transition()
                if changed or k % self._status_every == 0:
                    self._want_status = True
                if k % self._ownership_every == self._ownership_phase:
                    self._want_graph = True
                self._next_chore_step()
            except Exception as exc:  # noqa: BLE001 - never let the loop die silently: log, keep the watchdogs
                if not self.context.ok():
                    break  # shutting down (SIGINT/SIGTERM): the context is gone
                self._chore = None
                self.reject("control_loop", f"{type(exc).__name__}: {exc}")
            # behind: skip the control periods already past instead of running them back to
            # back (a burst of commands computed from the same state helps nobody); then
            # still hand the GIL to the other threads
            skipped = loop.skipped
            loop.wait()
            if self.commands_sent:   # skipped once commanding began (not while WAITING at start-up)
                self.periods_skipped_commanding += loop.skipped - skipped

    def _next_chore_step(self) -> None:
        """One step of the control thread's chores, after a period's command. The status and
        the graph read took a few 100 us each on this machine (more under load), so the period
        that ran one whole started the next one late; cut into steps, each period's work stays
        near its normal cost. The graph read goes first (it decides a hold); a status asked for
        while one is being built is built again after it (it must show the newest state)."""
        if self._chore is None:
            if self._want_graph:
                self._want_graph = False
                self._chore = self._graph_chore()
            elif self._want_status:
                self._want_status = False
                self._chore = self._status_chore()
            else:
                return
        try:
            next(self._chore)
        except StopIteration:
            self._chore = None

    def _graph_chore(self) -> Iterator[None]:
        """The ownership graph read as a chore (one step)."""
        self._check_ownership()
        yield

    def _status_chore(self) -> Iterator[None]:
        """The status as a chore: the two percentile sorts, the values, the encoding and
        publication, one step each."""
        late = self._periodic.lateness_percentiles((50.0, 99.0))
        yield
        work = self._periodic.work_percentiles((50.0, 99.0))
        yield
        level, message, values = self.status_values((late, work))
        yield
        self._send_status(level, message, values)

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
        if self.inputs is not None and self.input_node is not None and not self._thread.is_alive():
            self.inputs.close()
            self.input_node.destroy_node()
        self.close_lockstep_inputs()
        release = self._release() if self.context.ok() else None
        if release is not None:
            # a forward controller would apply the last torque for good: zero, delivered (reliable)
            self.pub.publish(release)
        self.wait_for_acks()   # the release and every command delivered (e.g. recorded) before the node goes
        rejected = ", ".join(f"{k}: {v}" for k, v in sorted(self.rejections.items())) or "none"
        # print, not the rclpy logger: the context is already shut down when close() runs
        (late50, late99), (work50, work99) = self._periodic.percentiles((50.0, 99.0))
        late = "" if self.lockstep else (
            f"; wake-up lateness p50 {_ms(late50)} ms, p99 {_ms(late99)} ms; "
            f"work per period p50 {_ms(work50)} ms, p99 {_ms(work99)} ms")
        print(f"[impedance_bridge] sent {self.commands_sent} torque commands; control periods skipped "
              f"{self.periods_skipped} ({self.periods_skipped_commanding} after the first command){late}; "
              f"rejected inputs: {rejected}", file=sys.stderr, flush=True)
        self.cpu_wakeup.close()

    def _on_timer(self) -> tuple[bytes | None, bool]:
        """One control period (called with the lock held): (torque command bytes to publish or
        None, whether the hold state changed)."""
        now = self._now()
        p = self.params
        prev = self.state
        self.state, self.reason = bridge_state(now - self.t_state, now - self.t_sp_rx, now - self.t_k_rx,
                                               p["state_timeout"], p["setpoint_timeout"], self._intrusion())
        changed = self.state != prev
        if self.state in (WAITING, NO_STATE):
            if changed and self.state == NO_STATE:
                self.no_state_episodes += 1
            return self._release(), changed
        if self.state == HOLDING:
            if not self.holding:
                self.holding = True
                self.holds += 1
                self.q_hold[:] = self.q
            tau = self.law.torque(self.q, self.qd, self.q_hold, self.zero, self.mapping.k_safe, self.dt)
        else:  # TRACKING: leave a hold only once BOTH streams are fresh
            self.holding = False
            tau = self.law.torque(self.q, self.qd, self.q_d, self.qd_d, self.k_cmd, self.dt,
                                  lead=now - self.t_sp_stamp)
        if tau is None or not np.isfinite(tau).all():
            self.reject("torque", "non-finite input to (or output of) the impedance law: not commanding")
            return self._release(), changed
        cmd = self.output                 # serialized message written in place (dmp_impedance.wire.templates)
        if cmd.stamped:
            if self.lockstep:
                cmd.set_stamp(*divmod(self._tick_ns, 1_000_000_000))
            elif p["command_stamp"] == "input" and self.k_stamp is not None and self.state == TRACKING:
                cmd.set_stamp(*self.k_stamp)
            else:
                cmd.set_stamp(*self.get_clock().now().seconds_nanoseconds())
        self._commanding = True
        return cmd.command(tau), changed

    def _release(self) -> bytes | None:
        """The output's release command once when commanding stops (output ros2_control: zero
        effort; baxter: None, its own command timeout holds position), else None."""
        release = self.output.release() if self._commanding else None
        if release is not None:
            self._commanding = False
            self.releases += 1
        return release

    def _log_transition(self) -> None:
        log = self.get_logger()
        if self.state == NO_STATE:
            log.warning("joint states stale: not commanding (robot holds position)" if self.output.release() is None
                        else "joint states stale: zero effort sent once, not commanding")
        elif self.state == HOLDING:
            log.warning(f"{self.reason}: holding position with safe stiffness" if self.reason.startswith("intruder")
                        else f"setpoint/stiffness stale: holding position with safe stiffness (stale: {self.reason})")
        elif self.state == TRACKING:
            log.info("inputs fresh: tracking the plan" + (" again" if self.holds or self.no_state_episodes else ""))

    def status_values(self, loop_percentiles: tuple[np.ndarray, np.ndarray] | None = None,
                      ) -> tuple[int, str, list[tuple[str, str]]]:
        """The current status as (level, message, key-value pairs): state, reason, counters,
        the loop's wake-up lateness and work time (``loop_percentiles``: p50 and p99 of each,
        as :meth:`PeriodicLoop.percentiles` gives them; None: computed now), input ages. The
        lock is held only to copy the numbers; they are formatted after."""
        now = self._now()
        (late50, late99), (work50, work99) = (self._periodic.percentiles((50.0, 99.0))
                                              if loop_percentiles is None else loop_percentiles)
        with self._lock:
            state, reason = self.state, self.reason
            counters = (self.holds, self.no_state_episodes, self.commands_sent, self.releases,
                        self.periods_skipped, self.periods_skipped_commanding, sum(self.rejections.values()))
            k, q_hold = self.law.K.copy(), self.q_hold.copy()
            sp, k_in = self._owned_inputs()
            owners = (sp.own.owner_node, k_in.own.owner_node, sp.own.intruders + k_in.own.intruders,
                      sum(o.own.dropped for o in self.owned.values()), sp.own.releases)
            watches = [(key, w.age(now), w.count, w.gaps, w.longest_gap_s, dict(w.gaps_by_cause))
                       for key, w in self.watch.items()]
        holds, no_state, sent, releases, skipped, skipped_cmd, rejected = counters
        vals: dict[str, Any] = {
            "state": state, "reason": reason, "mode": self.params["mode"], "holds": holds,
            "no_state_episodes": no_state, "commands_sent": sent,
            "output": self.params["output"], "releases": releases,
            "periods_skipped": skipped, "periods_skipped_commanding": skipped_cmd, "rejected": rejected,
            "period_lateness_p50_ms": _ms(late50), "period_lateness_p99_ms": _ms(late99),
            "period_work_p50_ms": _ms(work50), "period_work_p99_ms": _ms(work99),
            "hold_reason": reason if state == HOLDING else "",
            "k": ",".join(f"{v:.4g}" for v in k), "q_hold": ",".join(f"{v:.6f}" for v in q_hold),
            "owner": owners[0], "stiffness_owner": owners[1], "intruders": owners[2],
            "foreign_dropped": owners[3], "owner_releases": owners[4],
            "cpu_wakeup_latency_us": self.cpu_wakeup.microseconds if self.cpu_wakeup.held else "none",
        }
        for key, age, count, gaps, longest, causes in watches:
            vals[f"{key}.age_s"] = round(age, 4) if math.isfinite(age) else "inf"
            vals[f"{key}.count"] = count
            vals[f"{key}.gaps"] = gaps
            vals[f"{key}.longest_gap_s"] = round(longest, 4)
            vals[f"{key}.gap_causes"] = ",".join(f"{c}:{n}" for c, n in sorted(causes.items()))
        level = DiagnosticStatus.OK if state == TRACKING else DiagnosticStatus.WARN   # a 1-byte bytes
        return level[0], state, [(k, str(v)) for k, v in vals.items()]

    def _publish_status(self) -> None:
        """Publish the status, encoded by hand (:func:`~dmp_impedance.wire.cdr_writer.diagnostic_status_cdr`,
        byte-identical to rclpy's serialization of the message: test_cdr_writer): building ~35
        KeyValue objects for rclpy to convert cost about 0.5 ms (measured). Real time: the control
        thread's status chore builds it in steps (:meth:`_status_chore`); this whole one is the
        service's and lockstep's (status timer on sim time, every change of state)."""
        self._send_status(*self.status_values())

    def _send_status(self, level: int, message: str, values: list[tuple[str, str]]) -> None:
        """Encode and publish a status of :meth:`status_values`."""
        payload = diagnostic_status_cdr(level, "impedance_bridge", message, self._fqn, values)
        with self._status_lock:
            self.pub_status.publish(payload)


def _without_info(handler: Callable[[bytes, Any], None]) -> Callable[[bytes], None]:
    """A raw lockstep callback: ``handler`` with no message info (None)."""
    def call(raw: bytes) -> None:
        handler(raw, None)
    return call


def _info_times(info: Any) -> tuple[float, float, float]:
    """(source timestamp, DDS receive timestamp, now) [s, wall clock] of a message's info dict
    (NaN without one)."""
    if not info:
        return math.nan, math.nan, math.nan
    return info["source_timestamp"] * 1e-9, info["received_timestamp"] * 1e-9, time.time()


def _ms(seconds: float) -> str:
    """``seconds`` in ms with 3 decimals ("nan" when not known)."""
    return f"{seconds * 1e3:.3f}"


def main(argv: list[str] | None = None) -> None:
    sys.exit(run_node(ImpedanceBridge, argv))


if __name__ == "__main__":
    main()
