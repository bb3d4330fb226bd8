"""Real sEMG amplifiers over LSL (Lab Streaming Layer): resolve, connect, pull, reconnect; no rclpy.

The ``emg_publisher`` node (``source:=lsl``) and ``dmp-impedance calibrate --lsl`` are thin
wrappers around :class:`LslStream`: it resolves one stream by name / type / source_id
(:func:`predicate`), opens an inlet, checks the stream's layout, selects and reorders the
channels into the antagonistic pairs the estimator expects (:func:`select_channels`), cuts
the pulled samples into fixed-size chunks (:class:`ChunkAssembler`) and stamps each chunk's
first sample in ROS time (:class:`ClockMap`). It never blocks longer than the timeout it is
given, and when the stream goes away (``LostError``, or no sample for ``2 timeout_s``, at least 1 s) it drops
the inlet and resolves again, so a device that comes back is picked up by itself.

Clock domains
-------------
* **the device's LSL clock** (``t_lsl``): the outlet's ``pylsl.local_clock()``, a steady clock
  (``std::chrono::steady_clock``, ``CLOCK_MONOTONIC`` on Linux) of the machine that runs the
  outlet (the amplifier's bridge application), in seconds since some boot-dependent origin.
  Every sample carries a stamp in that clock (the bridge's or the device's own).
* **this machine's LSL clock**: ``pylsl.local_clock()`` here; ``inlet.time_correction()``
  is the offset to *add* to a remote stamp to get this clock (liblsl estimates it from NTP-like
  probes in the background; about -1e-5 s when both are on one machine).
* **ROS time** (``t_ros``): the node's clock, system time (UTC epoch) unless ``use_sim_time``
  (then the mapping is meaningless: an LSL device runs in real time).

Mapping, per sample: ``t_ros = t_lsl + correction + (ros_now - lsl_local_clock())``, where
the last term is the offset between the two local clocks, sampled back to back (the tightest
of three readings) and refreshed every second, since system time can be slewed by NTP while
the steady clock is not. Stamps are dejittered by liblsl (``proc_dejitter``: a least-squares
line of stamp against sample index, for streams with a nominal rate) unless disabled.
"""
from __future__ import annotations

import contextlib
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import pylsl

#: LSL's resolve scopes (``[multicast] ResolveScope``): how far discovery reaches
SCOPES = ("machine", "link", "site", "organization", "global")

_configured: str | None = None


def configure(scope: str = "site") -> str:
    """Set liblsl's configuration for this process (must run before any other LSL call; only the
    first call has an effect). ``machine`` keeps discovery and data on this host (tests); LSL's
    own default is ``site``. liblsl's own log is limited to fatal errors (its "re-connecting..."
    after a loss is the caller's state change here). When ``LSLAPICFG`` names a configuration file, that file wins.
    Returns a line describing what is in force."""
    global _configured
    if _configured is not None:
        return _configured
    if scope not in SCOPES:
        raise ValueError(f"LSL scope '{scope}' is not one of {', '.join(SCOPES)}")
    if os.environ.get("LSLAPICFG"):
        _configured = f"LSL configuration from LSLAPICFG={os.environ['LSLAPICFG']}"
    else:
        pylsl.set_config_content(f"[multicast]\nResolveScope = {scope}\n[ports]\nIPv6 = disable\n"
                                 "[log]\nlevel = -3\n")
        _configured = f"LSL resolve scope {scope}"
    return _configured


def _quote(value: str) -> str:
    if "'" in value and '"' in value:
        raise ValueError(f"LSL property value {value!r} holds both quote characters")
    return f'"{value}"' if "'" in value else f"'{value}'"


def predicate(name: str = "", type_: str = "", source_id: str = "") -> str:
    """XPath predicate for ``pylsl.resolve_bypred`` matching every non-empty property."""
    parts = [f"{prop}={_quote(v)}" for prop, v in (("name", name), ("type", type_), ("source_id", source_id)) if v]
    if not parts:
        raise ValueError("give at least one of the LSL stream's name, type or source_id")
    return " and ".join(parts)


def select_channels(n_stream: int, labels: Sequence[str], indices: Sequence[int] = (),
                    by_label: Sequence[str] = ()) -> list[int]:
    """Stream columns to publish, in output order: ``indices`` (0-based) or the columns whose
    metadata label is each of ``by_label``; all columns when neither is given. ``ValueError``
    names what does not fit the stream."""
    if indices and by_label:
        raise ValueError("select channels by index or by label, not both")
    if by_label:
        missing = [lb for lb in by_label if lb not in labels]
        if missing:
            raise ValueError(f"channel label(s) {missing} not in the stream's labels {list(labels)}")
        if len(set(labels)) != len(labels) and any(list(labels).count(lb) > 1 for lb in by_label):
            raise ValueError(f"channel labels {list(labels)} are not unique: select by index")
        out = [list(labels).index(lb) for lb in by_label]
    elif indices:
        bad = [i for i in indices if not 0 <= int(i) < n_stream]
        if bad:
            raise ValueError(f"channel index(es) {bad} outside the stream's {n_stream} channels (0..{n_stream - 1})")
        out = [int(i) for i in indices]
    else:
        out = list(range(n_stream))
    if len(set(out)) != len(out):
        raise ValueError(f"channel selection {out} names a channel twice")
    return out


