"""``emg_publisher``: raw sEMG stream in chunks, synthetic, replayed from a file, or a real amplifier over LSL.

Publishes ``/emg/raw`` (sensor_msgs/Image 64FC1 chunks, STREAM_QOS) and the latched
``/emg/raw/info`` (diagnostic_msgs/DiagnosticStatus: rate, channel names, pairs, units).
Pacing is drift-free (:class:`dmp_impedance.emg.sources.Pacer`): chunk stamps are computed from
the start time and the sample index, and a chunk is sent once its last sample "was acquired".

LSL (``source:=lsl``, :mod:`dmp_impedance.emg.lsl_source`): a reader thread resolves the stream
(``lsl_name`` / ``lsl_type`` / ``lsl_source_id``), pulls its samples as they arrive, selects and
reorders ``lsl_channels`` (or ``lsl_channel_labels``), publishes ``chunk_size`` chunks stamped in
ROS time (``t_ros = t_lsl + inlet.time_correction() + (ros_now - lsl_local_clock())``) and
``/emg/raw/info`` once the first stream is connected (its nominal rate, the selected channels).
When the stream is lost it resolves again, forever (one log line per state change).

Lockstep (``lockstep: true``, :mod:`dmp_impedance.lockstep`): paced by the ticks (joint-state stamps);
the stream starts at the first tick at which ``wait_for_subscribers`` are matched (until then the
simulation waits), and after each tick the publisher grants the simulation up to just before the
next chunk is due.
"""
from __future__ import annotations

import struct
import sys
import threading
from typing import Any

from diagnostic_msgs.msg import DiagnosticStatus
from rclpy.clock import Clock as RosClock
from rclpy.clock_type import ClockType
from sensor_msgs.msg import Image, JointState

from dmp_impedance import topics
from dmp_impedance.emg.cocontraction import format_pairs, parse_pairs
from dmp_impedance.emg.sources import (
    ActivationProfile,
    FileSource,
    Pacer,
    SyntheticConfig,
    SyntheticEmg,
    default_channel_names,
    load_recording,
)
from dmp_impedance.lockstep import FOREVER_NS
from dmp_impedance.nodes.lockstep_link import LockstepLink, LockstepNode, lockstep_executor
from dmp_impedance.nodes.params import Param, ParameterError
from dmp_impedance.nodes.qos import LATCHED_QOS, LOCKSTEP_QOS, STREAM_QOS
from dmp_impedance.nodes.runtime import run_node
from dmp_impedance.nodes.emg_msgs import StreamInfo, chunk_to_image
from rcl_interfaces.msg import ParameterType

DBL_ARRAY = ParameterType.PARAMETER_DOUBLE_ARRAY
INT_ARRAY = ParameterType.PARAMETER_INTEGER_ARRAY
STR_ARRAY = ParameterType.PARAMETER_STRING_ARRAY
_TIME = struct.Struct("<iI")   # builtin_interfaces/Time right after the 4-byte CDR encapsulation


def _check_profile_times(v: Any) -> str | None:
    if len(v) and (v[0] < 0 or any(b <= a for a, b in zip(v, v[1:]))):
        return "must start >= 0 and increase strictly"
    return None


def _csv(text: str) -> list[str]:
    return [v.strip() for v in text.split(",") if v.strip()]


def _check_gains(text: str) -> str | None:
    try:
        g = [float(v) for v in _csv(text)]
    except ValueError:
        return f"'{text}' is not a comma-separated list of numbers"
    if any(not (v >= 0) for v in g):
        return "gains must be >= 0"
    return None


