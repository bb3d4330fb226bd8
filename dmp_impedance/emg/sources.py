"""Raw sEMG sources (no rclpy): synthetic physiological sEMG, recorded files, real-time pacing.

Synthetic model, per channel ``i`` and sample time ``t`` (stream units, default mV):

* carrier ``c_i``: unit-variance white Gaussian noise shaped by the Shwedyk sEMG spectrum
  ``S(f) ~ f_h^4 f^2 / ((f^2 + f_l^2)(f^2 + f_h^2)^2)`` (f_l = 40 Hz, f_h = 100 Hz: peak
  about 50 Hz, median about 75 Hz), realised as ``H(s) = w_h^2 s / ((s + w_l)(s + w_h)^2)``
  through the bilinear transform;
* activation ``a_i(t) = clip(gain_i * level_i(t), 0, 1)`` from a piecewise-linear profile
  (co-contraction level over time; shared by all channels or one column per channel);
* ``u_i = (rest_amp + (max_amp - rest_amp) * a_i) * c_i + offset
  + baseline_amp * sin(2 pi baseline_hz t + phi_i) + line_amp * sum_h sin(2 pi h line_hz t + psi_h) / h
  + floor_std * n_i + artefacts``, then clipped to ``+-clip_level`` when ``clip_level > 0``.

Artefacts are random (Poisson, ``artefact_rate_hz``) exponentially decaying steps
(``artefact_amp``, time constant 20 ms) on one random channel. The generator is stateful and
seedable; the same seed gives the same stream.
"""
from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import numpy.typing as npt

from dmp_impedance.emg.filters import signal

DEFAULT_CHANNELS_4 = ("biceps", "triceps", "forearm_flexor", "forearm_extensor")


def default_channel_names(n: int) -> list[str]:
    """Two antagonistic pairs for 4 channels (upper arm, forearm); ``ch0..`` otherwise."""
    return list(DEFAULT_CHANNELS_4) if n == 4 else [f"ch{i}" for i in range(n)]


def shwedyk_sos(fs: float, f_l: float = 40.0, f_h: float = 100.0) -> np.ndarray:
    """SOS filter with the Shwedyk sEMG spectrum and unit output variance for unit white input."""
    sig = signal()  # scipy.signal, on first use (dmp_impedance.emg.filters.signal)
    wl, wh = 2 * math.pi * f_l, 2 * math.pi * f_h
    z, p, k = sig.bilinear_zpk([0.0], [-wl, -wh, -wh], wh ** 2, fs)
    sos = sig.zpk2sos(z, p, k)
    n = int(max(fs, 200))
    imp = np.zeros(n)
    imp[0] = 1.0
    h = sig.sosfilt(sos, imp)
    sos[0, :3] /= math.sqrt(float(np.sum(h * h)))
    return sos


class ActivationProfile:
    """Piecewise-linear activation level over time, shared or per channel, optionally looped.

    ``times`` (k,) s strictly increasing from >= 0; ``levels`` (k,) or (k, n_channels) in
    [0, 1] (clipped). With ``loop`` the profile repeats with period ``times[-1]``.
    """

    def __init__(self, times: npt.ArrayLike, levels: npt.ArrayLike, loop: bool = True) -> None:
        t = np.asarray(times, dtype=float)
        lv = np.asarray(levels, dtype=float)
        if t.ndim != 1 or t.size < 1:
            raise ValueError("activation profile: need at least one time")
        if lv.shape[0] != t.size:
            raise ValueError(f"activation profile: {t.size} times but {lv.shape[0]} levels")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(lv))):
            raise ValueError("activation profile: times and levels must be finite")
        if t[0] < 0 or np.any(np.diff(t) <= 0):
            raise ValueError("activation profile: times must start >= 0 and increase strictly")
        self.times = t
        self.levels = np.clip(lv if lv.ndim == 2 else lv[:, None], 0.0, 1.0)
        self.loop = bool(loop) and t[-1] > 0

    @classmethod
    def from_csv(cls, path: str | Path, loop: bool = True) -> "ActivationProfile":
        """CSV with a header; first column time (s), then one level column (shared) or one per channel."""
        try:
            arr = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as exc:
            raise ValueError(f"activation profile {path}: {exc}") from None
        if arr.shape[1] < 2:
            raise ValueError(f"activation profile {path}: need a time column and at least one level column")
        lv = arr[:, 1] if arr.shape[1] == 2 else arr[:, 1:]
        return cls(arr[:, 0], lv, loop)

    def __call__(self, t: np.ndarray, n_channels: int) -> np.ndarray:
        """Levels ``(len(t), n_channels)`` at times ``t`` (s)."""
        t = np.asarray(t, dtype=float)
        if self.loop:
            t = np.mod(t, self.times[-1])
        cols = self.levels.shape[1]
        if cols not in (1, n_channels):
            raise ValueError(f"activation profile has {cols} level columns for {n_channels} channels")
        out = np.empty((t.size, cols))
        for j in range(cols):
            out[:, j] = np.interp(t, self.times, self.levels[:, j])
        return np.broadcast_to(out, (t.size, n_channels)) if cols == 1 else out


