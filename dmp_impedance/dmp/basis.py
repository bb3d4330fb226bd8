"""Basis: ``n_basis`` centres equally spaced in time, ``c_i = exp(-alpha_s * i / (n_basis - 1))``;
widths from the overlap ``o`` = value of a basis function midway to its neighbour,
``h_i = 4 ln(1/o) / (c_{i+1} - c_i)^2`` (the last one reuses its left spacing).

Banded evaluation: each basis function is local, so a phase only needs a band of neighbouring
functions (see :data:`BAND_MIN_EXPONENT` and :class:`Basis`); the design matrix is never formed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: Basis functions whose exponent ``h_i (s - c_i)^2`` is at least this large anywhere in a band
#: interval are left out of that band: ``exp(-40) = 4e-18``, below double-precision resolution of
#: the normalised features (whose denominator is >= ~basis_overlap), so banded and dense
#: evaluation agree to rounding.
BAND_MIN_EXPONENT = 40.0


def _band_layout(c: np.ndarray, h: np.ndarray) -> tuple[int, int]:
    """``(width, stride)`` of the banded basis evaluation, or ``(0, 0)`` for dense.

    A phase ``s`` in ``[c_j, c_{j-1}]`` (interval ``j``; centres decreasing) only needs the
    basis functions ``R`` either side of it: every other one has exponent
    ``>= BAND_MIN_EXPONENT`` there (checked exactly per interval, for the actual centres and
    widths). Band starts are rounded down to multiples of ``stride = R`` so that consecutive
    samples share a band over ``R`` intervals (few segments, each one numpy product), which
    makes the band ``width = 3R - 1`` wide.
    """
    n = c.shape[0]
    if n < 4 or np.any(np.diff(c) >= 0):
        return 0, 0
    idx = np.arange(n)
    j = np.arange(1, n)                             # interval j = [c_j, c_{j-1}]
    for R in range(1, n):
        w = 3 * R - 1
        if w >= n:
            return 0, 0
        j0 = np.clip(((j - R) // R) * R, 0, n - w)[:, None]
        left = idx[None, :] < j0                     # c_i > c_{j-1}
        right = idx[None, :] >= j0 + w               # c_i < c_j
        dist = np.where(left, c[None, :] - c[j - 1][:, None],
                        np.where(right, c[j][:, None] - c[None, :], np.inf))
        if float(np.min(h[None, :] * dist * dist)) >= BAND_MIN_EXPONENT:
            return w, R
    return 0, 0


@dataclass(frozen=True)
class Basis:
    """Normalised Gaussian basis over the phase, ``features(s) = s * psi(s) / sum(psi(s))``.

    Each basis function is local, so for a phase inside the centres' range only a band of
    ``band_width`` neighbouring functions is evaluated (:func:`_band_layout`); phases outside
    it (``s < c_last``, i.e. past ``t = tau``, where the Gaussians' tails are all comparable)
    are evaluated densely. Both give the same numbers to rounding.
    """

    centres: np.ndarray  # (n_basis,)
    widths: np.ndarray   # (n_basis,)
    # derived by __post_init__ (_band_layout); not constructor arguments, not compared
    band_width: int = field(init=False, repr=False, compare=False)
    _stride: int = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        w, stride = _band_layout(np.asarray(self.centres, float), np.asarray(self.widths, float))
        object.__setattr__(self, "band_width", w)
        object.__setattr__(self, "_stride", stride)

    @classmethod
    def equidistant_in_time(cls, n_basis: int, alpha_s: float, overlap: float) -> "Basis":
        if n_basis < 2:
            raise ValueError(f"n_basis must be >= 2, got {n_basis}")
        if not 0.0 < overlap < 1.0:
            raise ValueError(f"basis_overlap must be in (0, 1), got {overlap}")
        c = np.exp(-alpha_s * np.linspace(0.0, 1.0, n_basis))
        d = np.abs(np.diff(c))
        d = np.append(d, d[-1])
        h = 4.0 * math.log(1.0 / overlap) / d**2
        return cls(c, h)

    @property
    def exponent_matrix(self) -> np.ndarray:
        """(3, n_basis) ``E`` with ``-h_i (s - c_i)^2 = [1, s, s^2] @ E[:, i]``: the basis
        exponents for many phase values are one small matrix product."""
        c, h = self.centres, self.widths
        return np.stack([-h * c * c, 2.0 * h * c, -h])

    def psi(self, s: np.ndarray) -> np.ndarray:
        """Unnormalised basis values ``psi_i(s)`` (len(s), n_basis), dense."""
        s = np.asarray(s, dtype=float)
        powers = np.stack([np.ones_like(s), s, s * s], axis=1)
        out = powers @ self.exponent_matrix
        return np.exp(out, out=out)

    def features(self, s: np.ndarray) -> np.ndarray:
        """Design matrix (len(s), n_basis) for phase values ``s``, dense."""
        s = np.asarray(s, dtype=float)
        psi = self.psi(s)
        psi *= (s / np.maximum(psi.sum(axis=1), 1e-300))[:, None]
        return psi

    # -- banded evaluation ---------------------------------------------------------------
    def segments(self, s: np.ndarray) -> list[tuple[int, int, int, int]]:
        """Split phase samples ``s`` (N,) into runs ``(row0, row1, col0, col1)`` whose features
        are non-negligible only in columns ``col0:col1`` (a band, or all columns)."""
        n = self.centres.shape[0]
        N = s.shape[0]
        if self.band_width == 0:
            return [(0, N, 0, n)]
        count = np.searchsorted(-self.centres, -s, side="right")   # number of c_i >= s
        R, w = self._stride, self.band_width
        code = np.clip(((count - R) // R) * R, 0, n - w)
        code[(count == 0) | (count == n)] = -1                      # outside: dense
        cuts = np.flatnonzero(code[1:] != code[:-1]) + 1
        starts = np.concatenate(([0], cuts))
        stops = np.concatenate((cuts, [N]))
        out = []
        for r0, r1 in zip(starts.tolist(), stops.tolist()):
            c0 = int(code[r0])
            out.append((r0, r1, 0, n) if c0 < 0 else (r0, r1, c0, c0 + w))
        return out

    def _segment_features(self, E: np.ndarray, powers: np.ndarray, s: np.ndarray,
                          r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
        P = powers[r0:r1] @ E[:, c0:c1]
        np.exp(P, out=P)
        P *= (s[r0:r1] / np.maximum(P.sum(axis=1), 1e-300))[:, None]
        return P

    @staticmethod
    def _powers(s: np.ndarray) -> np.ndarray:
        powers = np.empty((s.shape[0], 3))
        powers[:, 0] = 1.0
        powers[:, 1] = s
        np.multiply(s, s, out=powers[:, 2])
        return powers

    def normal_equations(self, s: np.ndarray, T: np.ndarray,
                         A: np.ndarray | None = None, XtT: np.ndarray | None = None
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Accumulate ``A += X^T X`` and ``XtT += X^T T`` for ``X = features(s)`` without forming
        ``X``: per segment, one small banded block (see :meth:`segments`)."""
        s = np.asarray(s, dtype=float)
        n = self.centres.shape[0]
        A = np.zeros((n, n)) if A is None else A
        XtT = np.zeros((n, T.shape[1])) if XtT is None else XtT
        E = self.exponent_matrix
        powers = self._powers(s)
        for r0, r1, c0, c1 in self.segments(s):
            P = self._segment_features(E, powers, s, r0, r1, c0, c1)
            A[c0:c1, c0:c1] += P.T @ P
            XtT[c0:c1] += P.T @ T[r0:r1]
        return A, XtT

    def weighted_sum(self, s: np.ndarray, W: np.ndarray, *, transposed: bool = False) -> np.ndarray:
        """``features(s) @ W`` (len(s), W.shape[1]) without forming the design matrix: per
        segment one product ``psi @ [W | 1]`` over the band, then a row scale ``s / sum(psi)``.

        Computed as the (W.shape[1], len(s)) transpose, C-contiguous, which ``transposed=True``
        returns: the layout in which per-dimension coefficients broadcast along long rows (see
        :meth:`DMP.rollout`); otherwise its (len(s), W.shape[1]) view."""
        s = np.asarray(s, dtype=float)
        m = W.shape[1]
        W1 = np.empty((W.shape[0], m + 1))
        W1[:, :-1] = W
        W1[:, -1] = 1.0
        out = np.empty((m, s.shape[0]))
        W1t = np.ascontiguousarray(W1.T)                     # (m + 1, n_basis)
        Et = np.ascontiguousarray(self.exponent_matrix.T)    # (n_basis, 3)
        powers_t = np.ascontiguousarray(self._powers(s).T)   # (3, N)
        for r0, r1, c0, c1 in self.segments(s):
            P = Et[c0:c1] @ powers_t[:, r0:r1]               # (band, rows)
            np.exp(P, out=P)
            fw = W1t[:, c0:c1] @ P                           # (m + 1, rows)
            np.multiply(fw[:m], s[r0:r1] / np.maximum(fw[m], 1e-300), out=out[:, r0:r1])
        return out if transposed else out.T
