"""``bag_recorder``: record topics into a rosbag2-compatible MCAP bag (stands in for ``ros2 bag record``).

The node subscribes with *raw* subscriptions and writes the CDR bytes exactly as they came off
the wire (never re-serialized; a sample from a publisher of the same process padded as the wire
pads it, :func:`as_on_the_wire`), with ``log_time`` = receive time and ``publish_time`` = source
time (both from the middleware's message info, ns since the epoch; with ``use_sim_time`` the
log time is the node clock, as rosbag2 does). Topics are matched against ``topics`` (exact
names or shell-style patterns, ``*`` = everything) and re-discovered every
``discovery_period`` seconds, so publishers that appear later are recorded too.

QoS is chosen as rosbag2 does: RELIABLE only if every publisher offers it (else BEST_EFFORT),
TRANSIENT_LOCAL only if every publisher offers it (else VOLATILE), KEEP_LAST(``qos_depth``).

The bag (``<output>/metadata.yaml`` v9 + ``<output>/<name>_0.mcap``) is finalized on SIGINT,
SIGTERM, node shutdown and after ``max_duration``. Finished chunks go to the OS at once and the
chunk in progress is closed every ``flush_period`` seconds, so after a SIGKILL
``dmp-impedance bag reindex <output>`` recovers everything up to the last finished chunk.
"""
from __future__ import annotations

import fnmatch
import re
import struct
import sys
import time
from pathlib import Path
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterType
from rclpy.clock import Clock, ClockType
from rclpy.event_handler import QoSRequestedIncompatibleQoSInfo, SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from dmp_impedance.bags.errors import BagError

from dmp_impedance.bags.privacy import semg_custom_data
from dmp_impedance.bags.qos import OfferedQos

from dmp_impedance.bags.writer import BagWriter

from dmp_impedance.wire.message_types import message_class
from dmp_impedance.nodes.lockstep_link import LockstepLink
from dmp_impedance.nodes.params import Param, ParameterError, ParamNode
from dmp_impedance.nodes.raw_take import take_serialized
from dmp_impedance.nodes.runtime import keep_spinning, run_node, spin_once_guarded, spin_until_stopped

_STAMP = struct.Struct("<iI")   # header.stamp (sec, nanosec) right after the 4-byte CDR encapsulation
LOCKSTEP_GRANT_PERIOD_S = 0.02  # s (wall): the recorder's grants, when it has recorded new ticks


def as_on_the_wire(data: bytes) -> bytes:
    """A serialized message as a subscriber in another process receives it: RTPS carries a
    payload padded with zero bytes to a multiple of 4, while Fast DDS hands a sample published in
    the same process over as it was serialized (e.g. a MarkerArray of 2165 bytes arrives with
    2168). With this, a bag is bit for bit the same whether its recorder runs in the publishers'
    process (the composed lockstep trial) or in its own; samples from the wire pass unchanged."""
    pad = -len(data) & 3
    return data + b"\0" * pad if pad else data


def _check_regex(value: str) -> str | None:
    try:
        re.compile(value)
    except re.error as exc:
        return f"is not a valid regular expression ({exc})"
    return None


def _check_topics(value: list[str]) -> str | None:
    for t in value:
        if not t.strip():
            return "contains an empty entry"
    return None


def adapt_qos(offers: list[OfferedQos], depth: int) -> QoSProfile:
    """rosbag2's subscription QoS for a topic whose publishers offer ``offers``."""
    reliable = bool(offers) and all(q.reliability == "reliable" for q in offers)
    latched = bool(offers) and all(q.durability == "transient_local" for q in offers)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


