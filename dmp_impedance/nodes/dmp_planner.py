"""``dmp_planner``: learns the trajectory + stiffness DMP and streams the generalised plan.

Model source (one of): ``model_path`` (a model YAML written by ``dmp-impedance train`` or by
this node) or ``demo_bag`` (learned at start-up with :mod:`dmp_impedance.experiment.training`; saved to
``model_out`` when set).

Goal (parameters; from ``--params-file config/goals/*.yaml`` or at run time through the
parameter services): ``joint_goal`` (rad, 7 or empty = demonstrated), ``stiffness_goal``
(indicator or per-joint, empty = demonstrated), ``tau`` (s, 0 = demonstrated). Each change is
validated (length, finite, joint limits, stiffness bounds, tau >= 0); a rejected change keeps
the previous goal. During execution accepted changes are applied smoothly (filtered goal/tau).

Execution: ``~/start`` (std_srvs/Trigger) resets the DMP at the measured joint state and
streams, at ``setpoint_rate``, ``/dmp/setpoint`` (trajectory_msgs/JointTrajectory, one point:
q_d, qd_d, qdd_d) and ``/dmp/stiffness`` (JointState: per-joint stiffness in ``position``
[N m/rad], its rate in ``velocity``) with identical stamps, plus ``/dmp/stiffness_indicator``
and ``/dmp/progress``. Phase stopping: with the tracking error ``e = |q_d - q|_2`` from
``/robot/joint_states``, the DMP receives ``max(0, e - phase_stop_threshold)`` and slows the
shared phase by ``tau_eff = tau (1 + phase_stop_gain * that)``. After the phase has run out the
final setpoint keeps being streamed (status DONE) until ``~/stop``.

Lockstep (``lockstep: true``, with ``fake_baxter`` in lockstep; :mod:`dmp_impedance.lockstep`):
no timer; each joint state is a tick, the plan steps on the ``setpoint_rate`` grid of sim time
from the start instant, and after each tick the planner grants the simulation up to just before
its next one. Until it is started it grants nothing: the simulation waits at its first instant,
so the plan starts at a known sim time (start with ``~/start`` or ``autostart``).
"""
from __future__ import annotations

import math
import struct
import sys
from pathlib import Path
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterType
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dmp_impedance import topics
from dmp_impedance.robot.baxter_limits import POSITION_LOWER, POSITION_UPPER
from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
from dmp_impedance.experiment.goals import goal_problem
from dmp_impedance.lockstep import FOREVER_NS
from dmp_impedance.nodes.lockstep_link import LockstepLink, LockstepNode, lockstep_executor
from dmp_impedance.nodes.params import Param, ParameterError
from dmp_impedance.nodes.qos import LATCHED_QOS, LOCKSTEP_QOS, SENSOR_QOS, STREAM_QOS
from dmp_impedance.nodes.runtime import run_node
from dmp_impedance.robot.stiffness_map import load_mapping, mapping_for_joints
from dmp_impedance.wire.cdr import JointStateReader
from dmp_impedance.wire.templates import TrajectoryPointTemplate, joint_state_template

DOUBLES = ParameterType.PARAMETER_DOUBLE_ARRAY
_STAMP = struct.Struct("<iI")   # header.stamp (sec, nanosec) right after the 4-byte CDR encapsulation


def _path_check(value: str) -> str | None:
    if value and ("\x00" in value or len(value) > 4096):
        return "is not a valid path"
    return None


