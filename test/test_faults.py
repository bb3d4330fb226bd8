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
from conftest import executable  # noqa: E402

LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]


# =========================================================================== helpers
def make_model(path: Path) -> Path:
    """A small trajectory + stiffness skill (the built-in cut, 4 s) saved to ``path``."""
    from dmp_impedance.baxter import LeftArm
    from dmp_impedance.demonstration import CutDemonstration
    from dmp_impedance.dmp import ImpedanceDMP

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

        from dmp_impedance.baxter import EFFORT_LIMIT
        from dmp_impedance.nodes.common import LATCHED_QOS, STREAM_QOS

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
        self.node.create_subscription(JointState, "/robot/limb/left/joint_command", self._on_cmd, 1000)
        self.node.create_subscription(JointState, "/robot/joint_states", self._on_state, STREAM_QOS)
        self.node.create_subscription(JointTrajectory, "/dmp/setpoint", self._on_setpoint, STREAM_QOS)
        self.node.create_subscription(JointState, "/stiffness/joint", self._on_k, STREAM_QOS)
        self.node.create_subscription(DiagnosticStatus, "/robot/state", self._on_robot, LATCHED_QOS)
        self.node.create_subscription(DiagnosticStatus, "/stiffness/status", self._on_estimator, LATCHED_QOS)
        self.node.create_subscription(DiagnosticStatus, "/dmp/status", self._on_plan, LATCHED_QOS)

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
        for name, p in reversed(list(self.procs.items())):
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


