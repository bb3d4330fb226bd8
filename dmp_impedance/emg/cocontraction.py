"""Normalised activations and the co-contraction stiffness indicator (pipeline steps 6-8 of
:mod:`dmp_impedance.emg`)."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np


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

    def indicator(self, act: np.ndarray,
                  channel_valid: np.ndarray | None = None) -> tuple[np.ndarray | None, np.ndarray]:
        """``(p, group_indices)``; ``p`` has shape ``act.shape[:-1]`` in [0, 1] or is None (no usable group)."""
        valid = np.ones(self.n_channels, bool) if channel_valid is None else np.asarray(channel_valid, bool)
        idx = self.indices(act, valid)
        _, _, w, wsum = self._for_mask(valid)
        if wsum <= 0:
            return None, idx
        p = (idx @ w) / wsum
        return np.clip(np.where(np.isfinite(p), p, 0.0), 0.0, 1.0), idx

    def indicator_row(self, act: np.ndarray, channel_valid: np.ndarray) -> tuple[float | None, np.ndarray]:
        """:meth:`indicator` of one sample, ``act`` (1, n_channels) float64 and a boolean
        ``channel_valid``: ``(p, group_indices (1, n_groups))`` with ``p`` a float (the same
        value as ``indicator``'s ``p[0]``) or None; the validity mask is looked up once."""
        avg_t, use, w, wsum = self._for_mask(channel_valid)
        idx = act @ avg_t if self.method == "mean" else np.where(use, act[..., None, :], np.inf).min(axis=-1)
        if wsum <= 0:
            return None, idx
        p = float(((idx @ w) / wsum)[0])
        if not math.isfinite(p):
            return 0.0, idx
        return (0.0 if p < 0.0 else (1.0 if p > 1.0 else p)), idx   # np.clip's value (also -0.0)