@dataclass
class SyntheticConfig:
    """Parameters of :class:`SyntheticEmg` (amplitudes in stream units, RMS; frequencies Hz)."""

    rest_amp: float = 0.01
    max_amp: float = 1.0
    channel_gains: Sequence[float] = ()
    line_hz: float = 50.0
    line_amp: float = 0.0
    line_harmonics: int = 1
    baseline_amp: float = 0.0
    baseline_hz: float = 1.0
    floor_std: float = 0.002
    offset: float = 0.0
    artefact_rate_hz: float = 0.0
    artefact_amp: float = 2.0
    clip_level: float = 0.0


class SyntheticEmg:
    """Stateful synthetic sEMG generator (see module doc); ``generate(n)`` -> ``(n, n_channels)``."""

    ARTEFACT_TAU_S = 0.02

    def __init__(self, fs: float, n_channels: int, profile: ActivationProfile | None = None,
                 config: SyntheticConfig | None = None, seed: int = 0) -> None:
        if not fs > 0 or n_channels < 1:
            raise ValueError("SyntheticEmg: need fs > 0 and n_channels >= 1")
        self.fs = float(fs)
        self.n_channels = int(n_channels)
        self.cfg = config or SyntheticConfig()
        self.profile = profile or ActivationProfile([0.0, 1.0], [0.5, 0.5])
        g = np.asarray(self.cfg.channel_gains, float) if len(self.cfg.channel_gains) else np.ones(n_channels)
        if g.shape != (n_channels,):
            raise ValueError(f"SyntheticEmg: {g.size} channel gains for {n_channels} channels")
        self.gains = g
        self.rng = np.random.default_rng(seed)
        self.sos = shwedyk_sos(self.fs)
        self._sosfilt = signal().sosfilt
        self.zi = np.zeros((self.sos.shape[0], 2, n_channels))
        self.phase_base = self.rng.uniform(0, 2 * np.pi, n_channels)
        self.phase_line = self.rng.uniform(0, 2 * np.pi, max(int(self.cfg.line_harmonics), 1))
        self.sample = 0
        self._artefacts: list[tuple[int, int, float]] = []  # (start sample, channel, amplitude)
        # settle the shaping filter so the first samples already have the target spectrum
        warm = self.rng.standard_normal((int(0.2 * self.fs), n_channels))
        _, self.zi = self._sosfilt(self.sos, warm, axis=0, zi=self.zi)
        self.last_activation = np.zeros((0, n_channels))

    def generate(self, n: int) -> np.ndarray:
        """The next ``n`` samples; the activation used is kept in ``last_activation``."""
        c = self.cfg
        idx = self.sample + np.arange(n)
        t = idx / self.fs
        act = np.clip(self.profile(t, self.n_channels) * self.gains, 0.0, 1.0)
        self.last_activation = act
        carrier, self.zi = self._sosfilt(self.sos, self.rng.standard_normal((n, self.n_channels)), axis=0, zi=self.zi)
        x = (c.rest_amp + (c.max_amp - c.rest_amp) * act) * carrier
        if c.floor_std > 0:
            x += c.floor_std * self.rng.standard_normal((n, self.n_channels))
        if c.offset:
            x += c.offset
        if c.baseline_amp > 0:
            x += c.baseline_amp * np.sin(2 * np.pi * c.baseline_hz * t[:, None] + self.phase_base[None, :])
        if c.line_amp > 0:
            for h in range(1, max(int(c.line_harmonics), 1) + 1):
                if h * c.line_hz < self.fs / 2:
                    x += (c.line_amp / h) * np.sin(2 * np.pi * h * c.line_hz * t + self.phase_line[h - 1])[:, None]
        if c.artefact_rate_hz > 0:
            k = self.rng.poisson(c.artefact_rate_hz * n / self.fs)
            for _ in range(k):
                self._artefacts.append((int(self.sample + self.rng.integers(0, n)),
                                        int(self.rng.integers(0, self.n_channels)),
                                        float(c.artefact_amp * self.rng.choice((-1.0, 1.0)))))
            tau = self.ARTEFACT_TAU_S * self.fs
            keep = []
            for start, ch, amp in self._artefacts:
                rel = idx - start
                m = rel >= 0
                x[m, ch] += amp * np.exp(-rel[m] / tau)
                if idx[-1] - start < 8 * tau:
                    keep.append((start, ch, amp))
            self._artefacts = keep
        if c.clip_level > 0:
            np.clip(x, -c.clip_level, c.clip_level, out=x)
        self.sample += n
        return x