class EmgPublisher(LockstepNode):
    NODE_NAME = "emg_publisher"
    DESCRIPTION = (
        "Raw sEMG stream on /emg/raw (sensor_msgs/Image 64FC1 chunks: height = samples, width = channels, "
        "stamp = first sample) with the latched /emg/raw/info (rate, channel names, pairs, units). "
        "Synthetic source: Shwedyk-spectrum noise amplitude-modulated by a co-contraction profile, with "
        "optional line noise, baseline wander, motion artefacts and clipping (seeded, deterministic). "
        "File source: replays a CSV/NPY/NPZ recording at its own rate. Real-time pacing without drift. "
        "LSL source: a real amplifier's Lab Streaming Layer stream (resolved by name/type/source_id, channels "
        "selected and reordered, stamps mapped to ROS time with LSL's time correction, reconnects by itself)."
    )
    PARAMS = [
        Param("source", "synthetic", "where samples come from", choices=("synthetic", "file", "lsl")),
        Param("sample_rate_hz", 2000.0, "sample rate (synthetic; file source: used when the file has none)",
              min=50.0, max=100000.0, unit="Hz"),
        Param("chunk_size", 20, "samples per published chunk", min=1, max=10000),
        Param("n_channels", 4, "channels (synthetic source)", min=1, max=64),
        Param("channel_names", "", "channel names, comma separated (empty: biceps, triceps, forearm_flexor, "
              "forearm_extensor for 4 channels, else ch0..)"),
        Param("pairs", "", "antagonistic channel groups announced to receivers, e.g. '0-1,2-3' "
              "(empty: consecutive pairs)"),
        Param("units", "mV", "sample units"),
        Param("seed", 0, "random seed of the synthetic source", min=0),
        Param("profile_times", [0.0, 3.0, 5.0, 9.0, 11.0, 14.0], "activation profile breakpoints",
              type=DBL_ARRAY, min=0.0, check=_check_profile_times, unit="s"),
        Param("profile_levels", [0.05, 0.05, 0.65, 0.65, 0.05, 0.05], "co-contraction level at each "
              "breakpoint (linear in between), shared by all channels", type=DBL_ARRAY, min=0.0, max=1.0),
        Param("profile_loop", True, "repeat the profile (period = last breakpoint time)"),
        Param("profile_file", "", "CSV activation profile (t, level or t, one level per channel); "
              "overrides profile_times/levels"),
        Param("channel_gains", "", "per-channel activation gain, comma separated (empty: 1)",
              check=_check_gains),
        Param("rest_amplitude", 0.01, "RMS of the sEMG carrier at activation 0", min=0.0, unit="units"),
        Param("max_amplitude", 1.0, "RMS of the sEMG carrier at activation 1", min=0.0, unit="units"),
        Param("noise_floor", 0.002, "white noise floor RMS", min=0.0, unit="units"),
        Param("offset", 0.0, "DC offset", unit="units"),
        Param("line_noise_hz", 50.0, "power-line frequency", min=1.0, max=1000.0, unit="Hz"),
        Param("line_noise_amplitude", 0.0, "power-line noise amplitude (0 = off)", min=0.0, unit="units"),
        Param("line_noise_harmonics", 1, "number of line harmonics (amplitude 1/h)", min=1, max=10),
        Param("baseline_amplitude", 0.0, "baseline wander amplitude (0 = off)", min=0.0, unit="units"),
        Param("baseline_hz", 1.0, "baseline wander frequency", min=0.01, max=20.0, unit="Hz"),
        Param("artefact_rate_hz", 0.0, "mean rate of motion artefacts (0 = off)", min=0.0, max=100.0, unit="1/s"),
        Param("artefact_amplitude", 2.0, "motion artefact step amplitude", min=0.0, unit="units"),
        Param("clip_level", 0.0, "clip samples to +-clip_level (0 = off); announced as full_scale",
              min=0.0, unit="units"),
        Param("full_scale", 0.0, "sensor full scale announced to receivers (0: clip_level)", min=0.0, unit="units"),
        Param("file_path", "", "recording to replay (.csv with header [t,]names, .npy, .npz)"),
        Param("file_loop", True, "loop the recording"),
        Param("max_burst_chunks", 50, "late chunks sent at once after a stall; older ones are skipped",
              min=1, max=100000),
        Param("frame_id", "emg", "header.frame_id of the chunks"),
        Param("wait_for_subscribers", 0, "start streaming only once this many /emg/raw subscribers matched "
              "(0 = start at once)", min=0, max=100),
        Param("lsl_name", "", "LSL source: the stream's name to resolve (empty: any name)"),
        Param("lsl_type", "EMG", "LSL source: the stream's content type to resolve (empty: any type; "
              "the OT Bioelettronica app announces 'ExG')"),
        Param("lsl_source_id", "", "LSL source: the stream's source_id to resolve (empty: any)"),
        Param("lsl_timeout_s", 1.0, "LSL source: how long a search goes before it is logged (the resolver "
              "keeps looking), how long opening a found stream may take; a stream silent for twice this (at "
              "least 1 s) counts as lost and is resolved again", min=0.05, max=60.0, unit="s"),
        Param("lsl_channels", [], "LSL source: stream channels to publish, 0-based, in output order "
              "(antagonistic pairs next to each other, e.g. [3, 1, 0, 2]; empty: all)", type=INT_ARRAY,
              min=0, max=1023),
        Param("lsl_channel_labels", [], "LSL source: stream channels to publish by metadata label, in output "
              "order (instead of lsl_channels)", type=STR_ARRAY),
        Param("lsl_scale", 1.0, "LSL source: factor applied to every sample (e.g. 1000 for a stream in V "
              "published in mV)", min=-1e12, max=1e12, unit="units per stream unit"),
        Param("lsl_dejitter", True, "LSL source: let liblsl dejitter the stamps (least-squares fit against the "
              "sample index; needs a nominal rate)"),
        Param("lsl_scope", "site", "LSL source: discovery scope (liblsl ResolveScope; 'machine' keeps it on this "
              "host; ignored when LSLAPICFG names a config file)", choices=("machine", "link", "site",
                                                                             "organization", "global")),
        Param("lockstep", False, "deterministic lockstep with fake_baxter (lockstep: true): paced by the "
              "joint-state ticks, grants the simulation up to the next chunk", read_only=True),
    ]

    def __init__(self) -> None:
        super().__init__()
        self.sent_chunks = 0
        self.pub = self.create_publisher(Image, topics.EMG_RAW, LOCKSTEP_QOS if self.lockstep else STREAM_QOS)
        self.info_pub = self.create_publisher(DiagnosticStatus, topics.EMG_RAW_INFO, LATCHED_QOS)
        self.lsl: LslReader | None = None
        if self.params["source"] == "lsl":
            self.lsl = LslReader(self)
            return
        self._build_source()
        self.info_pub.publish(self.info.to_msg(self.NODE_NAME))
        self.pacer: Pacer | None = None
        self._out_ns = 0
        self.exhausted = False
        period = self.params["chunk_size"] / self.fs
        self.timer: Any
        if self.lockstep:
            self.link = LockstepLink(self)
            self.create_subscription(JointState, topics.JOINT_STATES, self._on_tick_raw, LOCKSTEP_QOS,
                                     raw=True)   # the ticks: joint states (every step; /clock may be sparser)
            # re-check the subscribers while the simulation waits at its first tick for this stream
            self.timer = self.create_timer(0.01, self._lockstep_tick, clock=self._wall_clock())
        else:
            self._start_if_ready()
            # wake at twice the chunk rate: a chunk leaves at most half a chunk after its last sample
            self.timer = self.create_timer(min(period / 2.0, 0.025), self._on_timer)
        self._skipped_logged = 0
        self.get_logger().info(
            f"{self.source_kind} sEMG: {self.n_channels} ch {', '.join(self.names)} at {self.fs:g} Hz, "
            f"{self.params['chunk_size']}-sample chunks ({self.fs / self.params['chunk_size']:.1f} Hz) "
            f"on {topics.EMG_RAW}")

    # ------------------------------------------------------------------ set-up
    def check_parameters(self, params: dict[str, Any]) -> str | None:
        if params["source"] == "lsl":
            return lsl_parameter_problem(params)
        if params["source"] == "file" and not params["file_path"]:
            return "parameter 'file_path' is required with source:=file"
        if params["source"] == "synthetic":
            if len(params["profile_times"]) != len(params["profile_levels"]) or not params["profile_times"]:
                return "'profile_times' and 'profile_levels' need the same non-zero length"
            if params["max_amplitude"] < params["rest_amplitude"]:
                return "'max_amplitude' must be >= 'rest_amplitude'"
            if params["channel_gains"] and len(_csv(params["channel_gains"])) != params["n_channels"]:
                return f"'channel_gains' needs {params['n_channels']} values"
            if params["channel_names"] and len(_csv(params["channel_names"])) != params["n_channels"]:
                return f"'channel_names' needs {params['n_channels']} names"
        return None

    def _build_source(self) -> None:
        p = self.params
        try:
            if p["source"] == "file":
                rec = load_recording(p["file_path"], fs=p["sample_rate_hz"],
                                     channel_names=_csv(p["channel_names"]) or None)
                self.src: Any = FileSource(rec, loop=p["file_loop"])
                self.fs, self.names, units = rec.fs, rec.channel_names, rec.units
                self.source_kind = f"file {p['file_path']}"
            else:
                n = p["n_channels"]
                profile = (ActivationProfile.from_csv(p["profile_file"], p["profile_loop"]) if p["profile_file"]
                           else ActivationProfile(p["profile_times"], p["profile_levels"], p["profile_loop"]))
                cfg = SyntheticConfig(
                    rest_amp=p["rest_amplitude"], max_amp=p["max_amplitude"],
                    channel_gains=[float(v) for v in _csv(p["channel_gains"])],
                    line_hz=p["line_noise_hz"], line_amp=p["line_noise_amplitude"],
                    line_harmonics=p["line_noise_harmonics"], baseline_amp=p["baseline_amplitude"],
                    baseline_hz=p["baseline_hz"], floor_std=p["noise_floor"], offset=p["offset"],
                    artefact_rate_hz=p["artefact_rate_hz"], artefact_amp=p["artefact_amplitude"],
                    clip_level=p["clip_level"])
                self.fs = p["sample_rate_hz"]
                self.src = SyntheticEmg(self.fs, n, profile, cfg, seed=p["seed"])
                self.names = _csv(p["channel_names"]) or default_channel_names(n)
                units = p["units"]
                self.source_kind = "synthetic"
            self.n_channels = len(self.names)
            groups = parse_pairs(p["pairs"], self.n_channels)
        except (OSError, ValueError) as exc:
            raise ParameterError(str(exc)) from None
        full_scale = p["full_scale"] or (p["clip_level"] if p["source"] == "synthetic" else 0.0)
        self.info = StreamInfo(sample_rate_hz=self.fs, channel_names=self.names, pairs=format_pairs(groups),
                               units=units, chunk_size=p["chunk_size"], full_scale=full_scale,
                               source=self.source_kind)

    # ------------------------------------------------------------------ streaming
    def _wall_clock(self) -> Any:
        return RosClock(clock_type=ClockType.STEADY_TIME)

    def _start_if_ready(self) -> Pacer | None:
        """The stream's pacer, created once ``wait_for_subscribers`` are matched (None until then)."""
        if self.pacer is None and self.pub.get_subscription_count() >= self.params["wait_for_subscribers"]:
            # lockstep: no burst limit (the simulation waits for every chunk: none is ever late)
            self.pacer = Pacer(self.fs, self.params["chunk_size"], self._now_ns(),
                               2**62 if self.lockstep else self.params["max_burst_chunks"])
        return self.pacer

    def _on_tick_raw(self, raw: bytes) -> None:
        """Lockstep: a tick, the stamp of a joint state (CDR: right after the encapsulation header)."""
        sec, nanosec = _TIME.unpack_from(raw, 4)
        t_ns = sec * 1_000_000_000 + nanosec
        if t_ns > self._tick_ns:
            self._tick_ns = t_ns
            self._lockstep_tick()

    def _lockstep_tick(self) -> None:
        """Lockstep: send the chunks due at this tick, then grant up to just before the next is due."""
        pacer = self._start_if_ready() if self._tick_ns >= 0 else None
        if pacer is None:
            return
        if self.timer is not None:
            self.timer.cancel()   # started: the ticks pace the stream from now on
            self.timer = None
        self._on_timer()
        until = FOREVER_NS if self.exhausted else pacer.stamp_ns(pacer.next_index + 1) - 1
        self.link.grant(until, self._out_ns)

    def _on_timer(self) -> None:
        pacer = self._start_if_ready()
        if pacer is None:
            return
        now = self._now_ns()
        chunk = pacer.chunk  # not params["chunk_size"]: the stamps use the start-up size (changes need a restart)
        for k in pacer.due(now):
            data = self.src.generate(chunk)
            if data.shape[0] == 0:
                if getattr(self.src, "exhausted", False):
                    self.get_logger().info("end of recording reached (file_loop false)")
                    self.exhausted = True
                    if self.timer is not None:
                        self.timer.cancel()
                return
            self.pub.publish(chunk_to_image(data, pacer.stamp_ns(k), self.params["frame_id"]))
            self._out_ns = pacer.stamp_ns(k)
            self.sent_chunks += 1
        if pacer.skipped > self._skipped_logged:
            self.get_logger().warning(f"publisher stalled: skipped {pacer.skipped - self._skipped_logged} "
                                      f"chunk(s) (receivers see a stamp gap)")
            self._skipped_logged = pacer.skipped

    def make_executor(self) -> Any:
        """rclpy's EventsExecutor (C++ event queue and timers), in real time as in lockstep: the
        pacing timer wakes the node at twice the chunk rate, and the SingleThreadedExecutor
        rebuilt a wait set over every entity of the node in Python at each of those wake-ups."""
        return lockstep_executor()

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        self.get_logger().warning(f"parameters {sorted(changed)} take effect after a restart")

    def close(self) -> None:
        if self.lsl is not None:
            self.lsl.stop()
        self.wait_for_acks()   # every chunk delivered (e.g. recorded) before the publisher goes


