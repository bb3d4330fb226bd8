r"""Dynamic movement primitives for joint trajectories AND stiffness, on one shared phase.

No ROS imports. Units: time in s; joint dimensions in rad; stiffness dimensions in the units of
the stiffness signal (the dimensionless indicator ``p`` of the paper, or N m/rad per joint).

Equations (exactly what :meth:`DMP.rollout` and :meth:`DMP.step` integrate)
--------------------------------------------------------------------------
Canonical system (one for every dimension, closed form)::

    tau * ds/dt = -alpha_s * s,          s(t) = exp(-alpha_s * t / tau),  s(0) = 1

Transformation system of each dimension ``y`` (``v`` is the scaled velocity)::

    tau * dy/dt = v
    tau * dv/dt = K * (g - y) - D * v + F(s)            K = alpha_z * beta_z,  D = alpha_z

with the forcing term ``f(s) = s * sum_i(w_i psi_i(s)) / sum_i(psi_i(s))``,
``psi_i(s) = exp(-h_i (s - c_i)^2)`` and, per dimension, one of two formulations:

* ``"pastor"`` (default; Hoffmann, Pastor et al. 2009, the paper's ref. [4])::

      F(s) = K * f(s) - K * (g - y0) * gamma(s),        gamma(s) = s ** goal_gate_power

  With ``goal_gate_power = 1`` this is the published form. Its goal-shift term decays only as
  fast as the phase, so after a goal change the system is still ~2.5 % of the change away
  from the goal at ``t = tau`` (alpha_s = ln 100). The default ``goal_gate_power = 3`` gates the
  shift with ``s^3`` instead, which leaves 2.5e-4 of the change at ``t = tau`` (and the start
  remains jump-free: ``gamma(1) = 1``). The forcing ``K f(s)`` keeps its absolute shape for any
  goal, so a goal close to or across the start never amplifies or mirrors the shape.
* ``"ijspeert"`` (the paper's eq. (5)-(6), Ijspeert 2002)::

      F(s) = (g - y0) * f(s)

  New goals scale the demonstrated shape affinely around ``y0`` (and mirror it when the goal
  crosses the start). Guard: if a demonstration's ``|g - y0|`` is below ``ijspeert_guard`` x its
  range, that dimension is learned and run with the constant factor ``range`` instead of
  ``(g - y0)`` (decided once at fit time and stored in the model, so behaviour never switches
  during execution); :attr:`DMP.guarded` lists such dimensions.

Basis: ``n_basis`` centres equally spaced in time, ``c_i = exp(-alpha_s * i / (n_basis - 1))``;
widths from the overlap ``o`` = value of a basis function midway to its neighbour,
``h_i = 4 ln(1/o) / (c_{i+1} - c_i)^2`` (the last one reuses its left spacing).

Learning: one ridge least-squares solve for all dimensions (shared design matrix, Cholesky),
``W = (X^T X + lambda I)^-1 X^T f_target`` with ``lambda = regularization * trace(X^T X) / n_basis``.
Several demonstrations of different durations are stacked in normalised time ``t / T_demo``.
``X`` is never formed: each sample only sees a band of neighbouring basis functions (all others
are below ``exp(-40)`` there, see :class:`Basis`), so ``X^T X`` and ``X^T f`` are accumulated
band block by band block, the same numbers to rounding at a fraction of the cost.

Discretisation: the transformation system is linear in ``(y, v)`` with input ``F(s(t))``; each step
uses its exact solution with ``F`` interpolated linearly between the step ends (first-order
hold), ``x_{k+1} = Phi x_k + (M0 - M1) F_k + M1 F_{k+1}``, ``Phi = exp(A dt/tau)``. This is exact for
the spring-damper part and agrees with a DOP853 solve of the ODE to ~1e-9 at dt = 1 ms.
:meth:`DMP.rollout` evaluates the same recursion for all samples at once (closed-form homogeneous
part + one IIR filter per gain group for the position; the velocity follows from consecutive
positions of the same recursion); :meth:`DMP.step` advances it online, sample by sample.

Online changes (:meth:`DMP.step`): goal and tau can change at any time; the values used by the
equations follow the requested ones through first-order filters (time constants
``goal_filter_time`` and ``tau_filter_time``), so ``y``, ``dy/dt`` and ``d2y/dt2`` stay continuous.
Phase stopping (temporal coupling): a tracking-error input ``e >= 0`` slows phase and dynamics
together, ``tau_eff = tau * (1 + phase_stop_gain * e)`` (passed through the same tau filter), i.e.
``tau_eff ds/dt = -alpha_s s``, ``tau_eff dy/dt = v``, ``tau_eff dv/dt = ...``; with a constant error
the path is the same, traversed more slowly, and it resumes when the error vanishes.

Stiffness (:class:`ImpedanceDMP`): the stiffness group is encoded as ``y = ln(k)`` (default) and
decoded as ``k = clip(exp(y), k_min, k_max)``, so any goal yields a positive stiffness inside the
bounds; ``"linear"`` encoding (``y = k``, then clipped) is available.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np
import scipy.linalg
import scipy.signal
import yaml

FORMULATIONS = ("pastor", "ijspeert")
MODEL_FORMAT = "dmp_impedance.ImpedanceDMP"
MODEL_FORMAT_DMP = "dmp_impedance.DMP"
MODEL_VERSION = 1
DEFAULT_ALPHA_S = math.log(100.0)  # phase = 0.01 at t = tau

EQUATIONS_TEXT = {
    "canonical": "tau*ds/dt = -alpha_s*s ; s(t) = exp(-alpha_s*t/tau)",
    "transformation": "tau*dy/dt = v ; tau*dv/dt = K*(g-y) - D*v + F(s) ; K = alpha_z*beta_z, D = alpha_z",
    "forcing": "f(s) = s*sum(w_i*psi_i(s))/sum(psi_i(s)) ; psi_i(s) = exp(-h_i*(s-c_i)^2)",
    "pastor": "F(s) = K*f(s) - K*(g-y0)*s^goal_gate_power  (Hoffmann/Pastor 2009 with goal_gate_power=1)",
    "ijspeert": "F(s) = (g-y0)*f(s)  (guarded dims: F(s) = range*f(s))",
    "discretisation": "exact solution of the linear system per step with first-order hold of F",
    "phase_stopping": "tau_eff = tau*(1 + phase_stop_gain*e), e = tracking error",
    "stiffness_encoding": "log: y = ln(k), k = clip(exp(y), k_min, k_max) ; linear: y = k, k = clip(y, k_min, k_max)",
}


# ============================================================================ validation
def _finite_array(name: str, value: Any, ndim: int | None = None) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric: {exc}") from None
    if ndim is not None and arr.ndim != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        bad = int(np.count_nonzero(~np.isfinite(arr)))
        raise ValueError(f"{name} contains {bad} NaN/inf value(s)")
    return arr


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {value!r}")
    return v


def _vector(name: str, value: Any, n: int) -> np.ndarray:
    arr = _finite_array(name, value)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name} must have {n} element(s), got shape {arr.shape}")
    return arr


# ============================================================================ basis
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


# ============================================================================ exact discretisation
def _expm_spring_damper(K: float, D: float, h: Any) -> tuple[Any, Any, Any, Any]:
    """Entries ``(p11, p12, p21, p22)`` of ``exp(A h)``, ``A = [[0, 1], [-K, -D]]``.

    ``h`` (normalised time) is a float or an array. Closed form via Cayley-Hamilton:
    ``exp(A h) = e^{-D h/2} (cosh(mu h) I + sinh(mu h)/mu (A + D/2 I))``, ``mu^2 = D^2/4 - K``
    (cos/sin when under-damped, the series around ``mu = 0`` near critical damping).
    """
    xp = math if isinstance(h, float) else np
    hmax = h if isinstance(h, float) else float(np.max(h, initial=0.0))
    half = -0.5 * D                # eigenvalues: half +- mu
    mu2 = 0.25 * D * D - K
    if abs(mu2) * hmax * hmax < 1e-8:
        x = mu2 * h * h
        ch = 1.0 + 0.5 * x
        sh = h * (1.0 + x / 6.0)
    elif mu2 > 0.0:
        mu = math.sqrt(mu2)
        ch, sh = xp.cosh(mu * h), xp.sinh(mu * h) / mu
    else:
        mu = math.sqrt(-mu2)
        ch, sh = xp.cos(mu * h), xp.sin(mu * h) / mu
    e = xp.exp(half * h)
    return e * (ch - half * sh), e * sh, -K * e * sh, e * (ch + sh * (-D - half))


def _foh_coefficients(K: float, D: float, h: float) -> tuple[float, ...]:
    """Exact first-order-hold step of ``x' = A x + B u``, ``A = [[0,1],[-K,-D]]``, ``B = [0,1]``.

    ``h`` is the step in normalised time (dt / tau). Returns the 8 numbers
    ``(p11, p12, p21, p22, a0, a1, b0, b1)`` of
    ``y+ = p11 y + p12 v + a0 u_k + a1 u_{k+1}``, ``v+ = p21 y + p22 v + b0 u_k + b1 u_{k+1}``.
    Plain float arithmetic so that it can be recomputed every control cycle when tau changes.
    """
    p11, p12, p21, p22 = _expm_spring_damper(K, D, float(h))
    # A^-1 = [[-D/K, -1/K], [1, 0]];  M0 = A^-1 (Phi - I) B;  M1 = M0 - A^-1 (h Phi - A^-1 (Phi - I)) B / h
    m0y = (-D * p12 - (p22 - 1.0)) / K
    m0v = p12
    r1 = h * p12 - m0y            # (h Phi - A^-1 (Phi - I)) B
    r2 = h * p22 - m0v
    m1y = m0y - (-D * r1 - r2) / K / h
    m1v = m0v - r1 / h
    return p11, p12, p21, p22, m0y - m1y, m1y, m0v - m1v, m1v


# ============================================================================ results
@dataclass
class Trajectory:
    """Rollout of a :class:`DMP`: times (N,), positions, velocities, accelerations (N, n_dims)
    and the phase (N,)."""

    t: np.ndarray
    y: np.ndarray
    yd: np.ndarray | None     # None after rollout(derivatives=False)
    ydd: np.ndarray | None
    s: np.ndarray

    def __iter__(self):  # allows ``t, Y, Yd, Ydd = dmp.rollout()``
        return iter((self.t, self.y, self.yd, self.ydd))


@dataclass
class Plan:
    """Rollout of an :class:`ImpedanceDMP` on the shared phase.

    ``t`` (N,) s; ``q``, ``qd``, ``qdd`` (N, n_joints) rad, rad/s, rad/s^2; ``k`` (N, n_stiffness)
    stiffness in the model's units, ``kd`` its time derivative; ``s`` (N,) phase.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray | None     # None after rollout(derivatives=False)
    qdd: np.ndarray | None
    k: np.ndarray
    kd: np.ndarray | None
    s: np.ndarray