class BagRecorder(ParamNode):
    NODE_NAME = "bag_recorder"
    DESCRIPTION = __doc__
    PARAMS = [
        Param("output", "", "bag directory to create; empty = ./rosbag2_YYYY_MM_DD-HH_MM_SS",
              read_only=True),
        Param("topics", ["*"], "topics to record: exact names or shell patterns "
              "(e.g. /robot/*); '*' = all topics", check=_check_topics, min_length=1,
              type=ParameterType.PARAMETER_STRING_ARRAY),
        Param("exclude", "", "regular expression; matching topics are not recorded "
              "(empty = none)", check=_check_regex),
        Param("include_hidden", False, "also record hidden topics (a path element starting "
              "with '_')"),
        Param("discovery_period", 0.5, "how often new topics/publishers are looked for",
              min=0.05, max=60.0, unit="s"),
        Param("compression", "zstd", "MCAP chunk compression", choices=("zstd", "lz4", "none"),
              read_only=True),
        Param("chunk_size", 1048576, "uncompressed MCAP chunk size", min=4096, max=1 << 30,
              unit="B", read_only=True),
        Param("flush_period", 1.0, "close the chunk in progress at least this often (bounds "
              "what a crash can lose); 0 = only when full", min=0.0, max=3600.0, unit="s"),
        Param("qos_depth", 60000, "KEEP_LAST depth of the recording subscriptions (60000: a stall "
              "of 2 s at 30 kHz; the package's DDS profile lifts Fast DDS's 5000-sample cap)", min=1,
              max=100000, read_only=True),
        Param("overwrite", False, "replace an existing bag at output", read_only=True),
        Param("max_duration", 0.0, "stop and finalize after this long (0 = until "
              "SIGINT/SIGTERM)", min=0.0, unit="s", read_only=True),
        Param("max_drain", 1000, "messages taken per subscription wake-up (batching)", min=1,
              max=100000, read_only=True),
        Param("batch_period", 0.002, "pause between executor wake-ups so that messages are "
              "taken in batches (lower CPU at high rates; must stay well below "
              "qos_depth / message rate)", min=0.0, max=0.1, unit="s", read_only=True),
        Param("lockstep_tick_topic", "", "lockstep (dmp_impedance.lockstep): after recording each message of "
              "this topic (e.g. /robot/joint_states) grant its stamp + lockstep_lookahead, so that a "
              "simulation that lists this node as an observer never runs away from the recording "
              "('' = not a lockstep peer)", read_only=True),
        Param("lockstep_lookahead", 0.2, "lockstep: how far the simulation may run ahead of the recording "
              "(at most the lockstep publishers' history, 1000 samples, over the fastest stream's rate)",
              min=0.0, max=1.0, unit="s", read_only=True),
    ]

    def __init__(self) -> None:
        super().__init__()
        p = self.params
        out = p["output"] or time.strftime("rosbag2_%Y_%m_%d-%H_%M_%S")
        try:
            self.writer = BagWriter(out, compression=p["compression"], chunk_size=p["chunk_size"],
                                    overwrite=p["overwrite"], background=True,
                                    custom_data=semg_custom_data([]))
        except (BagError, OSError) as exc:  # e.g. output:=/proc/x, a read-only or full disk: one error line
            raise ParameterError(f"output: {exc}") from None
        self.output = Path(out)
        self._subs: dict[str, Any] = {}
        self._offers: dict[str, list[OfferedQos]] = {}
        self._skipped: set[str] = set()
        self._exclude = re.compile(p["exclude"]) if p["exclude"] else None
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        # housekeeping runs on the steady clock, also with use_sim_time (no /clock yet)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._discovery_timer = self._timer(p["discovery_period"], self._discover)
        self._flush_timer = (self._timer(p["flush_period"], self.writer.flush)
                             if p["flush_period"] > 0 else None)
        if p["max_duration"] > 0:
            self._stop_timer = self._timer(p["max_duration"], self._stop)
        self.get_logger().info(f"recording to {self.output} (topics {p['topics']})")
        self._tick_topic = p["lockstep_tick_topic"]
        self.link = LockstepLink(self) if self._tick_topic else None
        self._recorded_ns = -1
        if self.link is not None:   # at most 50 grants/s (the tick stream is 1 kHz)
            self._timer(LOCKSTEP_GRANT_PERIOD_S, self._grant)
        self._discover()

    def _timer(self, period_s: float, callback: Any) -> Any:
        return self.create_timer(period_s, callback, clock=self._steady)

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        """Run-time changes: new patterns apply at the next discovery (topics already being
        recorded stay recorded); periods apply at once."""
        if "exclude" in changed:
            self._exclude = re.compile(changed["exclude"]) if changed["exclude"] else None
        if {"topics", "exclude", "include_hidden"} & changed.keys():
            self._skipped.clear()
        if "discovery_period" in changed:
            self._discovery_timer.cancel()
            self.destroy_timer(self._discovery_timer)
            self._discovery_timer = self._timer(changed["discovery_period"], self._discover)
        if "flush_period" in changed:
            if self._flush_timer is not None:
                self._flush_timer.cancel()
                self.destroy_timer(self._flush_timer)
                self._flush_timer = None
            if changed["flush_period"] > 0:
                self._flush_timer = self._timer(changed["flush_period"], self.writer.flush)

    # -- discovery -------------------------------------------------------------------
    def _wanted(self, topic: str) -> bool:
        if not self.params["include_hidden"] and topic_or_service_is_hidden(topic):
            return False
        if self._exclude is not None and self._exclude.search(topic):
            return False
        return any(pat == topic or fnmatch.fnmatchcase(topic, pat) for pat in self.params["topics"])

    def _discover(self) -> None:
        if self.writer.closed:
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs:
                self._refresh_offers(topic)
                continue
            if topic in self._skipped or not self._wanted(topic):
                continue
            if len(types) != 1:
                self._skipped.add(topic)
                self.get_logger().warning(f"not recording {topic}: several types {types}")
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue  # only subscribers so far: the publishers decide the QoS
            try:
                self._subscribe(topic, types[0], infos)
            except BagError as exc:
                self._skipped.add(topic)
                self.get_logger().warning(f"not recording {topic}: {exc}")

    def _refresh_offers(self, topic: str) -> None:
        offers = self._offers[topic]
        new = False
        for info in self.get_publishers_info_by_topic(topic):
            q = OfferedQos.from_rclpy(info.qos_profile)
            if q not in offers:
                offers.append(q)
                new = True
        if new:
            self.writer.set_offered_qos(topic, offers)

    def _subscribe(self, topic: str, type_name: str, infos: list[Any]) -> None:
        cls = message_class(type_name)
        offers: list[OfferedQos] = []
        for info in infos:
            q = OfferedQos.from_rclpy(info.qos_profile)
            if q not in offers:
                offers.append(q)
        hashes = {str(i.topic_type_hash) for i in infos} - {"INVALID"}
        qos = adapt_qos(offers, self.params["qos_depth"])
        cid = self.writer.add_topic(topic, type_name, qos_profiles=offers,
                                    type_hash=sorted(hashes)[0] if hashes else None)
        self.writer.custom_data.update(semg_custom_data(self.writer.topic_types.items()))
        self._offers[topic] = offers
        callback = self._make_callback(cid, tick=topic == self._tick_topic)

        def incompatible_qos(e: QoSRequestedIncompatibleQoSInfo, t: str = topic) -> None:
            self.get_logger().warning(f"{t}: incompatible QoS with a publisher (policy {e.last_policy_kind})")

        events = SubscriptionEventCallbacks(incompatible_qos=incompatible_qos)
        sub = self.create_subscription(cls, topic, callback, qos, raw=True,
                                       event_callbacks=events)
        callback.sub = sub
        self._subs[topic] = sub
        self.get_logger().info(
            f"recording {topic} [{type_name}] ({qos.reliability.name.lower()}, "
            f"{qos.durability.name.lower()}, depth {qos.depth})")

    def _grant(self) -> None:
        """Lockstep: grant the newest recorded tick + lookahead; announce the tick as output."""
        if self.link is not None and self._recorded_ns >= 0:
            self.link.grant(self._recorded_ns + int(self.params["lockstep_lookahead"] * 1e9), self._recorded_ns)

    def _make_callback(self, cid: int, tick: bool = False) -> Any:
        write = self.writer.add_message  # (channel, log_ns, data, publish_ns)
        drain = int(self.params["max_drain"])
        sim = self._sim_time
        clock = self.get_clock()
        wire = as_on_the_wire

        def callback(data: bytes, info: dict[str, Any]) -> None:
            if sim:
                write(cid, clock.now().nanoseconds, wire(data), info["source_timestamp"])
            else:
                write(cid, info["received_timestamp"], wire(data), info["source_timestamp"])
            # batch: take what else is queued now, without a trip through the executor; the
            # handle is held once for the whole drain, the loop stays in this frame
            sub = callback.sub  # type: ignore[attr-defined]
            handle = sub.handle
            take, msg_type = handle.take_message, sub.msg_type
            n = 1
            with handle:
                while n < drain:
                    got = take(msg_type, True)
                    if got is None:
                        break
                    data, i = got
                    write(cid, clock.now().nanoseconds if sim else i["received_timestamp"], wire(data),
                          i["source_timestamp"])
                    n += 1
            if tick and len(data) >= 12:   # recorded up to this stamp (granted by a timer)
                sec, nanosec = _STAMP.unpack_from(data, 4)
                self._recorded_ns = sec * 1_000_000_000 + nanosec

        callback.sub = None  # type: ignore[attr-defined]
        return callback

    def take_all(self) -> None:
        """Record what every subscription has queued (each through its callback, which drains the
        rest of its queue), then grant (lockstep): the composed recorder's work without an executor
        wake-up per callback (:func:`spin_polled`)."""
        for sub in list(self._subs.values()):
            handle = sub.handle
            with handle:
                got = handle.take_message(sub.msg_type, True)
            if got is not None:
                sub.callback(*got)
        self._grant()

    # -- shutdown ----------------------------------------------------------------------
    def _stop(self) -> None:
        self.get_logger().info(f"max_duration {self.params['max_duration']} s reached")
        self.close()
        rclpy.try_shutdown()

    def close(self) -> None:
        if self.writer.closed:
            return
        clock = self.get_clock()
        for topic, sub in self._subs.items():  # what is queued but not yet taken
            cid = self.writer.topics[topic]
            try:
                for data, info in take_serialized(sub):
                    log_ns = clock.now().nanoseconds if self._sim_time else info["received_timestamp"]
                    self.writer.write_id(cid, log_ns, as_on_the_wire(data), info["source_timestamp"])
            except Exception as exc:  # noqa: BLE001 - best effort at shutdown
                self.get_logger().debug(f"{topic}: final drain stopped ({exc})")
            self.destroy_subscription(sub)
        self._subs.clear()
        try:
            self.writer.close()
        except BagError as exc:  # e.g. disk full: the summary cannot be written
            print(f"[bag_recorder] bag {self.output} not finalized ({exc}); recover it with "
                  f"`dmp-impedance bag reindex {self.output}`", file=sys.stderr, flush=True)
            return
        counts = self.writer.counts()
        text = ", ".join(f"{t}: {n}" for t, n in sorted(counts.items())) or "no topics"
        line = f"bag {self.output} closed: {self.writer.message_count} messages ({text})"
        if self.context.ok():
            self.get_logger().info(line)
        else:  # after SIGINT/SIGTERM the rosout publisher is gone
            print(f"[bag_recorder] {line}", file=sys.stderr, flush=True)


