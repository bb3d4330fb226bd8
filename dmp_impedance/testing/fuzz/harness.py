"""The campaign itself: nodes as processes, an in-process fuzzer and monitor, final checks."""
from __future__ import annotations

import math
import random
import subprocess
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any, Callable

import numpy as np

from dmp_impedance.testing.processes import stop_process, stop_processes
from dmp_impedance.nodes.client import spin_for
from dmp_impedance.testing.fuzz.values import FUZZ, Gen, INF, LEFT, NAN, NODES, REJECTING_NODES
from dmp_impedance.testing.fuzz.messages import CONFUSED, Messages, TOPICS, _import, _noop
from dmp_impedance.testing.fuzz.params import _empty_value, param_cases
from dmp_impedance.testing.fuzz.stats import Stats
from dmp_impedance.testing.fuzz.setup import build_model, default_node_args, prepare_files

#: bridge commands (1 s at 1 kHz) that end the recovery wait
RECOVERY_COMMANDS = 1000


class Harness:
    """Nodes as processes + the in-process fuzzer/monitor node.

    The checks that wait for an answer of the nodes (a state change, K again, the bridge
    commanding after recovery) end when it came, or after ``event_timeout`` [s] (then they fail).
    """

    event_timeout = 20.0

    def __init__(self, env: dict[str, str], work: Path, start: Callable[[list[str], dict[str, str], Path], Any],
                 executable: Callable[[str], str], seed: int = 0) -> None:
        self.env = env
        self.work = work
        self.start_process = start
        self.executable = executable
        self.rng = random.Random(seed)
        self.stats = Stats()
        self.files = prepare_files(work / "files")
        self.gen = Gen(self.rng, self.files)
        self.msgs = Messages(self.gen)
        self.model = build_model(work / "model.yaml")
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.node: Any = None
        self._last_bridge_cmd = 0.0
        self.bridge_cmds_after: float = math.inf

    # ------------------------------------------------------------------ processes
    def start_nodes(self) -> None:
        args = default_node_args(self.model, self.work)
        for name in NODES:
            self.logs[name] = self.work / f"{name}.log"
            self.procs[name] = self.start_process([self.executable(name), *args[name]], self.env, self.logs[name])

    def stop_nodes(self, timeout: float = 20.0) -> dict[str, int]:
        codes, killed = stop_processes(self.procs, timeout)
        for name in killed:
            self.stats.violation(f"{name} did not exit within {timeout} s of SIGINT (killed)")
        self.stats.exit_codes = codes
        return codes

    def dead_nodes(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    # ------------------------------------------------------------------ rclpy side
    def open(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from dmp_impedance.robot.baxter import EFFORT_LIMIT
        from dmp_impedance.robot.stiffness_map import load_mapping

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(self.env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("fuzzer", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._clients: dict[str, Any] = {}
        vol = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pubs = {s.topic: self.node.create_publisher(_import(s.type_name), s.topic, latched if s.latched else vol)
                     for s in TOPICS}
        # a second type on a topic needs another DDS participant (Fast DDS refuses it in one)
        self.ctx2 = rclpy.Context()
        rclpy.init(context=self.ctx2, domain_id=int(self.env["ROS_DOMAIN_ID"]))
        self.node2 = rclpy.create_node("fuzzer_types", context=self.ctx2)
        self.confused = {(t, ty): self.node2.create_publisher(_import(ty), t, vol) for t, ty in CONFUSED}
        self.effort_limit = np.asarray(EFFORT_LIMIT, float)
        m = load_mapping()
        self.k_lo, self.k_hi = m.k_min.min(), m.k_max.max()
        # the monitor: own context, node and executor in its own thread, so that the fuzzing never
        # starves it (it must take ~1.6 k messages/s: every bridge command plus the other outputs)
        mon = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.mctx = rclpy.Context()
        rclpy.init(context=self.mctx, domain_id=int(self.env["ROS_DOMAIN_ID"]))
        # The node is never spun: the thread takes the messages straight from the subscriptions'
        # queues (~20 us each instead of an executor round per message), so it keeps up on a
        # loaded machine; the DDS history (depth 10000) buffers between polls.
        self.mnode = rclpy.create_node("fuzz_monitor", context=self.mctx, start_parameter_services=False)
        subs = [
            (self.mnode.create_subscription(JointState, "/robot/limb/left/joint_command", self._on_command, mon),
             self._on_command),
            (self.mnode.create_subscription(JointState, "/robot/joint_states", self._on_joint_states, mon),
             self._on_joint_states),
            (self.mnode.create_subscription(JointTrajectory, "/dmp/setpoint", self._on_setpoint, mon),
             self._on_setpoint),
            (self.mnode.create_subscription(JointState, "/dmp/stiffness", _noop, mon),
             lambda m: self._on_k(m, "/dmp/stiffness")),
            (self.mnode.create_subscription(JointState, "/stiffness/joint", _noop, mon),
             lambda m: self._on_k(m, "/stiffness/joint")),
        ]
        self._mon_stop = threading.Event()

        def monitor_loop() -> None:
            while not self._mon_stop.is_set():
                try:
                    for sub, cb in subs:
                        for _ in range(20000):
                            with sub.handle:
                                got = sub.handle.take_message(sub.msg_type, False)
                            if got is None:
                                break
                            cb(got[0])
                except Exception as exc:  # noqa: BLE001 - a monitor failure is a finding, not a hang
                    if not self._mon_stop.is_set():
                        self.stats.violation(f"monitor error: {type(exc).__name__}: {exc}")
                time.sleep(0.002)

        self._mon_thread = threading.Thread(target=monitor_loop, name="fuzz_monitor", daemon=True)
        self._mon_thread.start()
        from diagnostic_msgs.msg import DiagnosticStatus
        self.est_status: dict[str, str] = {}
        #: every state in the estimator's statuses, in order: it publishes one on every change, and
        #: a reader of depth 1 that a busy machine delays sees only the newest (a FAULT that the
        #: next stream info clears within 0.3 s was missed so)
        self.est_states: list[str] = []
        every_status = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                  reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)

        def on_est_status(m: Any) -> None:
            values = {v.key: v.value for v in m.values}
            self.est_status.update(values)
            self.est_states.append(values.get("state", "?"))

        self.plan_status: dict[str, str] = {}
        self.node.create_subscription(DiagnosticStatus, "/stiffness/status", on_est_status, every_status)
        self.node.create_subscription(DiagnosticStatus, "/dmp/status",
                                      lambda m: self.plan_status.update({v.key: v.value for v in m.values}), latched)

    def close(self) -> None:
        if getattr(self, "_mon_thread", None) is not None:
            self._mon_stop.set()
            self._mon_thread.join(timeout=5.0)
            self.mnode.destroy_node()
            self.rclpy.try_shutdown(context=self.mctx)
            self._mon_thread = None
        if self.node is not None:
            self.ex.shutdown()
            self.node.destroy_node()
            self.rclpy.try_shutdown(context=self.ctx)
            self.node2.destroy_node()
            self.rclpy.try_shutdown(context=self.ctx2)
            self.node = None

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        return spin_for(self.ex, seconds, until)

    # ------------------------------------------------------------------ monitor
    @staticmethod
    def _ours(frame_id: str) -> bool:
        return frame_id.startswith(FUZZ)

    def _on_command(self, m: Any) -> None:
        if self._ours(m.header.frame_id):
            self.stats.monitored["fuzz_joint_command_seen"] += 1
            return
        s = self.stats
        s.monitored["bridge_commands"] += 1
        self._last_bridge_cmd = time.monotonic()
        if self._last_bridge_cmd > self.bridge_cmds_after:
            s.monitored["bridge_commands_after_recovery"] += 1
        eff = np.asarray(m.effort, dtype=float)
        if list(m.name) != LEFT or len(m.position) or len(m.velocity):
            s.violation(f"bridge command with names {list(m.name)[:8]}, {len(m.position)} positions, "
                        f"{len(m.velocity)} velocities")
        if eff.shape != (7,):
            s.violation(f"bridge torque command with {eff.size} efforts")
            return
        if not np.isfinite(eff).all():
            s.monitored["bridge_bad_commands"] += 1
            s.violation(f"NON-FINITE torque command {eff.tolist()}")
            return
        if np.any(np.abs(eff) > self.effort_limit * (1 + 1e-9)):
            s.monitored["bridge_bad_commands"] += 1
            s.violation(f"OUT-OF-LIMIT torque command {eff.tolist()}")
            return
        ratio = float(np.max(np.abs(eff) / self.effort_limit))   # finite here
        s.monitored["bridge_max_effort_permille"] = max(s.monitored["bridge_max_effort_permille"], int(1000 * ratio))

    def _on_joint_states(self, m: Any) -> None:
        if self._ours(m.header.frame_id):
            return
        self.stats.monitored["robot_joint_states"] += 1
        for f in ("position", "velocity", "effort"):
            if not np.isfinite(np.asarray(getattr(m, f), dtype=float)).all():
                self.stats.violation(f"fake_baxter published a non-finite joint state {f}")

    def _on_setpoint(self, m: Any) -> None:
        if self._ours(m.header.frame_id):
            return
        self.stats.monitored["planner_setpoints"] += 1
        for pt in m.points:
            if not (np.isfinite(pt.positions).all() and np.isfinite(pt.velocities).all()):
                self.stats.violation("dmp_planner published a non-finite setpoint")

    def _on_k(self, m: Any, topic: str) -> None:
        if self._ours(m.header.frame_id):
            return
        self.stats.monitored[topic] += 1
        k = np.asarray(m.position, dtype=float)
        if not np.isfinite(k).all() or np.any(k < self.k_lo - 1e-9) or np.any(k > self.k_hi + 1e-9):
            self.stats.violation(f"{topic}: stiffness outside [{self.k_lo}, {self.k_hi}]: {k.tolist()}")

    # ------------------------------------------------------------------ services
    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 30.0,
             pump: Callable[[], None] | None = None) -> Any:
        """Service call; while waiting, ``pump`` (default: spin) keeps the executor going. None when
        the service did not appear or answer within ``timeout`` s (the nodes are alive and serve:
        only a bound, generous for a 2-core machine that other tests keep busy)."""
        cli = self._clients.get(name)
        if cli is None:
            cli = self._clients[name] = self.node.create_client(srv_type, name)
        if not cli.wait_for_service(timeout_sec=timeout):
            return None
        fut = cli.call_async(request)
        end = time.monotonic() + timeout
        while not fut.done() and time.monotonic() < end:
            if pump is not None:
                pump()
            else:
                self.ex.spin_once(timeout_sec=0.01)
        return fut.result() if fut.done() else None

    def start_plan(self) -> bool:
        from std_srvs.srv import Trigger
        res = self.call(Trigger, "/dmp_planner/start", Trigger.Request())
        return bool(res and res.success)

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Every node up (its parameter service answers) and the bridge commanding."""
        from rcl_interfaces.srv import ListParameters
        end = time.monotonic() + timeout
        for name in NODES:
            cli = self.node.create_client(ListParameters, f"/{name}/list_parameters")
            while not cli.wait_for_service(timeout_sec=0.2):
                self.ex.spin_once(timeout_sec=0.0)
                dead = self.dead_nodes()
                if dead or time.monotonic() > end:
                    raise RuntimeError(f"nodes not ready (dead: {dead}); logs in {self.work}")
            self.node.destroy_client(cli)
        while not self.start_plan():
            if time.monotonic() > end or self.dead_nodes():
                raise RuntimeError(f"dmp_planner did not start; logs in {self.work}")
            self.spin(0.5)
        if not self.spin(max(1.0, end - time.monotonic()), lambda: self.stats.monitored["bridge_commands"] > 50):
            raise RuntimeError(f"impedance_bridge is not commanding; logs in {self.work}")

    # ------------------------------------------------------------------ regressions
    def regressions(self) -> dict[str, bool]:
        """The crashes and the NaN torque the fuzzing found (fixed), replayed deterministically."""
        from rcl_interfaces.msg import Parameter as PMsg
        from rcl_interfaces.msg import ParameterType as T
        from rcl_interfaces.msg import ParameterValue
        from rcl_interfaces.srv import SetParameters
        from sensor_msgs.msg import JointState

        from dmp_impedance.nodes.emg_msgs import StreamInfo

        def set_(node: str, name: str, value: ParameterValue) -> Any:
            res = self.call(SetParameters, f"/{node}/set_parameters",
                            SetParameters.Request(parameters=[PMsg(name=name, value=value)]))
            return res.results[0] if res else None

        def dbl(v: float) -> ParameterValue:
            return ParameterValue(type=T.PARAMETER_DOUBLE, double_value=v)

        def txt(v: str) -> ParameterValue:
            return ParameterValue(type=T.PARAMETER_STRING, string_value=v)

        out: dict[str, bool] = {}
        # 1. fake_baxter: any accepted run-time parameter change crashed the node (its rosgraph Clock
        #    message shadowed rclpy.Node._clock, used for the parameter event stamp). (Found with
        #    speed_ratio, a safety bound fixed at start since; any run-time parameter shows it.)
        r1, r2 = set_("fake_baxter", "max_lag", dbl(0.2)), set_("fake_baxter", "max_lag", dbl(0.1))
        self.spin(0.5)
        out["fake_baxter accepts a run-time parameter change"] = bool(
            r1 and r1.successful and r2 and r2.successful) and "fake_baxter" not in self.dead_nodes()
        # 2. fake_baxter: task_object that raises OSError (name too long) / YAML errors crashed it
        rs = [set_("fake_baxter", "task_object", txt(v)) for v in
              ("x" * 10000, self.files["bad_yaml"], self.files["evil_yaml"], self.files["noperm"],
               self.files["binary"], self.files["dir"])]
        self.spin(0.5)
        out["fake_baxter rejects unloadable task_object with a reason"] = all(
            r is not None and not r.successful and r.reason for r in rs) and "fake_baxter" not in self.dead_nodes()
        # 3. stiffness_estimator: /emg/raw/info with an infinite or huge rate crashed it (OverflowError)
        names = ["biceps", "triceps", "forearm_flexor", "forearm_extensor"]
        #    The waits end on the estimator's own status (published on every state change), not
        #    after fixed windows: on a loaded machine its answer may take longer than a window.
        healthy = ("OK", "WARMUP", "DEGRADED")
        first = len(self.est_states)
        for rate in (INF, 1e308, 1e9):
            info = StreamInfo(rate, names, "0-1,2-3", "mV", 20, 0.0, FUZZ)
            self.pubs["/emg/raw/info"].publish(info.to_msg("fuzz"))
            self.spin(0.3)
        faulted = self.spin(self.event_timeout, lambda: "FAULT" in self.est_states[first:])
        after = len(self.est_states)
        self.pubs["/emg/raw/info"].publish(StreamInfo(2000.0, names, "0-1,2-3", "mV", 20, 0.0,
                                                      "synthetic").to_msg("emg_publisher"))
        recovered = self.spin(self.event_timeout, lambda: any(st in healthy for st in self.est_states[after:]))
        out["stiffness_estimator survives an infinite/huge stream rate (FAULT, then recovers)"] = (
            faulted and recovered and "stiffness_estimator" not in self.dead_nodes())
        self.stats.recovery["estimator_states_after_bad_info"] = self.est_states[first:]
        # 4. impedance_bridge: huge finite joint states (q = -1e308, qd = +1e308) gave NaN torques
        bad_before = self.stats.monitored["bridge_bad_commands"]
        for _ in range(50):
            m = JointState(name=list(LEFT), position=[-1e308] * 7, velocity=[1e308] * 7, effort=[0.0] * 7)
            m.header.frame_id = FUZZ
            self.pubs["/robot/joint_states"].publish(m)
            self.spin(0.01)
        self.spin(0.5)
        out["impedance_bridge never commands NaN for huge finite joint states"] = (
            self.stats.monitored["bridge_bad_commands"] == bad_before and "impedance_bridge" not in self.dead_nodes())
        # 5. stiffness_estimator: one valid chunk stamped in 2038 silenced /stiffness/joint for good
        #    (the output stamps had to keep increasing)
        from dmp_impedance.nodes.emg_msgs import chunk_to_image
        self.pubs["/emg/raw"].publish(chunk_to_image(np.random.default_rng(0).normal(0, 0.1, (20, 4)),
                                                     (2 ** 31 - 1) * 1_000_000_000, FUZZ))
        self.spin(2.0)
        k0 = self.stats.monitored["/stiffness/joint"]
        #    (more than 20 K after the 2 s the chunk had to be handled in: ends when they came)
        self.spin(self.event_timeout, lambda: self.stats.monitored["/stiffness/joint"] - k0 > 20)
        out["stiffness_estimator keeps publishing K after a chunk stamped in the far future"] = (
            self.stats.monitored["/stiffness/joint"] - k0 > 20 and "stiffness_estimator" not in self.dead_nodes())
        self.stats.recovery["regressions"] = out
        for name, ok in out.items():
            if not ok:
                self.stats.violation(f"regression: {name}")
        return out

    # ------------------------------------------------------------------ topic fuzz
    def publish_one(self) -> None:
        specs = TOPICS
        spec = self.rng.choices(specs, weights=[s.weight for s in specs])[0]
        msg = getattr(self.msgs, spec.gen)(spec.topic)
        self.pubs[spec.topic].publish(msg)
        self.stats.topic_cases[spec.topic] += 1

    def publish_confused(self) -> None:
        from std_msgs.msg import Float64, String
        from sensor_msgs.msg import JointState
        (topic, ty), pub = self.rng.choice(list(self.confused.items()))
        msg = {"std_msgs.msg.String": String(data="x" * 100), "std_msgs.msg.Float64": Float64(data=NAN),
               "sensor_msgs.msg.JointState": JointState()}[ty]
        pub.publish(msg)
        self.stats.confused_cases[f"{topic} as {ty}"] += 1

    # ------------------------------------------------------------------ parameter fuzz
    def param_batches(self, n_random: int, pump: Callable[[], None] | None = None
                      ) -> list[tuple[str, str, list[tuple[str, Any]], Any]]:
        """[(node, param, cases, original ParameterValue)] for every parameter of every node."""
        from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters
        out = []
        for node in NODES:
            names = self.call(ListParameters, f"/{node}/list_parameters", ListParameters.Request(), pump=pump)
            if names is None:
                self.stats.service_failures.append(f"{node}: list_parameters did not answer")
                continue
            names = sorted(names.result.names)
            desc = self.call(DescribeParameters, f"/{node}/describe_parameters",
                             DescribeParameters.Request(names=names), pump=pump)
            if desc is None:
                self.stats.service_failures.append(f"{node}: describe_parameters did not answer")
                continue
            got = self.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=names), pump=pump)
            values = list(got.values) if got is not None else []
            if len(values) != len(names):
                # rclpy answers nothing at all when one of the names is declared without a value (the
                # [] defaults): ask one by one; those are restored as an empty array of their type
                values = []
                for name, d in zip(names, desc.descriptors):
                    got = self.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=[name]),
                                    pump=pump)
                    values.append(got.values[0] if got is not None and got.values else _empty_value(d.type))
            for name, d, v in zip(names, desc.descriptors, values):
                # read-only ones are fuzzed too (must be refused) but need no restoring
                out.append((node, name, param_cases(self.gen, name, d, n_random), None if d.read_only else v))
        return out

    def fuzz_node(self, node: str, batches: list[tuple[str, list[tuple[str, Any]], Any]], dwell: float,
                  pump: Callable[[], None]) -> None:
        """Set every case of every parameter of ``node`` (one request; the service sets each entry
        on its own and answers per entry), let the last values act together for ``dwell`` seconds
        (while ``pump`` keeps the topic fuzz going), then restore the original values."""
        from rcl_interfaces.msg import Parameter as PMsg
        from rcl_interfaces.srv import SetParameters
        if node in self.dead_nodes():
            return  # reported as a dead node; do not wait for its services
        flat = [(name, label, v) for name, cases, _ in batches for label, v in cases]
        req = SetParameters.Request(parameters=[PMsg(name=n, value=v) for n, _, v in flat])
        res = self.call(SetParameters, f"/{node}/set_parameters", req, timeout=60.0, pump=pump)
        if res is None:
            self.stats.service_failures.append(f"{node}: set_parameters did not answer "
                                               f"(alive: {node not in self.dead_nodes()})")
            return
        for (name, label, _), r in zip(flat, res.results):
            key = f"{node}/{name}"
            self.stats.param_tried[key] += 1
            if r.successful:
                self.stats.param_accepted[key] += 1
                acc = self.stats.param_accepted_samples.setdefault(key, [])
                if len(acc) < 6:
                    acc.append(label)
            else:
                self.stats.param_rejected[key] += 1
                if not r.reason.strip():
                    self.stats.param_no_reason.append(f"{key} = {label}")
                samples = self.stats.param_reasons.setdefault(key, [])
                if len(samples) < 3 and r.reason not in samples:
                    samples.append(r.reason[:200])
        end = time.monotonic() + dwell
        while time.monotonic() < end:
            pump()
        todo = [(name, original) for name, _, original in batches if original is not None]
        for _attempt in range(3):   # cross-parameter rules may need another order
            res = self.call(SetParameters, f"/{node}/set_parameters",
                            SetParameters.Request(parameters=[PMsg(name=n, value=v) for n, v in todo]),
                            timeout=30.0, pump=pump)
            if res is None:
                break
            todo = [(n, v) for (n, v), r in zip(todo, res.results) if not r.successful]
            if not todo:
                return
        self.stats.service_failures.append(f"{node}: restoring {[n for n, _ in todo]} failed "
                                           f"({res.results[-1].reason if res else 'no answer'})")

    # ------------------------------------------------------------------ the campaign
    def run(self, duration: float, rate_hz: float = 400.0, n_random: int = 2, dwell: float = 0.1,
            param_rounds: int = 1, progress: Callable[[str], None] | None = None,
            restore_period: float = 2.0) -> None:
        """Topic fuzz for ``duration`` s at ~``rate_hz`` messages/s, with ``param_rounds`` sweeps
        over every parameter interleaved; then recovery checks."""
        t_end = time.monotonic() + duration
        period = 1.0 / rate_hz
        state = {"next": time.monotonic()}

        state["restore"] = time.monotonic() + restore_period

        def pump() -> None:
            now = time.monotonic()
            if now >= state["restore"]:   # undo robot-level fuzz (stop, disable, 1 Hz states) now and then
                state["restore"] = now + restore_period
                state["enable"] = now + 0.1    # enable after the reset was surely handled
                self._restore_inputs(enable=False)
            if now >= state.get("enable", math.inf):
                state["enable"] = math.inf
                self._restore_inputs(reset=False)
            while state["next"] <= now:
                self.publish_one()
                if self.rng.random() < 0.01:
                    self.publish_confused()
                state["next"] += period
                if now - state["next"] > 0.5:      # fell behind (machine busy): do not burst
                    state["next"] = now
            self.ex.spin_once(timeout_sec=min(period, 0.005))

        rounds = 0
        last_report = time.monotonic()
        while True:
            if rounds < param_rounds:
                by_node: dict[str, list[tuple[str, list[tuple[str, Any]], Any]]] = defaultdict(list)
                for node, name, cases, original in self.param_batches(n_random, pump):
                    by_node[node].append((name, cases, original))
                for node, batches in by_node.items():
                    self.fuzz_node(node, batches, dwell, pump)
                    if progress and time.monotonic() - last_report > 10:
                        last_report = time.monotonic()
                        progress(self.progress_line())
                rounds += 1
            if time.monotonic() >= t_end and rounds >= param_rounds:
                break
            if rounds >= param_rounds:
                while time.monotonic() < t_end:
                    pump()
                    if progress and time.monotonic() - last_report > 10:
                        last_report = time.monotonic()
                        progress(self.progress_line())
        self.recover()

    def progress_line(self) -> str:
        s = self.stats
        return (f"topic cases {sum(s.topic_cases.values())}, param cases {sum(s.param_tried.values())}, "
                f"bridge commands judged {s.monitored['bridge_commands']}, violations {len(s.violations)}, "
                f"dead {self.dead_nodes()}")

    def _restore_inputs(self, reset: bool = True, enable: bool = True) -> None:
        """Undo the fuzz of latched-style inputs: reset + enable the robot, default command timeout,
        speed ratio and joint-state rate, the true sEMG stream info."""
        from std_msgs.msg import Bool, Empty, Float64, UInt16

        from dmp_impedance.nodes.emg_msgs import StreamInfo
        if reset:
            self.pubs["/robot/set_super_reset"].publish(Empty())
            self.pubs["/robot/limb/left/joint_command_timeout"].publish(Float64(data=0.2))
            self.pubs["/robot/limb/left/set_speed_ratio"].publish(Float64(data=0.3))
            self.pubs["/robot/joint_state_publish_rate"].publish(UInt16(data=100))
            info = StreamInfo(2000.0, ["biceps", "triceps", "forearm_flexor", "forearm_extensor"], "0-1,2-3",
                              "mV", 20, 0.0, "synthetic")
            self.pubs["/emg/raw/info"].publish(info.to_msg("emg_publisher"))
        if enable:
            self.pubs["/robot/set_super_enable"].publish(Bool(data=True))

    def recover(self) -> None:
        """Back to a sane input set: the system must recover (bridge commanding, estimator not FAULT)."""
        self.spin(0.3)
        self._restore_inputs(enable=False)
        self.spin(0.3)
        self._restore_inputs(reset=False)
        self.spin(0.5)
        self.stats.recovery["planner_restarted"] = self.start_plan()
        self.bridge_cmds_after = time.monotonic() + 0.5
        # until the bridge has commanded for a while again (RECOVERY_COMMANDS, ten times what the
        # test asks) or event_timeout [s] (then the checks fail); not a fixed window, which a
        # loaded machine could leave too short
        self.spin(self.event_timeout,
                  lambda: self.stats.monitored["bridge_commands_after_recovery"] >= RECOVERY_COMMANDS)
        self.stats.recovery["bridge_commands_after_recovery"] = self.stats.monitored["bridge_commands_after_recovery"]
        self.stats.recovery["estimator_state"] = self.est_status.get("state", "?")
        self.stats.recovery["estimator_reasons"] = self.est_status.get("reasons", "")
        self.stats.recovery["planner_state"] = self.plan_status.get("state", "?")
        self.stats.recovery["dead_nodes"] = self.dead_nodes()

    # ------------------------------------------------------------------ start-up cases
    def run_startup_cases(self, cases: list[tuple[str, list[str]]], parallel: int = 3,
                          timeout: float = 40.0) -> None:
        """Each must exit with code 2 and an ``error:`` line, without a traceback."""
        pending = list(enumerate(cases))
        running: list[tuple[int, str, list[str], subprocess.Popen, Path, float]] = []
        while pending or running:
            while pending and len(running) < parallel:
                i, (node, args) = pending.pop(0)
                log = self.work / f"startup_{i}_{node}.log"
                running.append((i, node, args, self.start_process([self.executable(node), *args], self.env, log),
                                log, time.monotonic()))
            time.sleep(0.05)
            for item in list(running):
                i, node, args, proc, log, t0 = item
                rc = proc.poll()
                if rc is None and time.monotonic() - t0 < timeout:
                    continue
                if rc is None:
                    stop_process(proc, timeout=10.0)
                    rc = "running"
                running.remove(item)
                text = log.read_text(errors="replace")
                err = [ln for ln in text.splitlines() if "error:" in ln]
                ok = rc == 2 and "Traceback" not in text and len(err) == 1
                self.stats.startup_cases.append({"node": node, "args": " ".join(args[1:]), "rc": rc,
                                                 "error": err[0][:240] if err else text[-240:], "ok": ok})
                if not ok:
                    self.stats.violation(f"start-up case {node} {' '.join(args[1:])}: rc {rc}, "
                                         f"{'traceback' if 'Traceback' in text else ''} {text[-300:]!r}")

    # ------------------------------------------------------------------ final checks
    def final_checks(self) -> None:
        s = self.stats
        for name, log in self.logs.items():
            text = log.read_text(errors="replace")
            lines = [ln for ln in text.splitlines() if "rejected" in ln]
            s.rejection_lines[name] = len(lines)
            # rclpy's Future.__del__ at interpreter exit ("Exception ignored in") is not a node failure
            ignored = text.count("Exception ignored in: <function Future.__del__")
            s.monitored[f"{name}_ignored_exit_warnings"] += ignored
            if text.count("Traceback") > ignored:
                s.violation(f"{name}: traceback in its log")
            if name == "impedance_bridge":
                import re
                m = re.search(r"sent (\d+) torque commands", text)
                if m:
                    s.monitored["bridge_commands_sent"] = int(m.group(1))
            if name in REJECTING_NODES and not lines:
                s.violation(f"{name}: no 'rejected' line in its log although it was fed bad input")
        for name in s.recovery.get("dead_nodes", []):
            s.violation(f"{name} died during the fuzzing (see {self.logs[name]})")
        for name, rc in s.exit_codes.items():
            if rc != 0:
                s.violation(f"{name} exit code {rc} after SIGINT")
        if Path(self.files["marker"]).exists():
            s.violation("the !!python/object YAML payload was executed")
        if s.monitored["bridge_commands"] == 0:
            s.violation("no bridge command was judged")
        if not s.recovery.get("bridge_commands_after_recovery"):
            s.violation("the bridge did not command after recovery")
        if s.param_no_reason:
            s.violation(f"{len(s.param_no_reason)} parameter rejections without a reason")
        for f in s.service_failures:
            s.violation(f"parameter service: {f}")
        try:
            from dmp_impedance.bags.reader import read_messages
            n = sum(1 for _ in read_messages(self.work / "bag"))
            s.recovery["bag_messages"] = n
            if n == 0:
                s.violation("the bag is empty")
        except Exception as exc:  # noqa: BLE001 - reported as a finding
            s.violation(f"the bag is not readable: {type(exc).__name__}: {exc}")


