"""The paper's experiment end to end over real ROS 2 processes (the main job's engine).

1. Demonstration: ``fake_baxter`` with the demonstration object, ``teleop_demonstrator`` driving
   it in position mode through the cut, ``emg_publisher`` streaming sEMG whose co-contraction
   follows the tutor's indicator profile, ``stiffness_estimator`` turning it into ``p``, and
   ``bag_recorder`` writing everything to ``bags/demonstration``.
2. Training from that bag (:mod:`dmp_impedance.training`): ``model.yaml``.
3. Generalisation + execution, one trial per goal file: ``fake_baxter`` with the new object,
   ``dmp_planner`` (model + goal file) -> ``impedance_bridge`` -> torque mode, each trial
   recorded to ``bags/trial_<goal>``.
4. Outcome from the trial bags: success, final depth, peak z force, duration.

Every node is its own process (:class:`dmp_impedance.supervisor.Supervisor`) on one isolated
ROS domain; this process joins the domain with a small rclpy node to call services and to
follow the trial.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from dmp_impedance import topics
from dmp_impedance.goals import Goal, load_goal_file
from dmp_impedance.resources import apply_dds_profile, config_path
from dmp_impedance.supervisor import Supervisor

DEMO_TOPICS = [topics.JOINT_STATES, topics.EMG_RAW, f"{topics.EMG_RAW}/info", topics.EMG_ENVELOPE,
               topics.STIFFNESS_INDICATOR, topics.STIFFNESS_JOINT, topics.STIFFNESS_DIAGNOSTICS,
               topics.TASK_STATE, topics.LEFT_JOINT_COMMAND, topics.LEFT_ENDPOINT_POSE,
               topics.LEFT_ENDPOINT_WRENCH]
TRIAL_TOPICS = [topics.JOINT_STATES, topics.TASK_STATE, topics.LEFT_JOINT_COMMAND, topics.LEFT_ENDPOINT_POSE,
                topics.LEFT_ENDPOINT_WRENCH, topics.PLAN_SETPOINT, topics.PLAN_STIFFNESS,
                topics.PLAN_STIFFNESS_INDICATOR, topics.PLAN_PROGRESS, topics.PLAN_STATUS]


#: lockstep: the ticks are the joint states (every step), so /clock (the ROS time of every other
#: node) need not be: every 10 ms spares each node 900 callbacks a second
FB_CLOCK = "clock_period:=0.01"


@dataclass
class ExperimentConfig:
    """What to run. Objects are names in ``config/objects/`` or YAML paths."""

    out: Path
    goal_files: list[Path]
    demo_object: str = "demo_object"
    trial_object: str = "hard_object"
    demo_duration: float = 9.0          # s, including t_rest before and after the motion
    demo_rest: float = 1.0              # s of rest before/after the motion (the envelope settles)
    settle: float = 1.5
    seed: int = 1
    domain_id: int | None = None
    #: deterministic lockstep simulation (dmp_impedance.lockstep); False: real time, as on Baxter
    lockstep: bool = True
    exe_dir: Path | None = None          # where the console scripts are (default: next to python)
    #: executable name -> command prefix, e.g. {"fake_baxter": ["ip", "netns", "exec", "robot"]}
    #: (distributed runs, see benchmarks/distributed_demo.sh); default from $DMP_IMPEDANCE_NODE_PREFIX
    node_prefix: dict[str, list[str]] = field(default_factory=lambda: node_prefix_from_env(os.environ))


@dataclass
class TrialResult:
    goal_file: str
    label: str
    goal_stiffness_indicator: float
    success: bool
    final_depth_m: float
    thickness_m: float
    peak_force_z_n: float
    duration_s: float
    bag: str
    series: dict[str, Any] = field(default_factory=dict, repr=False)
    #: the same plan in the offline 1 kHz simulation (dmp_impedance.cut_prediction)
    offline_success: bool | None = None
    offline_final_depth_m: float = math.nan


def node_prefix_from_env(environ: Any) -> dict[str, list[str]]:
    """Per-executable command prefixes from ``DMP_IMPEDANCE_NODE_PREFIX``.

    Format: ``"name[,name...]=prefix command[;name...=prefix]"``, e.g.
    ``"fake_baxter,impedance_bridge=ip netns exec robot"`` (the prefix is split like a shell
    would); unset or empty = no prefix (every node is started directly, as before).
    """
    import shlex

    out: dict[str, list[str]] = {}
    for group in environ.get("DMP_IMPEDANCE_NODE_PREFIX", "").split(";"):
        if not group.strip():
            continue
        names, sep, prefix = group.partition("=")
        if not sep:
            raise ValueError(f"DMP_IMPEDANCE_NODE_PREFIX: '{group}' is not 'names=prefix'")
        for name in names.split(","):
            if name.strip():
                out[name.strip()] = shlex.split(prefix)
    return out


def _cmd(cfg: ExperimentConfig, name: str) -> list[str]:
    """Start of the command line of executable ``name``: its prefix (if any) + its path."""
    return [*cfg.node_prefix.get(name, []), _exe(cfg, name)]


def _exe(cfg: ExperimentConfig, name: str) -> str:
    base = cfg.exe_dir or Path(sys.executable).parent
    path = Path(base) / name
    if not path.exists():
        found = shutil.which(name)
        if found is None:
            raise FileNotFoundError(f"executable {name} not found in {base} or on PATH")
        return found
    return str(path)


def ros_environment(domain_id: int | None) -> dict[str, str]:
    """The environment of every child: one isolated domain, discovery limited to this host."""
    env = dict(os.environ)
    if domain_id is None:
        domain_id = int(env.get("DMP_IMPEDANCE_DOMAIN_ID", 0)) or 100 + os.getpid() % 100
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    apply_dds_profile(env)   # the package's Fast DDS profile unless the user chose one
    return env


# =========================================================================== ROS side helper
class Observer:
    """This process's rclpy node on the experiment's domain."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import Image, JointState

        from dmp_impedance.nodes.qos import LATCHED_QOS, SENSOR_QOS

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.node = rclpy.create_node("dmp_impedance_demo", context=self.context)
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self.last: dict[str, Any] = {}
        self.counts: dict[str, int] = {}

        def keep(name: str) -> Callable[[Any], None]:
            def cb(msg: Any) -> None:
                self.last[name] = msg
                self.counts[name] = self.counts.get(name, 0) + 1
            return cb

        self.node.create_subscription(JointState, topics.TASK_STATE, keep("task"), SENSOR_QOS)
        self.node.create_subscription(DiagnosticStatus, topics.PLAN_STATUS, keep("plan_status"), LATCHED_QOS)
        self.node.create_subscription(JointState, topics.PLAN_PROGRESS, keep("progress"), SENSOR_QOS)
        self.node.create_subscription(JointState, topics.STIFFNESS_INDICATOR, keep("indicator"), SENSOR_QOS)
        self.node.create_subscription(Image, topics.EMG_RAW, keep("emg"), SENSOR_QOS)
        self.node.create_subscription(DiagnosticStatus, topics.BRIDGE_STATUS, keep("bridge"), LATCHED_QOS)
        self.node.create_subscription(DiagnosticStatus, topics.ROBOT_STATE, keep("robot"), LATCHED_QOS)

    def wait_recorded(self, t_s: float, sup: Supervisor, timeout: float = 60.0) -> None:
        """Lockstep: spin until the recorder has recorded the joint state of sim time ``t_s`` (the
        output stamp of its grants; subscribed only meanwhile: the bridge grants at 1 kHz)."""
        from sensor_msgs.msg import TimeReference

        from dmp_impedance.nodes.qos import LOCKSTEP_QOS

        recorded = [-1]

        def on_grant(msg: Any) -> None:
            if msg.source == "bag_recorder":
                recorded[0] = max(recorded[0], msg.time_ref.sec * 1_000_000_000 + msg.time_ref.nanosec)
        sub = self.node.create_subscription(TimeReference, topics.LOCKSTEP_GRANT, on_grant, LOCKSTEP_QOS)
        try:
            if not self.spin_until(lambda: recorded[0] >= round(t_s * 1e9) - 500, timeout, sup):
                raise RuntimeError(f"the recorder did not record up to sim time {t_s:.3f} s within "
                                   f"{timeout:.0f} s (recorded up to {recorded[0] * 1e-9:.3f} s)")
        finally:
            self.node.destroy_subscription(sub)

    def paused_at(self) -> float:
        """Lockstep: sim time [s] at which fake_baxter waits for a peer (NaN while it runs)."""
        vals = self.status_values("robot")
        if not vals.get("lockstep_waiting_for"):
            return math.nan
        return float(vals["stamp_s"])

    def reset(self) -> None:
        self.last.clear()
        self.counts.clear()

    def spin_until(self, cond: Callable[[], bool], timeout: float, sup: Supervisor,
                   tick: Callable[[], None] | None = None) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.05)
            if cond():
                return True
            sup.check()
            if tick is not None:
                tick()
        return False

    def trigger(self, service: str, timeout: float = 15.0) -> tuple[bool, str]:
        from std_srvs.srv import Trigger

        cli = self.node.create_client(Trigger, service)
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                return False, f"service {service} not available"
            fut = cli.call_async(Trigger.Request())
            self.ex.spin_until_future_complete(fut, timeout_sec=timeout)
            if not fut.done() or fut.result() is None:
                return False, f"{service} did not answer"
            return bool(fut.result().success), str(fut.result().message)
        finally:
            self.node.destroy_client(cli)

    # ---------------------------------------------------------------- readiness
    def status_values(self, name: str) -> dict[str, str]:
        """Key/values of the newest DiagnosticStatus kept under ``name`` (``{}`` before one)."""
        msg = self.last.get(name)
        return {kv.key: kv.value for kv in msg.values} if msg is not None else {}

    def recorder_missing(self, topic_list: Sequence[str], node: str = "bag_recorder") -> list[str]:
        """Those of ``topic_list`` that have a publisher but no subscription of ``node`` (ROS graph)."""
        out = []
        for t in topic_list:
            if self.node.count_publishers(t) and not any(
                    i.node_name == node for i in self.node.get_subscriptions_info_by_topic(t)):
                out.append(t)
        return out

    def wait_ready(self, what: str, cond: Callable[[], str], timeout: float, sup: Supervisor) -> None:
        """Spin until ``cond()`` returns ``""`` (ready); else raise one line naming what is missing."""
        missing = ["?"]

        def ok() -> bool:
            missing[0] = cond()
            return not missing[0]
        if not self.spin_until(ok, timeout, sup):
            raise RuntimeError(f"{what} not ready after {timeout:.0f} s: {missing[0]}")

    def sim_time(self) -> float:
        """Stamp of the newest task state [s] (sim time; NaN before one)."""
        msg = self.last.get("task")
        return math.nan if msg is None else msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec

    def task_value(self, key: str) -> float:
        msg = self.last.get("task")
        if msg is None or key not in msg.name:
            return math.nan
        return float(msg.position[list(msg.name).index(key)])

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


