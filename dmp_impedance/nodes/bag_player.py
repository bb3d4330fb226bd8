"""``bag_player``: replay a rosbag2 MCAP bag (stands in for ``ros2 bag play``).

Publishes the recorded CDR bytes unchanged, paced by the recorded receive times (``log_time``,
as rosbag2 does) divided by ``rate``, from ``start_offset`` seconds into the bag. Each topic's
publisher uses the recorded QoS: the reliability and durability the recorded publishers
offered when they all agree (otherwise RELIABLE/VOLATILE), KEEP_LAST(``qos_depth``).
``topics`` selects topics (exact names or shell patterns), ``remap`` renames them
(``/from:=/to`` pairs, comma separated). With ``clock`` > 0 the bag time is published on
``/clock`` (rosgraph_msgs/Clock) at that rate, so nodes with ``use_sim_time`` follow the bag.
At the end the player waits up to ``ack_timeout`` for reliable subscribers to acknowledge
everything, then exits (or loops, or stays up with ``exit_on_end`` false).
"""
from __future__ import annotations

import fnmatch
import sys
import time
from typing import Any

from rcl_interfaces.msg import ParameterType
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock

from dmp_impedance import topics
from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.qos import OfferedQos
from dmp_impedance.bags.reader import BagInfo, bag_info, read_messages
from dmp_impedance.wire.message_types import message_class
from dmp_impedance.nodes.params import Param, ParameterError, ParamNode
from dmp_impedance.nodes.runtime import run_node, spin_once_guarded, spin_until_stopped


def parse_remap(text: str) -> dict[str, str]:
    """``"/a:=/b, /c:=/d"`` -> ``{"/a": "/b", "/c": "/d"}`` (ValueError on bad entries)."""
    out: dict[str, str] = {}
    for item in text.split(","):
        item = item.strip()
        if not item:
            continue
        src, sep, dst = item.partition(":=")
        src, dst = src.strip(), dst.strip()
        if not sep or not src or not dst:
            raise ValueError(f"bad remap entry '{item}' (expected /from:=/to)")
        out[src] = dst
    return out


def _check_remap(value: str) -> str | None:
    try:
        parse_remap(value)
    except ValueError as exc:
        return str(exc)
    return None


def playback_qos(offers: list[OfferedQos], depth: int) -> QoSProfile:
    """Publisher QoS from the recorded offers (rosbag2's adapt_offer_to_recorded_offers)."""
    rel = {q.reliability for q in offers}
    dur = {q.durability for q in offers}
    reliability = (ReliabilityPolicy.BEST_EFFORT if rel == {"best_effort"}
                   else ReliabilityPolicy.RELIABLE)
    durability = (DurabilityPolicy.TRANSIENT_LOCAL if dur == {"transient_local"}
                  else DurabilityPolicy.VOLATILE)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability,
                      durability=durability)


