"""``stiffness_estimator``: raw sEMG chunks -> envelope -> indicator p -> joint stiffness K.

Subscribes ``/emg/raw`` (Image 64FC1 chunks) and its latched ``/emg/raw/info``; per accepted chunk
publishes ``/emg/envelope`` (same layout and stamp), ``/stiffness/indicator`` and
``/stiffness/joint`` (JointState, stamp = time of the chunk's last sample); and the latched
``/stiffness/status`` (DiagnosticStatus, OK / WARMUP / DEGRADED / STALE / FAULT with the reasons).
All algorithms are in :class:`dmp_impedance.emg.estimator.StiffnessEstimator`; this node only wires them.

Latency (chunk -> stiffness, issue 18): the node spins rclpy's EventsExecutor, takes the chunks
as serialized bytes and reads them in place (:class:`dmp_impedance.nodes.emg_msgs.ChunkReader`;
rclpy deserializes whatever it is not certain about), publishes K and p from serialized
templates written in place (:mod:`dmp_impedance.wire.templates`) and the envelope as the chunk's
own bytes with the envelope as data; the periodic status goes out right after a chunk's outputs.
The values are those of the message objects (test_emg_nodes checks them bit for bit).

Lockstep (``lockstep: true``, :mod:`dmp_impedance.lockstep`): a peer downstream of the stream's
publisher ``lockstep_upstream``: once it has processed every chunk that publisher announced, it
grants what the publisher granted plus ``lockstep_lookahead`` (an observer of the simulation: it
must only never fall far enough behind for its input queue to overflow). The stream is then
paced by the simulation, so the stale watchdog (a wall-clock silence) does not apply.
"""
from __future__ import annotations

import math
import sys
import time
from collections import deque
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import Image, JointState

from dmp_impedance import topics
from dmp_impedance.emg.calibration import Calibration
from dmp_impedance.emg.cocontraction import format_pairs, parse_pairs
from dmp_impedance.emg.estimator import HealthConfig, StiffnessEstimator
from dmp_impedance.emg.filters import signal
from dmp_impedance.nodes.lockstep_link import LockstepLink, LockstepNode
from dmp_impedance.nodes.params import Param, ParameterError
from dmp_impedance.nodes.cpu_wakeup import CPU_WAKEUP_PARAM, node_cpu_wakeup
from dmp_impedance.nodes.periodic import realtime_thread
from dmp_impedance.nodes.qos import LATCHED_QOS, LOCKSTEP_QOS, STREAM_QOS
from dmp_impedance.nodes.runtime import run_node
from dmp_impedance.nodes.emg_msgs import (
    ChunkLike,
    ChunkReader,
    RawChunk,
    StreamInfo,
    image_layout_error,
    image_to_chunk,
    joint_state,
    key_values,
    stamp_ns,
    time_msg,
)
from dmp_impedance.nodes.lockstep_link import lockstep_executor
from dmp_impedance.robot.stiffness_map import load_mapping
from dmp_impedance.wire.cdr import MessageTemplate
from dmp_impedance.wire.templates import joint_state_template


#: diagnostic_msgs level of each estimator state
DIAG_LEVEL = {"OK": DiagnosticStatus.OK, "WARMUP": DiagnosticStatus.WARN, "DEGRADED": DiagnosticStatus.WARN,
              "STALE": DiagnosticStatus.STALE, "FAULT": DiagnosticStatus.ERROR}

#: the status timer leaves the periodic status to the chunk callback while chunks arrived within
#: this long, unless it is overdue by as much [s]
STATUS_GRACE_S = 0.05

FILTER_PARAMS = ("band_low_hz", "band_high_hz", "bp_order", "notch_hz", "notch_q", "notch_harmonics", "ma_ms",
                 "lp_hz", "lp_order")
HEALTH_PARAMS = ("clip_fraction", "nonfinite_fraction", "flat_window_s", "flat_ratio", "flat_min_std",
                 "gap_reset_s", "warmup_s", "invalid_hold_s", "event_hold_s")