def lsl_parameter_problem(params: dict[str, Any]) -> str | None:
    """Why the LSL parameters cannot work together, or None."""
    if params["lockstep"]:
        return "source:=lsl streams in real time: it cannot run in lockstep (lockstep: false)"
    if not (params["lsl_name"] or params["lsl_type"] or params["lsl_source_id"]):
        return "source:=lsl needs at least one of lsl_name, lsl_type, lsl_source_id"
    if params["lsl_channels"] and params["lsl_channel_labels"]:
        return "give lsl_channels or lsl_channel_labels, not both"
    for key in ("lsl_channels", "lsl_channel_labels"):
        if len(set(params[key])) != len(params[key]):
            return f"'{key}' names a channel twice"
    n_sel = len(params["lsl_channels"]) or len(params["lsl_channel_labels"])
    names = _csv(params["channel_names"])
    if names and n_sel and len(names) != n_sel:
        return f"'channel_names' has {len(names)} names for {n_sel} selected LSL channels"
    if any(not v for v in params["lsl_channel_labels"]):
        return "'lsl_channel_labels' holds an empty label"
    return None


class LslReader:
    """The node's LSL side: a thread running :class:`LslStream` and publishing what it yields."""

    def __init__(self, node: EmgPublisher) -> None:
        p = node.params
        self.node = node
        clock = node.get_clock()
        if node.get_parameter("use_sim_time").value:
            node.get_logger().warning("use_sim_time with source:=lsl: an LSL device runs in real time; stamps are "
                                      "mapped onto the simulated clock as if it were the wall clock")
        from dmp_impedance.emg.lsl_source import LslStream  # noqa: PLC0415 - pylsl only with source:=lsl
        try:
            self.stream = LslStream(name=p["lsl_name"], type_=p["lsl_type"], source_id=p["lsl_source_id"],
                                    timeout_s=p["lsl_timeout_s"], chunk_size=p["chunk_size"],
                                    channels=p["lsl_channels"], labels=p["lsl_channel_labels"],
                                    scale=p["lsl_scale"], dejitter=p["lsl_dejitter"],
                                    ros_now_ns=lambda: clock.now().nanoseconds, scope=p["lsl_scope"])
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        self.source_kind = f"lsl {self.stream.pred}"
        self.info_sent = False
        self._info_problem = ""
        self._stop = threading.Event()
        node.get_logger().info(f"LSL source: resolving {self.stream.pred} ({self.stream.config_line}); "
                               f"{p['chunk_size']}-sample chunks on {topics.EMG_RAW}")
        self.thread = threading.Thread(target=self._run, name="lsl_reader", daemon=True)
        self.thread.start()

    def _info(self) -> StreamInfo:
        p, lay = self.node.params, self.stream.layout
        assert lay is not None
        sel = lay.selected
        labels = [lay.labels[i] for i in sel]
        names = _csv(p["channel_names"]) or (labels if all(labels) and len(set(labels)) == len(labels)
                                             else default_channel_names(len(sel)))
        if len(names) != len(sel):
            raise ParameterError(f"'channel_names' has {len(names)} names for {len(sel)} LSL channels")
        units = {lay.units[i] for i in sel}
        unit = units.pop() if len(units) == 1 and p["lsl_scale"] == 1.0 and "" not in units else p["units"]
        groups = parse_pairs(p["pairs"], len(sel))
        return StreamInfo(sample_rate_hz=lay.sample_rate_hz, channel_names=names, pairs=format_pairs(groups),
                          units=unit, chunk_size=p["chunk_size"], full_scale=p["full_scale"],
                          source=self.source_kind,
                          extra={"lsl_name": lay.name, "lsl_type": lay.type, "lsl_source_id": lay.source_id,
                                 "lsl_hostname": lay.hostname, "lsl_channels": ",".join(map(str, sel)),
                                 "lsl_labels": ",".join(labels)})

    def _run(self) -> None:
        node, log = self.node, self.node.get_logger()
        frame = node.params["frame_id"]
        while not self._stop.is_set() and node.context.ok():
            try:
                chunks = self.stream.step(0.05)
            except Exception as exc:  # noqa: BLE001 - keep the reader alive; the error is logged
                node.reject("lsl_reader", f"LSL reader error: {exc!r}", 5.0)
                self._stop.wait(0.5)
                continue
            for state, message in self.stream.pop_events():
                if state == "connected":
                    log.info(message)
                elif state == "refused":
                    log.error(message)
                else:
                    log.warning(message)
            if self.stream.state == "connected" and not self.info_sent:
                try:
                    info = self._info()
                except (ParameterError, ValueError) as exc:
                    if str(exc) != self._info_problem:
                        self._info_problem = str(exc)
                        log.error(f"LSL stream does not fit the parameters: {exc}; not publishing")
                    self._stop.wait(1.0)
                    continue
                node.info_pub.publish(info.to_msg(node.NODE_NAME))
                self.info_sent = True
                log.info(f"/emg/raw/info: {len(info.channel_names)} ch {', '.join(info.channel_names)} at "
                         f"{info.sample_rate_hz:g} Hz, pairs {info.pairs}, units {info.units}")
            if not self.info_sent:
                continue
            for c in chunks:
                node.pub.publish(chunk_to_image(c.data, c.stamp_ns, frame))
                node.sent_chunks += 1

    def stop(self) -> None:
        self._stop.set()
        self.thread.join(timeout=self.stream.timeout_s + 2.0)
        self.stream.close()


def main() -> None:
    sys.exit(run_node(EmgPublisher))


if __name__ == "__main__":
    main()