class ClockMap:
    """LSL stamps -> ROS time: ``t_ros = t_lsl + correction + (ros_now - lsl_local_clock())``.

    ``ros_now_ns`` reads the ROS clock (ns), ``lsl_clock`` this machine's LSL clock (s);
    ``correction`` is the inlet's ``time_correction()`` (s, remote -> local LSL clock).
    """

    def __init__(self, ros_now_ns: Callable[[], int], lsl_clock: Callable[[], float],
                 refresh_s: float = 1.0) -> None:
        self.ros_now_ns = ros_now_ns
        self.lsl_clock = lsl_clock
        self.refresh_s = refresh_s
        self.correction = 0.0
        self.offset_ns = 0
        self._refreshed = -math.inf
        self.refresh_offset()

    def refresh_offset(self) -> int:
        """Sample (ROS, LSL, ROS) three times back to back; keep the tightest reading."""
        best: tuple[int, int] | None = None
        for _ in range(3):
            r1 = self.ros_now_ns()
            lsl = self.lsl_clock()
            r2 = self.ros_now_ns()
            if best is None or r2 - r1 < best[0]:
                best = (r2 - r1, (r1 + r2) // 2 - round(lsl * 1e9))
        assert best is not None
        self.offset_ns = best[1]
        self._refreshed = time.monotonic()
        return self.offset_ns

    def maybe_refresh(self) -> None:
        if time.monotonic() - self._refreshed >= self.refresh_s:
            self.refresh_offset()

    def to_ros_ns(self, t_lsl: float) -> int:
        """ROS time (ns) of a remote LSL stamp (s)."""
        return round((t_lsl + self.correction) * 1e9) + self.offset_ns


@dataclass
class Chunk:
    """``data`` (chunk_size, n_selected) float64, ``t_lsl`` the remote stamp of its first sample,
    ``stamp_ns`` that stamp in ROS time."""

    data: np.ndarray
    t_lsl: float
    stamp_ns: int


class ChunkAssembler:
    """Selected, reordered and scaled samples cut into chunks of ``chunk_size`` rows (the rest
    waits for the next push). Each chunk keeps the stamp of its first sample."""

    def __init__(self, chunk_size: int, channels: Sequence[int], scale: float = 1.0) -> None:
        if chunk_size < 1:
            raise ValueError("chunk_size must be >= 1")
        self.chunk_size = int(chunk_size)
        self.channels = np.asarray(list(channels), dtype=np.intp)
        self.scale = float(scale)
        self.reset()

    def reset(self) -> None:
        """Drop a partial chunk (the stream was lost: its samples would not be contiguous)."""
        self._data = np.zeros((0, self.channels.size))
        self._stamps = np.zeros(0)

    @property
    def pending(self) -> int:
        return int(self._stamps.size)

    def push(self, samples: np.ndarray, stamps: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """``samples`` (n, n_stream) and their stamps (n,) in -> complete ``(data, first stamp)`` chunks out."""
        samples = np.asarray(samples)
        stamps = np.asarray(stamps, dtype=float).reshape(-1)
        if samples.ndim != 2 or samples.shape[0] != stamps.size:
            raise ValueError(f"samples {samples.shape} do not match {stamps.size} stamps")
        sel = samples[:, self.channels].astype(np.float64)
        if self.scale != 1.0:
            sel *= self.scale
        data = np.concatenate([self._data, sel]) if self._data.size else sel
        ts = np.concatenate([self._stamps, stamps]) if self._stamps.size else stamps
        n_full = data.shape[0] // self.chunk_size
        cut = n_full * self.chunk_size
        out = [(np.ascontiguousarray(data[i:i + self.chunk_size]), float(ts[i]))
               for i in range(0, cut, self.chunk_size)]
        self._data, self._stamps = data[cut:], ts[cut:]
        return out


@dataclass
class StreamLayout:
    """What the connected stream is, and what is published from it."""

    name: str
    type: str
    source_id: str
    hostname: str
    sample_rate_hz: float
    channel_count: int
    labels: list[str]
    units: list[str]
    channel_format: int
    selected: list[int] = field(default_factory=list)


def read_layout(full_info: Any) -> StreamLayout:
    """A :class:`StreamLayout` from a *full* ``pylsl.StreamInfo`` (``inlet.info()``, with its desc)."""
    n = full_info.channel_count()
    labels: list[str] = []
    units: list[str] = []
    ch = full_info.desc().child("channels").child("channel")
    while not ch.empty() and len(labels) < n:
        labels.append(ch.child_value("label"))
        units.append(ch.child_value("unit"))
        ch = ch.next_sibling()
    if len(labels) != n:
        labels, units = [""] * n, [""] * n
    return StreamLayout(name=full_info.name(), type=full_info.type(), source_id=full_info.source_id(),
                        hostname=full_info.hostname(), sample_rate_hz=float(full_info.nominal_srate()),
                        channel_count=n, labels=labels, units=units, channel_format=full_info.channel_format())


class LslStream:
    """One LSL sEMG stream, kept connected: call :meth:`step` in a loop (a thread of its own).

    States: ``searching`` (nothing matched within ``timeout_s``; a background resolver keeps
    looking), ``connected``, ``lost`` (the outlet
    went away, or stopped streaming for :attr:`silence_s`: the inlet is dropped and the search starts again)
    and ``refused`` (a stream matched but its layout does not fit: channel selection out of range,
    irregular rate, or a reconnecting stream whose rate or channel count differs from the first
    one's; retried every ``timeout_s``). Each change is queued once in :attr:`events` as
    ``(state, message)`` for the caller to log. The first connected stream fixes the layout
    (:attr:`layout`).
    """

    def __init__(self, *, name: str = "", type_: str = "", source_id: str = "", timeout_s: float = 1.0,
                 chunk_size: int = 20, channels: Sequence[int] = (), labels: Sequence[str] = (),
                 scale: float = 1.0, dejitter: bool = True, ros_now_ns: Callable[[], int] = time.time_ns,
                 scope: str = "site", max_buflen_s: int = 30) -> None:
        self.config_line = configure(scope)
        self.pylsl = pylsl
        self.pred = predicate(name, type_, source_id)
        self.timeout_s = float(timeout_s)
        #: no sample this long -> lost (a closed outlet raises LostError at once; this catches a hung one)
        self.silence_s = max(2.0 * self.timeout_s, 1.0)
        self.chunk_size = int(chunk_size)
        self.want_indices = [int(i) for i in channels]
        self.want_labels = [str(lb) for lb in labels]
        self.scale = float(scale)
        self.flags = (pylsl.proc_dejitter | pylsl.proc_monotonize) if dejitter else 0
        self.max_buflen_s = int(max_buflen_s)
        self.clock = ClockMap(ros_now_ns, pylsl.local_clock)
        self.state = "idle"
        self.events: list[tuple[str, str]] = []
        self.layout: StreamLayout | None = None
        self.inlet: Any = None
        self.assembler: ChunkAssembler | None = None
        self.connections = 0
        self.samples = 0
        self._retry_at = 0.0
        self._last_data = 0.0
        self._corr_at = 0.0
        self._got_data = False
        self._resolver: Any = None
        self._search_start = 0.0
        self._uid = ""
        #: uids of outlets that closed (LostError): a restarted outlet has a new uid, and the resolver
        #: may list a dead one for a while
        self._dead_uids: set[str] = set()

    # ------------------------------------------------------------------ states
    def _set_state(self, state: str, message: str) -> None:
        if state != self.state:
            self.state = state
            self.events.append((state, message))

    def pop_events(self) -> list[tuple[str, str]]:
        ev, self.events = self.events, []
        return ev

    def close(self) -> None:
        if self.inlet is not None:
            with contextlib.suppress(Exception):  # the stream is gone either way
                self.inlet.close_stream()
            self.inlet = None

    def _drop(self, state: str, message: str) -> None:
        self.close()
        if self.assembler is not None:
            self.assembler.reset()
        self._set_state(state, message)

    # ------------------------------------------------------------------ connecting
    def _connect(self, wait_s: float) -> bool:
        """Poll the background resolver; open the first new matching stream. (A blocking
        ``resolve_bypred`` after a lost stream was seen to overrun its timeout by seconds and miss
        the returning outlet, so discovery runs in a ``ContinuousResolver`` while searching.)"""
        pylsl = self.pylsl
        now = time.monotonic()
        if self._resolver is None:
            self._resolver = pylsl.ContinuousResolver(pred=self.pred, forget_after=max(2.0 * self.timeout_s, 1.0))
            self._search_start = now
        found = [i for i in self._resolver.results() if i.uid() not in self._dead_uids]
        if not found:
            if now - self._search_start >= self.timeout_s:
                self._set_state("searching", f"no LSL stream matching {self.pred} within {self.timeout_s:g} s; "
                                             f"still resolving ({self.config_line})")
            time.sleep(wait_s)
            return False
        info = found[0]
        inlet = pylsl.StreamInlet(info, max_buflen=self.max_buflen_s, recover=False, processing_flags=self.flags)
        try:
            full = inlet.info(timeout=self.timeout_s)
            if full.uid() != info.uid():
                # a stale resolver entry of an outlet that is gone, whose port a new outlet now holds:
                # that one answers for itself but never streams the old uid's data
                self._dead_uids.add(info.uid())
                inlet.close_stream()
                return False
            layout = read_layout(full)
            problem = self._layout_problem(layout)
            if problem:
                inlet.close_stream()
                self._retry_at = time.monotonic() + self.timeout_s
                self._set_state("refused", f"LSL stream {layout.name} ({layout.source_id}) on {layout.hostname} "
                                           f"matches {self.pred} but {problem}; retrying every {self.timeout_s:g} s")
                return False
            try:   # first: its probes take ~0.64 s, and samples are queued only once the stream is open
                self.clock.correction = float(inlet.time_correction(timeout=max(self.timeout_s, 1.0)))
            except pylsl.util.TimeoutError:
                self.clock.correction = 0.0
            inlet.open_stream(timeout=self.timeout_s)
            self._corr_at = time.monotonic()
        except (pylsl.util.TimeoutError, pylsl.util.LostError) as exc:
            self._set_state("searching", f"LSL stream matching {self.pred} found but not opened ({exc}); retrying")
            return False
        self.clock.refresh_offset()
        if self.layout is None:
            self.layout = layout
            self.assembler = ChunkAssembler(self.chunk_size, layout.selected, self.scale)
        self.inlet = inlet
        self._resolver = None
        self._uid = info.uid()
        self.connections += 1
        self._last_data = time.monotonic()
        self._got_data = False
        more = f" ({len(found)} streams matched, took the first)" if len(found) > 1 else ""
        self._set_state("connected", f"LSL stream {layout.name} (type {layout.type}, source_id "
                                     f"{layout.source_id or '-'}) on {layout.hostname}: {layout.channel_count} ch at "
                                     f"{layout.sample_rate_hz:g} Hz, publishing channels {self.layout.selected}; "
                                     f"time correction {self.clock.correction * 1e3:.3f} ms{more}")
        return True

    def _layout_problem(self, layout: StreamLayout) -> str | None:
        if not layout.sample_rate_hz > 0:
            return "it has no nominal rate (irregular stream): the estimator needs a fixed rate"
        try:
            layout.selected = select_channels(layout.channel_count, layout.labels, self.want_indices, self.want_labels)
        except ValueError as exc:
            return str(exc)
        first = self.layout
        if first is not None:
            if layout.sample_rate_hz != first.sample_rate_hz or layout.channel_count != first.channel_count:
                return (f"its layout ({layout.channel_count} ch at {layout.sample_rate_hz:g} Hz) differs from the "
                        f"first stream's ({first.channel_count} ch at {first.sample_rate_hz:g} Hz); restart the node")
            if layout.selected != first.selected:
                return f"its channel selection {layout.selected} differs from the first stream's {first.selected}"
        return None

    # ------------------------------------------------------------------ data
    def step(self, wait_s: float = 0.05) -> list[Chunk]:
        """Connect if needed, else wait up to ``wait_s`` for samples; the completed chunks."""
        if self.inlet is None:
            now = time.monotonic()
            if now < self._retry_at:
                time.sleep(min(wait_s, self._retry_at - now))
                return []
            self._connect(wait_s)
            return []
        pylsl = self.pylsl
        try:
            samples, stamps = self.inlet.pull_chunk(timeout=wait_s, max_samples=8192, min_samples=1, as_numpy=True)
        except pylsl.util.LostError:
            self._dead_uids.add(self._uid)
            self._drop("lost", f"LSL stream {self.pred} lost (the outlet closed); resolving again")
            return []
        now = time.monotonic()
        if not len(stamps):
            if self._got_data and now - self._last_data > self.silence_s:   # (an outlet that has not
                # started streaming yet is waited for: it is there, and closing it raises LostError)
                self._drop("lost", f"LSL stream {self.pred} silent for {self.silence_s:g} s; resolving again")
            return []
        self._last_data = now
        self._got_data = True
        if now - self._corr_at > 5.0:   # the cached background estimate (liblsl refreshes it every ~2 s)
            self._corr_at = now
            with contextlib.suppress(pylsl.util.TimeoutError, pylsl.util.LostError):
                self.clock.correction = float(self.inlet.time_correction(timeout=0.1))
        self.clock.maybe_refresh()
        self.samples += len(stamps)
        assert self.assembler is not None
        return [Chunk(data, t0, self.clock.to_ros_ns(t0))
                for data, t0 in self.assembler.push(np.asarray(samples).reshape(len(stamps), -1), np.asarray(stamps))]
