"""The experiment process's own rclpy node on the experiment's domain (:class:`Observer`): it
follows the trial (latched status, task state, lockstep grants) and calls services."""
from __future__ import annotations

import math
import time
from typing import Any, Callable, Sequence

from dmp_impedance import topics
from dmp_impedance.experiment.supervisor import Supervisor
from dmp_impedance.nodes.client import call_trigger


class Observer:
    """This process's rclpy node on the experiment's domain."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from sensor_msgs.msg import Image, JointState

        from dmp_impedance.nodes.qos import LATCHED_QOS, SENSOR_QOS

        from dmp_impedance.security import checked, enclave_arguments

        self.rclpy = rclpy
        self.context = rclpy.Context()
        # SROS2 enclave /dmp_impedance/demo; a security failure is one line (SecurityUnavailable)
        with checked():
            rclpy.init(args=["--ros-args", *enclave_arguments("demo")], context=self.context, domain_id=domain_id)
            try:
                self.node = rclpy.create_node("dmp_impedance_demo", context=self.context)
            except Exception:
                rclpy.try_shutdown(context=self.context)
                raise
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
        output stamp of its grants on /lockstep/grant/bag_recorder; subscribed only meanwhile)."""
        from sensor_msgs.msg import TimeReference

        from dmp_impedance.nodes.qos import LOCKSTEP_QOS

        recorded = [-1]

        def on_grant(msg: Any) -> None:
            if msg.source == "bag_recorder":
                recorded[0] = max(recorded[0], msg.time_ref.sec * 1_000_000_000 + msg.time_ref.nanosec)
        sub = self.node.create_subscription(TimeReference, topics.lockstep_grant("bag_recorder"), on_grant,
                                            LOCKSTEP_QOS)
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
        """Call the Trigger ``service``: ``(success, message)`` (see :func:`call_trigger`)."""
        return call_trigger(self.node, self.ex, service, timeout)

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