@pytest.fixture(scope="module")
def faults(tmp_path_factory):
    """The running stack (executing the plan in torque mode) and its monitor."""
    from conftest import _next_domain

    tmp = tmp_path_factory.mktemp("faults")
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(_next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    env.pop("ROS_LOCALHOST_ONLY", None)
    old = {k: os.environ.get(k) for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    model = make_model(tmp / "model.yaml")
    stack = Stack(env, tmp, stack_argv(model, tmp))
    mon = None
    try:
        for name in ORDER:
            stack.start(name)
        mon = Monitor(int(env["ROS_DOMAIN_ID"]))
        assert mon.spin(60.0, lambda: mon.n_states > 20 and mon.estimator.get("state") in ("OK", "WARMUP")
                        and mon.plan_status == "IDLE"), "stack did not come up"
        mon.start_plan()
        assert mon.spin(30.0, lambda: mon.robot.get("mode") == "torque" and mon.n_cmd > 200), \
            "no torque-mode execution"
        yield stack, mon, tmp
    finally:
        codes = stack.stop_all()
        if mon is not None:
            mon.close()
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        print("exit codes:", codes)


@pytest.fixture(autouse=True)
def _torque_bounded(request):
    """After each test of the module: every torque command so far was finite and in limits."""
    yield
    if "faults" in request.fixturenames:
        _stack, mon, _tmp = request.getfixturevalue("faults")
        assert mon.n_cmd_bad == 0, f"{mon.n_cmd_bad} non-finite or out-of-limit torque commands"


# =========================================================================== tests
def test_kill_planner_bridge_holds_then_restart_resumes(faults) -> None:
    stack, mon, _ = faults
    hold = "setpoint/stiffness stale: holding position"
    n_hold = stack.log_text("impedance_bridge").count(hold)
    stack.kill("dmp_planner")
    assert wait_log(stack, "impedance_bridge", hold, mon, 10.0, n_hold + 1)
    n = mon.n_cmd
    assert mon.spin(10.0, lambda: mon.n_cmd > n + 200), "the bridge stopped commanding while holding"
    assert mon.robot.get("mode") == "torque"
    assert stack.log_text("impedance_bridge").count(hold) == n_hold + 1, "hold re-entered while stale"
    stack.start("dmp_planner")
    assert mon.spin(60.0, lambda: mon.plan_status == "IDLE" and stack.alive("dmp_planner"))
    n_sp = mon.n_setpoints
    mon.start_plan()
    assert mon.spin(20.0, lambda: mon.n_setpoints > n_sp + 50 and mon.plan_status == "RUNNING")
    assert wait_log(stack, "impedance_bridge", "tracking the plan again", mon, 10.0)


def test_kill_estimator_bridge_holds_with_safe_stiffness_then_restart(faults) -> None:
    stack, mon, _ = faults
    hold = "setpoint/stiffness stale: holding position"
    back = "tracking the plan again"
    log = stack.log_text("impedance_bridge")
    n_hold, n_back = log.count(hold), log.count(back)
    stack.kill("stiffness_estimator")
    assert wait_log(stack, "impedance_bridge", hold, mon, 10.0, n_hold + 1)
    n = mon.n_cmd
    assert mon.spin(10.0, lambda: mon.n_cmd > n + 200)
    # setpoints keep coming while the stiffness is stale: the hold must not flap
    log = stack.log_text("impedance_bridge")
    assert log.count(hold) == n_hold + 1 and log.count(back) == n_back, "hold flapped while stiffness stale"
    n_k = mon.n_k
    stack.start("stiffness_estimator")
    assert mon.spin(90.0, lambda: "estimating from" in stack.log_text("stiffness_estimator", all_starts=False)
                    and mon.n_k > n_k + 50 and mon.estimator.get("state") == "OK"), mon.estimator
    assert wait_log(stack, "impedance_bridge", back, mon, 10.0, n_back + 1)


def test_kill_emg_publisher_estimator_stale_k_to_safe_then_recovers(faults) -> None:
    from dmp_impedance.stiffness_map import load_mapping

    stack, mon, _ = faults
    k_safe = load_mapping(None).k_safe
    stack.kill("emg_publisher")
    assert mon.spin(10.0, lambda: mon.estimator.get("state") == "STALE")
    # K ramps to k_safe (time constant safe_tau_s = 0.5 s) and keeps being published
    assert mon.spin(15.0, lambda: np.allclose(mon.k, k_safe, rtol=0.02, atol=0.05)), mon.k
    n = mon.n_cmd
    assert mon.spin(10.0, lambda: mon.n_cmd > n + 200), "the bridge must keep commanding with k_safe"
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
    assert mon.spin(60.0, lambda: mon.robot.get("mode") == "torque"), "bridge restart did not resume torque mode"


def test_kill_fake_baxter_bridge_stops_commanding_then_restart(faults) -> None:
    stack, mon, _ = faults
    stale = "joint states stale: not commanding"
    n_stale = stack.log_text("impedance_bridge").count(stale)
    stack.kill("fake_baxter")
    assert wait_log(stack, "impedance_bridge", stale, mon, 10.0, n_stale + 1)
    # the bridge's log stamp and the command stamps are the same (ROS) clock: no command after it
    t_stale = log_stamps(stack.log_text("impedance_bridge"), stale)[n_stale]
    n = mon.n_cmd
    mon.spin(1.5)
    assert mon.cmd_stamp <= t_stale, f"commands stamped {mon.cmd_stamp - t_stale:.3f} s after the stale warning"
    n_states = mon.n_states
    stack.start("fake_baxter")
    assert mon.spin(60.0, lambda: mon.n_states > n_states + 20 and mon.robot.get("mode") == "torque"
                    and mon.n_cmd > n + 200), "no torque commands after the robot came back"


def test_kill_recorder_bag_reindex_recovers(faults) -> None:
    from dmp_impedance.bag import bag_info, read_messages

    stack, mon, tmp = faults
    bag = tmp / "bag_1"
    stack.kill("bag_recorder")
    r = subprocess.run([executable("dmp-impedance"), "bag", "reindex", str(bag)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    info = bag_info(bag)
    counts = {t.name: t.message_count for t in info.topics}
    assert counts.get("/robot/joint_states", 0) > 100 and counts.get("/emg/raw", 0) > 100, counts
    n = sum(1 for _ in read_messages(bag))
    assert n == info.message_count
    # a restarted recorder records into a new bag
    stack.argv["bag_recorder"] = restarted_recorder_argv(stack.argv["bag_recorder"], tmp / "bag_2")
    stack.start("bag_recorder")
    assert wait_log(stack, "bag_recorder", "recording /robot/joint_states", mon, 60.0, 2)


def _limit_file_size(limit: int) -> Callable[[], None]:
    def pre() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG (like ENOSPC)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return pre


def test_full_disk_while_recording_clear_error_and_earlier_data_intact(faults) -> None:
    from dmp_impedance.bag import bag_info, read_messages

    stack, mon, tmp = faults
    bag = tmp / "bag_full"
    stack.argv["recorder_full"] = restarted_recorder_argv(stack.argv["bag_recorder"], bag)
    p = stack.start("recorder_full", preexec=_limit_file_size(500_000))
    # /emg/raw is ~70 kB/s uncompressed: the 500 kB file limit is reached within ~7 s, which
    # leaves a loaded machine time to discover every topic before the disk is "full"
    mon.spin(90.0, lambda: p.poll() is not None)
    log = stack.log_text("recorder_full")
    assert p.poll() is not None, "the recorder kept running with a full disk"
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
