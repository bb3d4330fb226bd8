"""Chunk-by-chunk sEMG -> indicator p -> joint stiffness K with health checks (pipeline of
:mod:`dmp_impedance.emg`, step 9: ``K = mapping(p)``, clamped and rate-limited)."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from dmp_impedance.emg.calibration import Calibration
from dmp_impedance.emg.cocontraction import CoContraction, normalize, parse_pairs
from dmp_impedance.emg.filters import EnvelopeFilter
from dmp_impedance.robot.stiffness_map import StiffnessMapping


@dataclass
class HealthConfig:
    """Thresholds of the health checks (times in s, fractions of a chunk's samples)."""

    full_scale: float = 0.0          # stream units; |x| >= 0.999*full_scale counts as clipped (0 = off)
    clip_fraction: float = 0.01      # clipped share of a chunk that flags saturation
    nonfinite_fraction: float = 0.05  # non-finite share of a chunk that invalidates the channel
    flat_window_s: float = 0.2       # rolling window of the flat-line std test
    flat_ratio: float = 0.1          # flat when std < flat_ratio * rest_std (calibrated)
    flat_min_std: float = 0.0        # ... or std <= this absolute floor (stream units)
    flat_ptp_s: float = 0.05         # flat when the last flat_ptp_s of samples are all equal
    gap_reset_s: float = 0.1         # stamp gap above which the filters are reset
    backjump_reset_s: float = 1.0    # stamps this far in the past mean a restarted stream (reset)
    warmup_s: float = 0.5            # settling time after a reset; K is held meanwhile
    invalid_hold_s: float = 0.5      # a channel stays excluded this long after its last bad chunk
    event_hold_s: float = 1.0        # transient events (gap, clipping, drops) keep DEGRADED this long
    rate_tolerance: float = 0.05     # relative disagreement of stamps and sample rate that is flagged
    rate_window_s: float = 2.0       # stamp span over which the rate is checked


@dataclass
class EstimatorOutput:
    """Result of one accepted chunk (or of a stale tick, with ``envelope`` None)."""

    stamp_ns: int                    # time of the chunk's LAST sample (the values' time)
    p: float                         # stiffness indicator in [0, 1]
    k: np.ndarray                    # joint stiffness (n_joints,), N*m/rad
    level: str                       # OK / WARMUP / DEGRADED / STALE / FAULT
    reasons: list[str]
    group_indices: np.ndarray        # (n_groups,) co-contraction index per group, last sample
    envelope: np.ndarray | None = None    # (n, n_channels) stream units
    channel_valid: np.ndarray | None = None


class StiffnessEstimator:
    """Chunk-by-chunk sEMG -> indicator p -> joint stiffness K with health checks (no ROS).

    Feed :meth:`process_chunk` with ``(stamp_ns, data)`` where ``stamp_ns`` is the time of the
    chunk's first sample and ``data`` is ``(n_samples, n_channels)``; call :meth:`stale` with the
    elapsed time when no data arrives. Every output has finite ``p in [0, 1]`` and
    ``K in [k_min, k_max]``, and respects the mapping's rate limit.

    Handling (see ``shared/reference/emg.md`` section 4): duplicates / out-of-order chunks
    (first stamp not after the previous chunk's) are dropped and counted; a stamp gap below
    ``gap_reset_s`` is bridged (flagged, never zero-filled), above it the filters are reset and
    warm up for ``warmup_s`` while K is held; non-finite samples are sanitised and a channel
    with more than ``nonfinite_fraction`` of them is excluded; clipping is flagged; flat-line
    channels (electrode off) are excluded together with their group; no usable group -> FAULT and
    K ramps to ``k_safe``; :meth:`stale` -> STALE and the same ramp.
    """

    def __init__(self, fs: float, channel_names: Sequence[str], mapping: StiffnessMapping, *,
                 groups: Sequence[Sequence[int]] | str = "", weights: Sequence[float] | None = None,
                 method: str = "mean", calibration: Calibration | None = None,
                 default_rest: float = 0.0, default_mvc: float = 1.0,
                 filter_kwargs: Mapping[str, Any] | None = None, health: HealthConfig | None = None) -> None:
        self.fs = float(fs)
        self.channel_names = list(channel_names)
        self.n_channels = len(self.channel_names)
        self.mapping = mapping
        self.filter_kwargs = dict(filter_kwargs or {})
        self.filter = EnvelopeFilter(self.fs, self.n_channels, **self.filter_kwargs)
        self.groups = parse_pairs(groups, self.n_channels) if isinstance(groups, str) else \
            parse_pairs([list(g) for g in groups], self.n_channels)
        self.cocon = CoContraction(self.groups, self.n_channels, weights, method)
        self.health = health or HealthConfig()
        self.calibrated = calibration is not None
        if calibration is not None:
            if len(calibration.channel_names) != self.n_channels:
                raise ValueError(f"calibration has {len(calibration.channel_names)} channels, "
                                 f"stream has {self.n_channels}")
            self.rest, self.mvc, self.rest_std = calibration.rest, calibration.mvc, calibration.rest_std
        else:
            if not default_mvc > default_rest:
                raise ValueError("default_mvc must be > default_rest")
            self.rest = np.full(self.n_channels, float(default_rest))
            self.mvc = np.full(self.n_channels, float(default_mvc))
            self.rest_std = np.zeros(self.n_channels)
        self._inv_span = 1.0 / np.maximum(self.mvc - self.rest, 1e-12)
        h = self.health
        self._flat_thr = np.maximum(h.flat_ratio * self.rest_std, h.flat_min_std)
        self._ring_len = max(int(round(h.flat_window_s * self.fs)), 2)
        self._ptp_len = min(max(int(round(h.flat_ptp_s * self.fs)), 2), self._ring_len)
        self.counts: Counter[str] = Counter()
        self.k = mapping.k_safe.copy()
        self.p = 0.0
        self.group_indices = np.zeros(len(self.groups))
        self.level = "WARMUP"
        self.reasons: list[str] = ["no data yet"]
        self._last_first_ns: int | None = None
        self._now_ns = -(2 ** 62)
        self._next_ns: int | None = None
        self._period_ns = 1e9 / self.fs
        self._events: dict[str, int] = {}      # reason -> stamp until which it is reported
        self._nonfinite_until = np.full(self.n_channels, -(2 ** 62), dtype=np.int64)
        self._flat_until = np.full(self.n_channels, -(2 ** 62), dtype=np.int64)
        self._saturated_until = np.full(self.n_channels, -(2 ** 62), dtype=np.int64)
        self._reset_stream(None)

    # ------------------------------------------------------------------ state
    def _reset_stream(self, stamp_ns: int | None) -> None:
        self.filter.reset()
        self._ring = np.zeros((self.n_channels, self._ring_len))
        self._ring_pos = 0
        self._ring_fill = 0
        self._since_std = 0
        self._std_flat = np.zeros(self.n_channels, bool)
        self._warm_until = (stamp_ns if stamp_ns is not None else 0) + int(self.health.warmup_s * 1e9)
        self._warm_from_start = stamp_ns is None
        self._rate_t0: int | None = None
        self._rate_samples = 0

    def _event(self, reason: str, until_ns: int) -> None:
        self._events[reason] = until_ns

    @property
    def channel_valid(self) -> np.ndarray:
        """Channels currently used (not excluded by a health check)."""
        return np.maximum(self._nonfinite_until, self._flat_until) < self._now_ns

    # ------------------------------------------------------------------ chunks
    def process_chunk(self, stamp_ns: int, data: np.ndarray) -> EstimatorOutput | None:
        """Process one chunk; ``None`` when it was dropped (duplicate / out of order, counted).

        Raises ``ValueError`` for a wrong shape (the caller rejects the message). The steps, in
        order: sequence checks, clock, stamp rate, sanitising, flat line, envelope, stiffness,
        status. Each works on the whole chunk (numpy, no per-sample Python).
        """
        data = np.asarray(data, dtype=float)
        if data.ndim != 2 or data.shape[1] != self.n_channels or data.shape[0] < 1:
            self.counts["bad_layout"] += 1
            raise ValueError(f"chunk shape {data.shape}, expected (n>=1, {self.n_channels})")
        n = data.shape[0]
        stamp_ns = int(stamp_ns)
        if not self._accept_sequence(stamp_ns):
            return None
        end_ns = self._advance_clock(stamp_ns, n)
        self._check_rate(stamp_ns, n)
        xt = self._sanitise(data, end_ns)
        self._check_flat_line(xt, end_ns)
        env_t = self._envelope(xt, end_ns)
        valid, nonfinite = self._valid_channels(end_ns)
        level, reasons = self._update_stiffness(env_t, valid, n / self.fs, end_ns)
        reasons += self._status_reasons(valid, nonfinite, end_ns)
        if level == "OK" and reasons:
            level = "DEGRADED"
        self.level, self.reasons = level, reasons
        return EstimatorOutput(stamp_ns=end_ns, p=self.p, k=self.k.copy(), level=level, reasons=reasons,
                               group_indices=self.group_indices.copy(), envelope=env_t.T,
                               channel_valid=valid)

    # -- the steps of process_chunk ------------------------------------------------------
    def _accept_sequence(self, stamp_ns: int) -> bool:
        """Duplicates and out-of-order chunks are dropped (False); a stamp jump back of more than
        ``backjump_reset_s`` is a restarted stream, a gap above ``gap_reset_s`` resets the
        filters, smaller gaps are bridged; all flagged."""
        h = self.health
        if self._last_first_ns is None or self._next_ns is None:  # both set by the first chunk
            return True
        if stamp_ns <= self._last_first_ns:
            if self._last_first_ns - stamp_ns > h.backjump_reset_s * 1e9:
                self.counts["restarts"] += 1
                self._reset_stream(stamp_ns)
                self._event("stream restarted (stamps jumped back): filters reset",
                            stamp_ns + int(h.event_hold_s * 1e9))
                return True
            key = "duplicates" if stamp_ns == self._last_first_ns else "out_of_order"
            self.counts[key] += 1
            self._event(f"{key.replace('_', '-')} chunk(s) dropped",
                        self._last_first_ns + int(h.event_hold_s * 1e9))
            return False
        delta = stamp_ns - self._next_ns
        if delta > 0.5 * self._period_ns:
            gap_s = delta / 1e9
            if gap_s > h.gap_reset_s:
                self.counts["gap_resets"] += 1
                self._reset_stream(stamp_ns)
                self._event(f"gap of {gap_s * 1e3:.0f} ms: filters reset",
                            stamp_ns + int(h.event_hold_s * 1e9))
            else:
                self.counts["gaps_bridged"] += 1
                self._event("gap(s) <= %.0f ms bridged" % (h.gap_reset_s * 1e3),
                            stamp_ns + int(h.event_hold_s * 1e9))
        elif delta < -0.5 * self._period_ns:
            self.counts["overlaps"] += 1
            self._event("overlapping chunk stamps", stamp_ns + int(h.event_hold_s * 1e9))
        return True

    def _advance_clock(self, stamp_ns: int, n: int) -> int:
        """Record the accepted chunk's stamps; returns the time of its last sample [ns]."""
        if self._warm_from_start:
            self._warm_until = stamp_ns + int(self.health.warmup_s * 1e9)
            self._warm_from_start = False
        self._last_first_ns = stamp_ns
        self._next_ns = stamp_ns + int(round(n * self._period_ns))
        end_ns = stamp_ns + int(round((n - 1) * self._period_ns))
        self._now_ns = end_ns
        self.counts["chunks"] += 1
        self.counts["samples"] += n
        return end_ns

    def _check_rate(self, stamp_ns: int, n: int) -> None:
        """Flag stamps whose rate over ``rate_window_s`` disagrees with the configured ``fs``."""
        h = self.health
        if self._rate_t0 is None:
            self._rate_t0, self._rate_samples = stamp_ns, 0
        else:
            span = stamp_ns - self._rate_t0
            if span >= h.rate_window_s * 1e9:
                measured = self._rate_samples / (span / 1e9)
                if abs(measured / self.fs - 1.0) > h.rate_tolerance:
                    self.counts["rate_mismatch"] += 1
                    self._event(f"stamps give {measured:.0f} Hz, configured {self.fs:.0f} Hz",
                                stamp_ns + int(h.rate_window_s * 1e9))
                self._rate_t0, self._rate_samples = stamp_ns, 0
        self._rate_samples += n

    def _sanitise(self, data: np.ndarray, end_ns: int) -> np.ndarray:
        """Sanitised chunk ``(n_channels, n)``; excludes channels with too many non-finite
        samples and flags clipping (``full_scale``)."""
        h = self.health
        n = data.shape[0]
        xt, bad = self.filter.sanitize_checked(data)   # bad: None when every sample is finite
        if bad is not None:
            self.counts["nonfinite_samples"] += int(bad.sum())
            frac_bad = bad / n
            over = frac_bad > h.nonfinite_fraction
            self._nonfinite_until[over] = end_ns + int(h.invalid_hold_s * 1e9)
            self._event("non-finite samples sanitised", end_ns + int(h.event_hold_s * 1e9))
        if h.full_scale > 0:
            clipped = (np.abs(xt) >= 0.999 * h.full_scale).sum(axis=1) / n > h.clip_fraction
            if clipped.any():
                self.counts["saturated_chunks"] += 1
                self._saturated_until[clipped] = end_ns + int(h.event_hold_s * 1e9)
        return xt

    def _check_flat_line(self, xt: np.ndarray, end_ns: int) -> None:
        """Electrode off: rolling std and peak-to-peak on the sanitised raw signal."""
        h = self.health
        n = xt.shape[1]
        self._push_ring(xt)
        if self._ring_fill < self._ptp_len:
            return
        flat = self._recent_flat()
        self._since_std += n
        if self._ring_fill >= self._ring_len and self._since_std >= self._ptp_len:
            self._since_std = 0
            r = self._ring - self._ring.mean(axis=1, keepdims=True)
            self._std_flat = np.sqrt(np.einsum("ij,ij->i", r, r) / self._ring_len) <= self._flat_thr
        if self._ring_fill >= self._ring_len:
            flat |= self._std_flat
        if flat.any():
            newly = flat & (self._flat_until < end_ns)
            self.counts["flat_events"] += int(newly.sum())
            self._flat_until[flat] = end_ns + int(h.invalid_hold_s * 1e9)

    def _envelope(self, xt: np.ndarray, end_ns: int) -> np.ndarray:
        """Envelope ``(n_channels, n)``; a non-finite filter state resets the stream (zeros)."""
        env_t = self.filter.process_sanitized(xt)
        if not self.filter.state_finite():
            self.counts["state_resets"] += 1
            self._reset_stream(end_ns)
            env_t = np.zeros_like(env_t)
            self._event("non-finite filter state: reset", end_ns + int(self.health.event_hold_s * 1e9))
        return env_t

    def _valid_channels(self, end_ns: int) -> tuple[np.ndarray, np.ndarray]:
        """``(valid, nonfinite)`` channel masks at ``end_ns``."""
        nonfinite = self._nonfinite_until >= end_ns
        flat_now = self._flat_until >= end_ns
        return ~(nonfinite | flat_now), nonfinite

    def _update_stiffness(self, env_t: np.ndarray, valid: np.ndarray, dt: float,
                          end_ns: int) -> tuple[str, list[str]]:
        """Activation of the last sample -> indicator p -> K (held while warming up, ramped to
        ``k_safe`` without a usable group); returns the level and its reasons."""
        act = (env_t[:, -1] - self.rest) * self._inv_span
        act[~(act >= 0.0)] = 0.0  # also NaN
        np.minimum(act, 1.0, out=act)
        p, gidx = self.cocon.indicator_row(act[None, :], valid)
        self.group_indices = gidx[-1]
        if p is None:
            self.k = self.mapping.toward_safe(self.k, dt)
            return "FAULT", ["no usable channel group"]
        self.p = p
        if end_ns < self._warm_until:
            return "WARMUP", ["filters settling after (re)start; K held"]
        self.k = self.mapping.rate_limit(self.k, self.mapping.stiffness_scalar(self.p), dt)
        return "OK", []

    def _status_reasons(self, valid: np.ndarray, nonfinite: np.ndarray, end_ns: int) -> list[str]:
        """Excluded and saturated channels, then the transient events still held at ``end_ns``."""
        reasons: list[str] = []
        if not valid.all():
            for i in np.flatnonzero(~valid):
                why = "non-finite samples" if nonfinite[i] else "flat line (electrode off?)"
                reasons.append(f"{self.channel_names[i]}: {why}, excluded")
        sat = self._saturated_until >= end_ns
        if sat.any():
            for i in np.flatnonzero(sat):
                reasons.append(f"{self.channel_names[i]}: saturated (indicator is a lower bound)")
        if self._events:
            for reason, until in list(self._events.items()):
                if until >= end_ns:
                    reasons.append(reason)
                else:
                    del self._events[reason]
        return reasons

    def activation(self, env: np.ndarray) -> np.ndarray:
        """Normalised activations ``(n, n_channels)`` in [0, 1] of an envelope block."""
        return normalize(env, self.rest, self.mvc)

    def _push_ring(self, xt: np.ndarray) -> None:
        n = xt.shape[1]
        L = self._ring_len
        if n >= L:
            self._ring[:, :] = xt[:, -L:]
            self._ring_pos = 0
        else:
            pos = self._ring_pos
            first = min(n, L - pos)
            self._ring[:, pos:pos + first] = xt[:, :first]
            if first < n:
                self._ring[:, : n - first] = xt[:, first:]
            self._ring_pos = (pos + n) % L
        self._ring_fill = min(self._ring_fill + n, L)

    def _recent_flat(self) -> np.ndarray:
        """Channels whose last ``flat_ptp_s`` of samples are all equal (peak-to-peak 0)."""
        m, pos = self._ptp_len, self._ring_pos
        if pos >= m:
            recent = self._ring[:, pos - m:pos]
            # all equal to the newest (the ring holds sanitised samples: no NaN), as max == min
            return (recent == recent[:, -1:]).all(axis=1)
        a, b = self._ring[:, : pos], self._ring[:, self._ring_len - (m - pos):]
        hi = b.max(axis=1) if a.shape[1] == 0 else np.maximum(a.max(axis=1), b.max(axis=1))
        lo = b.min(axis=1) if a.shape[1] == 0 else np.minimum(a.min(axis=1), b.min(axis=1))
        return hi == lo

    def stale(self, dt_s: float, silent_s: float) -> EstimatorOutput:
        """No data for ``silent_s`` s: ramp K towards ``k_safe`` over ``dt_s``; status STALE."""
        self.counts["stale_ticks"] += 1
        self.k = self.mapping.toward_safe(self.k, dt_s)
        self.level = "STALE"
        self.reasons = [f"no sEMG data for {silent_s * 1e3:.0f} ms; K ramping to safe stiffness"]
        return EstimatorOutput(stamp_ns=max(self._now_ns, 0), p=self.p, k=self.k.copy(), level=self.level,
                               reasons=list(self.reasons), group_indices=self.group_indices.copy())