# ============================================================================ DMP
class DMP:
    """Multi-dimensional discrete DMP: every dimension driven by one canonical system.

    Parameters
    ----------
    n_dims: number of dimensions.
    n_basis: basis functions per dimension (shared basis).
    formulation: ``"pastor"`` (default) or ``"ijspeert"``; a sequence gives one per dimension.
    alpha_z, beta_z: transformation gains (scalar or per dimension); ``beta_z`` defaults to
        ``alpha_z / 4`` (critical damping).
    alpha_s: canonical decay (default ln 100: phase 0.01 at t = tau).
    basis_overlap: value of a basis function midway to its neighbour, in (0, 1).
    regularization: relative ridge factor of the least-squares solve.
    goal_gate_power: exponent of the Pastor goal-shift gate ``s**goal_gate_power``.
    ijspeert_guard: relative amplitude below which the Ijspeert (g - y0) factor is replaced.
    goal_filter_time, tau_filter_time: time constants (s) of the online goal/tau filters.
    phase_stop_gain: gain of the tracking error in ``tau_eff = tau (1 + gain * e)``.
    """

    def __init__(
        self,
        n_dims: int,
        n_basis: int = 50,
        formulation: str | Sequence[str] = "pastor",
        *,
        alpha_z: float | Sequence[float] = 25.0,
        beta_z: float | Sequence[float] | None = None,
        alpha_s: float = DEFAULT_ALPHA_S,
        basis_overlap: float = 0.5,
        regularization: float = 1e-10,
        goal_gate_power: float = 3.0,
        ijspeert_guard: float = 0.05,
        goal_filter_time: float = 0.1,
        tau_filter_time: float = 0.1,
        phase_stop_gain: float = 10.0,
    ) -> None:
        if int(n_dims) != n_dims or n_dims < 1:
            raise ValueError(f"n_dims must be a positive integer, got {n_dims!r}")
        if int(n_basis) != n_basis or n_basis < 2:
            raise ValueError(f"n_basis must be an integer >= 2, got {n_basis!r}")
        self.n_dims = int(n_dims)
        self.n_basis = int(n_basis)
        forms = [formulation] * self.n_dims if isinstance(formulation, str) else list(formulation)
        if len(forms) != self.n_dims:
            raise ValueError(f"formulation needs {self.n_dims} entries, got {len(forms)}")
        for f in forms:
            if f not in FORMULATIONS:
                raise ValueError(f"unknown formulation {f!r}; choose one of {FORMULATIONS}")
        self.formulation = forms
        self.alpha_z = _vector("alpha_z", alpha_z, self.n_dims)
        self.beta_z = self.alpha_z / 4.0 if beta_z is None else _vector("beta_z", beta_z, self.n_dims)
        if np.any(self.alpha_z <= 0) or np.any(self.beta_z <= 0):
            raise ValueError("alpha_z and beta_z must be > 0")
        self.alpha_s = _positive("alpha_s", alpha_s)
        self.basis_overlap = float(basis_overlap)
        self.regularization = float(regularization)
        if not (math.isfinite(self.regularization) and self.regularization >= 0):
            raise ValueError(f"regularization must be finite and >= 0, got {regularization!r}")
        self.goal_gate_power = _positive("goal_gate_power", goal_gate_power)
        self.ijspeert_guard = float(ijspeert_guard)
        self.goal_filter_time = _positive("goal_filter_time", goal_filter_time)
        self.tau_filter_time = _positive("tau_filter_time", tau_filter_time)
        self.phase_stop_gain = float(phase_stop_gain)
        if not (math.isfinite(self.phase_stop_gain) and self.phase_stop_gain >= 0):
            raise ValueError(f"phase_stop_gain must be finite and >= 0, got {phase_stop_gain!r}")
        self.basis = Basis.equidistant_in_time(self.n_basis, self.alpha_s, self.basis_overlap)
        self._derive_gains()
        # learned state
        self.weights: np.ndarray | None = None      # (n_basis, n_dims)
        self.y0: np.ndarray | None = None           # demo start (mean over demos)
        self.goal: np.ndarray | None = None         # demo goal (mean over demos)
        self.tau: float | None = None               # demo duration (mean over demos)
        self.amplitude: np.ndarray | None = None    # Ijspeert scale denominators (demo g - y0 or range)
        self.guarded: np.ndarray = np.zeros(self.n_dims, dtype=bool)
        self.fit_rmse: np.ndarray | None = None     # forcing-target fit residual per dimension
        self._online: _OnlineState | None = None

    # ------------------------------------------------------------------ helpers
    def _derive_gains(self) -> None:
        self.K = self.alpha_z * self.beta_z
        self.D = self.alpha_z.copy()
        self._pastor = np.array([f == "pastor" for f in self.formulation])
        pairs = list(dict.fromkeys(zip(self.K.tolist(), self.D.tolist())))
        self._gain_groups = pairs
        self._gain_index = np.array([pairs.index((k, d)) for k, d in zip(self.K, self.D)])
        self._group_dims = [np.flatnonzero(self._gain_index == i) for i in range(len(pairs))]

    def _require_fit(self) -> None:
        if self.weights is None:
            raise RuntimeError("the DMP is not fitted: call fit() or load a model first")

    def phase(self, t: np.ndarray | float, tau: float | None = None) -> np.ndarray:
        """Canonical phase ``s(t) = exp(-alpha_s t / tau)``."""
        tau = self.tau if tau is None else tau
        if tau is None:
            raise RuntimeError("tau unknown: fit first or pass tau")
        return np.exp(-self.alpha_s * np.asarray(t, dtype=float) / tau)

    def _gate(self, s: np.ndarray | float) -> np.ndarray | float:
        p = self.goal_gate_power
        if p == 3.0:  # the default: two multiplications instead of pow()
            return s * s * s
        return s ** p

    # ------------------------------------------------------------------ learning
    def fit(self, t: Any, Y: Any = None) -> "DMP":
        """Learn the weights from one demonstration ``(t (N,), Y (N, n_dims))`` or from several.

        Several demonstrations: pass ``t`` as a sequence of ``(t_i, Y_i)`` pairs (``Y=None``);
        their durations may differ (they are aligned in normalised time). Time must be strictly
        increasing; each demo needs at least ``n_basis`` samples. The demonstrated start,
        goal and duration (means over demos) become the defaults of :meth:`rollout`.
        """
        demos = self._demos(t, Y)
        y0s, gs, taus, ranges = [], [], [], []
        for ti, Yi in demos:
            y0s.append(Yi[0]); gs.append(Yi[-1]); taus.append(ti[-1] - ti[0])
            Yt = np.ascontiguousarray(Yi.T)  # reductions along rows are ~4x faster
            ranges.append(Yt.max(axis=1) - Yt.min(axis=1))
        y0m, gm, rng = np.mean(y0s, axis=0), np.mean(gs, axis=0), np.max(ranges, axis=0)
        amp = gm - y0m
        guarded = (~self._pastor) & (np.abs(amp) < self.ijspeert_guard * np.maximum(rng, 1e-12))
        amplitude = np.where(guarded, np.where(rng > 0, rng, 1.0), amp)
        A = np.zeros((self.n_basis, self.n_basis))
        XtT = np.zeros((self.n_basis, self.n_dims))
        TtT = np.zeros(self.n_dims)
        n_rows = 0
        for (ti, Yi), y0, g in zip(demos, y0s, gs):
            tau = ti[-1] - ti[0]
            tt = ti - ti[0]
            steps = np.diff(tt)
            uniform = bool(np.all(np.abs(steps - steps[0]) <= 1e-9 * steps[0]))
            spacing = steps[0] if uniform else tt  # the scalar-spacing path is ~2x faster
            yd = np.gradient(Yi, spacing, axis=0, edge_order=2)
            ydd = np.gradient(yd, spacing, axis=0, edge_order=2)
            s = np.exp(-self.alpha_s * tt / tau)
            # F = tau^2 ydd + D tau yd - K (g - y): the forcing the demo needs
            amp_i = np.where(guarded, amplitude, g - y0)
            if np.any((~self._pastor) & ~guarded & (np.abs(amp_i) < 1e-12)):
                raise ValueError("ijspeert formulation: a demonstration has goal == start in a "
                                 "dimension that is not guarded; use the pastor formulation")
            # target f(s): pastor F/K + (g - y0) gamma(s); ijspeert F / amplitude. Scaled in
            # place: target = c2 ydd + c1 yd + c0 (y - g) [+ (g - y0) gamma(s)]
            div = np.where(self._pastor, self.K, amp_i)
            target = ydd
            target *= tau * tau / div
            yd *= self.D * tau / div
            target += yd
            np.subtract(Yi, g, out=yd)
            yd *= self.K / div
            target += yd
            if self._pastor.any():
                target += np.multiply.outer(self._gate(s), np.where(self._pastor, g - y0, 0.0))
            self.basis.normal_equations(s, target, A, XtT)
            TtT += np.einsum("ij,ij->j", target, target)
            n_rows += target.shape[0]
        lam = self.regularization * np.trace(A) / self.n_basis
        G = A.copy()
        A[np.diag_indices_from(A)] += lam
        W = scipy.linalg.cho_solve(scipy.linalg.cho_factor(A, lower=True, check_finite=False),
                                   XtT, check_finite=False)
        self.weights = W
        # |X W - T|^2 per column from the normal-equation pieces: no second pass over X
        sq = np.einsum("ij,ij->j", W, G @ W) - 2.0 * np.einsum("ij,ij->j", W, XtT) + TtT
        self.fit_rmse = np.sqrt(np.maximum(sq, 0.0) / n_rows)
        self.y0, self.goal, self.tau = y0m, gm, float(np.mean(taus))
        self.amplitude = amplitude
        self.guarded = guarded
        self._online = None
        return self

    def _demos(self, t: Any, Y: Any) -> list[tuple[np.ndarray, np.ndarray]]:
        pairs = [(t, Y)] if Y is not None else list(t)
        if not pairs:
            raise ValueError("no demonstration given")
        out = []
        for i, (ti, Yi) in enumerate(pairs):
            tag = "" if len(pairs) == 1 else f" (demo {i})"
            ti = _finite_array(f"t{tag}", ti, ndim=1)
            Yi = _finite_array(f"Y{tag}", Yi)
            if Yi.ndim == 1 and self.n_dims == 1:
                Yi = Yi[:, None]
            if Yi.ndim != 2 or Yi.shape[1] != self.n_dims:
                raise ValueError(f"Y{tag} must have shape (N, {self.n_dims}), got {Yi.shape}")
            if Yi.shape[0] != ti.shape[0]:
                raise ValueError(f"t{tag} has {ti.shape[0]} samples but Y has {Yi.shape[0]}")
            if ti.shape[0] < max(self.n_basis, 3):
                raise ValueError(f"demo{tag} has {ti.shape[0]} samples; at least n_basis = "
                                 f"{self.n_basis} are needed")
            if np.any(np.diff(ti) <= 0):
                raise ValueError(f"t{tag} must be strictly increasing")
            if ti[-1] - ti[0] <= 0:
                raise ValueError(f"demo{tag} has zero duration")
            out.append((ti, Yi))
        return out

    # ------------------------------------------------------------------ forcing
    def _forcing_parts(self, goal: np.ndarray, y0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-dimension factors of ``F = a1 * f(s) + b0 * gamma(s)``.

        pastor: ``a1 = K``, ``b0 = -K (g - y0)``; ijspeert: ``a1 = g - y0`` (guarded: the demo
        range), ``b0 = 0``.
        """
        a1 = np.where(self._pastor, self.K, np.where(self.guarded, self.amplitude, goal - y0))
        b0 = np.where(self._pastor, -self.K * (goal - y0), 0.0)
        return a1, b0

    def _forcing(self, s: np.ndarray, goal: np.ndarray, y0: np.ndarray, *,
                 transposed: bool = False) -> np.ndarray:
        """Forcing F(s) for phase samples s (N,) -> (N, n_dims), or (n_dims, N) transposed."""
        a1, b0 = self._forcing_parts(goal, y0)
        F = self.basis.weighted_sum(s, self.weights * a1, transposed=transposed)
        if transposed:
            F += b0[:, None] * self._gate(s)
        else:
            F += b0 * self._gate(s)[:, None]
        return F

    # ------------------------------------------------------------------ rollout
    def rollout(
        self,
        y0: Any = None,
        goal: Any = None,
        tau: float | None = None,
        dt: float | None = None,
        *,
        yd0: Any = None,
        duration: float | None = None,
        derivatives: bool = True,
    ) -> Trajectory:
        """Open-loop rollout on ``t = 0, dt, ..., duration`` (default ``duration = tau``).

        ``y0``/``goal``/``tau`` default to the demonstration's; ``dt`` defaults to 1 ms;
        ``yd0`` (dy/dt at t = 0) to zero. Unpacks as ``t, Y, Yd, Ydd``. With
        ``derivatives=False`` only the positions are computed (``yd`` and ``ydd`` are None):
        about half the work, for callers that need just the path.
        """
        self._require_fit()
        assert self.y0 is not None and self.goal is not None and self.tau is not None
        y0 = self.y0 if y0 is None else _vector("y0", y0, self.n_dims)
        goal = self.goal if goal is None else _vector("goal", goal, self.n_dims)
        tau = self.tau if tau is None else _positive("tau", tau)
        dt = 1e-3 if dt is None else _positive("dt", dt)
        duration = tau if duration is None else _positive("duration", duration)
        yd0 = np.zeros(self.n_dims) if yd0 is None else _vector("yd0", yd0, self.n_dims)
        n = int(math.floor(duration / dt + 1e-9)) + 1
        # Computed in the transposed layout (n_dims, N): per-dimension coefficients then
        # broadcast along contiguous rows of N samples (about 3x faster than along rows of
        # n_dims); the result is returned as (N, n_dims) views of those arrays.
        # One sample more than returned: the forced velocity follows from the next position.
        t = np.arange(n + 1 if derivatives else n) * dt
        s = np.exp(-self.alpha_s * t / tau)
        FT = self._forcing(s, goal, y0, transposed=True)                  # (n_dims, n [+ 1])
        t, s = t[:n], s[:n]
        h = dt / tau
        hk = t / tau
        z0 = y0 - goal
        v0 = tau * yd0
        single = len(self._gain_groups) == 1
        YT = VT = None
        if not single:
            YT = np.empty((self.n_dims, n))
            VT = np.empty((self.n_dims, n))
        for gi, (Kg, Dg) in enumerate(self._gain_groups):
            dims = self._group_dims[gi]
            Fg = FT if single else FT[dims]
            Fn = Fg[:, :n]
            p11, p12, p21, p22, a0, a1, b0, b1 = _foh_coefficients(Kg, Dg, h)
            # w_k = x_k - G1 u_k obeys w_{k+1} = Phi w_k + Gh u_k (no direct term),
            # G1 = [a1, b1], Gh = Phi G1 + [a0, b0]
            gh0 = p11 * a1 + p12 * b1 + a0
            gh1 = p21 * a1 + p22 * b1 + b0
            w0z = (z0[dims] - a1 * Fg[:, 0])[:, None]
            w0v = (v0[dims] - b1 * Fg[:, 0])[:, None]
            e11, e12, e21, e22 = _expm_spring_damper(Kg, Dg, hk)
            # forced part (zero initial state, input delayed by one sample): numerator of
            # C (qI - Phi)^-1 Gh for C = [1, 0]
            a = np.array([1.0, -(p11 + p22), p11 * p22 - p12 * p21])
            bz = np.array([0.0, gh0, p12 * gh1 - p22 * gh0])
            wz = scipy.signal.lfilter(bz, a, Fg if derivatives else Fn, axis=-1)  # (m, n [+ 1])
            Yg = np.multiply(w0z, e11)
            Yg += w0v * e12
            Yg += wz[:, :n]
            Yg += a1 * Fn
            Yg += goal[dims][:, None]
            if single:
                YT = Yg
            else:
                YT[dims] = Yg
            if not derivatives:
                continue
            if p12 > 1e-5:  # forced v_k = (z_{k+1} - p11 z_k - gh0 u_k) / p12
                Vg = np.multiply(wz[:, :n], -p11 / p12)
                Vg += (1.0 / p12) * wz[:, 1:]
                Vg += (b1 - gh0 / p12) * Fn
            else:           # tiny dt/tau: that difference loses digits, filter v directly
                bv = np.array([0.0, gh1, p21 * gh0 - p11 * gh1])
                Vg = scipy.signal.lfilter(bv, a, Fn, axis=-1)
                Vg += b1 * Fn
            # + homogeneous part exp(A t_k / tau) w0, closed form
            Vg += w0z * e21
            Vg += w0v * e22
            if single:
                VT = Vg
            else:
                VT[dims] = Vg
        if not derivatives:
            return Trajectory(t, YT.T, None, None, s)
        FT = FT[:, :n]
        YdT = VT * (1.0 / tau)
        YddT = np.subtract(goal[:, None], YT)
        YddT *= self.K[:, None]
        YddT -= self.D[:, None] * VT
        YddT += FT
        YddT *= 1.0 / (tau * tau)
        Y, Yd, Ydd = YT.T, YdT.T, YddT.T
        return Trajectory(t, Y, Yd, Ydd, s)

    # ------------------------------------------------------------------ online stepping
    def reset(self, y0: Any = None, goal: Any = None, tau: float | None = None,
              yd0: Any = None) -> None:
        """Start online execution at ``y0`` (default: demo start) with velocity ``yd0``."""
        self._require_fit()
        assert self.y0 is not None and self.goal is not None and self.tau is not None
        y0 = self.y0.copy() if y0 is None else _vector("y0", y0, self.n_dims)
        goal = self.goal.copy() if goal is None else _vector("goal", goal, self.n_dims)
        tau = self.tau if tau is None else _positive("tau", tau)
        yd0 = np.zeros(self.n_dims) if yd0 is None else _vector("yd0", yd0, self.n_dims)
        self._online = _OnlineState(self, y0, yd0, goal, tau)

    def set_goal(self, goal: Any) -> None:
        """Change the goal during online execution (filtered: no jump in acceleration)."""
        self._online_state().set_goal(_vector("goal", goal, self.n_dims))

    def set_tau(self, tau: float) -> None:
        """Change the duration during online execution (filtered)."""
        st = self._online_state()
        st.tau_target = _positive("tau", tau)

    def _online_state(self) -> "_OnlineState":
        if self._online is None:
            raise RuntimeError("call reset() before step()")
        return self._online

    def step(self, dt: float, error: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance online execution by ``dt`` seconds; returns views ``(y, yd, ydd)``.

        ``error`` (>= 0, e.g. tracking error norm in rad) slows the phase (phase stopping). The
        returned arrays are reused by the next call: copy them to keep them.
        """
        st = self._online_state()
        st.advance(dt, error)
        return st.y, st.yd, st.ydd

    # ------------------------------------------------------------------ model file
    def to_dict(self) -> dict[str, Any]:
        self._require_fit()
        assert self.weights is not None and self.y0 is not None and self.goal is not None
        return {
            "n_dims": self.n_dims,
            "n_basis": self.n_basis,
            "formulation": list(self.formulation),
            "alpha_z": self.alpha_z.tolist(),
            "beta_z": self.beta_z.tolist(),
            "alpha_s": self.alpha_s,
            "basis_overlap": self.basis_overlap,
            "regularization": self.regularization,
            "goal_gate_power": self.goal_gate_power,
            "ijspeert_guard": self.ijspeert_guard,
            "goal_filter_time": self.goal_filter_time,
            "tau_filter_time": self.tau_filter_time,
            "phase_stop_gain": self.phase_stop_gain,
            "basis": {"centres": self.basis.centres.tolist(), "widths": self.basis.widths.tolist()},
            "demo": {"y0": self.y0.tolist(), "goal": self.goal.tolist(), "tau": self.tau,
                     "amplitude": self.amplitude.tolist(), "guarded": self.guarded.tolist()},
            "weights": self.weights.T.tolist(),  # one row of n_basis weights per dimension
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any], where: str = "model") -> "DMP":
        try:
            dmp = cls(
                int(d["n_dims"]), int(d["n_basis"]), list(d["formulation"]),
                alpha_z=d["alpha_z"], beta_z=d["beta_z"], alpha_s=d["alpha_s"],
                basis_overlap=d["basis_overlap"], regularization=d["regularization"],
                goal_gate_power=d["goal_gate_power"], ijspeert_guard=d["ijspeert_guard"],
                goal_filter_time=d["goal_filter_time"], tau_filter_time=d["tau_filter_time"],
                phase_stop_gain=d["phase_stop_gain"],
            )
            demo = d["demo"]
            W = _finite_array(f"{where}: weights", d["weights"], ndim=2)
            if W.shape != (dmp.n_dims, dmp.n_basis):
                raise ValueError(f"{where}: weights must be {dmp.n_dims} x {dmp.n_basis}, got {W.shape}")
            dmp.weights = W.T.copy()
            dmp.y0 = _vector(f"{where}: demo.y0", demo["y0"], dmp.n_dims)
            dmp.goal = _vector(f"{where}: demo.goal", demo["goal"], dmp.n_dims)
            dmp.tau = _positive(f"{where}: demo.tau", demo["tau"])
            dmp.amplitude = _vector(f"{where}: demo.amplitude", demo["amplitude"], dmp.n_dims)
            guarded = np.asarray(demo["guarded"], dtype=bool)
            if guarded.shape != (dmp.n_dims,):
                raise ValueError(f"{where}: demo.guarded must have {dmp.n_dims} entries")
            dmp.guarded = guarded
            basis = d["basis"]
            c = _vector(f"{where}: basis.centres", basis["centres"], dmp.n_basis)
            h = _vector(f"{where}: basis.widths", basis["widths"], dmp.n_basis)
            if not (np.allclose(c, dmp.basis.centres, rtol=1e-9) and np.allclose(h, dmp.basis.widths, rtol=1e-9)):
                raise ValueError(f"{where}: basis does not match n_basis/alpha_s/basis_overlap")
        except KeyError as exc:
            raise ValueError(f"{where}: missing field {exc}") from None
        except (TypeError, AttributeError) as exc:
            raise ValueError(f"{where}: malformed field: {exc}") from None
        return dmp

    def save(self, path: str | Path) -> None:
        _write_model(path, MODEL_FORMAT_DMP, {"dmp": self.to_dict()}, EQUATIONS_TEXT)

    @classmethod
    def load(cls, path: str | Path) -> "DMP":
        doc = _read_model(path, MODEL_FORMAT_DMP)
        return cls.from_dict(doc.get("dmp", {}) or {}, where=f"{path}")


