"""Lockstep simulation: conservative time grants between ``fake_baxter`` and its peers.

In lockstep mode the simulation advances only when every participant has done its work for the
current simulated instant, so the results do not depend on how fast the processes run: load only
slows a run down, and two runs give the same numbers bit for bit. This is the conservative
("lookahead") time management of co-simulation (Fujimoto, *Parallel and Distributed Simulation
Systems*, 2000, ch. 3; the HLA's time-advance grant), reduced to one time master.

Protocol (sim time in integer nanoseconds; ``t_n = epoch + n dt``, dt = 1 ms):

* The **time master** (``fake_baxter``) has computed the state at ``t_n``. It publishes
  ``/robot/joint_states`` and ``/clock`` stamped ``t_n``.
* Every **peer** answers with a *grant* on ``/lockstep/grant/<its name>`` (``sensor_msgs/TimeReference``):
  ``header.stamp`` = *until*: the peer has done everything it will do for all instants
  ``<= until`` (it needs to see no tick before ``until`` + dt); ``time_ref`` = *output*: the stamp
  of the newest message it published that a consumer must have before acting on ``until``
  (0 = none); ``source`` = the peer's name.
* The master computes the step ``t_n -> t_(n+1)`` (applying the joint commands stamped ``<= t_n``)
  only when, for every peer it waits for, ``until >= t_n`` and, for a peer that commands the
  robot, the newest joint command it has taken is stamped ``>= output`` (a grant and the data it
  announces travel on different topics, so either may arrive first). *Observers* are peers whose
  grant alone counts: nodes that must not fall behind the simulation without commanding it
  (the sEMG estimator, whose input queue would otherwise overflow under load).
* **Command as grant**: with one peer (the robot obeys one commander), its joint command stamped
  ``t`` is also its grant until ``t`` (output ``t``): the bridge grants explicitly only for a tick
  it does not command.
* A peer may itself wait for **upstream** peers before acting on a tick, with the same rule on
  the upstream's data (``impedance_bridge`` waits for ``dmp_planner``'s setpoints).

Peers grant as far ahead as they can: the bridge commands every step (its command: ``until = t_n``); the
planner streams at 200 Hz and grants up to just before its next tick. All links of the protocol
are reliable and transient-local, so a peer that joins late still receives the tick and the data
it has to answer, and no datagram loss can stall the protocol beyond one retransmission.

This module holds the bookkeeping without rclpy; the nodes wire it
(:class:`dmp_impedance.nodes.lockstep_link.LockstepLink`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable

#: "no limit": the grant of a peer that has left the protocol (e.g. the tutor after the demonstration);
#: the largest builtin_interfaces/Time (int32 seconds)
FOREVER_NS = (2**31 - 1) * 1_000_000_000 + 999_999_999
#: the sim time at which a lockstep run starts [ns] (1 s rather than 0: stamps of 0 read as "unset"
#: in parts of ROS, e.g. a ROS clock that has not received /clock yet)
LOCKSTEP_EPOCH_NS = 1_000_000_000


@dataclass
class Grant:
    """The newest grant of one peer."""

    until_ns: int = -1      # the peer is done with every instant <= this
    output_ns: int = 0      # stamp of the newest message announced with it (0 = none)
    count: int = 0          # grants received


class GrantBook:
    """The newest grant of each of a fixed set of peers, and the readiness test of the protocol."""

    def __init__(self, peers: Iterable[str], observers: Iterable[str] = ()) -> None:
        self.grants = {str(p): Grant() for p in [*peers, *observers]}
        #: the peers whose announced output the readiness test ignores
        self.observers = frozenset(str(p) for p in observers)

    def __bool__(self) -> bool:
        return bool(self.grants)

    def update(self, peer: str, until_ns: int, output_ns: int) -> bool:
        """Record a grant (ignored for peers not in the book, and if older than the one held).

        Returns whether it changed the book.
        """
        g = self.grants.get(peer)
        if g is None or until_ns < g.until_ns:
            return False
        g.until_ns, g.output_ns = int(until_ns), int(output_ns)
        g.count += 1
        return True

    def ready(self, t_ns: int, received_ns: Callable[[str], int]) -> bool:
        """Whether every peer has granted ``t_ns`` and its announced output has been received
        (``received_ns(peer)``: stamp of the newest message taken from that peer's outputs)."""
        for peer, g in self.grants.items():
            if g.until_ns < t_ns or (g.output_ns and peer not in self.observers and received_ns(peer) < g.output_ns):
                return False
        return True

    def waiting_for(self, t_ns: int, received_ns: Callable[[str], int]) -> list[str]:
        """The peers that keep ``t_ns`` from being processed, each with what is missing."""
        out = []
        for peer, g in self.grants.items():
            if g.until_ns < t_ns:
                out.append(f"{peer} (no grant for this step{'' if g.count else '; none received yet'})")
            elif g.output_ns and peer not in self.observers and received_ns(peer) < g.output_ns:
                out.append(f"{peer} (its output stamped {g.output_ns} ns not received yet)")
        return out


def next_tick_ns(start_ns: int, period_ns: int, t_ns: int) -> int:
    """The first instant ``start + k period`` (k >= 0) strictly after ``t_ns``."""
    if t_ns < start_ns:
        return start_ns
    return start_ns + ((t_ns - start_ns) // period_ns + 1) * period_ns