def filter_kwargs(params: dict[str, Any]) -> dict[str, Any]:
    """EnvelopeFilter keyword arguments from the node's (or calibrate's) filter parameters."""
    return {"band": (params["band_low_hz"], params["band_high_hz"]), "bp_order": params["bp_order"],
            "notch_hz": params["notch_hz"], "notch_q": params["notch_q"],
            "notch_harmonics": params["notch_harmonics"], "ma_ms": params["ma_ms"], "lp_hz": params["lp_hz"],
            "lp_order": params["lp_order"]}


def _csv_names(text: str) -> list[str]:
    return [n.strip() for n in text.split(",") if n.strip()]


def _csv_floats(text: str) -> list[float]:
    return [float(v) for v in _csv_names(text)]


def _check_weights(text: str) -> str | None:
    try:
        w = _csv_floats(text)
    except ValueError:
        return f"'{text}' is not a comma-separated list of numbers"
    if any(not math.isfinite(v) or v < 0 for v in w):
        return "weights must be finite and >= 0"
    return None


def _check_file(loader: Any) -> Any:
    """Param check: the file must load (a reason instead of an accepted bad path)."""
    def check(path: str) -> str | None:
        if not path:
            return None
        try:
            loader(path)
        except Exception as exc:  # noqa: BLE001 - any failure to load is a reason, never a crash
            return f"cannot be loaded: {exc}"
        return None
    return check


