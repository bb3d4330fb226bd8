"""Calibration of the rest and maximal co-contraction levels from a recording (versioned YAML)."""
from __future__ import annotations

import datetime as _dt
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import yaml

from dmp_impedance.emg.filters import EnvelopeFilter, envelope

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


#: a true rest (relaxed arm, the noise floor) lasts 3-5 s (shared/reference/emg.md, 1.2: "p_rest is
#: the mean envelope over 3-5 s of relaxed rest (noise floor)")
REST_MIN_S = 3.0
#: a rest level above this fraction of the maximal level is not a noise floor but a relaxed, still
#: active arm (a heuristic, chosen here: the built-in generator's rest is 1 % of its maximum, the
#: tutor's relaxed cutting level about 30 %)
REST_MAX_FRACTION = 0.10


def rest_warnings(calib: "Calibration") -> list[str]:
    """Why the rest segment of ``calib`` may not be a true rest (empty when it looks like one):
    shorter than :data:`REST_MIN_S`, or a level above :data:`REST_MAX_FRACTION` of the maximal
    level on some channel (e.g. a demonstration recorded without a relaxed segment)."""
    out = []
    a, b = calib.segments.get("rest", [0.0, 0.0])
    if b - a < REST_MIN_S:
        out.append(f"the rest segment {a:.2f}-{b:.2f} s is shorter than {REST_MIN_S:.0f} s")
    frac = calib.rest / calib.mvc
    for i in np.flatnonzero(frac > REST_MAX_FRACTION):
        out.append(f"{calib.channel_names[i]}: the rest level is {100 * frac[i]:.0f} % of the maximal level "
                   f"(a true rest is the noise floor, a few %)")
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Half-open index runs where ``mask`` is True."""
    m = np.concatenate(([False], np.asarray(mask, bool), [False]))
    d = np.diff(m.astype(np.int8))
    return list(zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist()))


def detect_segments(env: np.ndarray, fs: float,
                    min_len_s: float = 1.0) -> tuple[tuple[float, float], list[tuple[float, float]]]:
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
    assert rest is not None and mvc is not None  # given, or detected just above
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
