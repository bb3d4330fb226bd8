"""sEMG envelope, co-contraction stiffness indicator, health checks and calibration (no rclpy).

Pipeline per channel ``i`` (all causal, state carried between chunks, so processing a signal in
chunks gives exactly the same numbers as processing it at once):

1. sanitise: non-finite samples are replaced by the channel's last finite sample, values are
   clipped to ``+-input_limit`` (a NaN never reaches a filter state);
2. ``x_i = BP(u_i)``: Butterworth band-pass ``band`` (default 20-450 Hz, order 4); when
   ``fs < 1 kHz`` or the upper edge is too close to Nyquist, a high-pass at ``band[0]`` only;
   optional IIR notch(es) at ``notch_hz`` (and harmonics), quality ``notch_q``;
3. full-wave rectification ``|x_i|``;
4. optional causal moving average over ``W = ma_ms*fs/1000`` samples:
   ``A_i[n] = (1/W) sum_{k=0}^{W-1} |x_i[n-k]|``;
5. low-pass Butterworth ``lp_hz`` (default 2 Hz, order 2): envelope ``e_i`` (stream units);
6. normalisation ``a_i = clip((e_i - rest_i) / (mvc_i - rest_i), 0, 1)`` with the calibrated rest
   and maximal co-contraction levels;
7. co-contraction per channel group ``g`` (antagonistic pairs, e.g. ``0-1,2-3``):
   ``method="mean"``: ``c_g = mean_{i in g} a_i`` (Osu-Gomi sum index, scaled to [0,1]);
   ``method="min"``: ``c_g = min_{i in g} a_i`` (rises only with genuine co-contraction);
8. indicator ``p = sum_g w_g c_g / sum_g w_g`` over the valid groups, in [0, 1];
9. ``K = mapping(p)`` (see :mod:`dmp_impedance.robot.stiffness_map`), clamped and rate-limited.

The filters use ``scipy.signal`` second-order sections. For speed the hot path calls scipy's
compiled ``_sosfilt`` kernel directly (state layout ``(n_channels, n_sections, 2)``), which is what
:func:`scipy.signal.sosfilt` calls after its argument checks; the public function is the fallback
and the tests check both agree exactly.
"""
from __future__ import annotations

import datetime as _dt
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.signal as sig
import yaml

from dmp_impedance.robot.stiffness_map import StiffnessMapping

try:  # compiled kernel of scipy.signal.sosfilt (in place, x: (n_signals, n), zi: (n_signals, n_sec, 2))
    from scipy.signal._sosfilt import _sosfilt as _sosfilt_kernel
except ImportError:  # pragma: no cover - other scipy layouts
    _sosfilt_kernel = None


