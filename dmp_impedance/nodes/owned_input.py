"""A node's command ownership of one input topic: :class:`dmp_impedance.ownership.Ownership`
fed from the DDS graph (``get_publishers_info_by_topic``) and the per-message publisher GID.

The graph is read by :meth:`OwnedInput.refresh` (the node's ownership timer, ``ownership_check_rate``,
10 Hz by default) and, at most every 10 ms, when a message comes from a GID the last snapshot does
not hold; never per message otherwise. The read is rclpy's own graph query
(``rclpy_get_publishers_info_by_topic``, what ``Node.get_publishers_info_by_topic`` calls) on the
topic name expanded and remapped once, read as the dicts it returns: the public method also
expands, validates and remaps the name at every call and builds a ``TopicEndpointInfo`` (with
a ``QoSProfile``) per endpoint, about two thirds of its time (27 against 10 us here), for the
same node names, namespaces and GIDs. :meth:`OwnedInput.accept` is the per-message check: one
bytes comparison with the owner's GIDs on the fast path; without a GID (lockstep's
EventsExecutor passes no message info) the subscription's matched-publisher count (a counter of
the DDS reader, no graph query) stands in (docs/RELIABILITY.md#command-ownership).
"""
from __future__ import annotations

import time
from typing import Any

from rclpy.expand_topic_name import expand_topic_name
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.validate_full_topic_name import validate_full_topic_name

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
        self._fq_topic: str | None = None    # the topic expanded and remapped (fixed for a node)

    def refresh(self) -> bool:
        """Read the publishers on the topic from the graph; whether owner or hold changed."""
        if not self.enabled:
            return False
        return self.own.publishers(Publisher("" if name == UNKNOWN_NODE else name, ns, bytes(gid))
                                   for name, ns, gid in self._graph())

    def _graph(self) -> list[tuple[str, str, Any]]:
        """``(node name, namespace, endpoint GID)`` of every publisher on the topic now: what
        ``Node.get_publishers_info_by_topic(topic)`` reports, from the query under it (see the
        module docstring). A node object that is not an rclpy ``Node`` is asked the public way."""
        node = self.node
        if not isinstance(node, Node):
            return [(i.node_name, i.node_namespace, i.endpoint_gid)
                    for i in node.get_publishers_info_by_topic(self.topic)]
        with node.handle:
            if self._fq_topic is None:    # as Node._get_info_by_topic (remap rules are fixed at creation)
                fq = expand_topic_name(self.topic, node.get_name(), node.get_namespace())
                validate_full_topic_name(fq)
                self._fq_topic = _rclpy.rclpy_remap_topic_name(node.handle, fq)
            infos = _rclpy.rclpy_get_publishers_info_by_topic(node.handle, self._fq_topic, False)
        return [(i["node_name"], i["node_namespace"], i["endpoint_gid"]) for i in infos]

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
