"""The experiment process's own rclpy node on the experiment's domain (:class:`Observer`): it
follows the trial (latched status, task state, lockstep grants) and calls services.

What it watches costs CPU here per message: an executor wakes up once per message and builds its
wait set in Python each time (~0.3-0.5 ms here; with the sEMG chunks and the planner's progress,
which nothing reads, ~9700 messages made 4-5 s of the demo process's CPU). So the watched topics
(the latched statuses of robot, bridge and planner, the task state, the estimator's indicator)
are subscribed on a hidden node that no executor spins: :meth:`Observer.spin_until` takes what
is queued on them (CDR bytes) between its waits and deserialises only the newest message of each;
the executor spins the node with the services and the subscriptions made for one wait. Each
subscriber costs its publisher too (one more delivery to another process), so the observer
subscribes to nothing it does not read.

Its DDS participant has the package's profile (``config/dds/dmp_impedance.xml``, unless the user
chose a profiles file), as the demo's children have: among others a participant announcement
every 0.5 s (Fast DDS: 3 s). Started together, the demonstration's nodes were seen by this process
only at a node's next periodic announcement (benchmarks/LOCKSTEP_RESULTS.md, session 14).
"""
from __future__ import annotations

import contextlib
import math
import os
import time
from typing import Any, Callable, Iterator, Sequence

from dmp_impedance import topics
from dmp_impedance.experiment.supervisor import Supervisor
from dmp_impedance.nodes.client import call_trigger
from dmp_impedance.resources import DDS_PROFILE_VARS, dds_profile_path, users_dds_profile_chosen

#: how long :meth:`Observer.spin_until` waits between two looks at the watched topics [s]
POLL_S = 0.01


@contextlib.contextmanager
def observer_profile() -> Iterator[None]:
    """Around the creation of this process's first DDS participant: the package's profile
    (:func:`~dmp_impedance.resources.dds_profile_path`, the real-time one: the observer is no part
    of a lockstep loop) unless a profiles file of the user's is chosen (a variable of
    :data:`~dmp_impedance.resources.DDS_PROFILE_VARS` set to anything but one of the package's
    profiles); the environment is restored after (children started later do not inherit it).
    Fast DDS reads the file once per process: in a process that already made a participant
    (a test's) this changes nothing."""
    saved = {v: os.environ.get(v) for v in DDS_PROFILE_VARS}
    path = dds_profile_path(False)
    if not users_dds_profile_chosen(os.environ) and path.is_file():
        for v in DDS_PROFILE_VARS:
            os.environ[v] = str(path)
    try:
        yield
    finally:
        for v, value in saved.items():
            if value is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = value


class Observer:
    """This process's rclpy node on the experiment's domain."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState

        from dmp_impedance.nodes.qos import LATCHED_QOS, SENSOR_QOS

        from dmp_impedance.security import checked, enclave_arguments

        self.rclpy = rclpy
        self.context = rclpy.Context()
        # SROS2 enclave /dmp_impedance/demo; a security failure is one line (SecurityUnavailable)
        with checked(), observer_profile():
            rclpy.init(args=["--ros-args", *enclave_arguments("demo")], context=self.context, domain_id=domain_id)
            try:
                self.node = rclpy.create_node("dmp_impedance_demo", context=self.context)
                # the watched topics: taken by spin_until, never by an executor
                self.watch_node = rclpy.create_node("_dmp_impedance_demo_watch", context=self.context,
                                                    start_parameter_services=False, enable_rosout=False)
            except Exception:
                rclpy.try_shutdown(context=self.context)
                raise
        self.ex = SingleThreadedExecutor(context=self.context)
        self.ex.add_node(self.node)
        self.last: dict[str, Any] = {}
        self._deserialize = deserialize_message
        #: (name, subscription) of the watched topics: the newest message of each goes to last[name]
        self._watched = [(name, self.watch_node.create_subscription(msg_type, topic, _never_called, qos, raw=True))
                         for name, msg_type, topic, qos in (
                             ("task", JointState, topics.TASK_STATE, SENSOR_QOS),
                             ("plan_status", DiagnosticStatus, topics.PLAN_STATUS, LATCHED_QOS),
                             ("indicator", JointState, topics.STIFFNESS_INDICATOR, SENSOR_QOS),
                             ("bridge", DiagnosticStatus, topics.BRIDGE_STATUS, LATCHED_QOS),
                             ("robot", DiagnosticStatus, topics.ROBOT_STATE, LATCHED_QOS))]

    def poll(self) -> int:
        """Take every message queued on the watched topics; the newest of each, deserialised,
        becomes ``last[name]``. Returns how many were taken."""
        from dmp_impedance.nodes.raw_take import take_serialized

        n = 0
        for name, sub in self._watched:
            newest = None
            for raw, _info in take_serialized(sub):
                newest = raw
                n += 1
            if newest is not None:
                self.last[name] = self._deserialize(newest, sub.msg_type)
        return n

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

    @contextlib.contextmanager
    def counted_subscriber(self, topic: str, msg_type: Any) -> Iterator[Callable[[], bool]]:
        """Inside the block this process subscribes to ``topic`` (raw, nothing deserialised) until
        its first message; yields whether that came. A publisher that waits for N subscribers
        (emg_publisher's ``wait_for_subscribers``) counts this one: it starts only once this
        process subscribes, and this subscription ends with its first message (the stream
        started), so the stream is not delivered here."""
        from dmp_impedance.nodes.qos import SENSOR_QOS

        got = [False]

        def first(_raw: bytes) -> None:
            got[0] = True
        sub = self.node.create_subscription(msg_type, topic, first, SENSOR_QOS, raw=True)
        try:
            yield lambda: got[0]
        finally:
            self.node.destroy_subscription(sub)

    def paused_at(self) -> float:
        """Lockstep: sim time [s] at which fake_baxter waits for a peer (NaN while it runs)."""
        vals = self.status_values("robot")
        if not vals.get("lockstep_waiting_for"):
            return math.nan
        return float(vals["stamp_s"])

    def reset(self) -> None:
        self.poll()   # (what was queued belongs to the phase before)
        self.last.clear()

    def spin_until(self, cond: Callable[[], bool], timeout: float, sup: Supervisor,
                   tick: Callable[[], None] | None = None) -> bool:
        """Until ``cond()`` holds (True) or ``timeout`` [s] passed (False): take the watched
        topics (:meth:`poll`), check ``cond``, the children (``sup.check``) and ``tick``, then
        spin the executor (services, a wait's own subscriptions) for up to :data:`POLL_S`."""
        end = time.monotonic() + timeout
        while True:
            self.poll()
            if cond():
                return True
            if time.monotonic() >= end:
                return False
            sup.check()
            if tick is not None:
                tick()
            self.ex.spin_once(timeout_sec=POLL_S)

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
        self.watch_node.destroy_node()
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)


def _never_called(_msg: Any) -> None:
    """The callback of a watched subscription (no executor spins its node)."""
