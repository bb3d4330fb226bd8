"""A node's end of the lockstep protocol (:mod:`dmp_impedance.lockstep`): grants, the executor."""
from __future__ import annotations

import struct
from typing import Any, Callable, Sequence

import rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription
from rclpy.serialization import serialize_message
from sensor_msgs.msg import TimeReference

from dmp_impedance import topics
from dmp_impedance.lockstep import GrantBook
from dmp_impedance.nodes.params import ParamNode
from dmp_impedance.nodes.qos import GRANT_QOS, LOCKSTEP_QOS

_TIME = struct.Struct("<iI")                    # builtin_interfaces/Time in CDR (little-endian)
_U32 = struct.Struct("<I")
_SENTINEL_UNTIL = (0x5EC0_0001, 0x1A2B_3C4D)    # distinct values that occur nowhere else
_SENTINEL_OUTPUT = (0x5EC0_0002, 0x2B3C_4D5E)

def lockstep_executor(context: Any = None) -> Any:
    """The executor of lockstep nodes: rclpy's EventsExecutor (C++ event queue).

    A lockstep run is a chain of message round trips, so the cost per callback sets its speed.
    Measured here (rclpy 7.1.6, two processes, JointState ping-pong, reliable transient local):
    round trip p50 214 us with the EventsExecutor against 749 us with the SingleThreadedExecutor.
    """
    from rclpy.experimental import EventsExecutor  # noqa: PLC0415 - the bag recorder/player never spin it
    return EventsExecutor(context=context)


class LockstepInputs:
    """Composed lockstep (:mod:`dmp_impedance.nodes.lockstep_loop`): raw subscriptions that the
    physics thread takes itself, in a fixed order, instead of its executor dispatching each
    message.

    In the composed loop every tick, grant and command of a step is published by the physics
    thread itself, so each is in its subscriber's queue as soon as ``publish`` returns (Fast DDS
    delivers within the process in the writer's thread). Through the EventsExecutor each is a
    ``spin_once`` of its own (its event queue, a ``Context.ok`` call, the GIL released and taken
    back): 13-26 us of the thread's CPU besides the callback, measured in the composed loop
    (benchmarks/LOCKSTEP_RESULTS.md "Session 13"); a take here is a few us. The subscriptions are
    the same (topic, QoS, raw bytes, every publisher's messages, another process's included), on
    a hidden node that no executor spins.
    """

    def __init__(self) -> None:
        self._sources: list[tuple[Any, Any, Callable[[bytes], None]]] = []

    def add(self, sub: Subscription, handler: Callable[[bytes], None]) -> None:
        """Take ``sub``'s messages (CDR bytes) in :meth:`poll`, after those added before."""
        self._sources.append((sub.handle, sub.msg_type, handler))

    def extend(self, other: LockstepInputs) -> None:
        """Take ``other``'s subscriptions too, after these."""
        self._sources.extend(other._sources)

    def __len__(self) -> int:
        return len(self._sources)

    def poll(self) -> int:
        """Take at most one queued message of each subscription, in the order they were added,
        and call its handler with it (as the executor would: one message per callback); returns
        how many were taken. Ordered upstream first (the planner's tick before the bridge's
        inputs, fake_baxter's marker stiffness last), one pass takes a whole step's exchange
        (the bridge's command, which the executor dispatches, is out when it ends)."""
        n = 0
        for handle, msg_type, handler in self._sources:
            with handle:
                got = handle.take_message(msg_type, True)
            if got is not None:
                n += 1
                handler(got[0])
        return n


