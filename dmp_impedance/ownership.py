"""Command ownership of one input topic (no rclpy): who may command, who is an intruder.

A node that obeys a command stream (fake_baxter's joint commands, the impedance bridge's
setpoints and stiffness) keeps one :class:`Ownership` per input and feeds it two kinds of events:

* :meth:`Ownership.publishers`: the publishers on the topic now, from the DDS graph (node name,
  namespace, endpoint GID of each), checked periodically (10 Hz), never per message;
* :meth:`Ownership.message`: a message arrived from the publisher with this GID (a bytes
  comparison: cheap enough for 1 kHz), or from an unknown publisher (``gid=None``: no per-message
  identity on this path), together with the subscription's matched-publisher count.

Rules (docs/RELIABILITY.md#command-ownership):

* **owner**: with ``owner_name`` set, the node of that name (``name`` or ``/namespace/name``),
  only it, ever. Without it, the first publisher seen: the sole publisher in a graph snapshot, or
  the publisher of the first message while there is no owner. Every endpoint of the owner's node
  name is the owner: a restarted owner (same name, new GID) is accepted at once, even while the
  killed process's endpoint still lingers in the graph until its lease expires.
* **intruder**: a publisher on the topic whose node name is not the owner's. While one is in the
  graph the input is *held* (:attr:`Ownership.hold_reason` non-empty); each intruder endpoint is
  counted once (:attr:`Ownership.intruders`). Messages from anyone but the owner are never applied
  (:attr:`Ownership.dropped`).
* **lapse** (no ``owner_name``): when no endpoint of the owner's node name is left in the graph,
  the owner is forgotten; the next first publisher becomes owner (a hand-over after the owner left).
* **release** (:meth:`Ownership.release`, the nodes' ``~/release_owner``): forget the owner now;
  the next first publisher (first message, or sole publisher) becomes owner, every other one
  present is an intruder. With ``owner_name`` set the named node is owner again at once.
* a publisher whose node name discovery has not told yet (rmw's ``_NODE_NAME_UNKNOWN_``, for a
  few ms after it appears) is *pending*: not an intruder yet, its messages are not applied.
* without a per-message GID (``gid=None``) a message is applied only while nothing is held and the
  subscription has at most one matched publisher.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Iterable

#: verdicts of :meth:`Ownership.message`
OWNER = "owner"        # from the owner (or the only publisher, on a path without GIDs): apply it
FOREIGN = "foreign"    # from another publisher: never applied
UNKNOWN = "unknown"    # from a GID not in the last graph snapshot: refresh the graph, ask again


@dataclass(frozen=True)
class Publisher:
    """One publisher endpoint of the DDS graph."""

    name: str              #: node name ("" while discovery has not told it yet: pending)
    namespace: str         #: node namespace ("/" at the root)
    gid: bytes             #: endpoint GID (16 bytes with rmw_fastrtps)

    @property
    def node(self) -> str:
        """Fully qualified node name, ``/ns/name``."""
        ns = self.namespace.rstrip("/")
        return f"{ns}/{self.name}" if self.name else f"{ns}/?"

    def same_node(self, other: "Publisher") -> bool:
        return bool(self.name) and self.name == other.name and self.namespace == other.namespace


def name_matches(owner_name: str, pub: Publisher) -> bool:
    """Whether the ``owner_name`` parameter (``name`` or ``/ns/name``) names ``pub``'s node."""
    return owner_name == pub.name if not owner_name.startswith("/") else owner_name == pub.node


