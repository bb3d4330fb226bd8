"""The paper's experiment end to end over real ROS 2 processes (the main job's engine).

1. Demonstration: ``fake_baxter`` with the demonstration object, ``teleop_demonstrator`` driving
   it in position mode through the cut, ``emg_publisher`` streaming sEMG whose co-contraction
   follows the tutor's indicator profile, ``stiffness_estimator`` turning it into ``p``, and
   ``bag_recorder`` writing everything to ``bags/demonstration``. With ``n_demos`` > 1, that many
   repetitions (:func:`~dmp_impedance.experiment.demonstration.tutor_variations`: seeded timing,
   own sEMG seed), each to ``bags/demonstration_<i>``.
2. Training from that bag (:mod:`dmp_impedance.experiment.training`): ``model.yaml``; from all
   the bags with several, plus the spread report (:mod:`dmp_impedance.experiment.spread`).
3. Generalisation + execution, one trial per goal file: ``fake_baxter`` with the new object,
   ``dmp_planner`` (model + goal file) -> ``impedance_bridge`` -> torque mode, each trial
   recorded to ``bags/trial_<goal>``.
4. Outcome from the trial bags: success, final depth, peak z force, duration.

Every node is its own process (:class:`dmp_impedance.experiment.supervisor.Supervisor`) on one isolated
ROS domain, except a lockstep trial's loop (fake_baxter, impedance_bridge, dmp_planner) and its
bag_recorder: composed in one process (:mod:`dmp_impedance.nodes.lockstep_loop`;
``separate_processes`` for one each).
This process joins the domain with a small rclpy node to call services and to follow the trial
(:class:`~dmp_impedance.experiment.observer.Observer`); the outcome comes from the trial bags
(:mod:`dmp_impedance.experiment.analysis`).
"""
from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence

import numpy as np

from dmp_impedance import topics
from dmp_impedance.experiment.analysis import TrialResult, analyse_trial
from dmp_impedance.experiment.config import (LOOP_NAME, ExperimentConfig, composable, composed_ros_args,
                                             loop_command, node_command, ros_environment)
from dmp_impedance.experiment.goals import load_goal_file
from dmp_impedance.experiment.observer import Observer
from dmp_impedance.experiment.setups import TRIAL_TOPICS  # also recorded by the `trial` setup
from dmp_impedance.experiment.supervisor import Supervisor
from dmp_impedance.resources import config_path

if TYPE_CHECKING:   # (the demonstration module imports scipy and the arm model: only when recording)
    from dmp_impedance.experiment.demonstration import TutorVariation

#: the composed trial recorder's batch period [s] (it takes every queued sample this often,
#: :func:`dmp_impedance.nodes.bag_recorder.spin_polled`): each batch holds the GIL once; 10 ms is
#: 20-30 steps, well inside the 0.2 s sim lookahead of its grants
COMPOSED_RECORDER_BATCH_S = 0.01

DEMO_TOPICS = [topics.JOINT_STATES, topics.EMG_RAW, f"{topics.EMG_RAW}/info", topics.EMG_ENVELOPE,
               topics.STIFFNESS_INDICATOR, topics.STIFFNESS_JOINT, topics.STIFFNESS_DIAGNOSTICS,
               topics.TASK_STATE, topics.LEFT_JOINT_COMMAND, topics.LEFT_ENDPOINT_POSE,
               topics.LEFT_ENDPOINT_WRENCH, topics.ROBOT_MARKERS]


#: lockstep: the ticks are the joint states (every step), so /clock (the ROS time of every other
#: node) need not be: every 10 ms spares each node 900 callbacks a second
FB_CLOCK = "clock_period:=0.01"



