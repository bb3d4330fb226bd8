"""The fault tests' stack and monitor, shared by ``test/test_faults.py`` and
``benchmarks/fault_campaign.py``: :func:`make_model` (a small skill), :class:`Monitor` (an
in-process rclpy node on the stack's domain that watches the command path), :class:`Stack`
(the node processes by name, with log files and an optional command prefix per node),
:func:`stack_argv` (their command lines) and log helpers.
"""
from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dmp_impedance.nodes.client import call_trigger, spin_for
from dmp_impedance.testing.processes import executable, stop_processes

LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]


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
        from rclpy.experimental import EventsExecutor
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from dmp_impedance.robot.baxter import EFFORT_LIMIT
        from dmp_impedance.nodes.qos import LATCHED_QOS, SENSOR_QOS

        self.rclpy = rclpy
        self.limit = EFFORT_LIMIT * (1.0 + 1e-9)
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node("fault_monitor", context=self.context)
        # rclpy's EventsExecutor (C++ event queue): the monitor takes every torque command (1 kHz)
        # and joint state; the SingleThreadedExecutor rebuilds its wait set in Python for each
        # one, which made this process the largest CPU user of test_faults.py
        self.ex = EventsExecutor(context=self.context)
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
        return spin_for(self.ex, seconds, until)

    def trigger(self, service: str, timeout: float = 20.0) -> tuple[bool, str]:
        return call_trigger(self.node, self.ex, service, timeout)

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
        """Stop every node (SIGINT, last started first); their exit codes by name."""
        return stop_processes(dict(reversed(list(self.procs.items()))), timeout=15.0)[0]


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