class Ownership:
    """Owner and intruders of one input topic (see the module docstring). Thread-safe: the graph
    check and the message path may run on different threads."""

    def __init__(self, topic: str, owner_name: str = "") -> None:
        self.topic = topic
        self.owner_name = owner_name
        self.owner: Publisher | None = None
        self._owner_gids: frozenset[bytes] = frozenset()     # every endpoint of the owner's node
        self._known: dict[bytes, Publisher] = {}              # the last graph snapshot by GID
        self._counted: set[bytes] = set()                     # intruder endpoints already counted
        self.intruder: Publisher | None = None                 #: an intruder in the graph now
        self.intruders = 0        #: intruder endpoints seen (each counted once while it stays)
        self.dropped = 0          #: messages not applied (not from the owner)
        self.releases = 0         #: owner releases
        self.owner_changes = 0    #: times an owner was chosen
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ state
    @property
    def held(self) -> bool:
        """Whether the input is held (an intruder is on the topic)."""
        return self.intruder is not None

    @property
    def hold_reason(self) -> str:
        """``intruder <node> on <topic>`` while held, else ``""``."""
        i = self.intruder
        return "" if i is None else f"intruder {i.node} on {self.topic}"

    @property
    def owner_node(self) -> str:
        """The owner's fully qualified node name ("" without owner, "?" before the graph named it)."""
        o = self.owner
        return "" if o is None else (o.node if o.name else "?")

    def is_owner(self, gid: bytes) -> bool:
        """The per-message fast path: whether ``gid`` is an endpoint of the owner's node."""
        return gid in self._owner_gids

    # ------------------------------------------------------------------ events
    def publishers(self, pubs: Iterable[Publisher]) -> bool:
        """A graph snapshot: the publishers on the topic now. Returns whether :attr:`hold_reason`
        or the owner changed."""
        pubs = list(pubs)
        with self._lock:
            before = (self.hold_reason, self.owner_node)
            self._known = {p.gid: p for p in pubs}
            owner = self.owner
            if owner is not None and not owner.name:       # adopted from a message: name it now
                named = self._known.get(owner.gid)
                if named is not None:
                    owner = self.owner = named
            if owner is not None and owner.name:
                mine = [p for p in pubs if p.same_node(owner)]
                if mine:
                    self._owner_gids = frozenset(p.gid for p in mine) | {owner.gid}
                elif not self.owner_name:                  # lapse: the owner's node left the graph
                    owner = self.owner = None
                    self._owner_gids = frozenset()
            if owner is None:
                self._choose(pubs)
            self._classify(pubs)
            return (self.hold_reason, self.owner_node) != before

    def message(self, gid: bytes | None, matched: int = 1) -> str:
        """Verdict on one message: :data:`OWNER` (apply it), :data:`FOREIGN` (dropped, counted) or
        :data:`UNKNOWN` (a GID the last graph snapshot does not hold: refresh the graph and ask
        again; if it is still unknown, drop it with :meth:`drop`). ``matched``: the subscription's
        matched-publisher count (used on paths without a GID)."""
        if gid is None:
            if self.intruder is None and matched <= 1:
                return OWNER
            self.dropped += 1
            return FOREIGN
        if gid in self._owner_gids:
            return OWNER
        with self._lock:
            if gid in self._owner_gids:
                return OWNER
            pub = self._known.get(gid)
            if self.owner is None and (pub is not None or (matched <= 1 and not self.owner_name)):
                if pub is None:       # its first message came before the graph showed it: name later
                    pub = Publisher("", "", gid)
                if not self.owner_name or name_matches(self.owner_name, pub):
                    self._set_owner(pub)
                    self._classify(list(self._known.values()))
                    return OWNER
            if pub is None:
                return UNKNOWN
            self.dropped += 1
            return FOREIGN

    def drop(self) -> None:
        """Count a message that was not applied (an :data:`UNKNOWN` one after the refresh)."""
        self.dropped += 1

    def release(self) -> None:
        """Forget the owner (and the intruder): the next first publisher becomes owner."""
        with self._lock:
            self.owner = None
            self._owner_gids = frozenset()
            self.intruder = None
            self._counted.clear()
            self.releases += 1
            pubs = list(self._known.values())
            if self.owner_name or len(pubs) == 1:
                self._choose(pubs)
                self._classify(pubs)

    # ------------------------------------------------------------------ internals
    def _set_owner(self, pub: Publisher) -> None:
        self.owner = pub
        same = [p.gid for p in self._known.values() if pub.name and p.same_node(pub)]
        self._owner_gids = frozenset(same) | {pub.gid}
        self.owner_changes += 1

    def _choose(self, pubs: list[Publisher]) -> None:
        if self.owner_name:
            named = [p for p in pubs if name_matches(self.owner_name, p)]
            if named:
                self._set_owner(named[0])
        elif len(pubs) == 1:
            self._set_owner(pubs[0])

    def _classify(self, pubs: list[Publisher]) -> None:
        """The current intruder from ``pubs`` (counting each new intruder endpoint once). Without
        an owner, several unnamed publishers are not intruders yet (the first to send is owner);
        with a named owner everyone else is."""
        owner = self.owner
        if owner is None and not self.owner_name:
            self.intruder = None
            return
        foreign = [p for p in pubs if p.name and p.gid not in self._owner_gids
                   and not (owner is not None and p.same_node(owner))]
        present = {p.gid for p in foreign}
        self._counted &= present          # one that left and comes back is counted again
        for p in foreign:
            if p.gid not in self._counted:
                self._counted.add(p.gid)
                self.intruders += 1
        self.intruder = foreign[0] if foreign else None
