"""Inputs that a control thread takes itself, at the start of each period, instead of an executor.

A 1 kHz control loop in a Python node shares the GIL with its executor thread: every executor
wake-up (a joint state, a setpoint) runs Python callbacks, and a period that falls due meanwhile
waits for the GIL (up to ``sys.getswitchinterval()``) or is skipped. Subscriptions on a node
that no executor spins (a hidden node, name starting with ``_``) keep their messages in the DDS
reader's history (keep-last, the subscription's depth) until taken; :class:`PolledInputs` takes
them in the control thread as CDR bytes with their message info (the publisher GID too, where
:data:`~dmp_impedance.nodes.raw_take.GID_AVAILABLE`: command ownership needs it), so one thread
owns the hot path and an empty poll costs microseconds (rcl take: about 1.3 us, with the GID
through ctypes about 4.5 us).

Messages keep their order per topic; a handler is called for every message (counters, gap
watches and rejections see each one, as with callbacks). The latency is the same as with an
executor: a message that arrived during period ``n`` is used by the command of period ``n + 1``
either way.
"""
from __future__ import annotations

from typing import Any, Callable, Iterable, Sequence

from rclpy.subscription import Subscription

from dmp_impedance.nodes.raw_take import GID_AVAILABLE, GidTake, take_serialized

#: a handler of raw input: (CDR bytes, message info)
RawHandler = Callable[[bytes, dict[str, Any]], None]


class _Source:
    """One subscription, its handler and how its takes are read."""

    __slots__ = ("sub", "taker", "handler")

    def __init__(self, sub: Subscription, handler: RawHandler, gid: bool) -> None:
        self.sub = sub
        self.taker = GidTake(sub) if gid and GID_AVAILABLE else None
        self.handler = handler

    def takes(self) -> Iterable[tuple[bytes, dict[str, Any]]]:
        return self.taker if self.taker is not None else take_serialized(self.sub)


class PolledInputs:
    """Subscriptions taken by :meth:`poll` (call it from the one thread that uses them).

    ``raw``: (subscription, handler of the CDR bytes) pairs, taken without the publisher GID;
    ``owned_raw``: the same, taken with it (a handler that reads the bytes in place, checks the
    publisher and deserializes with rclpy what it cannot read). Topics are polled in that order.
    """

    def __init__(self, raw: Sequence[tuple[Subscription, RawHandler]],
                 owned_raw: Sequence[tuple[Subscription, RawHandler]] = ()) -> None:
        self._sources = ([_Source(s, h, gid=False) for s, h in raw]
                         + [_Source(s, h, gid=True) for s, h in owned_raw])

    def poll(self) -> int:
        """Take and handle every message that has arrived, topic by topic (oldest first);
        returns how many were taken."""
        n = 0
        for src in self._sources:
            handler = src.handler
            for data, info in src.takes():
                n += 1
                handler(data, info)
        return n

    def close(self) -> None:
        """Free the take buffers (before the subscriptions' node is destroyed)."""
        for src in self._sources:
            if src.taker is not None:
                src.taker.close()