class _OnlineState:
    """Preallocated state of online stepping (see :meth:`DMP.step`).

    The whole linear update is one small matrix product per gain group: with the state
    ``S = [y, v, F_k, F_{k+1}, g]`` (5, n) the exact FOH step gives
    ``[y, v, dy/dt, d2y/dt2]_{k+1} = M S`` with a (4, 5) matrix ``M`` that depends only on
    ``(K, D, dt/tau, tau)``. The forcing is two more small products (basis exponent from
    ``[1, s, s^2]``, then ``psi @ [W | 1]``). About ten numpy calls per step in total,
    independent of the number of dimensions, and no allocation.
    """

    def __init__(self, dmp: DMP, y0: np.ndarray, yd0: np.ndarray, goal: np.ndarray, tau: float):
        n = dmp.n_dims
        self.dmp = dmp
        self.n = n
        self.y_start = y0.astype(float).copy()
        self.goal_target = goal.astype(float).copy()
        self.goal_moving = False
        self.tau = tau
        self.tau_target = tau
        self.s = 1.0
        self.t = 0.0
        self.S = np.zeros((5, n))
        self.R = np.zeros((4, n))
        self.S[0] = y0
        self.S[1] = tau * yd0
        self.S[4] = goal
        # public views: y, v, goal live in S; outputs (y, yd, ydd) in R
        self.goal = self.S[4]
        self.S01, self.S2, self.S3 = self.S[0:2], self.S[2], self.S[3]
        self.R01 = self.R[0:2]
        self.y, self.yd, self.ydd = self.R[0], self.R[2], self.R[3]
        self.tmp = np.empty(n)
        # exponent of psi_i(s) = -h_i (s - c_i)^2 written as [1, s, s^2] @ E  (one small matmul)
        self.E = dmp.basis.exponent_matrix
        self.poly = np.ones(3)
        self.buf = np.empty(dmp.n_basis)
        self.fw = np.empty(n + 1)
        self.fw_head = self.fw[:n]
        self.has_pastor = bool(dmp._pastor.any())
        self.W1 = np.empty((dmp.n_basis, n + 1))
        self._update_goal_terms()
        # gain groups as contiguous column ranges (one matmul each); else per-dimension groups
        self.groups = self._column_groups()
        self.M = np.empty((len(self.groups), 4, 5))
        self._coef_key: tuple[float, float] | None = None
        self._forcing_at(1.0, self.S3)
        self.S2[:] = self.S3
        self.R[0] = y0
        self.R[2] = yd0
        self._coefficients(1e-3 / tau, tau)
        # acceleration at t = 0 from the ODE
        d = dmp
        self.R[3] = (d.K * (goal - y0) - d.D * self.S[1] + self.S3) / (tau * tau)

    def _column_groups(self) -> list[tuple[slice, float, float]]:
        d = self.dmp
        out: list[tuple[slice, float, float]] = []
        start = 0
        for j in range(1, d.n_dims + 1):
            if j == d.n_dims or d._gain_index[j] != d._gain_index[start]:
                g = d._gain_groups[d._gain_index[start]]
                out.append((slice(start, j), g[0], g[1]))
                start = j
        return out

    def _update_goal_terms(self) -> None:
        """Fold the goal-dependent factors into the forcing matrices: ``W1 = [W * a1 | 1]``."""
        d = self.dmp
        self.a1, self.b0 = d._forcing_parts(self.goal, self.y_start)
        np.multiply(d.weights, self.a1, out=self.W1[:, : self.n])
        self.W1[:, self.n] = 1.0

    def _forcing_at(self, s: float, out: np.ndarray) -> None:
        """``out = a1 * f(s) + b0 * s**goal_gate_power``."""
        poly = self.poly
        poly[1] = s
        poly[2] = s * s
        np.dot(poly, self.E, out=self.buf)
        np.exp(self.buf, out=self.buf)
        np.dot(self.buf, self.W1, out=self.fw)
        np.multiply(self.fw_head, s / max(float(self.fw[self.n]), 1e-300), out=out)
        if self.has_pastor:
            np.multiply(self.b0, s ** self.dmp.goal_gate_power, out=self.tmp)
            out += self.tmp

    def _coefficients(self, h: float, tau: float) -> None:
        """Build ``M`` (rows: y, v, dy/dt, d2y/dt2 of the next sample) for each gain group."""
        for gi, (_, K, D) in enumerate(self.groups):
            p11, p12, p21, p22, a0, a1, b0, b1 = _foh_coefficients(K, D, h)
            ry = (p11, p12, a0, a1, 1.0 - p11)
            rv = (p21, p22, b0, b1, -p21)
            M = self.M[gi]
            M[0] = ry
            M[1] = rv
            M[2] = rv
            M[2] /= tau
            inv = 1.0 / (tau * tau)
            M[3] = (inv * (-K * ry[0] - D * rv[0]), inv * (-K * ry[1] - D * rv[1]),
                    inv * (-K * ry[2] - D * rv[2]), inv * (-K * ry[3] - D * rv[3] + 1.0),
                    inv * (-K * ry[4] - D * rv[4] + K))
        self._coef_key = (h, tau)

    def set_goal(self, goal: np.ndarray) -> None:
        self.goal_target[:] = goal
        self.goal_moving = not np.array_equal(self.goal, self.goal_target)

    def advance(self, dt: float, error: float) -> None:
        d = self.dmp
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        if not (error > 0.0 and math.isfinite(error)):
            error = 0.0  # NaN, inf or negative errors never stop (or reverse) the phase
        # 1. filters of the requested goal and time scale (exact first-order discretisation)
        if self.goal_moving:
            np.subtract(self.goal_target, self.goal, out=self.tmp)
            self.tmp *= -math.expm1(-dt / d.goal_filter_time)
            self.goal += self.tmp
            if np.allclose(self.goal, self.goal_target, rtol=0.0, atol=1e-12):
                self.goal[:] = self.goal_target
                self.goal_moving = False
            self._update_goal_terms()
        tau_req = self.tau_target * (1.0 + d.phase_stop_gain * error) if error else self.tau_target
        if tau_req != self.tau:
            self.tau += (tau_req - self.tau) * -math.expm1(-dt / d.tau_filter_time)
            if abs(self.tau - tau_req) <= 1e-12 * tau_req:
                self.tau = tau_req
        tau = self.tau
        h = dt / tau
        # 2. phase and forcing F_{k+1} at the end of the step
        s_next = self.s * math.exp(-d.alpha_s * h)
        self._forcing_at(s_next, self.S3)
        # 3. exact FOH step: [y, v, yd, ydd]_{k+1} = M S
        if self._coef_key is None or self._coef_key[0] != h or self._coef_key[1] != tau:
            self._coefficients(h, tau)
        if len(self.groups) == 1:
            np.dot(self.M[0], self.S, out=self.R)
        else:
            for gi, (cols, _, _) in enumerate(self.groups):
                np.matmul(self.M[gi], self.S[:, cols], out=self.R[:, cols])
        # 4. state rotation: y, v <- new; F_k <- F_{k+1}
        self.S01[:] = self.R01
        self.S2[:] = self.S3
        self.s = s_next
        self.t += dt