class Experiment:
    def __init__(self, cfg: ExperimentConfig, report: Callable[[str], None] = print,
                 progress: Callable[[str, float, float], None] | None = None) -> None:
        self.cfg = cfg
        self.report = report
        self.progress = progress or (lambda _phase, _done, _total: None)
        self.env = ros_environment(cfg.domain_id, lockstep=cfg.lockstep)
        self.domain = int(self.env["ROS_DOMAIN_ID"])
        self.out = cfg.out
        self.bags = self.out / "bags"
        self.logs = self.out / "logs"
        self.sup: Supervisor | None = None
        self.obs: Observer | None = None
        self.tutor_terminal = 0.65

    # ------------------------------------------------------------------ helpers
    def check_inputs(self) -> None:
        """Validate every input file before any work (a ``ValueError`` naming the file and the
        problem): the goal files (keys, and values against the skill the demonstration will train:
        7 joints within their limits, one stiffness indicator within its bounds), the objects and
        the stiffness mapping."""
        from dmp_impedance.experiment.goals import goal_problem
        from dmp_impedance.experiment.training import untrained_skill
        from dmp_impedance.robot.baxter import POSITION_LOWER, POSITION_UPPER
        from dmp_impedance.robot.stiffness_map import load_mapping
        from dmp_impedance.robot.task import CuttingObject

        skill = untrained_skill(topics.LEFT_JOINT_NAMES, ["stiffness_indicator"])
        for f in self.cfg.goal_files:
            goal = load_goal_file(f)
            reason = goal_problem(skill, goal.joint_goal, goal.stiffness_goal, goal.tau,
                                  (POSITION_LOWER, POSITION_UPPER))
            if reason:
                raise ValueError(f"goal file {f}: {reason}")
        for name in (self.cfg.demo_object, self.cfg.trial_object):
            CuttingObject.load(name)
        try:
            load_mapping()
        except OSError as exc:
            raise ValueError(f"stiffness mapping: {exc}") from None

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

    def _recorder_args(self, bag: Path, topic_list: Sequence[str]) -> list[str]:
        lock = ["-p", f"lockstep_tick_topic:={topics.JOINT_STATES}"] if self.cfg.lockstep else []
        return ["-p", f"output:={bag}", "-p", f"topics:={list(topic_list)}", "-p", "discovery_period:=0.2", *lock]

    def _recorder(self, sup: Supervisor, bag: Path, topic_list: Sequence[str], name: str) -> None:
        sup.start(name, [*node_command(self.cfg, "bag_recorder"), "--ros-args", *self._recorder_args(bag, topic_list)],
                  stop_last=True)   # every publisher gone before it closes the bag

    # ------------------------------------------------------------------ phases
    def demonstrate(self, sup: Supervisor, obs: Observer, variation: TutorVariation | None = None) -> Path:
        """Record one demonstration; ``variation``: one of several repetitions (its own bag,
        activation profile, logs, timing and sEMG seed), None: the single nominal one."""
        from sensor_msgs.msg import Image

        from dmp_impedance.robot.baxter import LeftArm
        from dmp_impedance.experiment.demonstration import CutDemonstration

        cfg = self.cfg
        demo = CutDemonstration(duration=cfg.demo_duration, t_rest=cfg.demo_rest)
        tag, suffix, seed = "demo", "", cfg.seed
        if variation is not None:
            demo = variation.apply(demo)
            tag, suffix, seed = f"demo{variation.index}", f"_{variation.index}", variation.emg_seed
        self.tutor_terminal = demo.p_goal
        q_start = demo.joint_trajectory(np.array([0.0]), LeftArm())[0]
        # the tutor's co-contraction: the sEMG activation follows the indicator profile
        profile = self.out / f"activation_profile{suffix}.csv"
        t = np.linspace(0.0, demo.duration + 3.0, 400)
        np.savetxt(profile, np.column_stack([t, demo.indicator(t)]), delimiter=",", header="t,level",
                   comments="", fmt="%.6f")
        bag = self._fresh_bag(f"demonstration{suffix}")
        self._recorder(sup, bag, DEMO_TOPICS, f"{tag}_bag_recorder")
        lock = self._lockstep_args
        # lockstep: the tutor is the robot's one commander; the sEMG stream is paced by the
        # simulation (the tutor waits for it, the estimator processes every chunk of it)
        sup.start(f"{tag}_fake_baxter", [*node_command(cfg, "fake_baxter"), "--ros-args",
                                       "-p", f"task_object:={self._object_path(cfg.demo_object)}",
                                       "-p", f"initial_positions:={q_start.tolist()}",
                                       *lock(FB_CLOCK, "lockstep_peers:=[teleop_demonstrator]",
                                             "lockstep_observers:=[stiffness_estimator,bag_recorder]")])
        sup.start(f"{tag}_stiffness_estimator", [*node_command(cfg, "stiffness_estimator"), "--ros-args", *lock()])
        teleop = sup.start(f"{tag}_teleop", [*node_command(cfg, "teleop_demonstrator"), "--ros-args",
                                           "-p", f"duration:={demo.duration}", "-p", f"t_rest:={demo.t_rest}",
                                           *lock()],
                           expect_exit=True)
        # started with the others (its start-up overlaps theirs), the stream waits for its four
        # subscribers: the estimator, the teleoperation stand-in, the recorder and this process,
        # which subscribes only once the recorder is ready (below): one time origin
        sup.start(f"{tag}_emg_publisher", [*node_command(cfg, "emg_publisher"), "--ros-args",
                                         "-p", f"profile_file:={profile}", "-p", "profile_loop:=false",
                                         "-p", f"seed:={seed}", "-p", "wait_for_subscribers:=4", *lock()])
        obs.reset()
        # fake_baxter is up (its latched state; no 1 kHz joint-state stream to this process: on
        # two cores every subscriber of it costs the control loop)
        if not obs.spin_until(lambda: "robot" in obs.last, 60.0, sup):
            raise RuntimeError("fake_baxter does not come up (no /robot/state)")
        # every demonstration topic has its publisher (every node is up) and the recorder's
        # subscription, before the stream (and with it the teleoperated motion) may start
        obs.wait_ready("demonstration recorder", lambda: ", ".join(
            [f"no publisher of {t}" for t in DEMO_TOPICS if not obs.node.count_publishers(t)]
            + [f"not subscribed to {t}" for t in obs.recorder_missing(DEMO_TOPICS)]), 60.0, sup)
        total = demo.duration + 1.0
        t0 = math.nan
        phase = "demonstration" if variation is None else f"demonstration {variation.index}/{cfg.n_demos}"

        def tick() -> None:
            nonlocal t0
            if math.isnan(t0):
                t0 = obs.sim_time()
            self.progress(phase, min(max(obs.sim_time() - t0, 0.0), total) if t0 == t0 else 0.0, total)
        with obs.counted_subscriber(topics.EMG_RAW, Image) as streaming:   # the fourth subscriber
            if not obs.spin_until(streaming, 60.0, sup, tick=tick):
                raise RuntimeError("the sEMG stream did not start (emg_publisher waits for its subscribers: "
                                   "the estimator, the teleoperation stand-in, the recorder, this process)")
        done = obs.spin_until(lambda: teleop.proc.poll() is not None, total * 10 + 60.0, sup, tick=tick)
        if not done or teleop.proc.returncode != 0:
            raise RuntimeError(f"the demonstration did not finish:\n{teleop.tail()}")
        if cfg.lockstep:   # the simulation waits for the tutor, who left: wait until all is recorded
            if not obs.spin_until(lambda: obs.paused_at() == obs.paused_at(), 30.0, sup):
                raise RuntimeError("fake_baxter did not stop after the demonstration (lockstep)")
            obs.wait_recorded(obs.paused_at(), sup)
        obs.spin_until(lambda: False, 0.5, sup)
        depth, ok = obs.task_value("depth"), obs.task_value("success")
        which = "" if variation is None else (
            f" {variation.index}/{cfg.n_demos} (motion x{variation.duration_scale:.4f}, start "
            f"x{variation.start_scale:.4f}, sEMG seed {seed})")
        self.report(f"demonstration{which} recorded: cut depth {1e3 * depth:.1f} mm on {cfg.demo_object} "
                    f"({'cut through' if ok > 0.5 else 'not cut through'}), final indicator "
                    f"{self._last_indicator(obs):.3f}")
        self._stop_all(sup)
        return bag

    def _stop_all(self, sup: Supervisor) -> None:
        """Stop the phase's children; an exit code other than 0 (a node killed after its
        SIGINT/SIGTERM grace, or one that crashed) is reported with its log, not passed over."""
        bad = {name: code for name, code in sup.stop_all().items() if code != 0}
        if bad:
            self.report("warning: " + ", ".join(f"{name} ended with exit code {code}" for name, code in bad.items())
                        + f" when stopped (logs in {self.logs})")

    @staticmethod
    def _last_indicator(obs: Observer) -> float:
        m = obs.last.get("indicator")
        return float(m.position[0]) if m is not None and len(m.position) else math.nan

    def train(self, bag: Path) -> Path:
        from dmp_impedance.experiment.training import demonstration_from_bag, train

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

    def train_several(self, bags: Sequence[Path], variations: Sequence[TutorVariation]) -> tuple[Path, dict[str, Any]]:
        """One model from all demonstration bags, the spread report and its figure; returns the
        model and the summary entries (``demonstration_bags``, ``demonstrations``, ``spread``)."""
        from dmp_impedance.experiment.plots import plot_demonstrations
        from dmp_impedance.experiment.spread import skill_spread
        from dmp_impedance.experiment.training import demonstration_from_bag, train_several

        demos = [demonstration_from_bag(b) for b in bags]
        skill = train_several(demos)
        model = self.out / "model.yaml"
        skill.save(model)
        k, q = skill_spread(demos, skill)
        assert skill.tau is not None  # fitted
        self.report(f"trained from {len(demos)} bags: {', '.join(f'{d.t[-1]:.2f}' for d in demos)} s after "
                    f"trimming, model tau {skill.tau:.2f} s (their mean); model -> {model.name}")
        self.report(k.describe("stiffness indicator"))
        self.report(q.describe("joints", " rad"))
        for b, d in zip(bags, demos):
            if abs(float(d.k[-1, 0]) - self.tutor_terminal) > 0.1:
                self.report(f"WARNING: {b.name}: the demonstrated terminal indicator {d.k[-1, 0]:.2f} is far from "
                            f"the tutor's {self.tutor_terminal:.2f} (see logs/demo*_*.log)")
        fig = plot_demonstrations(
            k, q, self.out / "demonstrations.png", joint_names=skill.joint_names,
            title=f"{len(demos)} demonstrations and the learned profile on the normalised time",
            note="Grey: each demonstration (trimmed, resampled on t / T); band: their mean +- std; bold: the "
                 f"model reproduced with its mean start, goal and tau ({skill.tau:.2f} s).")
        rel = [f"bags/{b.name}" for b in bags]
        rows = [{"bag": r, "duration_scale": v.duration_scale, "start_scale": v.start_scale, "emg_seed": v.emg_seed,
                 "trimmed_duration_s": round(float(d.t[-1]), 4), "start_indicator": round(float(d.k[0, 0]), 5),
                 "terminal_indicator": round(float(d.k[-1, 0]), 5)}
                for r, v, d in zip(rel, variations, demos)]
        spread = {"model_tau_s": round(skill.tau, 4), "model_start_indicator": round(float(skill.k_start[0]), 5),
                  "model_goal_indicator": round(float(skill.k_goal[0]), 5),
                  "stiffness_indicator": k.stats(), "joints_rad": q.stats(), "figure": fig.name}
        return model, {"demonstration_bags": rel, "demonstrations": rows, "spread": spread}

    def trial(self, sup: Supervisor, obs: Observer, model: Path, goal_file: Path) -> TrialResult:
        from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP

        cfg = self.cfg
        goal = load_goal_file(goal_file)
        skill = ImpedanceDMP.load(model)
        q0 = skill.q_start.tolist()   # the demonstration's first joint positions
        bag = self._fresh_bag(f"trial_{goal_file.stem}")
        tag = goal_file.stem
        composed = composable(cfg)
        if not composed:
            self._recorder(sup, bag, TRIAL_TOPICS, f"{tag}_bag_recorder")
        lock = self._lockstep_args
        loop = {"fake_baxter": ["-p", f"task_object:={self._object_path(cfg.trial_object)}",
                                "-p", f"initial_positions:={q0}",
                                *lock(FB_CLOCK, f"realtime_priority:={cfg.lockstep_priority}",
                                      "lockstep_peers:=[impedance_bridge]",
                                      "lockstep_observers:=[bag_recorder]")],
                "impedance_bridge": lock("lockstep_upstream:=[dmp_planner]"),
                "dmp_planner": ["-p", f"model_path:={model}", *lock(), "--params-file", str(goal_file)]}
        if composed:   # one process, one DDS participant (dmp_impedance.nodes.lockstep_loop)
            # with its recorder (intraprocess: the loop's thread spends no shared-memory writes on it)
            loop["bag_recorder"] = [*self._recorder_args(bag, TRIAL_TOPICS),
                                    "-p", f"batch_period:={COMPOSED_RECORDER_BATCH_S}"]
            sup.start(f"{tag}_{LOOP_NAME}", [*loop_command(cfg), *composed_ros_args(loop)])
        else:
            for name, args in loop.items():
                sup.start(f"{tag}_{name}", [*node_command(cfg, name), "--ros-args", *args])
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
        tau = goal.tau if goal.tau > 0 else float(skill.tau or 0.0)   # a fitted skill has its tau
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
        if cfg.lockstep:   # the plan's end exactly (the task state seen here may be some steps older)
            t_done = float(obs.status_values("plan_status").get("done_stamp_s", t_done))
        obs.spin_until(lambda: obs.sim_time() >= t_done + cfg.settle, cfg.settle * 10 + 30.0, sup, tick=tick)
        if cfg.lockstep:   # the analysis window (settle s after the plan's end) is in the bag, with the
            # task state of its last instant (another topic than the ticks the recorder's grants count)
            obs.wait_recorded(t_done + cfg.settle + 0.02, sup)
        self._stop_all(sup)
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
            K = mapping.skill_stiffness(plan.k, indicator=skill.n_stiffness == 1)   # as dmp_planner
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
        from dmp_impedance.experiment.plots import Trace, plot_fig5

        cfg = self.cfg
        self.check_inputs()
        # this process's node first: ROS 2 security that cannot run here (SecurityUnavailable) is
        # one line before any output is written
        self.obs = Observer(self.domain)
        results: list[TrialResult] = []
        several: dict[str, Any] = {}
        try:
            for d in (self.out, self.out / "params", self.bags, self.logs):
                d.mkdir(parents=True, exist_ok=True)
            for f in cfg.goal_files:
                shutil.copy2(f, self.out / "params" / f.name)
            for name in (cfg.demo_object, cfg.trial_object):
                shutil.copy2(self._object_path(name), self.out / "params" / Path(self._object_path(name)).name)
            shutil.copy2(config_path("stiffness_mapping.yaml"), self.out / "params" / "stiffness_mapping.yaml")
            t_begin = time.monotonic()
            with Supervisor(self.logs, self.env) as sup:
                self.sup = sup
                if cfg.n_demos == 1:
                    model = self.train(self.demonstrate(sup, self.obs))
                else:
                    from dmp_impedance.experiment.demonstration import tutor_variations

                    variations = tutor_variations(cfg.n_demos, cfg.seed)
                    bags = [self.demonstrate(sup, self.obs, v) for v in variations]
                    model, several = self.train_several(bags, variations)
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
        if several:   # several demonstrations: every bag, the tutor's variations, the spread
            del summary["demonstration_bag"]
            summary.update(several)
        (self.out / "summary.json").write_text(json.dumps(summary, indent=2))
        return summary