class LockstepNode(ParamNode):
    """A :class:`ParamNode` that can take part in the lockstep protocol.

    Its ``PARAMS`` hold a read-only boolean ``lockstep``. With it set, the node spins
    :func:`lockstep_executor` and its time is the newest tick it has processed,
    ``self._tick_ns`` [ns] (set by the node's tick callback), instead of the ROS clock.

    ``polled`` (lockstep only; the composed loop, :mod:`dmp_impedance.nodes.lockstep_loop`): the
    node's lockstep inputs (:meth:`lockstep_subscription`) live on a hidden node ``_<name>_input``
    that no executor spins, listed in :attr:`lockstep_inputs` for the physics thread to take
    (:class:`LockstepInputs`); its timers, services and parameters stay with the executor.
    """

    def __init__(self, node_name: str | None = None, *, polled: bool = False, **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.lockstep = bool(self.params["lockstep"])
        self._tick_ns = -1      # lockstep: the newest tick (joint-state instant) processed [ns]
        #: composed lockstep: the inputs the physics thread takes (None: the executor dispatches them)
        self.lockstep_inputs = LockstepInputs() if polled and self.lockstep else None
        self.poll_node: Node | None = None if self.lockstep_inputs is None else rclpy.create_node(
            f"_{self.get_name()}_input", context=self.context, start_parameter_services=False,
            enable_rosout=False)

    def lockstep_subscription(self, msg_type: Any, topic: str, handler: Callable[[bytes], None],
                              qos: Any) -> Subscription:
        """A raw lockstep input: on this node (the executor calls ``handler`` with the CDR bytes),
        or with ``polled`` on the hidden input node, taken by :attr:`lockstep_inputs`."""
        if self.poll_node is None or self.lockstep_inputs is None:
            return self.create_subscription(msg_type, topic, handler, qos, raw=True)
        sub = self.poll_node.create_subscription(msg_type, topic, handler, qos, raw=True)
        self.lockstep_inputs.add(sub, handler)
        return sub

    def close_lockstep_inputs(self) -> None:
        """Destroy the hidden input node (``polled``; nothing else takes its messages then)."""
        if self.poll_node is not None:
            self.poll_node.destroy_node()
            self.poll_node = None

    def make_executor(self) -> Any:
        return lockstep_executor() if self.lockstep else super().make_executor()

    def _now_ns(self) -> int:
        """The node's time [ns]: the ROS clock, or in lockstep the newest tick processed."""
        return self._tick_ns if self.lockstep else self.get_clock().now().nanoseconds

    def _now(self) -> float:
        """The node's time [s] (see :meth:`_now_ns`)."""
        return self._now_ns() * 1e-9


class LockstepLink:
    """A node's end of the lockstep protocol (:mod:`dmp_impedance.lockstep`).

    Publishes this node's grants on ``/lockstep/grant/<node name>`` (unless ``publish`` is false:
    the time master only listens) and keeps the newest grant of each peer in ``upstream`` (a
    :class:`GrantBook`) from that peer's grant topic (so a node receives only the grants it waits
    for: not its own, nor those of the other peers); ``on_grant`` is called after a grant changed
    the book. The grant subscriptions are created on ``sub_node`` (default: ``node``), e.g. a node
    spun by the thread that waits for the grants; with ``inputs`` they are taken by it
    (:class:`LockstepInputs`; ``sub_node`` then is a node no executor spins).
    """

    def __init__(self, node: Node, upstream: Sequence[str] = (), *, observers: Sequence[str] = (),
                 publish: bool = True, sub_node: Node | None = None,
                 on_grant: Callable[[], None] | None = None, inputs: LockstepInputs | None = None) -> None:
        self.name = node.get_name()
        self.book = GrantBook(upstream, observers)
        self.on_grant = on_grant
        self.granted_ns = -1
        # the grant as serialized bytes with its two stamps written in place (publishing bytes
        # costs a fraction of converting a message object, and a grant goes out every step)
        sample = TimeReference(source=self.name)
        sample.header.frame_id = self.name
        sample.header.stamp.sec, sample.header.stamp.nanosec = _SENTINEL_UNTIL
        sample.time_ref.sec, sample.time_ref.nanosec = _SENTINEL_OUTPUT
        self._buf = bytearray(serialize_message(sample))
        self._until_at = self._buf.find(_TIME.pack(*_SENTINEL_UNTIL))
        self._output_at = self._buf.find(_TIME.pack(*_SENTINEL_OUTPUT))
        if min(self._until_at, self._output_at) < 0:
            raise RuntimeError("lockstep grant template: stamps not found in the serialized sample")
        self.pub = (node.create_publisher(TimeReference, topics.lockstep_grant(self.name), GRANT_QOS)
                    if publish else None)
        for peer in self.book.grants:
            sub = (sub_node or node).create_subscription(TimeReference, topics.lockstep_grant(peer),
                                                         self._on_grant, LOCKSTEP_QOS, raw=True)
            if inputs is not None:
                inputs.add(sub, self._on_grant)

    def _on_grant(self, raw: bytes) -> None:
        """A grant as CDR bytes: header.stamp (until), frame_id, time_ref (output), source."""
        try:
            sec, nanosec = _TIME.unpack_from(raw, 4)
            r = (12 + _U32.unpack_from(raw, 12)[0] + 3) & ~3      # after frame_id, aligned to 4
            out_sec, out_nanosec = _TIME.unpack_from(raw, 4 + r)
            length = _U32.unpack_from(raw, 12 + r)[0]
            source = raw[16 + r:15 + r + length].decode()
        except (struct.error, UnicodeDecodeError):
            return   # not a grant of this protocol
        if (self.book.update(source, sec * 1_000_000_000 + nanosec, out_sec * 1_000_000_000 + out_nanosec)
                and self.on_grant is not None):
            self.on_grant()

    def grant(self, until_ns: int, output_ns: int = 0) -> None:
        """Announce: done with every instant <= ``until_ns``; newest output stamped ``output_ns``."""
        if self.pub is None or until_ns <= self.granted_ns:
            return
        self.granted_ns = until_ns
        _TIME.pack_into(self._buf, self._until_at, *divmod(int(until_ns), 1_000_000_000))
        _TIME.pack_into(self._buf, self._output_at, *divmod(int(output_ns), 1_000_000_000))
        self.pub.publish(bytes(self._buf))