class BagPlayer(ParamNode):
    NODE_NAME = "bag_player"
    DESCRIPTION = __doc__
    PARAMS = [
        Param("bag", "", "bag directory or .mcap file to play (required)", read_only=True),
        Param("rate", 1.0, "playback speed factor", min=0.01, max=1000.0, read_only=True),
        Param("loop", False, "start again at the end", read_only=True),
        Param("start_offset", 0.0, "skip this much of the bag's beginning", min=0.0, unit="s",
              read_only=True),
        Param("topics", ["*"], "topics to play: exact names or shell patterns; '*' = all",
              type=ParameterType.PARAMETER_STRING_ARRAY, min_length=1, read_only=True),
        Param("remap", "", "topic renames, comma separated /from:=/to pairs",
              check=_check_remap, read_only=True),
        Param("clock", 0.0, "publish the bag time on /clock at this rate (0 = off)", min=0.0,
              max=10000.0, unit="Hz", read_only=True),
        Param("delay", 0.0, "wait this long before playing (discovery)", min=0.0, unit="s",
              read_only=True),
        Param("wait_for_subscribers", 0, "before playing, wait until every played topic has "
              "this many subscribers (0 = do not wait)", min=0, max=1000, read_only=True),
        Param("wait_timeout", 10.0, "longest wait for subscribers", min=0.0, unit="s",
              read_only=True),
        Param("qos_depth", 1000, "KEEP_LAST depth of the playback publishers: a reliable subscriber "
              "that falls further behind loses the oldest samples it has not acknowledged (at least a "
              "topic's message count: a lossless replay to however slow a reader)", min=1,
              max=100000, read_only=True),
        Param("ack_timeout", 5.0, "at the end, wait this long for reliable subscribers to "
              "acknowledge everything", min=0.0, unit="s", read_only=True),
        Param("exit_on_end", True, "exit when playback is done (false: stay up)",
              read_only=True),
    ]

    def __init__(self) -> None:
        super().__init__()
        p = self.params
        if not p["bag"]:
            raise ParameterError("parameter 'bag' is required (path of the bag to play)")
        try:
            self.info: BagInfo = bag_info(p["bag"])
        except BagError as exc:
            raise ParameterError(str(exc)) from None
        if p["start_offset"] * 1e9 > self.info.duration_ns:
            raise ParameterError(f"parameter 'start_offset' {p['start_offset']} s is beyond the "
                                 f"end of the bag ({self.info.duration_ns / 1e9:.3f} s)")
        remap = parse_remap(p["remap"])
        self.selected: list[str] = []
        self.pubs: dict[str, Any] = {}
        for t in self.info.topics:
            if not any(pat == t.name or fnmatch.fnmatchcase(t.name, pat) for pat in p["topics"]):
                continue
            try:
                cls = message_class(t.type)
            except BagError as exc:
                self.get_logger().warning(f"not playing {t.name}: {exc}")
                continue
            out = remap.get(t.name, t.name)
            self.pubs[t.name] = self.create_publisher(
                cls, out, playback_qos(t.offered_qos_profiles, p["qos_depth"]))
            self.selected.append(t.name)
        if not self.selected:
            raise ParameterError(f"{p['bag']}: no topic of the bag matches {p['topics']}")
        self.clock_pub = (self.create_publisher(Clock, topics.CLOCK, 10) if p["clock"] > 0 else None)
        self.published = 0
        self.get_logger().info(
            f"playing {p['bag']} ({self.info.message_count} messages, "
            f"{self.info.duration_ns / 1e9:.3f} s) at rate {p['rate']}: "
            + ", ".join(f"{t}->{remap.get(t, t)}" if t in remap else t for t in self.selected))

    # ------------------------------------------------------------------------------------
    def _publish_clock(self, bag_ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 1_000_000_000)
        assert self.clock_pub is not None  # the callers publish /clock only when it is on
        self.clock_pub.publish(msg)

    def _idle(self, executor: SingleThreadedExecutor, seconds: float) -> None:
        """Serve callbacks for ``seconds``; /clock (if on) holds the bag's start time meanwhile,
        so use_sim_time nodes have a valid time before the first message."""
        first = self.info.start_ns + int(self.params["start_offset"] * 1e9)
        end_at = time.monotonic() + seconds
        while self.context.ok():
            if self.clock_pub is not None:
                self._publish_clock(first)
            left = end_at - time.monotonic()
            if left <= 0:
                break
            period = 1.0 / self.params["clock"] if self.clock_pub is not None else 0.05
            spin_once_guarded(self, executor, min(left, period, 0.05))

    def _wait_for_subscribers(self, executor: SingleThreadedExecutor) -> None:
        need = self.params["wait_for_subscribers"]
        if need <= 0:
            return
        deadline = time.monotonic() + self.params["wait_timeout"]
        while self.context.ok() and time.monotonic() < deadline:
            if all(pub.get_subscription_count() >= need for pub in self.pubs.values()):
                self._idle(executor, 0.2)  # matched: let the reliable handshake complete
                return
            self._idle(executor, 0.02)
        missing = [t for t, pub in self.pubs.items() if pub.get_subscription_count() < need]
        if missing:
            self.get_logger().warning(f"playing without {need} subscriber(s) on {missing}")

    def play(self) -> None:
        """Blocking playback loop (run as the node's spin function)."""
        executor = SingleThreadedExecutor(context=self.context)
        executor.add_node(self)
        p = self.params
        self._idle(executor, p["delay"])
        self._wait_for_subscribers(executor)
        rate = float(p["rate"])
        period_clock = int(1e9 / p["clock"]) if self.clock_pub is not None else 0
        first = self.info.start_ns + int(p["start_offset"] * 1e9)
        while self.context.ok():
            wall0 = None
            for topic, _type, log_ns, data in read_messages(p["bag"], self.selected):
                if log_ns < first:
                    continue
                if wall0 is None:  # anchor the schedule once the first message is at hand
                    wall0 = time.monotonic_ns() - int((log_ns - first) / rate)
                    next_clock = last_spin = time.monotonic_ns()
                    if self.clock_pub is not None:
                        self._publish_clock(first + int((next_clock - wall0) * rate))
                        next_clock += period_clock
                target = wall0 + int((log_ns - first) / rate)
                while True:
                    now = time.monotonic_ns()
                    if self.clock_pub is not None and now >= next_clock:
                        self._publish_clock(first + int((now - wall0) * rate))
                        next_clock += period_clock
                        if next_clock < now:  # fell behind: do not burst
                            next_clock = now + period_clock
                    if now - last_spin > 50_000_000:
                        if not spin_once_guarded(self, executor, 0.0):
                            return
                        last_spin = now
                    if now >= target:
                        break
                    wake = min(target, next_clock) if self.clock_pub is not None else target
                    time.sleep(min(max(wake - now, 0) / 1e9, 0.05))
                self.pubs[topic].publish(data if isinstance(data, bytes) else bytes(data))
                self.published += 1
            if not p["loop"] or wall0 is None:
                break
        if not self.context.ok():
            return
        timeout = Duration(seconds=float(p["ack_timeout"]))
        for topic, pub in self.pubs.items():
            if not pub.wait_for_all_acked(timeout):
                self.get_logger().warning(f"{topic}: not every subscriber acknowledged in time")
        self.get_logger().info(f"done: published {self.published} messages")
        if not p["exit_on_end"]:
            spin_until_stopped(self, executor)


def _spin(node: BagPlayer) -> None:
    node.play()


def main() -> None:
    sys.exit(run_node(BagPlayer, spin=_spin))


if __name__ == "__main__":
    main()