# ============================================================================ model files
def _write_model(path: str | Path, fmt: str, body: dict[str, Any], equations: dict[str, str]) -> None:
    doc = {"format": fmt, "version": MODEL_VERSION, "equations": dict(equations)}
    doc.update(body)
    Path(path).write_text(yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=100))


def _read_model(path: str | Path, fmt: str) -> dict[str, Any]:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise ValueError(f"cannot read model file {p}: {exc.strerror or exc}") from None
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ValueError(f"{p}: not valid YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise ValueError(f"{p}: not a dmp_impedance model (expected a mapping)")
    if doc.get("format") != fmt:
        raise ValueError(f"{p}: format is {doc.get('format')!r}, expected {fmt!r}")
    if doc.get("version") != MODEL_VERSION:
        raise ValueError(f"{p}: model format version {doc.get('version')!r} is not supported "
                         f"(this dmp_impedance reads version {MODEL_VERSION})")
    return doc


# ============================================================================ impedance skill
STIFFNESS_ENCODINGS = ("log", "linear")


class ImpedanceDMP:
    """Joint trajectory + stiffness profile as two transformation systems on one phase.

    Dimensions ``0..n_joints-1`` are joint positions (rad), the next ``n_stiffness`` are the
    stiffness (one indicator ``p`` as in the paper, or one value per joint). Both groups share
    the canonical system and ``tau`` (phase-synchronised); each group has its own formulation
    and gains. Stiffness is learned in the ``stiffness_encoding`` space (``"log"``: ``ln k``) and
    decoded with clipping to ``[k_min, k_max]`` (per stiffness dimension), so every plan is
    positive and bounded whatever the goal.
    """

    def __init__(
        self,
        n_joints: int = 7,
        n_stiffness: int = 1,
        n_basis: int = 50,
        *,
        joint_formulation: str = "pastor",
        stiffness_formulation: str = "pastor",
        joint_alpha_z: float = 25.0,
        stiffness_alpha_z: float = 25.0,
        k_min: float | Sequence[float] | None = None,
        k_max: float | Sequence[float] | None = None,
        stiffness_encoding: str = "log",
        joint_names: Sequence[str] | None = None,
        stiffness_names: Sequence[str] | None = None,
        stiffness_units: str | None = None,
        **dmp_options: Any,
    ) -> None:
        if int(n_joints) != n_joints or n_joints < 1:
            raise ValueError(f"n_joints must be a positive integer, got {n_joints!r}")
        if int(n_stiffness) != n_stiffness or n_stiffness < 1:
            raise ValueError(f"n_stiffness must be a positive integer, got {n_stiffness!r}")
        if stiffness_encoding not in STIFFNESS_ENCODINGS:
            raise ValueError(f"stiffness_encoding must be one of {STIFFNESS_ENCODINGS}")
        self.n_joints, self.n_stiffness = int(n_joints), int(n_stiffness)
        indicator = self.n_stiffness == 1
        self.k_min = _vector("k_min", (1e-3 if indicator else 1.0) if k_min is None else k_min,
                             self.n_stiffness)
        self.k_max = _vector("k_max", (1.0 if indicator else 1e4) if k_max is None else k_max,
                             self.n_stiffness)
        if np.any(self.k_max <= self.k_min):
            raise ValueError("k_max must be > k_min for every stiffness dimension")
        if stiffness_encoding == "log" and np.any(self.k_min <= 0):
            raise ValueError("log stiffness encoding needs k_min > 0")
        self.stiffness_encoding = stiffness_encoding
        self.joint_names = list(joint_names) if joint_names is not None else \
            [f"joint_{i}" for i in range(self.n_joints)]
        self.stiffness_names = list(stiffness_names) if stiffness_names is not None else \
            (["stiffness_indicator"] if indicator else [f"k_{n}" for n in self.joint_names])
        if len(self.joint_names) != self.n_joints:
            raise ValueError(f"joint_names needs {self.n_joints} names")
        if len(self.stiffness_names) != self.n_stiffness:
            raise ValueError(f"stiffness_names needs {self.n_stiffness} names")
        self.stiffness_units = stiffness_units or ("1" if indicator else "N m/rad")
        n = self.n_joints + self.n_stiffness
        forms = [joint_formulation] * self.n_joints + [stiffness_formulation] * self.n_stiffness
        alpha = [joint_alpha_z] * self.n_joints + [stiffness_alpha_z] * self.n_stiffness
        self.dmp = DMP(n, n_basis, forms, alpha_z=alpha, **dmp_options)
        self._jk = slice(0, self.n_joints)
        self._ks = slice(self.n_joints, n)
        self._out: StepOutput | None = None

    # ------------------------------------------------------------------ encoding
    def encode(self, k: np.ndarray) -> np.ndarray:
        """Stiffness -> internal coordinate (clipped into the bounds first)."""
        kc = np.clip(k, self.k_min, self.k_max)
        return np.log(kc) if self.stiffness_encoding == "log" else kc

    def decode(self, y: np.ndarray, yd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Internal coordinate (and its rate) -> stiffness clipped to bounds (and dk/dt)."""
        raw = np.exp(y) if self.stiffness_encoding == "log" else y
        k = np.clip(raw, self.k_min, self.k_max)
        if yd is None:
            return k, None
        inside = (raw >= self.k_min) & (raw <= self.k_max)
        kd = (raw * yd if self.stiffness_encoding == "log" else yd) * inside
        return k, kd

    # ------------------------------------------------------------------ learning
    def fit(self, t: Any, q: Any = None, k: Any = None) -> "ImpedanceDMP":
        """Learn from ``t`` (N,), ``q`` (N, n_joints) rad and ``k`` (N, n_stiffness).

        Several demonstrations: ``fit([(t1, q1, k1), (t2, q2, k2), ...])``.
        """
        triples = [(t, q, k)] if q is not None else list(t)
        demos = []
        for i, trip in enumerate(triples):
            if len(trip) != 3:
                raise ValueError("each demonstration must be a (t, q, k) triple")
            ti, qi, ki = trip
            tag = "" if len(triples) == 1 else f" (demo {i})"
            qi = _finite_array(f"q{tag}", qi)
            ki = _finite_array(f"k{tag}", ki)
            if ki.ndim == 1:
                ki = ki[:, None]
            if qi.ndim != 2 or qi.shape[1] != self.n_joints:
                raise ValueError(f"q{tag} must have shape (N, {self.n_joints}), got {qi.shape}")
            if ki.ndim != 2 or ki.shape[1] != self.n_stiffness:
                raise ValueError(f"k{tag} must have shape (N, {self.n_stiffness}), got {ki.shape}")
            if qi.shape[0] != ki.shape[0]:
                raise ValueError(f"q{tag} has {qi.shape[0]} samples but k has {ki.shape[0]}")
            demos.append((ti, np.hstack([qi, self.encode(ki)])))
        self.dmp.fit(demos)
        return self

    @property
    def tau(self) -> float | None:
        return self.dmp.tau

    @property
    def q_start(self) -> np.ndarray:
        self.dmp._require_fit()
        return self.dmp.y0[self._jk].copy()

    @property
    def q_goal(self) -> np.ndarray:
        self.dmp._require_fit()
        return self.dmp.goal[self._jk].copy()

    @property
    def k_start(self) -> np.ndarray:
        self.dmp._require_fit()
        return self.decode(self.dmp.y0[self._ks])[0]

    @property
    def k_goal(self) -> np.ndarray:
        self.dmp._require_fit()
        return self.decode(self.dmp.goal[self._ks])[0]

    def _full(self, q: Any, k: Any, default: np.ndarray, what: str) -> np.ndarray:
        y = default.copy()
        if q is not None:
            y[self._jk] = _vector(f"q_{what}", q, self.n_joints)
        if k is not None:
            kv = _vector(f"k_{what}", k, self.n_stiffness)
            if np.any(kv < self.k_min) or np.any(kv > self.k_max):
                raise ValueError(f"k_{what} {kv.tolist()} outside the stiffness bounds "
                                 f"[{self.k_min.tolist()}, {self.k_max.tolist()}]")
            y[self._ks] = self.encode(kv)
        return y

    # ------------------------------------------------------------------ rollout
    def rollout(self, q_goal: Any = None, k_goal: Any = None, tau: float | None = None,
                dt: float | None = None, *, q0: Any = None, k0: Any = None, qd0: Any = None,
                duration: float | None = None, derivatives: bool = True) -> Plan:
        """Plan the joint trajectory and stiffness profile for new goals / duration / start.

        ``derivatives=False``: positions and stiffness only (``qd``, ``qdd``, ``kd`` are None)."""
        d = self.dmp
        d._require_fit()
        goal = self._full(q_goal, k_goal, d.goal, "goal")
        y0 = self._full(q0, k0, d.y0, "start")
        yd0 = None
        if qd0 is not None:
            yd0 = np.zeros(d.n_dims)
            yd0[self._jk] = _vector("qd0", qd0, self.n_joints)
        tr = d.rollout(y0, goal, tau, dt, yd0=yd0, duration=duration, derivatives=derivatives)
        if not derivatives:
            k, _ = self.decode(tr.y[:, self._ks])
            return Plan(tr.t, tr.y[:, self._jk], None, None, k, None, tr.s)
        k, kd = self.decode(tr.y[:, self._ks], tr.yd[:, self._ks])
        return Plan(tr.t, tr.y[:, self._jk], tr.yd[:, self._jk], tr.ydd[:, self._jk], k, kd, tr.s)

    # ------------------------------------------------------------------ online
    def reset(self, q0: Any = None, k0: Any = None, q_goal: Any = None, k_goal: Any = None,
              tau: float | None = None, qd0: Any = None) -> None:
        """Start online execution (e.g. from the measured joint state)."""
        d = self.dmp
        d._require_fit()
        yd0 = np.zeros(d.n_dims)
        if qd0 is not None:
            yd0[self._jk] = _vector("qd0", qd0, self.n_joints)
        d.reset(self._full(q0, k0, d.y0, "start"), self._full(q_goal, k_goal, d.goal, "goal"), tau, yd0)

    def set_goal(self, q_goal: Any = None, k_goal: Any = None) -> None:
        """Change joint and/or stiffness goal during execution (smooth)."""
        st = self.dmp._online_state()
        self.dmp.set_goal(self._full(q_goal, k_goal, st.goal_target, "goal"))

    def set_tau(self, tau: float) -> None:
        self.dmp.set_tau(tau)

    def step(self, dt: float, tracking_error: float = 0.0) -> "StepOutput":
        """Advance by ``dt`` s; ``tracking_error`` (>= 0) slows the shared phase.

        Returns a :class:`StepOutput` whose arrays are views reused by the next call.
        """
        self.dmp.step(dt, tracking_error)
        out = self._out
        if out is None or out.state is not self.dmp._online:
            out = self._out = self._make_output()
        raw, k, kd, same = out.raw, out.k, out.kd, out.same
        if self.stiffness_encoding == "log":
            np.exp(out.ys, out=raw)
            np.multiply(raw, out.yds, out=kd)        # dk/dt = k d(ln k)/dt
        else:
            raw[:] = out.ys
            kd[:] = out.yds
        np.clip(raw, self.k_min, self.k_max, out=k)
        np.equal(k, raw, out=same)                  # clipped dimensions do not move
        kd *= same
        out.s = out.state.s
        return out

    def _make_output(self) -> "StepOutput":
        st = self.dmp._online_state()
        jk, ks = self._jk, self._ks
        n = self.n_stiffness
        return StepOutput(st.y[jk], st.yd[jk], st.ydd[jk], np.empty(n), np.empty(n), st.s, st,
                          st.y[ks], st.yd[ks], np.empty(n), np.empty(n, dtype=bool))

    # ------------------------------------------------------------------ model file
    def save(self, path: str | Path) -> None:
        """Write the model as one versioned, human-readable YAML file."""
        body = {
            "joint_names": self.joint_names,
            "stiffness_names": self.stiffness_names,
            "units": {"time": "s", "joints": "rad", "stiffness": self.stiffness_units},
            "n_joints": self.n_joints,
            "n_stiffness": self.n_stiffness,
            "stiffness_encoding": self.stiffness_encoding,
            "k_min": self.k_min.tolist(),
            "k_max": self.k_max.tolist(),
            "demo_start": {"q": self.q_start.tolist(), "k": self.k_start.tolist()},
            "demo_goal": {"q": self.q_goal.tolist(), "k": self.k_goal.tolist()},
            "tau": self.tau,
            "dmp": self.dmp.to_dict(),
        }
        _write_model(path, MODEL_FORMAT, body, EQUATIONS_TEXT)

    @classmethod
    def load(cls, path: str | Path) -> "ImpedanceDMP":
        """Read a model written by :meth:`save`; malformed files raise ValueError saying why."""
        doc = _read_model(path, MODEL_FORMAT)
        where = str(path)
        try:
            d = doc["dmp"]
            n_j, n_k = int(doc["n_joints"]), int(doc["n_stiffness"])
            if not isinstance(d, dict):
                raise ValueError(f"{where}: field 'dmp' must be a mapping")
            forms = list(d["formulation"])
            alpha = list(d["alpha_z"])
            if len(forms) != n_j + n_k or len(alpha) != n_j + n_k:
                raise ValueError(f"{where}: dmp has {len(forms)} dims, expected {n_j + n_k}")
            skill = cls(
                n_j, n_k, int(d["n_basis"]),
                joint_formulation=forms[0], stiffness_formulation=forms[n_j],
                joint_alpha_z=alpha[0], stiffness_alpha_z=alpha[n_j],
                k_min=doc["k_min"], k_max=doc["k_max"],
                stiffness_encoding=doc["stiffness_encoding"],
                joint_names=doc["joint_names"], stiffness_names=doc["stiffness_names"],
                stiffness_units=doc["units"]["stiffness"],
            )
        except KeyError as exc:
            raise ValueError(f"{where}: missing field {exc}") from None
        except (TypeError, AttributeError) as exc:
            raise ValueError(f"{where}: malformed field: {exc}") from None
        skill.dmp = DMP.from_dict(d, where=where)
        return skill


@dataclass
class StepOutput:
    """One online step of :class:`ImpedanceDMP` (arrays are views reused by the next step).

    ``q`` rad, ``qd`` rad/s, ``qdd`` rad/s^2 (n_joints,); ``k`` stiffness and ``kd`` its rate
    (n_stiffness,), clipped to the bounds; ``s`` the shared phase.
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    k: np.ndarray
    kd: np.ndarray
    s: float
    state: Any = None            # the online state these views belong to
    ys: np.ndarray | None = None     # encoded stiffness (view)
    yds: np.ndarray | None = None    # its rate (view)
    raw: np.ndarray | None = None    # decoded stiffness before clipping (work buffer)
    same: np.ndarray | None = None   # not-clipped mask (work buffer)
