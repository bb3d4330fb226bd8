"""A node's command ownership of one input topic: :class:`dmp_impedance.ownership.Ownership`
fed from the DDS graph (``get_publishers_info_by_topic``) and the per-message publisher GID.

The graph is read by :meth:`OwnedInput.refresh` (the node's ownership timer, ``ownership_check_rate``,
10 Hz by default) and, at most every 10 ms, when a message comes from a GID the last snapshot does
not hold; never per message otherwise. :meth:`OwnedInput.accept` is the per-message check: one
bytes comparison with the owner's GIDs on the fast path; without a GID (lockstep's
EventsExecutor passes no message info) the subscription's matched-publisher count (a counter of
the DDS reader, no graph query) stands in (docs/RELIABILITY.md#command-ownership).
"""
from __future__ import annotations

import time
from typing import Any

from rclpy.node import Node

from dmp_impedance.ownership import OWNER, UNKNOWN, Ownership, Publisher

UNKNOWN_REFRESH_S = 0.01    # a message from an unknown GID re-reads the graph at most this often
UNKNOWN_NODE = "_NODE_NAME_UNKNOWN_"   # rmw's node name of an endpoint whose participant is not known yet


class OwnedInput:
    """Ownership of ``topic`` as seen by ``node`` (``sub``: the subscription whose messages are
    checked; ``owner_name``: the node that may command, "" = the first publisher seen)."""

    def __init__(self, node: Node, topic: str, owner_name: str = "", sub: Any = None, *,
                 enabled: bool = True) -> None:
        self.node = node
        self.topic = topic
        self.sub = sub
        #: False (the node's ``ownership: false``): every publisher is obeyed, as by Baxter itself;
        #: no owner is chosen, nothing is held
        self.enabled = enabled
        self.own = Ownership(topic, owner_name)
        self._t_unknown = -1.0

    def refresh(self) -> bool:
        """Read the publishers on the topic from the graph; whether owner or hold changed."""
        if not self.enabled:
            return False
        infos = self.node.get_publishers_info_by_topic(self.topic)
        return self.own.publishers(Publisher("" if i.node_name == UNKNOWN_NODE else i.node_name, i.node_namespace,
                                             bytes(i.endpoint_gid)) for i in infos)

    def accept(self, info: Any) -> bool:
        """Whether the message with message info ``info`` (a dict with ``publisher_gid``, or None)
        comes from the owner; a foreign one is counted in ``own.dropped``."""
        return self.accept_gid(info.get("publisher_gid") if info else None)

    def accept_gid(self, gid: bytes | None) -> bool:
        """:meth:`accept` of a message whose publisher GID is ``gid`` (None: unknown)."""
        if not self.enabled:
            return True
        if gid is not None and self.own.is_owner(gid):
            return True
        matched = self.sub.get_publisher_count() if self.sub is not None else 1
        verdict = self.own.message(gid, matched)
        if verdict == UNKNOWN:
            now = time.monotonic()
            if now - self._t_unknown >= UNKNOWN_REFRESH_S:
                self._t_unknown = now
                self.refresh()
                verdict = self.own.message(gid, matched)
            if verdict == UNKNOWN:
                self.own.drop()
        return verdict == OWNER