# =========================================================================== bag analysis
def _series(bag: Path, topic: str, names: Sequence[str] | None = None
            ) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(stamps [s], names, values (M, n)) of a JointState named-vector topic in a bag; the
    columns are ``names`` (default: those of the first message), looked up by name."""
    from rosbags.typesys import Stores, get_typestore

    from dmp_impedance.bags.reader import read_messages

    ts = get_typestore(Stores.ROS2_JAZZY)
    t, rows = [], []
    names = list(names) if names else []
    for _, type_name, _, data in read_messages(bag, [topic]):
        m: Any = ts.deserialize_cdr(data, type_name)
        msg_names = list(m.name)
        if not names:
            names = msg_names
        if len(m.position) != len(msg_names) or not set(names) <= set(msg_names):
            continue
        t.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)
        rows.append(np.asarray(m.position, dtype=float)[[msg_names.index(n) for n in names]])
    if not rows:
        return np.zeros(0), names, np.zeros((0, len(names)))
    return np.asarray(t), names, np.vstack(rows)


def analyse_trial(bag: Path, goal: Goal, goal_file: Path, t_start: float,
                  settle: float | None = None) -> TrialResult:
    """Outcome of one trial bag; t = 0 at the plan's first setpoint. With ``settle``, the trial
    ends ``settle`` s (sim time) after the plan's phase ran out (the first /dmp/progress of 1),
    whatever was recorded after that (the recording stops at a wall-clock moment)."""
    tt, names, task = _series(bag, topics.TASK_STATE)
    if len(tt) == 0:
        raise RuntimeError(f"trial bag {bag} holds no {topics.TASK_STATE} messages")
    col = {n: i for i, n in enumerate(names)}
    tp, _, p = _series(bag, topics.PLAN_STIFFNESS_INDICATOR)
    t0 = tp[0] if len(tp) else t_start
    if settle is not None:
        tg, _, prog = _series(bag, topics.PLAN_PROGRESS, ["progress"])
        done = tg[prog[:, 0] >= 1.0] if len(tg) else tg
        if len(done):
            end = done[0] + settle + 1e-6
            tt, task = tt[tt <= end], task[tt <= end]
            tp, p = tp[tp <= end], p[tp <= end]
    success = bool(task[-1, col["success"]] > 0.5)
    keep = tt - t0 >= -1.0          # 1 s before the plan starts, for the figures
    tt, task = tt[keep], task[keep]
    force = task[:, col["force_z"]]
    series = {
        "t_task": (tt - t0).tolist(), "tip_z": task[:, col["tip_z"]].tolist(), "force_z": force.tolist(),
        "depth": task[:, col["depth"]].tolist(), "t_plan": (tp - t0).tolist(),
        "indicator": p[:, 0].tolist() if len(tp) else [],
    }
    return TrialResult(
        goal_file=goal_file.name, label=goal.label,
        goal_stiffness_indicator=float(goal.stiffness_goal[0]) if goal.stiffness_goal else math.nan,
        success=success, final_depth_m=float(task[-1, col["depth"]]),
        thickness_m=float(task[-1, col["thickness"]]),
        peak_force_z_n=float(np.max(np.abs(force))) if len(force) else 0.0,
        duration_s=float(tt[-1] - t0), bag=str(bag.name), series=series)


# =========================================================================== the run
class Experiment:
    def __init__(self, cfg: ExperimentConfig, report: Callable[[str], None] = print,
                 progress: Callable[[str, float, float], None] | None = None) -> None:
        self.cfg = cfg
        self.report = report
        self.progress = progress or (lambda _phase, _done, _total: None)
        self.env = ros_environment(cfg.domain_id)
        self.domain = int(self.env["ROS_DOMAIN_ID"])
        self.out = cfg.out
        self.bags = self.out / "bags"
        self.logs = self.out / "logs"
        self.sup: Supervisor | None = None
        self.obs: Observer | None = None
        self.tutor_terminal = 0.65

    # ------------------------------------------------------------------ helpers
    def _object_path(self, name: str) -> str:
        p = Path(name)
        if p.suffix in (".yaml", ".yml"):
            if not p.is_file():
                raise FileNotFoundError(f"object file not found: {p}")
            return str(p.resolve())
        path = config_path("objects", f"{name}.yaml")
        if not path.is_file():
            raise FileNotFoundError(f"unknown object '{name}' (no {path})")
        return str(path)

    def _fresh_bag(self, name: str) -> Path:
        path = self.bags / name
        if path.exists():
            shutil.rmtree(path)
        return path

    def _recorder(self, sup: Supervisor, bag: Path, topic_list: Sequence[str], name: str) -> None:
        lock = ["-p", f"lockstep_tick_topic:={topics.JOINT_STATES}"] if self.cfg.lockstep else []
        sup.start(name, [*_cmd(self.cfg, "bag_recorder"), "--ros-args", "-p", f"output:={bag}",
                         "-p", f"topics:={list(topic_list)}", "-p", "discovery_period:=0.2", *lock])

    # ------------------------------------------------------------------ phases
    def demonstrate(self, sup: Supervisor, obs: Observer) -> Path:
        from dmp_impedance.robot.baxter import LeftArm
        from dmp_impedance.demonstration import CutDemonstration

        cfg = self.cfg
        demo = CutDemonstration(duration=cfg.demo_duration, t_rest=cfg.demo_rest)
        self.tutor_terminal = demo.p_goal
        q_start = demo.joint_trajectory(np.array([0.0]), LeftArm())[0]
        # the tutor's co-contraction: the sEMG activation follows the indicator profile
        profile = self.out / "activation_profile.csv"
        t = np.linspace(0.0, demo.duration + 3.0, 400)
        np.savetxt(profile, np.column_stack([t, demo.indicator(t)]), delimiter=",", header="t,level",
                   comments="", fmt="%.6f")
        bag = self._fresh_bag("demonstration")
        self._recorder(sup, bag, DEMO_TOPICS, "demo_bag_recorder")
        lock = self._lockstep_args
        # lockstep: the tutor is the robot's one commander; the sEMG stream is paced by the
        # simulation (the tutor waits for it, the estimator processes every chunk of it)
        sup.start("demo_fake_baxter", [*_cmd(cfg, "fake_baxter"), "--ros-args",
                                       "-p", f"task_object:={self._object_path(cfg.demo_object)}",
                                       "-p", f"initial_positions:={q_start.tolist()}",
                                       *lock(FB_CLOCK, "lockstep_peers:=[teleop_demonstrator]",
                                             "lockstep_observers:=[stiffness_estimator,bag_recorder]")])
        sup.start("demo_stiffness_estimator", [*_cmd(cfg, "stiffness_estimator"), "--ros-args", *lock()])
        teleop = sup.start("demo_teleop", [*_cmd(cfg, "teleop_demonstrator"), "--ros-args",
                                           "-p", f"duration:={demo.duration}", "-p", f"t_rest:={demo.t_rest}",
                                           *lock()],
                           expect_exit=True)
        obs.reset()
        # fake_baxter is up (its latched state; no 1 kHz joint-state stream to this process: on
        # two cores every subscriber of it costs the control loop)
        if not obs.spin_until(lambda: "robot" in obs.last, 60.0, sup):
            raise RuntimeError("fake_baxter does not come up (no /robot/state)")
        # the recorder subscribed to every demonstration topic published so far (the sEMG topics
        # appear with emg_publisher, which itself waits for its subscribers, the recorder included)
        obs.wait_ready("demonstration recorder", lambda: ", ".join(
            f"not subscribed to {t}" for t in obs.recorder_missing(DEMO_TOPICS)), 60.0, sup)
        # the stream (and with it the teleoperated motion) starts once the estimator, the
        # teleoperation stand-in, the recorder and this observer all subscribe: one time origin
        sup.start("demo_emg_publisher", [*_cmd(cfg, "emg_publisher"), "--ros-args",
                                         "-p", f"profile_file:={profile}", "-p", "profile_loop:=false",
                                         "-p", f"seed:={cfg.seed}", "-p", "wait_for_subscribers:=4", *lock()])
        total = demo.duration + 1.0
        t0 = math.nan

        def tick() -> None:
            nonlocal t0
            if math.isnan(t0):
                t0 = obs.sim_time()
            self.progress("demonstration", min(max(obs.sim_time() - t0, 0.0), total) if t0 == t0 else 0.0, total)
        done = obs.spin_until(lambda: teleop.proc.poll() is not None, total * 10 + 60.0, sup, tick=tick)
        if not done or teleop.proc.returncode != 0:
            raise RuntimeError(f"the demonstration did not finish:\n{teleop.tail()}")
        if cfg.lockstep:   # the simulation waits for the tutor, who left: wait until all is recorded
            if not obs.spin_until(lambda: obs.paused_at() == obs.paused_at(), 30.0, sup):
                raise RuntimeError("fake_baxter did not stop after the demonstration (lockstep)")
            obs.wait_recorded(obs.paused_at(), sup)
        obs.spin_until(lambda: False, 0.5, sup)
        depth, ok = obs.task_value("depth"), obs.task_value("success")
        self.report(f"demonstration recorded: cut depth {1e3 * depth:.1f} mm on {cfg.demo_object} "
                    f"({'cut through' if ok > 0.5 else 'not cut through'}), final indicator "
                    f"{self._last_indicator(obs):.3f}")
        sup.stop_all()
        return bag

    @staticmethod
    def _last_indicator(obs: Observer) -> float:
        m = obs.last.get("indicator")
        return float(m.position[0]) if m is not None and len(m.position) else math.nan

    def train(self, bag: Path) -> Path:
        from dmp_impedance.training import demonstration_from_bag, train

        demo = demonstration_from_bag(bag)
        skill = train(demo)
        model = self.out / "model.yaml"
        skill.save(model)
        terminal = float(demo.k[-1, 0])
        self.report(f"trained from {bag.name}: {len(demo.t)} samples, {demo.t[-1]:.2f} s after trimming, "
                    f"terminal indicator {terminal:.3f}; model -> {model.name}")
        if abs(terminal - self.tutor_terminal) > 0.1:
            self.report(f"WARNING: the demonstrated terminal indicator {terminal:.2f} is far from the "
                        f"tutor's {self.tutor_terminal:.2f} (sEMG stream or estimator starved? see "
                        f"logs/demo_*.log); the trials generalise from what was recorded")
        return model

    def trial(self, sup: Supervisor, obs: Observer, model: Path, goal_file: Path) -> TrialResult:
        import yaml

        cfg = self.cfg
        goal = load_goal_file(goal_file)
        q0 = yaml.safe_load(model.read_text())["demo_start"]["q"]
        bag = self._fresh_bag(f"trial_{goal_file.stem}")
        tag = goal_file.stem
        self._recorder(sup, bag, TRIAL_TOPICS, f"{tag}_bag_recorder")
        lock = self._lockstep_args
        sup.start(f"{tag}_fake_baxter", [*_cmd(cfg, "fake_baxter"), "--ros-args",
                                        "-p", f"task_object:={self._object_path(cfg.trial_object)}",
                                        "-p", f"initial_positions:={q0}",
                                        *lock(FB_CLOCK, "lockstep_peers:=[impedance_bridge]",
                                              "lockstep_observers:=[bag_recorder]")])
        sup.start(f"{tag}_impedance_bridge", [*_cmd(cfg, "impedance_bridge"), "--ros-args",
                                             *lock("lockstep_upstream:=[dmp_planner]")])
        sup.start(f"{tag}_dmp_planner", [*_cmd(cfg, "dmp_planner"), "--ros-args", "-p", f"model_path:={model}",
                                        *lock(), "--params-file", str(goal_file)])
        obs.reset()
        # the robot's and the planner's latched status (in lockstep the simulation waits at its
        # first instant until the plan starts: there is no stream of joint states to count yet)
        ready = obs.spin_until(lambda: "robot" in obs.last and "plan_status" in obs.last, 60.0, sup)
        if not ready:
            raise RuntimeError("trial nodes did not come up (no robot state or planner status)")
        # every participant live before the plan starts: the bridge has joint states (its status),
        # the robot is enabled in position mode, the planner idle, the recorder subscribed to all
        obs.wait_ready(f"trial {tag}", lambda: self._trial_missing(obs, "WAITING"), 60.0, sup)
        deadline = time.monotonic() + 15.0
        while True:  # the planner may not have matched /robot/joint_states yet: retry
            ok, msg = obs.trigger("/dmp_planner/start")
            if ok or time.monotonic() > deadline or "joint_states" not in msg:
                break
            obs.spin_until(lambda: False, 0.3, sup)
        if not ok:
            raise RuntimeError(f"dmp_planner refused to start: {msg}")
        # the bridge has fresh setpoints and stiffness and commands the robot in torque mode
        obs.wait_ready(f"trial {tag} execution", lambda: self._trial_missing(obs, "TRACKING"), 30.0, sup)
        tau = goal.tau if goal.tau > 0 else float(yaml.safe_load(model.read_text())["tau"])
        total = tau + cfg.settle
        t0 = obs.sim_time()

        def finished() -> bool:
            st = obs.last.get("plan_status")
            return st is not None and st.message == "DONE"

        def tick() -> None:
            self.progress(goal.label or goal_file.stem, min(max(obs.sim_time() - t0, 0.0), total), total)
        # sim time, not wall time: in lockstep the simulation runs as fast as the processes can
        if not obs.spin_until(finished, tau * 10 + 60.0, sup, tick=tick):
            raise RuntimeError(f"trial {tag}: the plan did not finish (planner {obs.last.get('plan_status')})")
        t_done = obs.sim_time()
        obs.spin_until(lambda: obs.sim_time() >= t_done + cfg.settle, cfg.settle * 10 + 30.0, sup, tick=tick)
        if cfg.lockstep:   # the analysis window (settle s after the plan's end) is in the bag
            obs.wait_recorded(t_done + cfg.settle, sup)
        sup.stop_all()
        result = analyse_trial(bag, goal, goal_file, t_start=0.0, settle=cfg.settle)
        z = np.asarray(result.series["tip_z"])
        if len(z) == 0 or np.ptp(z) < 0.01:
            raise RuntimeError(f"trial {goal_file.name}: the arm did not move (knife height range "
                               f"{np.ptp(z) if len(z) else 0:.4f} m); see the {tag}_* logs")
        self.report(f"trial {goal.label}: {'CUT THROUGH' if result.success else 'stalled'} at "
                    f"{1e3 * result.final_depth_m:.1f} / {1e3 * result.thickness_m:.0f} mm, "
                    f"peak |Fz| {result.peak_force_z_n:.2f} N")
        return result

    def offline_check(self, model: Path, results: Sequence[TrialResult]) -> None:
        """Run each trial's plan in the offline simulation and record its outcome beside the ROS one."""
        from dmp_impedance.cut_prediction import simulate_impedance_cut
        from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
        from dmp_impedance.robot.stiffness_map import load_mapping
        from dmp_impedance.robot.task import CuttingObject

        skill = ImpedanceDMP.load(model)
        mapping = load_mapping()
        obj = CuttingObject.load(self._object_path(self.cfg.trial_object))
        for r, f in zip(results, self.cfg.goal_files):
            kwargs = load_goal_file(f).rollout_kwargs()
            tau = float(kwargs["tau"] or skill.dmp.tau or 0.0)
            # as long as the ROS trial was recorded: past tau the planner keeps stepping the DMP
            # toward its goal (DONE), and so does this plan
            plan = skill.rollout(dt=0.001, duration=max(r.duration_s, tau), **kwargs)
            K = mapping.stiffness(plan.k[:, 0]) if skill.n_stiffness == 1 else mapping.clamp(plan.k)
            dyn = simulate_impedance_cut(obj, k_profile=K, trajectory=(plan.t, plan.q), mapping=mapping,
                                         hold=0.0)
            r.offline_success, r.offline_final_depth_m = bool(dyn["success"]), float(dyn["depth"])
            self.report(f"offline prediction {r.label}: {'cut through' if r.offline_success else 'stalled'} at "
                        f"{1e3 * r.offline_final_depth_m:.1f} mm (ROS {1e3 * r.final_depth_m:.1f} mm, "
                        f"difference {1e3 * abs(r.offline_final_depth_m - r.final_depth_m):.2f} mm)")

    def _lockstep_args(self, *params: str) -> list[str]:
        """``-p`` arguments that put a node in lockstep (with ``params``), or [] in real time."""
        if not self.cfg.lockstep:
            return []
        out = ["-p", "lockstep:=true", "-p", "use_sim_time:=true"]   # every node on /clock
        for p in params:
            out += ["-p", p]
        return out

    @staticmethod
    def _trial_missing(obs: Observer, bridge_state: str) -> str:
        """What keeps a trial from being ready ('' = ready): before the start (``WAITING``) the
        bridge must have joint states, the robot be enabled in position mode, the planner idle;
        after it (``TRACKING``) the bridge must track fresh setpoints and stiffness with the robot
        in torque mode; always the recorder subscribed to every published trial topic."""
        bridge, robot = obs.status_values("bridge"), obs.status_values("robot")
        plan = obs.last.get("plan_status")
        missing = []
        if bridge_state == "WAITING":
            if not bridge or "joint_states" in bridge.get("reason", "joint_states"):
                missing.append(f"bridge without joint states ({bridge.get('state', 'no status')})")
            if robot.get("enabled") != "true" or robot.get("mode") != "position":
                missing.append(f"robot not enabled in position mode ({robot.get('mode', 'no state')})")
            if plan is None or plan.message != "IDLE":
                missing.append(f"planner not IDLE ({plan.message if plan else 'no status'})")
        else:
            if bridge.get("state") != "TRACKING":
                missing.append(f"bridge {bridge.get('state', 'no status')} ({bridge.get('reason', '')})")
            if robot.get("mode") != "torque":
                missing.append(f"robot in {robot.get('mode', 'no state')} mode, not torque")
        missing += [f"recorder not subscribed to {t}" for t in obs.recorder_missing(TRIAL_TOPICS)]
        return "; ".join(missing)

    # ------------------------------------------------------------------ all of it
    def run(self) -> dict[str, Any]:
        from dmp_impedance.plots import Trace, plot_fig5

        cfg = self.cfg
        for d in (self.out, self.out / "params", self.bags, self.logs):
            d.mkdir(parents=True, exist_ok=True)
        for f in cfg.goal_files:
            shutil.copy2(f, self.out / "params" / f.name)
        for name in (cfg.demo_object, cfg.trial_object):
            shutil.copy2(self._object_path(name), self.out / "params" / Path(self._object_path(name)).name)
        shutil.copy2(config_path("stiffness_mapping.yaml"), self.out / "params" / "stiffness_mapping.yaml")
        t_begin = time.monotonic()
        self.obs = Observer(self.domain)
        results: list[TrialResult] = []
        try:
            with Supervisor(self.logs, self.env) as sup:
                self.sup = sup
                bag = self.demonstrate(sup, self.obs)
                model = self.train(bag)
                for f in cfg.goal_files:
                    results.append(self.trial(sup, self.obs, model, f))
        finally:
            self.obs.close()
        self.offline_check(model, results)
        traces = [Trace(r.label, np.asarray(r.series["t_plan"]), np.asarray(r.series["indicator"]),
                        z=np.asarray(r.series["tip_z"]), fz=np.asarray(r.series["force_z"]),
                        depth=np.asarray(r.series["depth"]), t_signals=np.asarray(r.series["t_task"]),
                        extra={"outcome": f"{r.label}: " + ("cut through" if r.success else
                                                            f"stalled at {1e3 * r.final_depth_m:.1f} mm")})
                  for r in results]
        thickness = results[0].thickness_m if results else None
        fig = plot_fig5(traces, self.out / "fig5_generalisation.png", thickness=thickness,
                        title=f"Generalised stiffness on {cfg.trial_object}: indicator, knife z, z force, depth",
                        note=f"t = 0: plan start. Each trial runs the plan (tau); after it the planner keeps the DMP "
                             f"converging to its goal for {cfg.settle:.1f} s more, then the trial ends. Stalled: the "
                             f"cut front did not advance for 0.5 s: the arm's push no longer exceeds the material's "
                             f"resistance (toughness x edge + flank friction).")
        summary = {
            "experiment": "demonstration -> training -> stiffness generalisation -> execution",
            "demo_object": cfg.demo_object, "trial_object": cfg.trial_object,
            "ros_domain_id": self.domain, "model": "model.yaml", "figure": fig.name,
            "demonstration_bag": "bags/demonstration", "wall_time_s": round(time.monotonic() - t_begin, 1),
            "trials": [{k: v for k, v in asdict(r).items() if k != "series"} for r in results],
        }
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary
