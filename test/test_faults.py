"""Fault tests over real DDS: SIGKILL of every node during a torque-mode execution, its restart,
and a bag recorder whose disk fills up.

One stack runs for the whole module: ``fake_baxter`` (torque mode), ``impedance_bridge`` in
``mode: tele`` (setpoints from ``dmp_planner``, stiffness from ``stiffness_estimator``, so that
every node is on the command path), ``emg_publisher``, ``stiffness_estimator``, ``dmp_planner``
and ``bag_recorder``. The tests kill one node at a time and check the documented degradation:

* ``dmp_planner`` / ``stiffness_estimator`` killed -> the bridge holds the position measured then
  with ``k_safe`` (setpoint/stiffness stale after ``setpoint_timeout``) and keeps commanding;
* ``emg_publisher`` killed -> the estimator reports STALE and ramps K to ``k_safe``; the bridge
  keeps tracking with that K;
* ``impedance_bridge`` killed -> ``fake_baxter`` falls back to position hold after its 0.2 s
  command timeout (``/robot/state`` mode ``position``, ``command_timeouts`` + 1);
* ``fake_baxter`` killed -> the bridge stops commanding (joint states stale);
* ``bag_recorder`` killed -> ``dmp-impedance bag reindex`` recovers the bag;

and that a restart of the killed node brings the loop back. Every torque command seen during
the whole module (one monitor subscription) must be finite and within Baxter's effort limits.
The full-disk test limits the recorder's file size (RLIMIT_FSIZE: writes fail with EFBIG like
ENOSPC, no root needed; the tmpfs variant with a real ENOSPC is in benchmarks/fault_campaign.py).

The tests assert states, never log lines: the bridge's ``/impedance_bridge/status`` (state,
reason, counters), the robot's ``/robot/state``, the estimator's ``/stiffness/status``, the
planner's ``/dmp/status`` and the ROS graph. Each test starts from a stack checked healthy
(:func:`healthy`: every node alive, the plan executing, bridge TRACKING, robot in torque mode,
estimator OK); a stack that does not get there is rebuilt from scratch, so one failure cannot
cascade into the tests after it.

The helpers (:class:`Monitor`, :class:`Stack`, :func:`make_model`) are reused by
``benchmarks/fault_campaign.py``.
"""
from __future__ import annotations

import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from conftest import executable

LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]


# =========================================================================== helpers
def make_model(path: Path) -> Path:
    """A small trajectory + stiffness skill (the built-in cut, 4 s) saved to ``path``."""
    from dmp_impedance.robot.baxter import LeftArm
    from dmp_impedance.experiment.demonstration import CutDemonstration
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP

    t, q, p = CutDemonstration(duration=4.0, t_rest=0.3).sample(200.0, LeftArm())
    ImpedanceDMP(7, 1, 30, joint_names=LEFT).fit(t, q, p).save(path)
    return path


class Monitor:
    """In-process rclpy node on the stack's domain that watches the command path."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from dmp_impedance.robot.baxter import EFFORT_LIMIT
        from dmp_impedance.nodes.qos import LATCHED_QOS, SENSOR_QOS

        self.rclpy = rclpy
        self.limit = EFFORT_LIMIT * (1.0 + 1e-9)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("fault_monitor", context=self.context)
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self.n_cmd = 0
        self.n_cmd_bad = 0              # non-finite, wrong size or beyond the effort limits
        self.max_abs_tau = np.zeros(7)
        self.t_cmd = 0.0                # monotonic receive time of the last command
        self.cmd_stamp = 0.0            # header stamp of the last command [s, ROS time]
        self.n_states = 0
        self.t_state = 0.0
        self.q = np.zeros(7)
        self.qd = np.zeros(7)
        self.max_abs_qd = 0.0
        self.n_setpoints = 0
        self.n_k = 0
        self.k = np.zeros(7)
        self.robot: dict[str, str] = {}
        self.estimator: dict[str, str] = {}
        self.plan_status = ""
        self.bridge: dict[str, str] = {}   # /impedance_bridge/status values (state, reason, counters)
        self.n_bridge_status = 0
        # best-effort (sensor data) like every watcher of a stream: a reliable watcher that is not
        # spun (between tests) would only make the writers keep and resend samples for it
        sensor = SENSOR_QOS
        self.node.create_subscription(JointState, "/robot/limb/left/joint_command", self._on_cmd, sensor)
        self.node.create_subscription(JointState, "/robot/joint_states", self._on_state, sensor)
        self.node.create_subscription(JointTrajectory, "/dmp/setpoint", self._on_setpoint, sensor)
        self.node.create_subscription(JointState, "/stiffness/joint", self._on_k, sensor)
        self.node.create_subscription(DiagnosticStatus, "/robot/state", self._on_robot, LATCHED_QOS)
        self.node.create_subscription(DiagnosticStatus, "/stiffness/status", self._on_estimator, LATCHED_QOS)
        self.node.create_subscription(DiagnosticStatus, "/dmp/status", self._on_plan, LATCHED_QOS)
        self.node.create_subscription(DiagnosticStatus, "/impedance_bridge/status", self._on_bridge, LATCHED_QOS)

    # -- callbacks
    def _on_cmd(self, m: Any) -> None:
        self.n_cmd += 1
        self.t_cmd = time.monotonic()
        self.cmd_stamp = max(self.cmd_stamp, m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)
        if len(m.effort) == 0:
            return  # position/velocity command (not from the bridge)
        tau = np.asarray(m.effort, dtype=float)
        if tau.shape != (7,) or not np.isfinite(tau).all() or np.any(np.abs(tau) > self.limit):
            self.n_cmd_bad += 1
            return
        np.maximum(self.max_abs_tau, np.abs(tau), out=self.max_abs_tau)

    def _on_state(self, m: Any) -> None:
        names = list(m.name)
        idx = [names.index(j) for j in LEFT]
        self.q = np.asarray(m.position)[idx]
        self.qd = np.asarray(m.velocity)[idx]
        self.max_abs_qd = max(self.max_abs_qd, float(np.max(np.abs(self.qd))))
        self.n_states += 1
        self.t_state = time.monotonic()

    def _on_setpoint(self, _m: Any) -> None:
        self.n_setpoints += 1

    def _on_k(self, m: Any) -> None:
        self.n_k += 1
        self.k = np.asarray(m.position, dtype=float)

    def _on_robot(self, m: Any) -> None:
        self.robot = {kv.key: kv.value for kv in m.values}

    def _on_estimator(self, m: Any) -> None:
        self.estimator = {kv.key: kv.value for kv in m.values}

    def _on_plan(self, m: Any) -> None:
        self.plan_status = m.message

    def _on_bridge(self, m: Any) -> None:
        self.bridge = {kv.key: kv.value for kv in m.values}
        self.n_bridge_status += 1

    def bridge_count(self, key: str) -> int:
        """An integer counter of the bridge status (0 before the first status)."""
        return int(self.bridge.get(key, 0))

    def fresh_bridge_status(self, timeout: float = 10.0) -> dict[str, str]:
        """The next bridge status received from now on (``{}`` if none within ``timeout`` s)."""
        n = self.n_bridge_status
        self.spin(timeout, lambda: self.n_bridge_status > n)
        return dict(self.bridge) if self.n_bridge_status > n else {}

    # -- waiting
    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        """Spin for ``seconds`` or until ``until()`` is true (returned)."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)
            if until is not None and until():
                return True
        return until() if until is not None else True

    def trigger(self, service: str, timeout: float = 20.0) -> tuple[bool, str]:
        from std_srvs.srv import Trigger

        cli = self.node.create_client(Trigger, service)
        try:
            if not cli.wait_for_service(timeout_sec=timeout):
                return False, f"{service} not available"
            fut = cli.call_async(Trigger.Request())
            self.ex.spin_until_future_complete(fut, timeout_sec=timeout)
            if not fut.done() or fut.result() is None:
                return False, f"{service} did not answer"
            return bool(fut.result().success), fut.result().message
        finally:
            self.node.destroy_client(cli)

    def start_plan(self, timeout: float = 30.0) -> None:
        """Call /dmp_planner/start until it accepts (it needs fresh joint states first)."""
        end = time.monotonic() + timeout
        msg = ""
        while time.monotonic() < end:
            ok, msg = self.trigger("/dmp_planner/start")
            if ok:
                return
            self.spin(0.3)
        raise AssertionError(f"dmp_planner did not start: {msg}")

    def close(self) -> None:
        self.ex.shutdown()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


class Stack:
    """The node processes of one run, by name, each with its log file; optional command prefix
    per node (``ip netns exec ...`` in the campaign)."""

    def __init__(self, env: dict[str, str], log_dir: Path, argv: dict[str, list[str]],
                 prefix: dict[str, list[str]] | None = None) -> None:
        self.env = env
        self.log_dir = log_dir
        self.argv = argv
        self.prefix = prefix or {}
        self.procs: dict[str, subprocess.Popen] = {}
        self.starts: dict[str, int] = {}

    def log(self, name: str) -> Path:
        return self.log_dir / f"{name}.{self.starts.get(name, 1)}.log"

    def log_text(self, name: str, all_starts: bool = True) -> str:
        n = self.starts.get(name, 0)
        files = [self.log_dir / f"{name}.{i}.log" for i in (range(1, n + 1) if all_starts else [n])]
        return "".join(f.read_text(errors="replace") for f in files if f.exists())

    def start(self, name: str, preexec: Callable[[], None] | None = None) -> subprocess.Popen:
        self.starts[name] = self.starts.get(name, 0) + 1
        fh = open(self.log(name), "wb")  # noqa: SIM115 - the child keeps it; closed with us
        p = subprocess.Popen([*self.prefix.get(name, []), *self.argv[name]], env=self.env, stdout=fh,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True,
                             preexec_fn=preexec)
        fh.close()
        self.procs[name] = p
        return p

    def kill(self, name: str) -> int:
        p = self.procs[name]
        p.send_signal(signal.SIGKILL)
        return p.wait(timeout=10)

    def alive(self, name: str) -> bool:
        return name in self.procs and self.procs[name].poll() is None

    def stop_all(self) -> dict[str, int]:
        codes = {}
        for p in reversed(list(self.procs.values())):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for name, p in reversed(list(self.procs.items())):
            try:
                codes[name] = p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
        return codes


def stack_argv(model: Path, bag_dir: Path, bridge_mode: str = "tele", tau: float = 20.0,
               q0: list[float] | None = None) -> dict[str, list[str]]:
    """Command lines of the fault stack (recorder bags go to ``bag_dir/bag_<n>``)."""
    import yaml

    q0 = q0 if q0 is not None else yaml.safe_load(model.read_text())["demo_start"]["q"]
    return {
        "fake_baxter": [executable("fake_baxter"), "--ros-args", "-p", f"initial_positions:={q0}",
                        "-p", "publish_clock:=false"],
        # input timeouts 0.5 s instead of 0.1 s: these tests are about the reaction to a dead node,
        # and a shared machine can stall a live process for longer than 0.1 s (the watchdog itself
        # is tested in test_planner_bridge.py)
        "impedance_bridge": [executable("impedance_bridge"), "--ros-args", "-p", f"mode:={bridge_mode}",
                             "-p", "setpoint_timeout:=0.5", "-p", "state_timeout:=0.5"],
        "emg_publisher": [executable("emg_publisher")],
        "stiffness_estimator": [executable("stiffness_estimator")],
        "dmp_planner": [executable("dmp_planner"), "--ros-args", "-p", f"model_path:={model}",
                        "-p", f"tau:={tau}"],
        "bag_recorder": [executable("bag_recorder"), "--ros-args", "-p", f"output:={bag_dir / 'bag_1'}",
                         "-p", "topics:=['/robot/joint_states', '/emg/raw', '/stiffness/joint']",
                         "-p", "flush_period:=0.2", "-p", "chunk_size:=65536", "-p", "discovery_period:=0.2"],
    }


