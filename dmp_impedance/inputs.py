"""Receive-time bookkeeping of a node's input streams (no rclpy): ages, gaps, counters.

:class:`InputWatch` follows one stream. Every accepted message is reported with its local
receive time and its header stamp (both in seconds of the node clock); when the receive times of
two consecutive messages are further apart than ``gap_threshold_s``, :meth:`InputWatch.received`
returns an :class:`InputGap` that describes how the gap ended. Comparing the receive gap with the
stamp gap tells the two usual causes apart:

* the publisher sent nothing (it died, or was starved): the stamps are as far apart as the
  receive times (``stamp_gap_s ~ rx_gap_s``);
* the samples were published on time but arrived late (a reliable stream waiting for the repair
  of one lost datagram, a starved receiving thread): the stamps are close together
  (``stamp_gap_s << rx_gap_s``) and the message that ends the gap is old when it arrives
  (``lag_s`` large).

:class:`BridgeHealth` turns the ages of the bridge's inputs into one hold state with a reason.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class InputGap:
    """A pause in one input stream, described when the message that ends it arrives."""

    name: str                 #: stream (topic) name
    rx_gap_s: float           #: receive time of this message minus that of the previous one [s]
    stamp_gap_s: float        #: header stamp of this message minus that of the previous one [s]
    prev_stamp_s: float       #: header stamp of the last message before the gap [s]
    stamp_s: float            #: header stamp of the message that ends the gap [s]
    lag_s: float              #: receive time minus header stamp of that message [s] (same clock)

    @property
    def late_delivery(self) -> bool:
        """True when the samples were published during the gap but delivered late (their stamps
        are less than half the receive gap apart), False when the publisher sent nothing."""
        return self.stamp_gap_s < 0.5 * self.rx_gap_s

    def describe(self) -> str:
        """One log line."""
        cause = ("published on time, delivered late" if self.late_delivery
                 else "nothing published in between")
        return (f"input gap on {self.name}: {self.rx_gap_s * 1e3:.1f} ms without a message; ended by "
                f"the message stamped {self.stamp_s:.6f} (previous {self.prev_stamp_s:.6f}, stamps "
                f"{self.stamp_gap_s * 1e3:.1f} ms apart, received {self.lag_s * 1e3:.1f} ms after its "
                f"stamp): {cause}")


class InputWatch:
    """Receive times, stamps, counts and gaps of one input stream.

    ``gap_threshold_s``: a receive-time gap longer than this is reported (and counted) [s].
    """

    def __init__(self, name: str, gap_threshold_s: float) -> None:
        self.name = name
        self.gap_threshold_s = float(gap_threshold_s)
        self.t_rx = -math.inf         #: receive time of the newest message [s]
        self.stamp = math.nan         #: header stamp of the newest message [s]
        self.count = 0                #: messages received
        self.gaps = 0                 #: gaps longer than the threshold
        self.longest_gap_s = 0.0      #: longest receive gap so far [s]
        self.last_gap: InputGap | None = None

    def received(self, t_rx: float, stamp: float) -> InputGap | None:
        """Record a message received at ``t_rx`` [s] with header stamp ``stamp`` [s]; return the
        gap it ends, if the previous message came more than ``gap_threshold_s`` earlier."""
        gap = None
        if self.count:
            rx_gap = t_rx - self.t_rx
            self.longest_gap_s = max(self.longest_gap_s, rx_gap)
            if rx_gap > self.gap_threshold_s:
                gap = InputGap(self.name, rx_gap, stamp - self.stamp, self.stamp, stamp, t_rx - stamp)
                self.gaps += 1
                self.last_gap = gap
        self.t_rx = t_rx
        self.stamp = stamp
        self.count += 1
        return gap

    def age(self, now: float) -> float:
        """Time since the newest message [s] (inf before the first)."""
        return now - self.t_rx


#: the bridge's hold states, in :attr:`BridgeHealth.state`
WAITING = "WAITING"           # no setpoint yet (or no joint states yet): sending nothing
TRACKING = "TRACKING"         # fresh joint states, setpoint and stiffness: tracking the plan
HOLDING = "HOLDING"           # setpoint or stiffness stale: holding the measured position, k_safe
NO_STATE = "NO_STATE"         # joint states stale: not commanding (the robot holds position)


def bridge_state(state_age_s: float, setpoint_age_s: float, stiffness_age_s: float, have_setpoint: bool,
                 state_timeout_s: float, setpoint_timeout_s: float) -> tuple[str, str]:
    """(state, reason) of the impedance bridge from the ages [s] of its inputs.

    The reason names every stale input (``joint_states``, ``setpoint``, ``stiffness``), or is
    ``""`` while tracking.
    """
    if state_age_s > state_timeout_s:
        return (NO_STATE if have_setpoint else WAITING), "joint_states"
    if not have_setpoint:
        return WAITING, "setpoint"
    stale = [n for n, a in (("setpoint", setpoint_age_s), ("stiffness", stiffness_age_s)) if a > setpoint_timeout_s]
    if stale:
        return HOLDING, ",".join(stale)
    return TRACKING, ""
