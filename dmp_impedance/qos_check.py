"""QoS compatibility of publisher/subscriber pairs from the ROS graph (no rclpy import).

DDS matches a reader with a writer only if the writer offers at least what the reader requests:
a RELIABLE reader never matches a BEST_EFFORT writer (it receives nothing), a TRANSIENT_LOCAL
reader never matches a VOLATILE writer. :func:`unmatched_pairs` lists, for the endpoints of one
topic (e.g. from ``Node.get_publishers_info_by_topic`` / ``get_subscriptions_info_by_topic``), each
(publishing node, subscribing node) pair where *no* subscription of the subscribing node matches
the publisher. (A node may subscribe twice on purpose, latched and volatile, to take either kind of
publisher: ``fake_baxter``'s configuration inputs; one match is enough.)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Iterable


@dataclass(frozen=True)
class Endpoint:
    """One publisher or subscription: node name, ``reliable`` / ``best_effort``, ``volatile`` /
    ``transient_local``."""

    node: str
    reliability: str
    durability: str

    @classmethod
    def from_info(cls, info: Any) -> "Endpoint":
        """From an rclpy ``TopicEndpointInfo`` (duck-typed: node_namespace, node_name, qos_profile)."""
        ns = info.node_namespace.rstrip("/")
        q = info.qos_profile
        return cls(f"{ns}/{info.node_name}", q.reliability.name.lower(), q.durability.name.lower())


def compatible(pub: Endpoint, sub: Endpoint) -> bool:
    """Whether the subscription ``sub`` matches the publisher ``pub`` (reliability, durability)."""
    if sub.reliability == "reliable" and pub.reliability != "reliable":
        return False
    return not (sub.durability == "transient_local" and pub.durability != "transient_local")


def unmatched_pairs(pubs: Iterable[Endpoint], subs: Iterable[Endpoint]) -> list[tuple[Endpoint, str]]:
    """(publisher, subscribing node) pairs where no subscription of that node matches the publisher."""
    by_node: dict[str, list[Endpoint]] = {}
    for s in subs:
        by_node.setdefault(s.node, []).append(s)
    return [(p, node) for p in pubs for node, ss in sorted(by_node.items())
            if not any(compatible(p, s) for s in ss)]