def wait_log(stack: Stack, name: str, text: str, mon: Monitor, timeout: float, count: int = 1) -> bool:
    """Spin until ``text`` occurs ``count`` times in the logs of ``name``."""
    return mon.spin(timeout, lambda: stack.log_text(name).count(text) >= count)


def log_stamps(text: str, needle: str) -> list[float]:
    """The ROS log stamps [s] of the lines that contain ``needle``."""
    import re

    out = []
    for line in text.splitlines():
        if needle in line:
            m = re.search(r"\[(\d+\.\d+)\]", line)
            if m:
                out.append(float(m.group(1)))
    return out


def restarted_recorder_argv(argv: list[str], output: Path) -> list[str]:
    return [a if not a.startswith("output:=") else f"output:={output}" for a in argv]


# =========================================================================== fixtures
ORDER = ("fake_baxter", "impedance_bridge", "stiffness_estimator", "dmp_planner", "bag_recorder", "emg_publisher")
RECORDED = ("/robot/joint_states", "/emg/raw", "/stiffness/joint")


def recorder_subscribed(mon: Monitor, topics: tuple[str, ...], node: str = "bag_recorder") -> bool:
    """Whether ``node`` has a subscription on every one of ``topics`` (ROS graph)."""
    return all(any(i.node_name == node for i in mon.node.get_subscriptions_info_by_topic(t)) for t in topics)


def healthy_now(stack: Stack, mon: Monitor) -> bool:
    """Every node of the stack alive, the bridge tracking the plan (fresh joint states, setpoints
    and stiffness), the robot in torque mode, the estimator OK, the planner executing, the
    recorder subscribed to all its topics."""
    return (all(stack.alive(n) for n in ORDER) and mon.bridge.get("state") == "TRACKING"
            and mon.robot.get("mode") == "torque" and mon.estimator.get("state") == "OK"
            and mon.plan_status in ("RUNNING", "DONE") and recorder_subscribed(mon, RECORDED))


def healthy_reason(stack: Stack, mon: Monitor) -> str:
    dead = [n for n in ORDER if not stack.alive(n)]
    return (f"dead {dead}, bridge {mon.bridge.get('state')} ({mon.bridge.get('reason')}), robot mode "
            f"{mon.robot.get('mode')}, estimator {mon.estimator.get('state')}, plan {mon.plan_status!r}")


