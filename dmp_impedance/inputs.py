"""Receive-time bookkeeping of a node's input streams (no rclpy): ages, gaps, counters.

:class:`InputWatch` follows one stream. Every accepted message is reported with its local
receive time and its header stamp (both in seconds of the node clock); when the receive times of
two consecutive messages are further apart than ``gap_threshold_s``, :meth:`InputWatch.received`
returns an :class:`InputGap` that describes how the gap ended. Comparing the receive gap with the
gaps of the middleware's timestamps tells the three usual causes apart:

* ``publisher``: it wrote nothing in between (it died, or was starved): the source timestamps
  are as far apart as the receive times;
* ``transport``: written on time, received late by this process's DDS layer (a reliable reader
  waiting for the repair of one lost datagram, a starved DDS receive thread);
* ``receiver``: received on time, but the sample waited for this node's executor (the node was
  starved: CPU, GIL, a blocked callback).

Header stamps alone cannot tell them apart: a starved publisher that catches up (fake_baxter's
physics, the paced sEMG stream) writes a burst of samples whose stamps are 10 ms apart.

:class:`BridgeHealth` turns the ages of the bridge's inputs into one hold state with a reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class InputGap:
    """A pause in one input stream, described when the message that ends it arrives.

    Times are seconds. ``publish_gap_s`` and ``wait_s`` need the middleware's message info
    (``source_timestamp`` = when the publisher wrote the sample, ``received_timestamp`` = when
    this process's DDS layer received it, both wall clock); they are NaN without it.
    """

    name: str                 #: stream (topic) name
    rx_gap_s: float           #: callback time of this message minus that of the previous one
    stamp_gap_s: float        #: header stamp of this message minus that of the previous one
    prev_stamp_s: float       #: header stamp of the last message before the gap
    stamp_s: float            #: header stamp of the message that ends the gap
    publish_gap_s: float = math.nan   #: source timestamp of this message minus the previous one's
    transit_s: float = math.nan       #: received_timestamp - source_timestamp of this message
    wait_s: float = math.nan          #: callback (wall) time - received_timestamp of this message

    @property
    def cause(self) -> str:
        """``publisher`` (it wrote nothing during the gap: dead or starved), ``receiver`` (the
        sample reached this process on time and waited for the executor: this node starved), or
        ``transport`` (written on time, received late: a reliable repair, a starved DDS receive
        thread). Without message info: ``publisher`` when the header stamps are as far apart
        as the receive times, else ``late`` (cannot tell which side)."""
        half = 0.5 * self.rx_gap_s
        if math.isnan(self.publish_gap_s):
            return "publisher" if self.stamp_gap_s >= half else "late"
        if self.publish_gap_s >= half:
            return "publisher"
        if self.wait_s >= half:
            return "receiver"
        return "transport"

    def describe(self) -> str:
        """One log line."""
        ms = 1e3
        return (f"input gap on {self.name}: {self.rx_gap_s * ms:.1f} ms without a message; ended by the "
                f"message stamped {self.stamp_s:.6f} (previous {self.prev_stamp_s:.6f}: stamps "
                f"{self.stamp_gap_s * ms:.1f} ms apart, published {self.publish_gap_s * ms:.1f} ms apart, "
                f"{self.transit_s * ms:.1f} ms publish -> DDS receive, {self.wait_s * ms:.1f} ms DDS receive "
                f"-> callback): cause {self.cause}")


class InputWatch:
    """Receive times, stamps, counts and gaps of one input stream.

    ``gap_threshold_s``: a receive-time gap longer than this is reported (and counted) [s].
    """

    def __init__(self, name: str, gap_threshold_s: float) -> None:
        self.name = name
        self.gap_threshold_s = float(gap_threshold_s)
        self.t_rx = -math.inf         #: receive (callback) time of the newest message [s, node clock]
        self.stamp = math.nan         #: header stamp of the newest message [s]
        self.published = math.nan     #: source timestamp of the newest message [s, wall clock]
        self.count = 0                #: messages received
        self.gaps = 0                 #: gaps longer than the threshold
        self.gaps_by_cause: dict[str, int] = {}
        self.longest_gap_s = 0.0      #: longest receive gap so far [s]
        self.last_gap: InputGap | None = None

    def received(self, t_rx: float, stamp: float, published: float = math.nan, delivered: float = math.nan,
                 t_wall: float = math.nan) -> InputGap | None:
        """Record a message taken at ``t_rx`` [s, node clock] with header stamp ``stamp`` [s]; with
        message info also its source timestamp ``published``, DDS ``delivered`` time and the
        callback's wall time ``t_wall`` [s, wall clock]. Returns the gap it ends, if the previous
        message came more than ``gap_threshold_s`` earlier."""
        gap = None
        if self.count:
            rx_gap = t_rx - self.t_rx
            self.longest_gap_s = max(self.longest_gap_s, rx_gap)
            if rx_gap > self.gap_threshold_s:
                gap = InputGap(self.name, rx_gap, stamp - self.stamp, self.stamp, stamp,
                               published - self.published, delivered - published, t_wall - delivered)
                self.gaps += 1
                self.gaps_by_cause[gap.cause] = self.gaps_by_cause.get(gap.cause, 0) + 1
                self.last_gap = gap
        self.t_rx = t_rx
        self.stamp = stamp
        self.published = published
        self.count += 1
        return gap

    def age(self, now: float) -> float:
        """Time since the newest message [s] (inf before the first)."""
        return now - self.t_rx


#: the bridge's hold states, in :attr:`BridgeHealth.state`
WAITING = "WAITING"           # an input never received yet: sending nothing
TRACKING = "TRACKING"         # fresh joint states, setpoint and stiffness: tracking the plan
HOLDING = "HOLDING"           # setpoint or stiffness stale, or an intruder: holding the measured position, k_safe
NO_STATE = "NO_STATE"         # joint states stale: not commanding (the robot holds position)


def bridge_state(state_age_s: float, setpoint_age_s: float, stiffness_age_s: float,
                 state_timeout_s: float, setpoint_timeout_s: float, intrusion: str = "") -> tuple[str, str]:
    """(state, reason) of the impedance bridge from the ages [s] of its inputs (``inf`` = never
    received).

    WAITING until every input has arrived once (reason: the missing ones), then NO_STATE while
    the joint states are older than ``state_timeout_s``, HOLDING while ``intrusion`` is set
    (reason: it, ``intruder <node> on <topic>``: a second publisher on an owned input, see
    :mod:`dmp_impedance.ownership`) or the setpoint or the stiffness is older than
    ``setpoint_timeout_s`` (reason: the stale ones), else TRACKING (reason ``""``).
    """
    ages = (("joint_states", state_age_s), ("setpoint", setpoint_age_s), ("stiffness", stiffness_age_s))
    missing = [n for n, a in ages if math.isinf(a)]
    if missing:
        return WAITING, ",".join(missing)
    if state_age_s > state_timeout_s:
        return NO_STATE, "joint_states"
    if intrusion:
        return HOLDING, intrusion
    stale = [n for n, a in ages[1:] if a > setpoint_timeout_s]
    if stale:
        return HOLDING, ",".join(stale)
    return TRACKING, ""