# =============================================================================== files
@dataclass
class Recording:
    """A raw sEMG recording: ``data`` (N, n_channels) stream units at ``fs`` Hz."""

    data: np.ndarray
    fs: float
    channel_names: list[str]
    units: str = "mV"


def load_recording(path: str | Path, fs: float | None = None,
                   channel_names: Sequence[str] | None = None) -> Recording:
    """Read a CSV, NPY or NPZ recording.

    * CSV: a header row of channel names; an optional first column ``t``/``time``/``time_s``
      (s) gives the rate (``1/median(diff(t))``), otherwise ``fs`` is required;
    * NPY: a (N, n_channels) array; ``fs`` required, names default to ``ch0..``;
    * NPZ: arrays ``data`` and ``sample_rate_hz`` (or ``fs``), optional ``channel_names``.

    ``fs`` / ``channel_names`` given here are used only when the file has none.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    units = "mV"
    if suffix == ".csv":
        with open(p, newline="", encoding="utf-8") as fh:
            header = next(csv.reader(fh), None)
        if not header:
            raise ValueError(f"{p}: empty CSV")
        header = [h.strip() for h in header]
        try:
            arr = np.loadtxt(p, delimiter=",", skiprows=1, ndmin=2)
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from None
        if arr.shape[1] != len(header):
            raise ValueError(f"{p}: {len(header)} header names but {arr.shape[1]} columns")
        if header[0].lower() in ("t", "time", "time_s", "timestamp"):
            t = arr[:, 0]
            if t.size < 2 or np.any(np.diff(t) <= 0):
                raise ValueError(f"{p}: time column must increase strictly")
            fs = float(1.0 / np.median(np.diff(t)))  # the file's rate wins
            arr, header = arr[:, 1:], header[1:]
        names = header
        data = arr
    elif suffix == ".npy":
        data = np.load(p, allow_pickle=False)
        names = list(channel_names) if channel_names else []
    elif suffix == ".npz":
        with np.load(p, allow_pickle=False) as z:
            if "data" not in z:
                raise ValueError(f"{p}: NPZ needs an array 'data'")
            data = z["data"]
            for key in ("fs", "sample_rate_hz"):  # the file's rate wins
                if key in z:
                    fs = float(z[key])
            names = [str(v) for v in z["channel_names"]] if "channel_names" in z else list(channel_names or [])
            if "units" in z:
                units = str(z["units"])
    else:
        raise ValueError(f"{p}: unsupported recording type '{suffix}' (use .csv, .npy or .npz)")
    data = np.asarray(data, dtype=float)
    if data.ndim == 1:
        data = data[:, None]
    if data.ndim != 2 or data.shape[0] < 1:
        raise ValueError(f"{p}: recording must be (samples, channels), got {data.shape}")
    if not fs or not (math.isfinite(fs) and fs > 0):
        raise ValueError(f"{p}: sample rate unknown (give it, or use a CSV time column / NPZ sample_rate_hz)")
    if not names:
        names = [f"ch{i}" for i in range(data.shape[1])]
    if len(names) != data.shape[1]:
        raise ValueError(f"{p}: {len(names)} channel names for {data.shape[1]} channels")
    return Recording(data=data, fs=float(fs), channel_names=list(names), units=units)


def save_recording(path: str | Path, data: np.ndarray, fs: float, channel_names: Sequence[str],
                   units: str = "mV") -> None:
    """Write a recording as NPZ (``data``, ``sample_rate_hz``, ``channel_names``, ``units``), NPY or CSV."""
    p = Path(path)
    data = np.asarray(data, dtype=float)
    if p.suffix.lower() == ".npz":
        np.savez(p, data=data, sample_rate_hz=float(fs), channel_names=np.array(list(channel_names)),
                 units=units)
    elif p.suffix.lower() == ".npy":
        np.save(p, data)
    elif p.suffix.lower() == ".csv":
        t = np.arange(data.shape[0]) / fs
        np.savetxt(p, np.column_stack([t, data]), delimiter=",", header=",".join(["t", *channel_names]),
                   comments="", fmt="%.17g")
    else:
        raise ValueError(f"{p}: unsupported recording type (use .npz, .npy or .csv)")


class FileSource:
    """Replays a :class:`Recording` chunk by chunk (looping when ``loop``)."""

    def __init__(self, recording: Recording, loop: bool = True) -> None:
        self.rec = recording
        self.loop = loop
        self.pos = 0
        self.fs = recording.fs
        self.n_channels = recording.data.shape[1]

    @property
    def exhausted(self) -> bool:
        return not self.loop and self.pos >= self.rec.data.shape[0]

    def generate(self, n: int) -> np.ndarray:
        """Next ``n`` samples (fewer at the end of a non-looping file, possibly 0)."""
        N = self.rec.data.shape[0]
        if not self.loop:
            out = self.rec.data[self.pos:self.pos + n]
            self.pos += out.shape[0]
            return out.copy()
        idx = (self.pos + np.arange(n)) % N
        self.pos = (self.pos + n) % N
        return self.rec.data[idx]


# =============================================================================== pacing
class Pacer:
    """Drift-free real-time schedule of fixed-size chunks.

    Chunk ``k`` holds samples ``[k*chunk, (k+1)*chunk)``; its first sample is stamped
    ``t0 + k*chunk/fs`` (integer ns, computed from ``k``, so stamps never accumulate rounding)
    and it is due once the wall clock passed the end of its acquisition,
    ``t0 + (k+1)*chunk/fs``. :meth:`due` returns the chunk indices to send now; calling it at any
    (jittery) times keeps the samples sent within one chunk of wall-clock time. When more than
    ``max_burst`` chunks are late (the process was stalled), the oldest are skipped and counted in
    ``skipped`` (receivers see a stamp gap and reset, which is better than a burst of stale data).
    """

    def __init__(self, fs: float, chunk: int, t0_ns: int, max_burst: int = 50) -> None:
        self.fs = float(fs)
        self.chunk = int(chunk)
        self.t0_ns = int(t0_ns)
        self.max_burst = int(max_burst)
        self.next_index = 0
        self.skipped = 0

    def stamp_ns(self, k: int) -> int:
        """Time of the first sample of chunk ``k``, ns."""
        return self.t0_ns + int(round(k * self.chunk * 1e9 / self.fs))

    def due(self, now_ns: int) -> range:
        total = int(math.floor((int(now_ns) - self.t0_ns) * self.fs / (self.chunk * 1e9)))
        if total - self.next_index > self.max_burst:
            self.skipped += total - self.max_burst - self.next_index
            self.next_index = total - self.max_burst
        start = self.next_index
        self.next_index = max(total, start)
        return range(start, self.next_index)