class StiffnessEstimatorNode(LockstepNode):
    NODE_NAME = "stiffness_estimator"
    DESCRIPTION = (
        "Causal sEMG envelope (band-pass 20-450 Hz, notch, rectification, moving average, 2 Hz low-pass), "
        "normalisation by calibrated rest / maximal co-contraction levels, co-contraction of antagonistic "
        "pairs -> stiffness indicator p in [0,1] -> joint stiffness K (config/stiffness_mapping.yaml), "
        "clamped and rate-limited. Subscribes /emg/raw (+ latched /emg/raw/info); publishes /emg/envelope, "
        "/stiffness/indicator, /stiffness/joint at the chunk rate and the latched /stiffness/status "
        "(OK / WARMUP / DEGRADED / STALE / FAULT with reasons). Bad input (NaN/inf, wrong layout, clipping, "
        "flat lines, gaps, duplicates, stale stream) is handled without stopping; K stays within bounds."
    )
    PARAMS = [
        Param("sample_rate_hz", 0.0, "stream sample rate (0: from /emg/raw/info)", min=0.0, max=100000.0, unit="Hz"),
        Param("channel_names", "", "stream channel names, comma separated (empty: from /emg/raw/info)"),
        Param("pairs", "", "antagonistic channel groups, e.g. '0-1,2-3' (empty: from info, else consecutive pairs)"),
        Param("method", "mean", "co-contraction index of a group: mean of its activations or their min",
              choices=("mean", "min")),
        Param("weights", "", "weight of each group in p, comma separated (empty: equal)", check=_check_weights),
        Param("calibration_file", "", "calibration YAML from `dmp-impedance calibrate` (empty: defaults, warned)",
              check=_check_file(Calibration.load)),
        Param("default_rest_level", 0.0078, "rest envelope level used without calibration (the synthetic "
              "emg_publisher's level at activation 0)", min=0.0, unit="units"),
        Param("default_mvc_level", 0.77, "maximal co-contraction envelope level used without calibration (the "
              "synthetic level at activation 1, so that p equals the synthetic activation)", min=1e-12, unit="units"),
        Param("mapping_file", "", "indicator -> stiffness mapping (empty: config/stiffness_mapping.yaml)",
              check=_check_file(load_mapping), safety=True),
        Param("band_low_hz", 20.0, "band-pass low edge (high-pass only when fs < 1 kHz)", min=0.1, unit="Hz"),
        Param("band_high_hz", 450.0, "band-pass high edge", min=1.0, unit="Hz"),
        Param("bp_order", 4, "band-pass Butterworth order", min=1, max=8),
        Param("notch_hz", 50.0, "power-line notch (0 = off; 60 in the US)", min=0.0, unit="Hz"),
        Param("notch_q", 30.0, "notch quality factor", min=1.0, max=200.0),
        Param("notch_harmonics", 1, "notch the first N multiples of notch_hz", min=1, max=10),
        Param("ma_ms", 50.0, "moving-average window after rectification (0 = off)", min=0.0, max=2000.0, unit="ms"),
        Param("lp_hz", 2.0, "envelope low-pass cut-off", min=0.05, max=50.0, unit="Hz"),
        Param("lp_order", 2, "envelope low-pass Butterworth order", min=1, max=6),
        Param("full_scale", 0.0, "clipping rail (0: the stream info's full_scale; 0 there = no clip check)",
              min=0.0, unit="units"),
        Param("clip_fraction", 0.01, "share of a chunk at the rail that flags saturation", min=0.0, max=1.0),
        Param("nonfinite_fraction", 0.05, "share of non-finite samples in a chunk that excludes the channel",
              min=0.0, max=1.0),
        Param("flat_window_s", 0.2, "window of the flat-line std test", min=0.01, max=10.0, unit="s"),
        Param("flat_ratio", 0.1, "flat line when std < flat_ratio * calibrated rest std", min=0.0, max=1.0),
        Param("flat_min_std", 0.0, "flat line when std <= this absolute floor", min=0.0, unit="units"),
        Param("gap_reset_s", 0.1, "stamp gap above which the filters reset and warm up", min=0.0, max=10.0, unit="s"),
        Param("warmup_s", 0.5, "settling time after a reset (K held)", min=0.0, max=10.0, unit="s"),
        Param("invalid_hold_s", 0.5, "an excluded channel stays excluded this long after its last bad chunk",
              min=0.0, max=60.0, unit="s"),
        Param("event_hold_s", 1.0, "transient events (gaps, drops, clipping) are reported this long",
              min=0.0, max=60.0, unit="s"),
        Param("stale_s", 0.1, "no data this long -> STALE, K ramps to k_safe", min=0.01, max=10.0, unit="s",
              safety=True),
        Param("lockstep", False, "deterministic lockstep with fake_baxter (lockstep: true): grant the "
              "simulation up to where the stream has been processed", read_only=True),
        Param("lockstep_upstream", "emg_publisher", "lockstep: the node that publishes /emg/raw", read_only=True),
        Param("lockstep_lookahead", 0.2, "lockstep: how far the simulation may run ahead of the chunks "
              "processed (the input queue holds 100 chunks)", min=0.0, max=0.9, unit="s", read_only=True),
        Param("realtime_priority", 50, "1..99: the thread that runs the chunk callbacks and this process's "
              "Fast DDS receive threads run SCHED_FIFO at this priority (needs CAP_SYS_NICE, else a warning "
              "and normal scheduling; docs/REALTIME.md); 0 = normal scheduling", min=0, max=99, read_only=True),
        CPU_WAKEUP_PARAM,
        Param("publish_envelope", True, "publish /emg/envelope chunks"),
        Param("status_period_s", 0.1, "status publication period (also on every state change)",
              min=0.01, max=10.0, unit="s"),
    ]

    def __init__(self) -> None:
        super().__init__()
        self.cpu_wakeup = node_cpu_wakeup(self)
        if not self.lockstep:
            # run_node spins this node in the thread that constructs it; the chunks reach it
            # through the Fast DDS receive threads, which exist once the node does
            realtime_thread(int(self.params["realtime_priority"]), self.get_logger(), "chunk thread",
                            middleware=True)
        try:
            self.mapping = load_mapping(self.params["mapping_file"] or None)
        except (OSError, ValueError) as exc:
            raise ParameterError(str(exc)) from None
        self.calibration: Calibration | None = None
        self._load_calibration()
        # scipy.signal (~0.75 s of CPU) now, with the parameters checked: the filters are designed
        # when the stream's info arrives, in a callback, where chunks would queue behind the import
        signal()
        self.env_pub = self.create_publisher(Image, topics.EMG_ENVELOPE, STREAM_QOS)
        self.env_info_pub = self.create_publisher(DiagnosticStatus, topics.EMG_ENVELOPE_INFO, LATCHED_QOS)
        self.p_pub = self.create_publisher(JointState, topics.STIFFNESS_INDICATOR, STREAM_QOS)
        self._rx_ns = self._out_ns = 0    # lockstep: newest chunk received, newest output published
        self.k_pub = self.create_publisher(JointState, topics.STIFFNESS_JOINT,
                                           LOCKSTEP_QOS if self.lockstep else STREAM_QOS)
        self.status_pub = self.create_publisher(DiagnosticStatus, topics.STIFFNESS_DIAGNOSTICS, LATCHED_QOS)
        self.est: StiffnessEstimator | None = None
        self.info: StreamInfo | None = None
        self.fault: str | None = None
        self._last_rx: float | None = None
        self._last_tick = time.monotonic()
        self._last_status = -math.inf
        self._last_level = ""
        self._proc_us: deque[float] = deque(maxlen=2000)
        self.k = self.mapping.k_safe.copy()
        self.p = 0.0
        self._p_msg = joint_state(["p"], np.zeros(1), 0)
        self._k_msg = joint_state(self.mapping.joint_names, self.k, 0)
        # the outputs as serialized templates written in place (names -> template)
        self._templates: dict[tuple[str, ...], MessageTemplate] = {}
        self._reader = ChunkReader()
        self._names_for: StiffnessEstimator | None = None
        self._last_out_ns = -1
        self._env_msg = Image(encoding="64FC1", is_bigendian=0)
        self.skipped_outputs = 0
        if self.params["sample_rate_hz"] > 0 and _csv_names(self.params["channel_names"]):
            self._configure(StreamInfo(self.params["sample_rate_hz"], _csv_names(self.params["channel_names"]),
                                       self.params["pairs"], source="parameters"))
        self.create_subscription(DiagnosticStatus, topics.EMG_RAW_INFO, self._on_info, LATCHED_QOS)
        self.create_subscription(Image, topics.EMG_RAW, self._on_raw, LOCKSTEP_QOS if self.lockstep else STREAM_QOS,
                                 raw=True)
        if self.lockstep:
            self.link = LockstepLink(self, [self.params["lockstep_upstream"]], on_grant=self._lockstep_try)
        self.create_timer(0.01, self._on_timer)
        self._publish_status(force=True)

    def make_executor(self) -> Any:
        """rclpy's EventsExecutor (C++ event queue), in lockstep and at real time alike: a chunk
        is one subscription callback, and the SingleThreadedExecutor's wake-up (a wait set
        rebuilt over every entity of the node) cost more than the chunk's processing."""
        return lockstep_executor()

    # ------------------------------------------------------------------ configuration
    def check_parameters(self, params: dict[str, Any]) -> str | None:
        if params["default_mvc_level"] <= params["default_rest_level"]:
            return "'default_mvc_level' must be > 'default_rest_level'"
        if params["band_high_hz"] <= params["band_low_hz"]:
            return "'band_high_hz' must be > 'band_low_hz'"
        if params["pairs"]:
            try:
                parse_pairs(params["pairs"], 10 ** 6)
            except ValueError as exc:
                return f"parameter 'pairs': {exc}"
        return None

    def _load_calibration(self) -> None:
        path = self.params["calibration_file"]
        self.calibration = None
        if not path:
            self.get_logger().warning(
                "no calibration_file: using default levels rest=%g, max=%g (stream units); run "
                "`dmp-impedance calibrate` for subject-specific levels"
                % (self.params["default_rest_level"], self.params["default_mvc_level"]))
            return
        try:
            self.calibration = Calibration.load(path)
        except (OSError, ValueError) as exc:
            raise ParameterError(f"calibration_file: {exc}") from None
        self.get_logger().info(f"calibration {path}: channels {', '.join(self.calibration.channel_names)}")

    def _configure(self, info: StreamInfo) -> None:
        """(Re)build the estimator for a stream; K carries over."""
        p = self.params
        fs = p["sample_rate_hz"] or info.sample_rate_hz
        names = _csv_names(p["channel_names"]) or info.channel_names
        if (p["sample_rate_hz"] and abs(info.sample_rate_hz / p["sample_rate_hz"] - 1) > 1e-6
                and info.source != "parameters"):
            self._set_fault(f"stream rate {info.sample_rate_hz:g} Hz differs from sample_rate_hz "
                            f"{p['sample_rate_hz']:g} Hz")
            return
        if p["channel_names"] and info.source != "parameters" and _csv_names(p["channel_names"]) != info.channel_names:
            self._set_fault(f"stream channels {info.channel_names} differ from channel_names {p['channel_names']}")
            return
        calib = self.calibration
        if calib is not None:
            if calib.channel_names != names:
                self.get_logger().error(f"calibration channels {calib.channel_names} do not match the stream "
                                        f"{names}: using default levels")
                calib = None
            elif abs(calib.sample_rate_hz - fs) > 1e-6 * fs:
                self.get_logger().warning(f"calibration recorded at {calib.sample_rate_hz:g} Hz, stream is {fs:g} Hz")
            fk = filter_kwargs(p)
            if calib is not None and calib.filter:
                mine = {"lp_hz": fk["lp_hz"], "ma_ms": fk["ma_ms"], "notch_hz": fk["notch_hz"]}
                theirs = {k: calib.filter.get(k) for k in mine}
                if any((t := theirs[k]) is not None and abs(float(t) - float(v)) > 1e-9 for k, v in mine.items()):
                    self.get_logger().warning(f"calibration made with filter {theirs}, estimator uses {mine}")
        pairs = p["pairs"] or info.pairs
        full_scale = p["full_scale"] or info.full_scale
        health = HealthConfig(full_scale=full_scale, **{k: p[k] for k in HEALTH_PARAMS})
        try:
            if not 0.0 < fs <= 100000.0:  # as the sample_rate_hz parameter; inf/huge rates overflow the filters
                raise ValueError(f"sample rate {fs:g} Hz outside (0, 100000] Hz")
            est = StiffnessEstimator(fs, names, self.mapping, groups=pairs, weights=_csv_floats(p["weights"]) or None,
                                     method=p["method"], calibration=calib,
                                     default_rest=p["default_rest_level"], default_mvc=p["default_mvc_level"],
                                     filter_kwargs=filter_kwargs(p), health=health)
        except (ValueError, ArithmeticError, MemoryError) as exc:  # a bad stream is a FAULT, never a crash
            self._set_fault(f"cannot configure for stream ({exc})")
            return
        est.k = self.k.copy()
        est.p = self.p
        self.est, self.info, self.fault = est, StreamInfo(fs, names, format_pairs(est.groups), info.units,
                                                           info.chunk_size, full_scale, info.source), None
        self.env_info_pub.publish(StreamInfo(fs, names, format_pairs(est.groups),
                                             (info.units + " envelope").strip(), info.chunk_size, 0.0,
                                             "stiffness_estimator").to_msg(self.NODE_NAME))
        self.get_logger().info(f"estimating from {len(names)} channels at {fs:g} Hz, groups "
                               f"{format_pairs(est.groups)}, calibrated={est.calibrated}")

    def _set_fault(self, reason: str) -> None:
        self.est, self.fault = None, reason
        self.get_logger().error(reason)
        self._publish_status(force=True)

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        if "mapping_file" in changed:
            try:
                self.mapping = load_mapping(self.params["mapping_file"] or None)
            except (OSError, ValueError) as exc:
                self.get_logger().error(f"mapping_file: {exc}; keeping the previous mapping")
        if "calibration_file" in changed:
            try:
                self._load_calibration()
            except ParameterError as exc:
                self.get_logger().error(f"{exc}; running uncalibrated")
        if self.info is not None or (self.params["sample_rate_hz"] > 0 and _csv_names(self.params["channel_names"])):
            self._configure(self.info or StreamInfo(self.params["sample_rate_hz"],
                                                    _csv_names(self.params["channel_names"]), self.params["pairs"],
                                                    source="parameters"))

    # ------------------------------------------------------------------ callbacks
    def _on_info(self, msg: DiagnosticStatus) -> None:
        try:
            info = StreamInfo.from_msg(msg)
        except ValueError as exc:
            self.reject("info", f"bad /emg/raw/info: {exc}")
            return
        cur = self.info
        if cur is not None and self.est is not None and info.sample_rate_hz == cur.sample_rate_hz \
                and info.channel_names == cur.channel_names and (self.params["pairs"] or info.pairs) == cur.pairs \
                and info.full_scale == cur.full_scale:
            return
        self._configure(info)


    def _received(self, _peer: str) -> int:
        return self._rx_ns

    def _lockstep_try(self) -> None:
        """Lockstep: grant what the stream's publisher granted once its announced chunks are in."""
        g = self.link.book.grants[self.params["lockstep_upstream"]]
        if g.until_ns >= 0 and self.link.book.ready(g.until_ns, self._received):
            self.link.grant(g.until_ns + int(self.params["lockstep_lookahead"] * 1e9), self._out_ns)

    def _on_raw(self, raw: bytes) -> None:
        """A chunk as serialized bytes: read in place (:class:`ChunkReader`), else by rclpy."""
        t0 = time.perf_counter()
        chunk = self._reader.read(raw)
        msg: ChunkLike | None = chunk
        if chunk is not None:
            ns = chunk.stamp_ns
        else:
            msg = self.deserialize_or_reject(raw, Image, "malformed", "/emg/raw chunk")
            if msg is None:
                return
            ns = stamp_ns(msg.header.stamp)
        if self.lockstep:
            self._rx_ns = max(self._rx_ns, ns)
            self._on_chunk(msg, ns, t0)
            self._lockstep_try()
        else:
            self._on_chunk(msg, ns, t0)

    def _on_chunk(self, msg: Any, first_ns: int, t0: float) -> None:
        """One chunk (``msg``: a :class:`RawChunk` or an ``Image``, first sample at ``first_ns``),
        received at ``time.perf_counter() == t0``."""
        est = self.est
        if est is None:
            self.reject("not_configured", self.fault or "no /emg/raw/info received yet (or set sample_rate_hz "
                        "and channel_names); chunk dropped")
            return
        why = image_layout_error(msg, est.n_channels)
        if why:
            self.reject("layout", f"bad /emg/raw chunk: {why}")
            return
        data = image_to_chunk(msg)
        try:
            out = est.process_chunk(first_ns, data)
        except ValueError as exc:  # pragma: no cover - layout checked above
            self.reject("layout", str(exc))
            return
        self._last_rx = time.monotonic()
        if out is None:
            self.reject("sequence", "duplicate or out-of-order chunk dropped")
            return
        self.k, self.p = out.k, out.p
        self._out_ns = out.stamp_ns
        self._publish_values(out.stamp_ns, out.p, out.group_indices, out.k)  # K first: lowest latency
        if self.params["publish_envelope"] and out.envelope is not None:
            if isinstance(msg, RawChunk):   # same header and layout, the envelope as data
                self.env_pub.publish(msg.with_data(out.envelope))
            else:
                env = self._env_msg
                env.header = msg.header
                env.height, env.width, env.step = msg.height, msg.width, msg.step
                env.data = np.ascontiguousarray(out.envelope, dtype="<f8").tobytes()
                self.env_pub.publish(env)
        self._proc_us.append((time.perf_counter() - t0) * 1e6)
        # the periodic status too goes out here, right after the outputs (the next chunk is a
        # chunk period away), not from the timer at a phase where it would delay a chunk
        self._publish_status(force=out.level != self._last_level)

    def _template(self, names: tuple[str, ...]) -> MessageTemplate:
        """The serialized JointState naming ``names`` with one position per name (cached)."""
        t = self._templates.get(names)
        if t is None:
            if len(self._templates) >= 16:
                self._templates.clear()
            t = self._templates[names] = joint_state_template(names, "", ("position",))
        return t

    def _publish_values(self, ns: int, p: float, groups: np.ndarray, k: np.ndarray) -> None:
        if ns <= self._last_out_ns and self._last_out_ns - ns < 1_000_000_000:
            # only right after a STALE period (stale outputs are stamped with the wall clock, data
            # outputs with their sample time): keep the output stamps strictly increasing
            self.skipped_outputs += 1
            return
        # (a jump back by >= 1 s is a stream restart, e.g. after one chunk stamped in the far
        # future: publishing goes on, otherwise K would stay silent until that stamp is reached)
        self._last_out_ns = ns
        est = self.est
        if est is not None and est is not self._names_for:
            self._names_for = est
            self._p_msg.name = ["p"] + ["+".join(est.channel_names[i] for i in g) for g in est.groups]
        sec, nsec = divmod(int(ns), 1_000_000_000)
        if not -2 ** 31 <= sec < 2 ** 31:
            time_msg(ns)    # raises as a message's stamp would (a builtin_interfaces/Time is int32 s)
        # published from serialized templates written in place: the same message as the
        # JointState objects (self._k_msg / self._p_msg), without rclpy's conversion of each field
        kt = self._template(tuple(self.mapping.joint_names))
        # (the mapping, a safety bound, is fixed at start: as many values as names)
        self.k_pub.publish(kt.filled(sec, nsec, k))
        names = self._p_msg.name
        if len(names) == 1 + len(groups):
            pt = self._template(tuple(names))
            pt.set_stamp(sec, nsec)
            pt.blocks[0][0] = p
            pt.blocks[0][1:] = groups
            self.p_pub.publish(pt.payload())
        else:   # names of another stream (a fault while stale): the indicator alone
            self._p_msg.header.stamp = time_msg(ns)
            self._p_msg.position = [float(p)]
            self.p_pub.publish(self._p_msg)

    def _on_timer(self) -> None:
        now = time.monotonic()
        dt = now - self._last_tick
        self._last_tick = now
        silent = math.inf if self._last_rx is None else now - self._last_rx
        if silent > self.params["stale_s"] and not self.lockstep:
            if self.est is not None:
                out = self.est.stale(dt, silent)
                self.k, self.p = out.k, out.p
                groups = out.group_indices
            else:
                self.k = self.mapping.toward_safe(self.k, dt)
                groups = np.zeros(0)
            self._publish_values(self.get_clock().now().nanoseconds, self.p, groups, self.k)
            if self._last_level != "STALE" and self.fault is None:
                self._publish_status(force=True)
        # while chunks arrive, the chunk callback publishes the periodic status (the timer only
        # when that is overdue by STATUS_GRACE_S, e.g. a slow chunk rate)
        self._publish_status(late_s=STATUS_GRACE_S if silent < STATUS_GRACE_S else 0.0)

    # ------------------------------------------------------------------ status
    def _publish_status(self, force: bool = False, late_s: float = 0.0) -> None:
        """Publish the status if ``force``d or ``status_period_s`` (+ ``late_s``) s have passed
        since the last one."""
        now = time.monotonic()
        if not force and now - self._last_status < self.params["status_period_s"] + late_s:
            return
        self._last_status = now
        est = self.est
        if self.fault is not None:
            level, reasons = "FAULT", [self.fault]
        elif est is None:
            level, reasons = "WARMUP", ["waiting for /emg/raw/info"]
        else:
            level, reasons = est.level, list(est.reasons)
            if self._last_rx is None:
                level, reasons = "STALE", ["no sEMG data received yet; K at safe stiffness"]
        self._last_level = level
        values: dict[str, Any] = {"state": level, "reasons": "; ".join(reasons), "p": f"{self.p:.6f}",
                                  "k": ",".join(f"{v:.6g}" for v in self.k),
                                  "joint_names": ",".join(self.mapping.joint_names)}
        if est is not None:
            values.update({"sample_rate_hz": est.fs, "channel_names": ",".join(est.channel_names),
                           "pairs": format_pairs(est.groups), "calibrated": str(est.calibrated).lower(),
                           "calibration_file": self.params["calibration_file"],
                           "channels_valid": ",".join(str(int(v)) for v in est.channel_valid)})
            for key in ("chunks", "samples", "duplicates", "out_of_order", "overlaps", "gaps_bridged",
                        "gap_resets", "restarts", "nonfinite_samples", "saturated_chunks", "flat_events",
                        "state_resets", "stale_ticks", "rate_mismatch"):
                values[key] = est.counts.get(key, 0)
        values["skipped_outputs"] = self.skipped_outputs
        for key, n in sorted(self.rejections.items()):
            values[f"rejected_{key}"] = n
        if self._proc_us:
            arr = np.fromiter(self._proc_us, float)
            values.update({"proc_us_p50": f"{np.percentile(arr, 50):.1f}",
                           "proc_us_p99": f"{np.percentile(arr, 99):.1f}", "proc_us_max": f"{arr.max():.1f}",
                           "proc_samples": arr.size})
        msg = DiagnosticStatus(level=DIAG_LEVEL[level], name=self.NODE_NAME,
                               message=level if not reasons else f"{level}: {'; '.join(reasons)}",
                               hardware_id="emg", values=key_values(values))
        self.status_pub.publish(msg)

    def close(self) -> None:
        self.wait_for_acks()   # every envelope and indicator delivered (e.g. recorded)
        self.cpu_wakeup.close()


def main() -> None:
    sys.exit(run_node(StiffnessEstimatorNode))


if __name__ == "__main__":
    main()