class DmpPlanner(LockstepNode):
    NODE_NAME = "dmp_planner"
    DESCRIPTION = __doc__ or ""
    PARAMS = (
        Param("model_path", "", "learned model YAML to load ('' = learn from demo_bag)", read_only=True,
              check=_path_check),
        Param("demo_bag", "", "demonstration bag to learn from at start-up", read_only=True, check=_path_check),
        Param("model_out", "", "where to save the model learned from demo_bag ('' = do not save)",
              read_only=True, check=_path_check),
        Param("stiffness_topic", topics.STIFFNESS_INDICATOR, "stiffness stream in demo_bag", read_only=True),
        Param("n_basis", 50, "basis functions per dimension when learning", min=2, max=1000, read_only=True),
        Param("mapping_file", "", "indicator -> stiffness mapping ('' = config/stiffness_mapping.yaml)",
              safety=True, check=_path_check),
        Param("goal_label", "", "free text naming the goal (reported in /dmp/status)"),
        Param("joint_goal", [], "joint goal, 7 values (left_s0..left_w2); [] = demonstrated", type=DOUBLES,
              unit="rad"),
        Param("stiffness_goal", [], "stiffness goal: 1 indicator value or one per joint; [] = demonstrated",
              type=DOUBLES),
        Param("tau", 0.0, "movement duration; 0 = demonstrated", min=0.0, max=3600.0, unit="s"),
        Param("setpoint_rate", 200.0, "setpoint stream rate", min=1.0, max=2000.0, unit="Hz", read_only=True),
        Param("phase_stop_threshold", 0.2, "tracking error below which the phase runs freely",
              min=0.0, max=10.0, unit="rad", safety=True),
        Param("phase_stop_gain", 10.0, "phase slow-down per rad of excess tracking error", min=0.0, max=1e4,
              unit="1/rad", safety=True),
        Param("state_timeout", 0.5, "joint states older than this block ~/start and phase stopping",
              min=0.01, max=60.0, unit="s", safety=True),
        Param("autostart", False, "start executing as soon as a joint state arrives", read_only=True),
        Param("lockstep", False, "deterministic lockstep with fake_baxter (lockstep: true): step on joint-state "
              "ticks, grant the simulation up to the next setpoint", read_only=True),
    )

    def __init__(self, *, polled: bool = False) -> None:
        """``polled``: lockstep only, in the composed loop (:mod:`dmp_impedance.nodes.lockstep_loop`):
        the joint states (ticks) are taken by fake_baxter's physics thread
        (:class:`~dmp_impedance.nodes.lockstep_link.LockstepInputs`), not dispatched by its executor."""
        super().__init__(polled=polled)
        self.skill = self._load_skill()
        reason = self._goal_problem(self.params)
        if reason:
            raise ParameterError(reason)
        try:
            self.mapping = mapping_for_joints(load_mapping(self.params["mapping_file"] or None),
                                              self.skill.joint_names)
        except (OSError, ValueError) as exc:  # one error line, exit code 2 (not a traceback)
            raise ParameterError(f"mapping_file: {exc}") from None
        self.indicator_model = self.skill.n_stiffness == 1
        n = self.skill.n_joints
        self.q_meas: np.ndarray | None = None
        self.q_meas_time = -math.inf
        self.running = False
        self.state = "IDLE"
        self._done_at = ""      # DONE: the stamp [s] of the first progress 1 (status done_stamp_s)
        self.tracking_error = 0.0
        self._names = list(self.skill.joint_names)
        self._next_ns = 0              # lockstep: the next instant of the setpoint grid
        self._out_ns = 0               # lockstep: stamp of the newest setpoint published
        out_qos = LOCKSTEP_QOS if self.lockstep else STREAM_QOS
        self.pub_setpoint = self.create_publisher(JointTrajectory, topics.PLAN_SETPOINT, out_qos)
        self.pub_stiffness = self.create_publisher(JointState, topics.PLAN_STIFFNESS, out_qos)
        self.pub_indicator = self.create_publisher(JointState, topics.PLAN_STIFFNESS_INDICATOR, out_qos)
        self.pub_progress = self.create_publisher(JointState, topics.PLAN_PROGRESS, out_qos)
        self.pub_status = self.create_publisher(DiagnosticStatus, topics.PLAN_STATUS, LATCHED_QOS)
        if self.lockstep:   # bytes: only the stamp is read at every tick, the positions at setpoint ticks
            self._js_raw: bytes | None = None
            self._js_reader = JointStateReader()
            self._js_index: dict[bytes, tuple[np.ndarray, int]] = {}   # name section -> (index, n names)
            self.lockstep_subscription(JointState, topics.JOINT_STATES, self._on_joint_states_raw, LOCKSTEP_QOS)
        else:
            self.create_subscription(JointState, topics.JOINT_STATES, self._on_joint_states, SENSOR_QOS)
        self.create_service(Trigger, "~/start", self._on_start)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self.period = 1.0 / self.params["setpoint_rate"]
        self.period_ns = int(round(1e9 / self.params["setpoint_rate"]))
        if self.lockstep:
            self.link = LockstepLink(self)
        else:
            self.timer = self.create_timer(self.period, self._on_timer)
        self._last_tick: float | None = None
        self._K_prev: np.ndarray | None = None
        # preallocated messages
        self._sp = JointTrajectory(joint_names=self._names, points=[JointTrajectoryPoint()])
        self._sp_q = np.zeros(0)     # the positions of the newest setpoint [rad] (none yet: empty)
        self._k = JointState(name=self._names)
        self._p = JointState(name=["stiffness_indicator"])
        self._prog = JointState(name=["phase", "progress", "tracking_error", "time"])
        if self.lockstep:   # the same messages as serialized templates (values written in place)
            self._sp_out = TrajectoryPointTemplate(self._names)
            self._k_out = joint_state_template(self._names, "", ("position", "velocity"))
            self._p_out = joint_state_template(self._p.name, "", ("position", "velocity"))
            self._prog_out = joint_state_template(self._prog.name, "", ("position",))
        self._publish_status()
        self.get_logger().info(
            f"skill: {n} joints + {self.skill.n_stiffness} stiffness, tau {self.skill.tau:.2f} s; "
            f"goal '{self.params['goal_label']}' stiffness {self.params['stiffness_goal'] or 'demonstrated'}")

    # ------------------------------------------------------------------ model
    def _load_skill(self) -> ImpedanceDMP:
        model, bag = self.params["model_path"], self.params["demo_bag"]
        if bool(model) == bool(bag):
            raise ParameterError("set exactly one of model_path or demo_bag")
        try:
            if model:
                return ImpedanceDMP.load(model)
            from dmp_impedance.experiment.training import demonstration_from_bag, train  # noqa: PLC0415 - only with demo_bag
            demo = demonstration_from_bag(bag, stiffness_topic=self.params["stiffness_topic"])
            skill = train(demo, n_basis=self.params["n_basis"])
            self.get_logger().info(f"learned from {bag}: {len(demo.t)} samples, {demo.t[-1]:.2f} s "
                                   f"(bag window {demo.trimmed[0]:.2f}..{demo.trimmed[1]:.2f} s)")
            if self.params["model_out"]:
                Path(self.params["model_out"]).parent.mkdir(parents=True, exist_ok=True)
                skill.save(self.params["model_out"])
                self.get_logger().info(f"saved model to {self.params['model_out']}")
            return skill
        except (ValueError, OSError) as exc:
            raise ParameterError(str(exc)) from None
        except Exception as exc:  # noqa: BLE001 - BagError and friends: one clear line
            raise ParameterError(f"{type(exc).__name__}: {exc}") from None

    def _goal_problem(self, params: dict[str, Any]) -> str | None:
        skill = getattr(self, "skill", None)
        if skill is None:
            return None
        return goal_problem(skill, params["joint_goal"], params["stiffness_goal"], params["tau"],
                            (POSITION_LOWER, POSITION_UPPER) if skill.n_joints == 7 else None)

    def check_parameters(self, params: dict[str, Any]) -> str | None:
        return self._goal_problem(params)

    def _goal_kwargs(self) -> dict[str, Any]:
        p = self.params
        return {"q_goal": np.asarray(p["joint_goal"]) if p["joint_goal"] else None,
                "k_goal": np.asarray(p["stiffness_goal"]) if p["stiffness_goal"] else None}

    def _tau(self) -> float:
        return self.params["tau"] if self.params["tau"] > 0 else float(self.skill.tau or 0.0)

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        self.skill.dmp.phase_stop_gain = float(self.params["phase_stop_gain"])
        if self.running and ({"joint_goal", "stiffness_goal"} & changed.keys()):
            g = self._goal_kwargs()
            self.skill.set_goal(g["q_goal"] if g["q_goal"] is not None else self.skill.q_goal,
                                g["k_goal"] if g["k_goal"] is not None else self.skill.k_goal)
        if self.running and "tau" in changed:
            self.skill.set_tau(self._tau())
        self.get_logger().info(f"goal updated: {changed}")
        self._publish_status()

    def make_executor(self) -> Any:
        """rclpy's EventsExecutor, in real time too: the planner's work is one timer at
        ``setpoint_rate`` and the joint states; the SingleThreadedExecutor spent more CPU on
        its wait sets than the plan and the publications (py-spy of a trial)."""
        return lockstep_executor()

    # ------------------------------------------------------------------ inputs
    def _on_joint_states(self, msg: JointState) -> None:
        try:
            idx = [msg.name.index(n) for n in self._names]
        except ValueError:
            return  # a partial state without our joints
        if len(msg.position) != len(msg.name):
            self.reject("joint_states", "position length differs from name length")
            return
        q = np.asarray(msg.position, dtype=float)[idx]
        if not np.isfinite(q).all():
            self.reject("joint_states", "non-finite joint positions")
            return
        self.q_meas = q
        self.q_meas_time = self._now()
        if self.params["autostart"] and self.state == "IDLE" and not self.lockstep:
            self._start()

    def _on_joint_states_raw(self, raw: bytes) -> None:
        """Lockstep: a joint state is a tick (its stamp); it is deserialized only when used."""
        if len(raw) < 12:
            self.reject("joint_states", "truncated joint state")
            return
        sec, nanosec = _STAMP.unpack_from(raw, 4)
        t_ns = sec * 1_000_000_000 + nanosec
        if t_ns <= self._tick_ns:
            return  # not newer than the tick in hand
        self._tick_ns = t_ns
        self._js_raw = raw
        if self.params["autostart"] and self.state == "IDLE":
            self._start()
        else:
            self._lockstep_tick()

    def _take_js(self) -> None:
        """Lockstep: the measured state from the newest tick's message (if not yet read), read in
        place (:class:`JointStateReader`) once its name list was validated by a full read."""
        if self._js_raw is None:
            return
        raw, self._js_raw = self._js_raw, None
        view = self._js_reader.read(raw)
        known = None if view is None else self._js_index.get(view[0])
        if view is None or known is None or len(view[1]) != known[1]:
            msg = self.deserialize_or_reject(raw, JointState, "joint_states", "joint state")
            if msg is None:
                return
            self._on_joint_states(msg)
            if view is not None and all(n in msg.name for n in self._names) and len(msg.position) == len(msg.name):
                self._js_index[view[0]] = (np.array([list(msg.name).index(n) for n in self._names]), len(msg.name))
            return
        q = view[1][known[0]]
        if not np.isfinite(q).all():
            self.reject("joint_states", "non-finite joint positions")
            return
        self.q_meas = q
        self.q_meas_time = self._now()

    def _lockstep_tick(self) -> None:
        """Lockstep: step the plan if the tick reached the setpoint grid, then grant up to the next."""
        if self.running:
            if self._tick_ns >= self._next_ns:
                self._take_js()
                self._out_ns = self._tick_ns
                self._next_ns += self.period_ns * max(1, (self._tick_ns - self._next_ns) // self.period_ns + 1)
                self._on_timer()    # grants as soon as the setpoint and the stiffness are out
            self.link.grant(self._next_ns - 1, self._out_ns)
        elif self.state != "IDLE":      # stopped or faulted: no longer part of the lockstep
            self.link.grant(FOREVER_NS, self._out_ns)

    def _state_fresh(self) -> bool:
        return self.q_meas is not None and self._now() - self.q_meas_time <= self.params["state_timeout"]

    # ------------------------------------------------------------------ services
    def _start(self) -> tuple[bool, str]:
        if self.lockstep:
            self._take_js()
        if not self._state_fresh():
            return False, "no fresh /robot/joint_states: cannot start from the measured state"
        g = self._goal_kwargs()
        self.skill.dmp.phase_stop_gain = float(self.params["phase_stop_gain"])
        self.skill.reset(q0=self.q_meas, q_goal=g["q_goal"], k_goal=g["k_goal"], tau=self._tau())
        self.running = True
        self.state = "RUNNING"
        self.t_start = self._now()
        self._last_tick = None
        self._K_prev = None
        self._publish_status()
        self.get_logger().info(f"started: goal '{self.params['goal_label']}', tau {self._tau():.2f} s")
        if self.lockstep:               # the first setpoint at the start instant
            self._next_ns = self._tick_ns
            self._lockstep_tick()
        return True, "started"

    def _on_start(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        resp.success, resp.message = self._start()
        return resp

    def _on_stop(self, _req: Trigger.Request, resp: Trigger.Response) -> Trigger.Response:
        was = self.state
        self.running = False
        self.state = "STOPPED" if was in ("RUNNING", "DONE") else self.state
        self._publish_status()
        if self.lockstep:
            self._lockstep_tick()
        resp.success, resp.message = True, f"stopped (was {was})"
        return resp

    # ------------------------------------------------------------------ streaming
    def _on_timer(self) -> None:
        if not self.running:
            return
        # lockstep: the tick's stamp as integers (no rclpy Time objects: ~10 us per tick here)
        now_msg = None if self.lockstep else self.get_clock().now()
        now_ns = self._tick_ns if now_msg is None else now_msg.nanoseconds
        now = now_ns * 1e-9
        dt = self.period if self._last_tick is None else now - self._last_tick
        if dt <= 0.0:
            return  # clock did not advance (sim time paused)
        dt = min(dt, 10.0 * self.period)  # a stalled executor must not jump the plan
        self._last_tick = now
        excess = 0.0
        if self._state_fresh() and self.q_meas is not None:
            sp_q = self._sp_q
            if len(sp_q):
                self.tracking_error = float(np.linalg.norm(sp_q - self.q_meas))
                excess = max(0.0, self.tracking_error - self.params["phase_stop_threshold"])
        out = self.skill.step(dt, excess)
        if not (np.isfinite(out.q).all() and np.isfinite(out.qd).all() and np.isfinite(out.k).all()):
            self.running = False
            self.state = "FAULT"
            self._publish_status("non-finite plan output; stopped streaming")
            return
        # per-joint stiffness through the shared mapping (indicator model) or clamped (per joint)
        K = self.mapping.skill_stiffness(out.k, indicator=self.indicator_model)
        kd = np.zeros_like(K) if self._K_prev is None else (K - self._K_prev) / dt
        self._K_prev = K
        sec, nanosec = divmod(now_ns, 1_000_000_000)   # the stamp (Time.to_msg()'s values)
        self._sp_q = out.q.copy()
        elapsed = now - self.t_start
        from_start = (int(elapsed), int((elapsed % 1.0) * 1e9))
        alpha = self.skill.dmp.alpha_s
        progress = min(1.0, -math.log(max(out.s, 1e-300)) / alpha)
        if self.lockstep:   # the same bytes from templates (a message object costs ~0.1-0.2 ms here)
            self._publish_lockstep(sec, nanosec, out, K, kd, from_start, progress, elapsed)
        else:   # (lockstep: no message objects, their conversion in rclpy costs ~10 us per array)
            assert now_msg is not None
            stamp = now_msg.to_msg()
            sp = self._sp
            sp.header.stamp = stamp
            pt = sp.points[0]
            pt.positions = out.q.tolist()
            pt.velocities = out.qd.tolist()
            pt.accelerations = out.qdd.tolist()
            pt.time_from_start = Duration(sec=from_start[0], nanosec=from_start[1])
            self.pub_setpoint.publish(sp)
            self._k.header.stamp = stamp
            self._k.position = [float(v) for v in K]
            self._k.velocity = [float(v) for v in kd]
            self.pub_stiffness.publish(self._k)
            if self.indicator_model:
                self._p.header.stamp = stamp
                self._p.position = [float(out.k[0])]
                self._p.velocity = [float(out.kd[0])]
                self.pub_indicator.publish(self._p)
            self._prog.header.stamp = stamp
            self._prog.position = [float(out.s), progress, self.tracking_error, elapsed]
            self.pub_progress.publish(self._prog)
        if progress >= 1.0 and self.state == "RUNNING":
            self.state = "DONE"
            self._done_at = f"{sec}.{nanosec:09d}"   # the stamp of the first progress 1
            self._publish_status()
            self.get_logger().info(f"plan finished after {elapsed:.2f} s; holding the final setpoint")

    def _publish_lockstep(self, sec: int, nanosec: int, out: Any, K: np.ndarray, kd: np.ndarray,
                          from_start: tuple[int, int], progress: float, elapsed: float) -> None:
        """Lockstep: setpoint and stiffness, the grant (the bridge may go on), then the indicator and
        the progress for monitors and recorders; every message the bytes of the object path."""
        sp = self._sp_out
        sp.set(sec, nanosec, out.q, out.qd, out.qdd, from_start)
        self.pub_setpoint.publish(sp.payload())
        k = self._k_out
        k.set_stamp(sec, nanosec)
        k.blocks[0][:] = K
        k.blocks[1][:] = kd
        self.pub_stiffness.publish(k.payload())
        self.link.grant(self._next_ns - 1, self._out_ns)
        if self.indicator_model:
            p = self._p_out
            p.set_stamp(sec, nanosec)
            p.blocks[0][0] = out.k[0]
            p.blocks[1][0] = out.kd[0]
            self.pub_indicator.publish(p.payload())
        g = self._prog_out
        g.set_stamp(sec, nanosec)
        g.blocks[0][:] = (out.s, progress, self.tracking_error, elapsed)
        self.pub_progress.publish(g.payload())

    def close(self) -> None:
        self.wait_for_acks()   # every setpoint, stiffness and progress delivered (e.g. recorded)
        self.close_lockstep_inputs()

    def _publish_status(self, message: str = "") -> None:
        levels = {"IDLE": DiagnosticStatus.OK, "RUNNING": DiagnosticStatus.OK, "DONE": DiagnosticStatus.OK,
                  "STOPPED": DiagnosticStatus.OK, "FAULT": DiagnosticStatus.ERROR}
        st = DiagnosticStatus(level=levels.get(self.state, DiagnosticStatus.WARN), name="dmp_planner",
                              message=message or self.state, hardware_id="dmp_planner")
        p = self.params
        st.values = [KeyValue(key="state", value=self.state),
                     KeyValue(key="goal_label", value=str(p["goal_label"])),
                     KeyValue(key="stiffness_goal", value=str(list(p["stiffness_goal"]))),
                     KeyValue(key="joint_goal", value=str(list(p["joint_goal"]))),
                     KeyValue(key="tau", value=f"{self._tau():.6g}")]
        if self.state == "DONE":   # sim (lockstep) or ROS time [s] at which the plan's phase ran out
            st.values.append(KeyValue(key="done_stamp_s", value=self._done_at))
        self.pub_status.publish(st)


def main(argv: list[str] | None = None) -> None:
    sys.exit(run_node(DmpPlanner, argv))


if __name__ == "__main__":
    main()
