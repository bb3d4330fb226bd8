"""sEMG envelope filters (pipeline steps 1-5 of :mod:`dmp_impedance.emg`): sanitise, band-pass
(+ notches), rectify, moving average, low-pass; causal, with state carried between chunks.

The filters use ``scipy.signal`` second-order sections. For speed the hot path calls scipy's
compiled ``_sosfilt`` kernel directly (state layout ``(n_channels, n_sections, 2)``), which is what
:func:`scipy.signal.sosfilt` calls after its argument checks; the public function is the fallback
and the tests check both agree exactly.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from types import ModuleType

#: compiled kernel of scipy.signal.sosfilt (in place, x: (n_signals, n), zi: (n_signals, n_sec, 2));
#: looked up with scipy.signal by the first filter designed (:func:`signal`), None where it is missing
_sosfilt_kernel: Any = None


def signal() -> ModuleType:
    """``scipy.signal``, imported on first use, and its compiled ``_sosfilt`` kernel.

    Importing scipy.signal costs ~0.75 s of CPU (it imports scipy.stats, scipy.interpolate, ...):
    a node process that exits on ``--help`` or a bad parameter before it designs a filter does
    without it. Only the filter design (at construction, not per chunk) calls this.
    """
    global _sosfilt_kernel
    import scipy.signal  # noqa: PLC0415 - see the docstring

    if _sosfilt_kernel is None:
        try:
            from scipy.signal._sosfilt import _sosfilt  # noqa: PLC0415
        except ImportError:  # pragma: no cover - other scipy layouts
            _sosfilt = False
        _sosfilt_kernel = _sosfilt
    return scipy.signal


def _sosfilt_inplace(sos: np.ndarray, x: np.ndarray, zi: np.ndarray) -> None:
    """Filter ``x`` (n_channels, n) in place with state ``zi`` (n_channels, n_sections, 2), updated in place."""
    if _sosfilt_kernel:
        _sosfilt_kernel(sos, x, zi)
        return
    y, zf = signal().sosfilt(sos, x, axis=1, zi=np.moveaxis(zi, 0, 1))  # pragma: no cover
    x[...] = y  # pragma: no cover
    zi[...] = np.moveaxis(zf, 1, 0)  # pragma: no cover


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
        sig = signal()
        self.highpass_only = fs < 1000.0 or high >= 0.9 * nyq or high <= low
        self.band: tuple[float, float | None]  # (low, None): high-pass only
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
        sig = signal()
        w, gd = sig.group_delay(sig.sos2tf(self.sos_lp), w=[1e-3], fs=self.fs)
        return float(gd[0]) / self.fs + (self.ma_len - 1) / 2.0 / self.fs if self.ma_len else float(gd[0]) / self.fs

    # ------------------------------------------------------------------ processing
    def sanitize(self, chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Channel-major sanitised copy ``(n_channels, n)`` and non-finite counts per channel.

        Non-finite samples take the channel's last finite value (carried across chunks); all
        values are clipped to ``+-input_limit``.
        """
        xt, counts = self.sanitize_checked(chunk)
        return xt, (np.zeros(self.n_channels, dtype=np.intp) if counts is None else counts)

    def sanitize_checked(self, chunk: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """:meth:`sanitize` with ``None`` for the counts when every sample was finite (the steady
        case: one test decides it, the per-channel counts are only computed otherwise)."""
        x = np.asarray(chunk, dtype=float)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise ValueError(f"chunk must have shape (n_samples, {self.n_channels}), got {x.shape}")
        xt = np.array(x.T, dtype=float, order="C")
        n = xt.shape[1]
        counts: np.ndarray | None = None
        if not np.isfinite(xt).all():   # the per-channel counts only when there are any
            bad = ~np.isfinite(xt)
            counts = bad.sum(axis=1)
            pos = np.where(bad, -1, np.arange(n)[None, :])
            np.maximum.accumulate(pos, axis=1, out=pos)
            prev = np.take_along_axis(xt, np.maximum(pos, 0), axis=1)
            fill = np.where(pos >= 0, prev, self._last_good[:, None])
            xt = np.where(bad, fill, xt)
        # clip to +-input_limit (no NaN is left, so maximum/minimum are np.clip's values)
        np.maximum(xt, -self.input_limit, out=xt)
        np.minimum(xt, self.input_limit, out=xt)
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