class FaultStack:
    """The module's stack and monitor; :meth:`ensure_healthy` repairs or rebuilds it."""

    def __init__(self, tmp: Path) -> None:
        from conftest import _next_domain

        self.tmp = tmp
        self.env = dict(os.environ)
        self.env.update(ROS_DOMAIN_ID=str(_next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        PYTHONUNBUFFERED="1")
        self.env.pop("ROS_LOCALHOST_ONLY", None)
        self.model = make_model(tmp / "model.yaml")
        self.builds = 0
        self.stack: Stack | None = None
        self.mon: Monitor | None = None

    def build(self) -> None:
        """A fresh stack (new log directory) executing the plan in torque mode."""
        self.close()
        self.builds += 1
        logs = self.tmp / f"stack_{self.builds}"
        logs.mkdir()
        self.stack = Stack(self.env, logs, stack_argv(self.model, logs))
        for name in ORDER:
            self.stack.start(name)
        self.mon = Monitor(int(self.env["ROS_DOMAIN_ID"]))

    def ensure_healthy(self, timeout: float = 60.0) -> None:
        """Restart what died, start the plan if the planner is idle; if the stack is still not
        healthy after ``timeout`` s, rebuild it once from scratch."""
        for attempt in range(2):
            if self.stack is not None and attempt:
                print(f"fault stack {self.builds} not healthy ({healthy_reason(self.stack, self.mon)}): rebuilt")
            if self.stack is None or attempt:
                self.build()
            stack, mon = self.stack, self.mon
            for name in ORDER:
                if not stack.alive(name):
                    stack.start(name)
            if mon.spin(timeout, lambda mon=mon: mon.n_states > 20 and mon.plan_status in ("IDLE", "RUNNING", "DONE")
                        and mon.estimator.get("state") in ("OK", "WARMUP")):
                if mon.plan_status == "IDLE":
                    try:
                        mon.start_plan()
                    except AssertionError:
                        continue
                if mon.spin(timeout, lambda stack=stack, mon=mon: healthy_now(stack, mon)):
                    return
        raise AssertionError(f"the fault stack is not healthy after a rebuild: {healthy_reason(self.stack, self.mon)}")

    def close(self) -> None:
        if self.stack is not None:
            print("exit codes:", self.stack.stop_all())
        if self.mon is not None:
            self.mon.close()
        self.stack = self.mon = None


@pytest.fixture(scope="module")
def fault_stack(tmp_path_factory):
    fs = FaultStack(tmp_path_factory.mktemp("faults"))
    old = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    try:
        yield fs
    finally:
        fs.close()
        if old is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = old


@pytest.fixture
def faults(fault_stack):
    """A healthy stack executing the plan in torque mode (repaired or rebuilt if a previous test
    left it broken), its monitor and log directory; after the test: every torque command seen so
    far was finite and within the effort limits."""
    fault_stack.ensure_healthy()
    mon = fault_stack.mon
    yield fault_stack.stack, mon, fault_stack.stack.log_dir
    assert mon.n_cmd_bad == 0, f"{mon.n_cmd_bad} non-finite or out-of-limit torque commands"


def wait_bridge(mon: Monitor, timeout: float, **want: Any) -> bool:
    """Spin until the bridge status has every ``key=value`` of ``want`` (values compared as text,
    callables as predicates of the text)."""
    def ok() -> bool:
        return all(v(mon.bridge.get(k, "")) if callable(v) else mon.bridge.get(k) == str(v) for k, v in want.items())
    return mon.spin(timeout, ok)


# =========================================================================== tests
def test_qos_of_every_publisher_subscriber_pair_matches(faults) -> None:
    """No subscription of the stack is left unmatched by a publisher on its topic (e.g. a reliable
    subscriber to a best-effort publisher), and the recorder records reliably."""
    from dmp_impedance.qos_check import Endpoint, unmatched_pairs

    stack, mon, _ = faults
    node = mon.node
    bad = []
    for topic, _types in node.get_topic_names_and_types():
        pubs = [Endpoint.from_info(i) for i in node.get_publishers_info_by_topic(topic)]
        subs = [Endpoint.from_info(i) for i in node.get_subscriptions_info_by_topic(topic)]
        bad += [f"{topic}: {p} -> {n}" for p, n in unmatched_pairs(pubs, subs)]
    assert not bad, bad
    for topic in RECORDED:
        rec = [i for i in node.get_subscriptions_info_by_topic(topic) if i.node_name == "bag_recorder"]
        assert [i.qos_profile.reliability.name for i in rec] == ["RELIABLE"], (topic, rec)
    bridge_in = [i for i in node.get_subscriptions_info_by_topic("/robot/joint_states")
                 if i.node_name == "impedance_bridge"]
    assert [i.qos_profile.reliability.name for i in bridge_in] == ["BEST_EFFORT"]


def test_kill_planner_bridge_holds_then_restart_resumes(faults) -> None:
    stack, mon, _ = faults
    holds = mon.bridge_count("holds")
    stack.kill("dmp_planner")
    assert wait_bridge(mon, 10.0, state="HOLDING", reason=lambda r: "setpoint" in r), mon.bridge
    h1 = mon.bridge_count("holds")
    assert h1 >= holds + 1
    sent = mon.bridge_count("commands_sent")
    assert wait_bridge(mon, 10.0, commands_sent=lambda v: int(v) > sent + 200), \
        "the bridge stopped commanding while holding"
    assert mon.robot.get("mode") == "torque"
    # the setpoint cannot come back while the planner is dead: no tracking, no second hold
    st = mon.fresh_bridge_status()
    assert st.get("state") != "TRACKING" and int(st["holds"]) == h1, f"hold re-entered while stale: {st}"
    stack.start("dmp_planner")
    assert mon.spin(60.0, lambda: mon.plan_status == "IDLE" and stack.alive("dmp_planner"))
    n_sp = mon.n_setpoints
    mon.start_plan()
    assert mon.spin(20.0, lambda: mon.n_setpoints > n_sp + 50 and mon.plan_status == "RUNNING")
    assert wait_bridge(mon, 10.0, state="TRACKING"), mon.bridge


def test_kill_estimator_bridge_holds_with_safe_stiffness_then_restart(faults) -> None:
    stack, mon, _ = faults
    holds = mon.bridge_count("holds")
    stack.kill("stiffness_estimator")
    assert wait_bridge(mon, 10.0, state="HOLDING", reason="stiffness"), mon.bridge
    h1 = mon.bridge_count("holds")
    assert h1 >= holds + 1
    sent = mon.bridge_count("commands_sent")
    assert wait_bridge(mon, 10.0, commands_sent=lambda v: int(v) > sent + 200)
    # setpoints keep coming while the stiffness is stale: the hold must not flap
    st = mon.fresh_bridge_status()
    assert st.get("state") != "TRACKING" and int(st["holds"]) == h1, f"hold flapped while stiffness stale: {st}"
    n_k = mon.n_k
    stack.start("stiffness_estimator")
    assert mon.spin(90.0, lambda: mon.n_k > n_k + 50 and mon.estimator.get("state") == "OK"), mon.estimator
    assert wait_bridge(mon, 10.0, state="TRACKING"), mon.bridge


def test_kill_emg_publisher_estimator_stale_k_to_safe_then_recovers(faults) -> None:
    from dmp_impedance.robot.stiffness_map import load_mapping

    stack, mon, _ = faults
    k_safe = load_mapping(None).k_safe
    stack.kill("emg_publisher")
    assert mon.spin(10.0, lambda: mon.estimator.get("state") == "STALE")
    # K ramps to k_safe (time constant safe_tau_s = 0.5 s) and keeps being published
    assert mon.spin(15.0, lambda: np.allclose(mon.k, k_safe, rtol=0.02, atol=0.05)), mon.k
    sent = mon.bridge_count("commands_sent")
    assert wait_bridge(mon, 10.0, commands_sent=lambda v: int(v) > sent + 200), \
        "the bridge must keep commanding with k_safe"
    assert wait_bridge(mon, 10.0, state="TRACKING"), mon.bridge   # k_safe is still a fresh stiffness
    resets = int(mon.estimator.get("gap_resets", 0)) + int(mon.estimator.get("restarts", 0))
    stack.start("emg_publisher")
    assert mon.spin(60.0, lambda: mon.estimator.get("state") in ("OK", "WARMUP", "DEGRADED")
                    and int(mon.estimator.get("gap_resets", 0)) + int(mon.estimator.get("restarts", 0)) > resets)
    assert mon.spin(60.0, lambda: mon.estimator.get("state") == "OK"), mon.estimator


def test_kill_bridge_robot_falls_back_to_position_hold_then_restart(faults) -> None:
    stack, mon, _ = faults
    timeouts = int(mon.robot.get("command_timeouts", 0))
    stack.kill("impedance_bridge")
    assert mon.spin(10.0, lambda: mon.robot.get("mode") == "position"
                    and int(mon.robot.get("command_timeouts", 0)) > timeouts), mon.robot
    n_states = mon.n_states
    assert mon.spin(10.0, lambda: mon.n_states > n_states + 50)
    assert float(np.max(np.abs(mon.qd))) < 0.2, f"the arm is not held in position: qd {mon.qd}"
    stack.start("impedance_bridge")
    assert mon.spin(60.0, lambda: mon.robot.get("mode") == "torque" and mon.bridge.get("state") == "TRACKING"), \
        ("bridge restart did not resume torque mode", mon.bridge)


def test_kill_fake_baxter_bridge_stops_commanding_then_restart(faults) -> None:
    stack, mon, _ = faults
    episodes = mon.bridge_count("no_state_episodes")
    stack.kill("fake_baxter")
    assert wait_bridge(mon, 10.0, state="NO_STATE", reason="joint_states"), mon.bridge
    assert mon.bridge_count("no_state_episodes") >= episodes + 1
    sent = mon.fresh_bridge_status()["commands_sent"]
    mon.spin(1.0)
    st = mon.fresh_bridge_status()
    assert st["state"] == "NO_STATE" and st["commands_sent"] == sent, f"commands sent without joint states: {st}"
    n_states, n = mon.n_states, mon.n_cmd
    stack.start("fake_baxter")
    assert mon.spin(60.0, lambda: mon.n_states > n_states + 20 and mon.robot.get("mode") == "torque"
                    and mon.bridge.get("state") == "TRACKING" and mon.n_cmd > n + 200), \
        ("no torque commands after the robot came back", mon.bridge, mon.robot)


def test_kill_recorder_bag_reindex_recovers(faults) -> None:
    from dmp_impedance.bags.reader import bag_info, read_messages

    stack, mon, logs = faults
    bag = logs / "bag_1"
    stack.kill("bag_recorder")
    r = subprocess.run([executable("dmp-impedance"), "bag", "reindex", str(bag)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    info = bag_info(bag)
    counts = {t.name: t.message_count for t in info.topics}
    assert counts.get("/robot/joint_states", 0) > 100 and counts.get("/emg/raw", 0) > 100, counts
    n = sum(1 for _ in read_messages(bag))
    assert n == info.message_count
    # a restarted recorder records into a new bag, subscribed to every topic again (new
    # subscriptions: the killed one's stay in the graph until its participant's lease expires)
    old = {bytes(i.endpoint_gid) for t in RECORDED for i in mon.node.get_subscriptions_info_by_topic(t)}
    stack.argv["bag_recorder"] = restarted_recorder_argv(stack.argv["bag_recorder"], logs / "bag_2")
    stack.start("bag_recorder")

    def resubscribed() -> bool:
        return all(any(i.node_name == "bag_recorder" and bytes(i.endpoint_gid) not in old
                       for i in mon.node.get_subscriptions_info_by_topic(t)) for t in RECORDED)
    assert mon.spin(60.0, resubscribed), stack.log_text("bag_recorder", False)


def _limit_file_size(limit: int) -> Callable[[], None]:
    def pre() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG (like ENOSPC)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return pre


#: RLIMIT_FSIZE of the full-disk recorder [bytes]. It limits every file the process writes, also
#: Fast DDS's shared-memory segment in /dev/shm (512 KiB payload + bookkeeping = ~549 kB): at
#: 500 kB the recorder lost its shared-memory transport ("Failed to create segment", "Unable to
#: Register SHM Transport") and talked UDP only. 1 MB leaves the segment room; the bag reaches
#: the limit within ~10-20 s.
FULL_DISK_LIMIT = 1_000_000


def test_full_disk_while_recording_clear_error_and_earlier_data_intact(faults) -> None:
    from dmp_impedance.bags.reader import bag_info, read_messages

    stack, mon, logs = faults
    bag = logs / "bag_full"
    stack.argv["recorder_full"] = restarted_recorder_argv(stack.argv["bag_recorder"], bag)
    p = stack.start("recorder_full", preexec=_limit_file_size(FULL_DISK_LIMIT))
    mon.spin(120.0, lambda: p.poll() is not None)
    log = stack.log_text("recorder_full")
    assert p.poll() is not None, "the recorder kept running with a full disk"
    assert "Unable to Register SHM" not in log and "Failed to create segment" not in log, log[-2000:]
    assert p.returncode != 0, log[-2000:]
    assert "File too large" in log or "No space left" in log, log[-2000:]
    assert "Traceback" not in log, log[-3000:]
    r = subprocess.run([executable("dmp-impedance"), "bag", "reindex", str(bag)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    info = bag_info(bag)
    assert info.message_count > 100, (info.message_count, log[-2000:])
    last = {}
    for topic, _type, log_ns, _data in read_messages(bag):
        assert log_ns >= last.get(topic, 0)
        last[topic] = log_ns
    assert set(last) >= {"/robot/joint_states", "/emg/raw"}, (sorted(last), log[-2000:])