def _spin(node: BagRecorder) -> None:
    """Executor loop with a short pause after each wake-up: callbacks drain their queues."""
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    pause = float(node.params["batch_period"])
    try:
        spin_until_stopped(node, executor, after_wake=(lambda: time.sleep(pause)) if pause > 0 else None,
                           passthrough=(BagError,))
    except BagError as exc:  # a write failed (disk full, I/O error): one clear line, exit code 1
        print(f"[bag_recorder] error: recording to {node.output} stopped: {exc}; every finished chunk "
              f"is kept (`dmp-impedance bag reindex {node.output}`)", file=sys.stderr, flush=True)
        raise SystemExit(1) from None
    finally:
        executor.remove_node(node)


def spin_polled(node: BagRecorder, housekeeping_s: float = 0.05) -> None:
    """The recorder in a thread of a process whose other nodes publish what it records (composed
    in :mod:`dmp_impedance.nodes.lockstep_loop`): every ``batch_period`` it takes every queued
    message (:meth:`BagRecorder.take_all`, one short hold of the GIL); its executor (timers:
    discovery, flush; parameter services) is polled only every ``housekeeping_s`` s [s]. An
    executor's wake-up rebuilds its wait set in Python (~0.1-0.3 ms here) and runs one callback:
    woken per callback, the recorder held the GIL 60-80 us per simulated step, time the loop's
    thread then waited for."""
    executor = SingleThreadedExecutor(context=node.context)
    executor.add_node(node)
    pause = max(float(node.params["batch_period"]), 0.001)
    next_housekeeping = time.monotonic()
    try:
        while keep_spinning(node):
            time.sleep(pause)
            node.take_all()
            now = time.monotonic()
            if now >= next_housekeeping:
                next_housekeeping = now + housekeeping_s
                if not spin_once_guarded(node, executor, 0.0, passthrough=(BagError,)):
                    break
    finally:
        executor.remove_node(node)


def main() -> None:
    sys.exit(run_node(BagRecorder, spin=_spin))


if __name__ == "__main__":
    main()