def _sosfilt_inplace(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> None:
    """Filter ``x`` (n_channels, n) in place with state ``zi`` (n_channels, n_sections, 2), updated in place."""
    if _sosfilt_kernel is not None:
        _sosfilt_kernel(sos, x, zi)
        return
    y, zf = sig.sosfilt(sos, x, axis=1, zi=np.moveaxis(zi, 0, 1))  # pragma: no cover
    x[...] = y  # pragma: no cover
    zi[...] = np.moveaxis(zf, 1, 0)  # pragma: no cover


# =============================================================================== envelope
class EnvelopeFilter:
    """Stateful, causal multichannel sEMG envelope (steps 1-5 of the module doc).

    ``process(chunk)`` takes ``(n_samples, n_channels)`` raw samples (stream units, e.g. mV)
    and returns the envelope with the same shape. Output sample ``n`` depends only on input
    samples ``<= n``. ``reset()`` clears all state (next chunk starts a new stream).

    Parameters (units, defaults): ``fs`` Hz; ``band`` (low, high) Hz (20, 450); ``bp_order``
    Butterworth order of the band-pass prototype (4); ``notch_hz`` Hz (50; 0 = off) with
    ``notch_q`` (30) and ``notch_harmonics`` (1 = fundamental only; multiples below Nyquist);
    ``ma_ms`` moving-average window ms (50; 0 = off); ``lp_hz`` Hz (2) and ``lp_order`` (2) of
    the envelope low-pass; ``input_limit`` stream units (1e6; samples are clipped to +-limit).
    With the defaults the smoothing delay is about 114 ms (low-pass) + 25 ms (moving average).
    """

    def __init__(self, fs: float, n_channels: int, *, band: tuple[float, float] = (20.0, 450.0),
                 bp_order: int = 4, notch_hz: float = 50.0, notch_q: float = 30.0,
                 notch_harmonics: int = 1, ma_ms: float = 50.0, lp_hz: float = 2.0, lp_order: int = 2,
                 input_limit: float = 1.0e6) -> None:
        fs = float(fs)
        if not (math.isfinite(fs) and fs > 0):
            raise ValueError(f"EnvelopeFilter: fs must be > 0 Hz, got {fs}")
        if int(n_channels) < 1:
            raise ValueError(f"EnvelopeFilter: n_channels must be >= 1, got {n_channels}")
        nyq = fs / 2.0
        low, high = float(band[0]), float(band[1])
        if not (0 < low < nyq):
            raise ValueError(f"EnvelopeFilter: band low edge {low} Hz must be in (0, fs/2={nyq})")
        if not (0 < lp_hz < nyq):
            raise ValueError(f"EnvelopeFilter: lp_hz {lp_hz} must be in (0, fs/2={nyq})")
        if ma_ms < 0 or not math.isfinite(ma_ms):
            raise ValueError("EnvelopeFilter: ma_ms must be >= 0")
        if not (input_limit > 0):
            raise ValueError("EnvelopeFilter: input_limit must be > 0")
        self.fs = fs
        self.n_channels = int(n_channels)
        self.input_limit = float(input_limit)
        # band-pass, or high-pass when the upper edge does not fit (fs < 1 kHz, e.g. Myo 200 Hz)
        self.highpass_only = fs < 1000.0 or high >= 0.9 * nyq or high <= low
        if self.highpass_only:
            pre = sig.butter(int(bp_order), low, btype="highpass", fs=fs, output="sos")
            self.band = (low, None)
        else:
            pre = sig.butter(int(bp_order), [low, high], btype="bandpass", fs=fs, output="sos")
            self.band = (low, high)
        self.notches: list[float] = []
        if notch_hz and notch_hz > 0:
            for k in range(1, max(int(notch_harmonics), 1) + 1):
                f0 = k * float(notch_hz)
                if f0 >= 0.98 * nyq:
                    break
                b, a = sig.iirnotch(f0, float(notch_q), fs=fs)
                pre = np.vstack([pre, sig.tf2sos(b, a)])
                self.notches.append(f0)
        self.sos_pre = np.ascontiguousarray(pre, dtype=float)
        self.sos_lp = np.ascontiguousarray(sig.butter(int(lp_order), float(lp_hz), fs=fs, output="sos"),
                                           dtype=float)
        self.ma_len = int(round(ma_ms * fs / 1000.0)) if ma_ms > 0 else 0
        if self.ma_len == 1:
            self.ma_len = 0
        self.settings = {
            "band_low_hz": low, "band_high_hz": high, "bp_order": int(bp_order),
            "notch_hz": float(notch_hz or 0.0), "notch_q": float(notch_q),
            "notch_harmonics": int(notch_harmonics), "ma_ms": float(ma_ms), "lp_hz": float(lp_hz),
            "lp_order": int(lp_order),
        }
        self._zi_pre_unit = sig.sosfilt_zi(self.sos_pre)  # steady state for a unit DC input
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget all filter state; the next sample initialises the band-pass at steady state."""
        c = self.n_channels
        self._zi_pre = np.zeros((c, self.sos_pre.shape[0], 2))
        self._zi_lp = np.zeros((c, self.sos_lp.shape[0], 2))
        self._ma_hist = np.zeros((c, self.ma_len))
        self._ma_acc = np.zeros((c, 1))
        self._last_good = np.zeros(c)
        self._fresh = True
        self.samples = 0

    def state_finite(self) -> bool:
        """True when every internal state value is finite."""
        return bool(np.isfinite(self._zi_pre).all() and np.isfinite(self._zi_lp).all()
                    and np.isfinite(self._ma_acc).all())

    @property
    def delay_s(self) -> float:
        """Approximate group delay at DC of the smoothing stage (MA + low-pass), s."""
        w, gd = sig.group_delay(sig.sos2tf(self.sos_lp), w=[1e-3], fs=self.fs)
        return float(gd[0]) / self.fs + (self.ma_len - 1) / 2.0 / self.fs if self.ma_len else float(gd[0]) / self.fs

    # ------------------------------------------------------------------ processing
    def sanitize(self, chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Channel-major sanitised copy ``(n_channels, n)`` and non-finite counts per channel.

        Non-finite samples take the channel's last finite value (carried across chunks); all
        values are clipped to ``+-input_limit``.
        """
        x = np.asarray(chunk, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise ValueError(f"chunk must have shape (n_samples, {self.n_channels}), got {x.shape}")
        xt = np.array(x.T, dtype=float, order="C")
        bad = ~np.isfinite(xt)
        counts = bad.sum(axis=1)
        n = xt.shape[1]
        if counts.any():
            pos = np.where(bad, -1, np.arange(n)[None, :])
            np.maximum.accumulate(pos, axis=1, out=pos)
            prev = np.take_along_axis(xt, np.maximum(pos, 0), axis=1)
            fill = np.where(pos >= 0, prev, self._last_good[:, None])
            xt = np.where(bad, fill, xt)
        np.clip(xt, -self.input_limit, self.input_limit, out=xt)
        if n:
            self._last_good = xt[:, -1].copy()
        return xt, counts

    def process_sanitized(self, xt: np.ndarray) -> np.ndarray:
        """Envelope of a sanitised channel-major block ``(n_channels, n)``; filtered in place."""
        n = xt.shape[1]
        if n == 0:
            return xt
        if self._fresh:
            self._zi_pre = np.ascontiguousarray(self._zi_pre_unit[None, :, :] * xt[:, 0][:, None, None])
            self._fresh = False
        _sosfilt_inplace(self.sos_pre, xt, self._zi_pre)
        np.abs(xt, out=xt)
        if self.ma_len:
            w = self.ma_len
            cat = np.concatenate((self._ma_hist, xt), axis=1)
            d = (cat[:, w:] - cat[:, :n]) * (1.0 / w)
            d[:, 0] += self._ma_acc[:, 0]
            np.cumsum(d, axis=1, out=xt)
            self._ma_acc = xt[:, -1:].copy()
            self._ma_hist = np.ascontiguousarray(cat[:, -w:])
        _sosfilt_inplace(self.sos_lp, xt, self._zi_lp)
        self.samples += n
        return xt

    def process(self, chunk: np.ndarray) -> np.ndarray:
        """Envelope of ``chunk`` (n_samples, n_channels) -> (n_samples, n_channels), stream units."""
        xt, _ = self.sanitize(chunk)
        return self.process_sanitized(xt).T.copy()


def envelope(data: np.ndarray, fs: float, **kwargs: Any) -> np.ndarray:
    """Envelope of a whole recording ``(N, n_channels)`` with a fresh :class:`EnvelopeFilter`."""
    data = np.asarray(data, dtype=float)
    return EnvelopeFilter(fs, data.shape[1], **kwargs).process(data)


# =============================================================================== normalisation + pairs
def normalize(env: np.ndarray, rest: np.ndarray, mvc: np.ndarray) -> np.ndarray:
    """``clip((env - rest) / (mvc - rest), 0, 1)`` per channel (last axis); NaN -> 0."""
    span = np.maximum(np.asarray(mvc, float) - np.asarray(rest, float), 1e-12)
    a = (np.asarray(env, float) - rest) / span
    np.nan_to_num(a, copy=False, nan=0.0)
    return np.clip(a, 0.0, 1.0, out=a)


def parse_pairs(text: str | Sequence[Sequence[int]], n_channels: int) -> list[tuple[int, ...]]:
    """Channel groups from ``"0-1,2-3"`` (or a list of index lists).

    An empty spec gives consecutive pairs ``0-1, 2-3, ...`` (one group of all channels when the
    count is odd). Raises ``ValueError`` for indices out of range or repeated channels.
    """
    if isinstance(text, str):
        text = text.strip()
        if not text:
            if n_channels >= 2 and n_channels % 2 == 0:
                return [(i, i + 1) for i in range(0, n_channels, 2)]
            return [tuple(range(n_channels))]
        groups = []
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            try:
                groups.append(tuple(int(v) for v in part.split("-")))
            except ValueError:
                raise ValueError(f"bad channel group '{part}' in '{text}' (expected e.g. '0-1,2-3')") from None
    else:
        groups = [tuple(int(v) for v in g) for g in text]
    if not groups:
        raise ValueError("no channel groups given")
    seen: set[int] = set()
    for g in groups:
        if not g:
            raise ValueError("empty channel group")
        for i in g:
            if not 0 <= i < n_channels:
                raise ValueError(f"channel {i} in group {g} out of range 0..{n_channels - 1}")
            if i in seen:
                raise ValueError(f"channel {i} appears in more than one group")
            seen.add(i)
    return groups


def format_pairs(groups: Sequence[Sequence[int]]) -> str:
    """Inverse of :func:`parse_pairs`: ``[(0, 1), (2, 3)] -> "0-1,2-3"``."""
    return ",".join("-".join(str(i) for i in g) for g in groups)


class CoContraction:
    """Co-contraction index per channel group and the combined indicator ``p`` (steps 7-8).

    A group is usable when all its channels are valid (pairs) or at least half of them (larger
    groups, e.g. the Myo-style mean of all channels). ``p`` is the weighted mean of the usable
    groups' indices; ``None`` when no group is usable.
    """

    METHODS = ("mean", "min")

    def __init__(self, groups: Sequence[Sequence[int]], n_channels: int, weights: Sequence[float] | None = None,
                 method: str = "mean") -> None:
        self.groups = [tuple(int(i) for i in g) for g in groups]
        if method not in self.METHODS:
            raise ValueError(f"co-contraction method must be one of {self.METHODS}, got '{method}'")
        self.method = method
        w = np.ones(len(self.groups)) if not weights else np.asarray(weights, dtype=float)
        if w.shape != (len(self.groups),) or np.any(~np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
            raise ValueError(f"need {len(self.groups)} finite non-negative weights with a positive sum")
        self.weights = w
        self.n_channels = int(n_channels)
        self._member = np.zeros((len(self.groups), self.n_channels), dtype=bool)
        for j, g in enumerate(self.groups):
            self._member[j, list(g)] = True
        self._size = self._member.sum(axis=1)
        self._need = np.where(self._size <= 2, self._size, np.ceil(self._size / 2.0)).astype(int)
        self._cache: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray, float]] = {}

    def _for_mask(self, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        """(averaging matrix, member mask, group weights, weight sum) for a validity mask (cached)."""
        key = valid.tobytes()
        hit = self._cache.get(key)
        if hit is None:
            use = self._member & valid[None, :]
            use = np.where(use.any(axis=1, keepdims=True), use, self._member)
            avg = use / use.sum(axis=1, keepdims=True)
            w = self.weights * ((self._member & valid[None, :]).sum(axis=1) >= self._need)
            hit = (np.ascontiguousarray(avg.T), use, w, float(w.sum()))
            if len(self._cache) < 4096:
                self._cache[key] = hit
        return hit

    def group_valid(self, channel_valid: np.ndarray) -> np.ndarray:
        """Usable groups for a boolean per-channel validity vector."""
        return self._for_mask(np.asarray(channel_valid, bool))[2] > 0

    def indices(self, act: np.ndarray, channel_valid: np.ndarray | None = None) -> np.ndarray:
        """Per-group index ``(..., n_groups)`` of normalised activations ``act`` (..., n_channels).

        Invalid channels are ignored inside larger groups (pairs need both channels).
        """
        act = np.asarray(act, dtype=float)
        valid = np.ones(self.n_channels, bool) if channel_valid is None else np.asarray(channel_valid, bool)
        avg_t, use, _, _ = self._for_mask(valid)
        if self.method == "mean":
            return act @ avg_t
        return np.where(use, act[..., None, :], np.inf).min(axis=-1)

    def indicator(self, act: np.ndarray, channel_valid: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
        """``(p, group_indices)``; ``p`` has shape ``act.shape[:-1]`` in [0, 1] or is None (no usable group)."""
        valid = np.ones(self.n_channels, bool) if channel_valid is None else np.asarray(channel_valid, bool)
        idx = self.indices(act, valid)
        _, _, w, wsum = self._for_mask(valid)
        if wsum <= 0:
            return None, idx
        p = (idx @ w) / wsum
        return np.clip(np.where(np.isfinite(p), p, 0.0), 0.0, 1.0), idx


# =============================================================================== calibration
CALIBRATION_VERSION = 1


@dataclass
class Calibration:
    """Per-channel rest and maximal co-contraction envelope levels (stream units).

    ``rest_std`` is the median 200 ms standard deviation of the raw signal at rest (sets the
    flat-line threshold). ``filter`` records the envelope settings used, which must match the
    estimator's for the levels to be meaningful.
    """

    channel_names: list[str]
    rest: np.ndarray
    mvc: np.ndarray
    rest_std: np.ndarray
    sample_rate_hz: float
    filter: dict[str, Any] = field(default_factory=dict)
    segments: dict[str, Any] = field(default_factory=dict)
    source: str = ""
    created: str = ""

    def __post_init__(self) -> None:
        n = len(self.channel_names)
        for name in ("rest", "mvc", "rest_std"):
            arr = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                raise ValueError(f"calibration: '{name}' needs {n} finite values")
            setattr(self, name, arr)
        if np.any(self.mvc <= self.rest):
            bad = [self.channel_names[i] for i in np.flatnonzero(self.mvc <= self.rest)]
            raise ValueError(f"calibration: maximal level not above rest level for channel(s) {bad}")

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": CALIBRATION_VERSION,
            "kind": "dmp_impedance/emg_calibration",
            "created": self.created,
            "source": self.source,
            "sample_rate_hz": float(self.sample_rate_hz),
            "channel_names": list(self.channel_names),
            "units": "stream units (envelope of |band-passed signal|)",
            "rest": [float(v) for v in self.rest],
            "mvc": [float(v) for v in self.mvc],
            "rest_std": [float(v) for v in self.rest_std],
            "filter": dict(self.filter),
            "segments": self.segments,
        }

    def save(self, path: str | Path) -> None:
        with open(path, "w", encoding="utf-8") as fh:
            fh.write("# sEMG calibration for dmp_impedance stiffness_estimator "
                     "(dmp-impedance calibrate)\n")
            yaml.safe_dump(self.to_dict(), fh, sort_keys=False)

    @classmethod
    def load(cls, path: str | Path) -> "Calibration":
        with open(path, encoding="utf-8") as fh:
            try:
                d = yaml.safe_load(fh)
            except yaml.YAMLError as exc:
                raise ValueError(f"calibration {path}: not valid YAML ({exc})") from None
        if not isinstance(d, Mapping) or d.get("version") != CALIBRATION_VERSION:
            raise ValueError(f"calibration {path}: not a version {CALIBRATION_VERSION} calibration file")
        try:
            return cls(channel_names=[str(n) for n in d["channel_names"]], rest=d["rest"], mvc=d["mvc"],
                       rest_std=d.get("rest_std", [0.0] * len(d["channel_names"])),
                       sample_rate_hz=float(d["sample_rate_hz"]), filter=dict(d.get("filter") or {}),
                       segments=d.get("segments") or {}, source=str(d.get("source", "")),
                       created=str(d.get("created", "")))
        except KeyError as exc:
            raise ValueError(f"calibration {path}: missing key {exc}") from None
        except ValueError as exc:
            raise ValueError(f"calibration {path}: {exc}") from None


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index runs where ``mask`` is True."""
    m = np.concatenate(([False], np.asarray(mask, bool), [False]))
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def detect_segments(env: np.ndarray, fs: float, min_len_s: float = 1.0) -> tuple[tuple[float, float], list[tuple[float, float]]]:
    """Find the rest segment and the maximal co-contraction segments in an envelope (N, n_ch).

    The channel-mean envelope is scaled between its 5th and 99th percentiles; samples above
    0.5 form candidate high segments, below 0.15 candidate rest. Runs shorter than
    ``min_len_s`` are ignored; the rest segment is the longest low run. Times in s from the
    first sample. Raises ``ValueError`` when either kind is missing.
    """
    m = np.asarray(env, float).mean(axis=1)
    lo, hi = np.percentile(m, 5), np.percentile(m, 99)
    if not hi > lo:
        raise ValueError("cannot detect segments: the envelope is constant")
    s = (m - lo) / (hi - lo)
    min_len = int(min_len_s * fs)
    high = [(a, b) for a, b in _runs(s > 0.5) if b - a >= min_len]
    low = [(a, b) for a, b in _runs(s < 0.15) if b - a >= min_len]
    if not high:
        raise ValueError("no maximal co-contraction segment (>= %.1f s above half level) found" % min_len_s)
    if not low:
        raise ValueError("no rest segment (>= %.1f s at low level) found" % min_len_s)
    a, b = max(low, key=lambda r: r[1] - r[0])
    return (a / fs, b / fs), [(x / fs, y / fs) for x, y in high]


def calibrate_levels(data: np.ndarray, fs: float, channel_names: Sequence[str] | None = None, *,
                     rest: tuple[float, float] | None = None,
                     mvc: Sequence[tuple[float, float]] | None = None,
                     filter_kwargs: Mapping[str, Any] | None = None, skip_s: float = 0.5,
                     window_s: float = 0.5, source: str = "") -> Calibration:
    """Rest and maximal co-contraction levels from a raw recording (pure function on arrays).

    ``data`` (N, n_ch) raw samples at ``fs`` Hz. Segments are (start, end) in s from the first
    sample; missing ones are detected with :func:`detect_segments`. The envelope is computed
    with the estimator's :class:`EnvelopeFilter` settings ``filter_kwargs``. For each segment
    the first ``skip_s`` (filter settling) are ignored.

    * ``rest_i`` = mean envelope over the rest segment;
    * ``mvc_i`` = maximum over the maximal segments of the ``window_s`` running mean envelope;
    * ``rest_std_i`` = median over 200 ms windows of the raw signal's standard deviation at rest.
    """
    data = np.asarray(data, dtype=float)
    if data.ndim != 2 or data.shape[0] < 2:
        raise ValueError(f"recording must be (samples, channels), got shape {data.shape}")
    n, c = data.shape
    names = list(channel_names) if channel_names else [f"ch{i}" for i in range(c)]
    if len(names) != c:
        raise ValueError(f"{len(names)} channel names for {c} channels")
    fkw = dict(filter_kwargs or {})
    env = envelope(data, fs, **fkw)
    detected = rest is None or not mvc
    if detected:
        d_rest, d_mvc = detect_segments(env, fs)
        rest = rest if rest is not None else d_rest
        mvc = list(mvc) if mvc else d_mvc
    dur = n / fs

    def idx(seg: tuple[float, float], what: str) -> tuple[int, int]:
        t0, t1 = float(seg[0]), float(seg[1])
        if not (0 <= t0 < t1 <= dur + 1e-9):
            raise ValueError(f"{what} segment {t0:g}-{t1:g} s outside the recording (0-{dur:.3f} s)")
        a = int(round((t0 + min(skip_s, 0.5 * (t1 - t0))) * fs))
        b = int(round(t1 * fs))
        if b - a < 2:
            raise ValueError(f"{what} segment {t0:g}-{t1:g} s too short")
        return a, b

    ra, rb = idx(rest, "rest")
    rest_lvl = env[ra:rb].mean(axis=0)
    win = max(int(round(200e-3 * fs)), 2)
    raw_rest = data[ra:rb]
    k = raw_rest.shape[0] // win
    if k >= 1:
        rest_std = np.median(raw_rest[: k * win].reshape(k, win, c).std(axis=1), axis=0)
    else:
        rest_std = raw_rest.std(axis=0)
    w = max(int(round(window_s * fs)), 1)
    peaks = []
    for seg in mvc:
        a, b = idx(seg, "maximal")
        e = env[a:b]
        if e.shape[0] >= w:
            cs = np.cumsum(np.vstack([np.zeros((1, c)), e]), axis=0)
            run = (cs[w:] - cs[:-w]) / w
        else:
            run = e.mean(axis=0, keepdims=True)
        peaks.append(run.max(axis=0))
    mvc_lvl = np.max(np.vstack(peaks), axis=0)
    return Calibration(
        channel_names=names, rest=rest_lvl, mvc=mvc_lvl, rest_std=rest_std, sample_rate_hz=fs,
        filter=EnvelopeFilter(fs, c, **fkw).settings,
        segments={"rest": [float(rest[0]), float(rest[1])],
                  "mvc": [[float(a), float(b)] for a, b in mvc], "detected": bool(detected)},
        source=source, created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
    )


# =============================================================================== estimator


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

        Raises ``ValueError`` for a wrong shape (the caller rejects the message).
        """
        data = np.asarray(data, dtype=float)
        if data.ndim != 2 or data.shape[1] != self.n_channels or data.shape[0] < 1:
            self.counts["bad_layout"] += 1
            raise ValueError(f"chunk shape {data.shape}, expected (n>=1, {self.n_channels})")
        h = self.health
        n = data.shape[0]
        stamp_ns = int(stamp_ns)
        # ---- sequence: duplicates, out of order, gaps, restarts
        if self._last_first_ns is not None:
            if stamp_ns <= self._last_first_ns:
                if self._last_first_ns - stamp_ns > h.backjump_reset_s * 1e9:
                    self.counts["restarts"] += 1
                    self._reset_stream(stamp_ns)
                    self._event("stream restarted (stamps jumped back): filters reset", stamp_ns + int(h.event_hold_s * 1e9))
                else:
                    key = "duplicates" if stamp_ns == self._last_first_ns else "out_of_order"
                    self.counts[key] += 1
                    self._event(f"{key.replace('_', '-')} chunk(s) dropped",
                                self._last_first_ns + int(h.event_hold_s * 1e9))
                    return None
            else:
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
        if self._warm_from_start:
            self._warm_until = stamp_ns + int(h.warmup_s * 1e9)
            self._warm_from_start = False
        self._last_first_ns = stamp_ns
        self._next_ns = stamp_ns + int(round(n * self._period_ns))
        end_ns = stamp_ns + int(round((n - 1) * self._period_ns))
        self._now_ns = end_ns
        self.counts["chunks"] += 1
        self.counts["samples"] += n
        # ---- stamp rate vs configured rate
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
        # ---- sanitise, non-finite, clipping
        xt, bad = self.filter.sanitize(data)
        hold = int(h.invalid_hold_s * 1e9)
        if bad.any():
            self.counts["nonfinite_samples"] += int(bad.sum())
            frac_bad = bad / n
            over = frac_bad > h.nonfinite_fraction
            self._nonfinite_until[over] = end_ns + hold
            self._event("non-finite samples sanitised", end_ns + int(h.event_hold_s * 1e9))
        if h.full_scale > 0:
            clipped = (np.abs(xt) >= 0.999 * h.full_scale).sum(axis=1) / n > h.clip_fraction
            if clipped.any():
                self.counts["saturated_chunks"] += 1
                self._saturated_until[clipped] = end_ns + int(h.event_hold_s * 1e9)
        # ---- flat line (electrode off): rolling std and peak-to-peak on the sanitised raw signal
        self._push_ring(xt)
        if self._ring_fill >= self._ptp_len:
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
                self._flat_until[flat] = end_ns + hold
        # ---- envelope, state guard
        env_t = self.filter.process_sanitized(xt)
        if not self.filter.state_finite():
            self.counts["state_resets"] += 1
            self._reset_stream(end_ns)
            env_t = np.zeros_like(env_t)
            self._event("non-finite filter state: reset", end_ns + int(h.event_hold_s * 1e9))
        env = env_t.T
        act = (env_t[:, -1] - self.rest) * self._inv_span
        act[~(act >= 0.0)] = 0.0  # also NaN
        np.minimum(act, 1.0, out=act)
        act = act[None, :]
        nonfinite = self._nonfinite_until >= end_ns
        flat_now = self._flat_until >= end_ns
        valid = ~(nonfinite | flat_now)
        p_all, gidx = self.cocon.indicator(act, valid)
        self.group_indices = gidx[-1]
        dt = n / self.fs
        reasons: list[str] = []
        level = "OK"
        if p_all is None:
            level = "FAULT"
            reasons.append("no usable channel group")
            self.k = self.mapping.toward_safe(self.k, dt)
        else:
            self.p = float(p_all[-1])
            if end_ns < self._warm_until:
                level = "WARMUP"
                reasons.append("filters settling after (re)start; K held")
            else:
                self.k = self.mapping.rate_limit(self.k, self.mapping.stiffness_scalar(self.p), dt)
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
        if level == "OK" and reasons:
            level = "DEGRADED"
        self.level, self.reasons = level, reasons
        return EstimatorOutput(stamp_ns=end_ns, p=self.p, k=self.k.copy(), level=level, reasons=reasons,
                               group_indices=self.group_indices.copy(), envelope=env, channel_valid=valid)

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
            return recent.max(axis=1) == recent.min(axis=1)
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
