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

Learning: one ridge least-squares solve for all dimensions (shared design matrix, Cholesky),
``W = (X^T X + lambda I)^-1 X^T f_target`` with ``lambda = regularization * trace(X^T X) / n_basis``.
Several demonstrations of different durations are stacked in normalised time ``t / T_demo``.
``X`` is never formed: each sample only sees a band of neighbouring basis functions (all others
are below ``exp(-40)`` there, see :class:`Basis`), so ``X^T X`` and ``X^T f`` are accumulated
band block by band block, the same numbers to rounding at a fraction of the cost.

Discretisation: :mod:`dmp_impedance.dmp.discretization`; online stepping:
:mod:`dmp_impedance.dmp.online`; basis: :mod:`dmp_impedance.dmp.basis`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Sequence, cast, overload

import numpy as np
import numpy.typing as npt

from dmp_impedance.dmp.basis import Basis
from dmp_impedance.dmp.discretization import expm_spring_damper, foh_coefficients
from dmp_impedance.dmp.model_file import EQUATIONS_TEXT, MODEL_FORMAT_DMP, read_model, write_model
from dmp_impedance.dmp.online import OnlineState
from dmp_impedance.dmp.validation import as_finite_array, as_positive, as_vector

FORMULATIONS = ("pastor", "ijspeert")
DEFAULT_ALPHA_S = math.log(100.0)  # phase = 0.01 at t = tau
#: several demonstrations for :meth:`DMP.fit`: ``[(t_1, Y_1), (t_2, Y_2), ...]``
Demos = Sequence[tuple[npt.ArrayLike, npt.ArrayLike]]



@dataclass
class Trajectory:
    """Rollout of a :class:`DMP`: times (N,), positions, velocities, accelerations (N, n_dims)
    and the phase (N,)."""

    t: np.ndarray
    y: np.ndarray
    yd: np.ndarray | None     # None after rollout(derivatives=False)
    ydd: np.ndarray | None
    s: np.ndarray

    def __iter__(self) -> Iterator[np.ndarray | None]:  # allows ``t, Y, Yd, Ydd = dmp.rollout()``
        return iter((self.t, self.y, self.yd, self.ydd))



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
        self.alpha_z = as_vector("alpha_z", alpha_z, self.n_dims)
        self.beta_z = self.alpha_z / 4.0 if beta_z is None else as_vector("beta_z", beta_z, self.n_dims)
        if np.any(self.alpha_z <= 0) or np.any(self.beta_z <= 0):
            raise ValueError("alpha_z and beta_z must be > 0")
        self.alpha_s = as_positive("alpha_s", alpha_s)
        self.basis_overlap = float(basis_overlap)
        self.regularization = float(regularization)
        if not (math.isfinite(self.regularization) and self.regularization >= 0):
            raise ValueError(f"regularization must be finite and >= 0, got {regularization!r}")
        self.goal_gate_power = as_positive("goal_gate_power", goal_gate_power)
        self.ijspeert_guard = float(ijspeert_guard)
        self.goal_filter_time = as_positive("goal_filter_time", goal_filter_time)
        self.tau_filter_time = as_positive("tau_filter_time", tau_filter_time)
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
        self._online: OnlineState | None = None

    # ------------------------------------------------------------------ helpers
    def _derive_gains(self) -> None:
        self.K = self.alpha_z * self.beta_z
        self.D = self.alpha_z.copy()
        self._pastor = np.array([f == "pastor" for f in self.formulation])
        pairs = list(dict.fromkeys(zip(self.K.tolist(), self.D.tolist())))
        self._gain_groups = pairs
        self._gain_index = np.array([pairs.index((k, d)) for k, d in zip(self.K, self.D)])
        self._group_dims = [np.flatnonzero(self._gain_index == i) for i in range(len(pairs))]

    def require_fitted(self) -> None:
        """Raise RuntimeError unless the DMP has weights (from :meth:`fit` or a model file)."""
        if self.weights is None:
            raise RuntimeError("the DMP is not fitted: call fit() or load a model first")

    def phase(self, t: np.ndarray | float, tau: float | None = None) -> np.ndarray:
        """Canonical phase ``s(t) = exp(-alpha_s t / tau)``."""
        tau = self.tau if tau is None else tau
        if tau is None:
            raise RuntimeError("tau unknown: fit first or pass tau")
        return np.exp(-self.alpha_s * np.asarray(t, dtype=float) / tau)

    @overload
    def goal_gate(self, s: float) -> float: ...
    @overload
    def goal_gate(self, s: np.ndarray) -> np.ndarray: ...
    def goal_gate(self, s: np.ndarray | float) -> np.ndarray | float:
        """The Pastor goal-shift gate ``gamma(s) = s ** goal_gate_power`` (phase array or float);
        the one implementation, used by fitting, :meth:`rollout` and :class:`OnlineState`."""
        p = self.goal_gate_power
        if p == 3.0:  # the default: two multiplications instead of pow()
            return s * s * s
        return s ** p

    # ------------------------------------------------------------------ learning
    def fit(self, t: npt.ArrayLike | Demos, Y: npt.ArrayLike | None = None) -> "DMP":
        """Learn the weights from one demonstration ``(t (N,), Y (N, n_dims))`` or from several.

        Several demonstrations: pass ``t`` as a sequence of ``(t_i, Y_i)`` pairs (``Y=None``);
        their durations may differ (they are aligned in normalised time). Time must be strictly
        increasing; each demo needs at least ``n_basis`` samples. The demonstrated start,
        goal and duration (means over demos) become the defaults of :meth:`rollout`.
        """
        demos = self._demos(t, Y)
        y0s, gs, taus, ranges = [], [], [], []
        for ti, Yi in demos:
            y0s.append(Yi[0])
            gs.append(Yi[-1])
            taus.append(ti[-1] - ti[0])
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
                target += np.multiply.outer(self.goal_gate(s), np.where(self._pastor, g - y0, 0.0))
            self.basis.normal_equations(s, target, A, XtT)
            TtT += np.einsum("ij,ij->j", target, target)
            n_rows += target.shape[0]
        import scipy.linalg  # noqa: PLC0415 - only fitting solves; the planner loading a model skips its import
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

    def _demos(self, t: npt.ArrayLike | Demos, Y: npt.ArrayLike | None
               ) -> list[tuple[np.ndarray, np.ndarray]]:
        # with Y, t is one demonstration's times; without, the sequence of (t_i, Y_i) pairs
        pairs = [(cast(npt.ArrayLike, t), Y)] if Y is not None else list(cast(Demos, t))
        if not pairs:
            raise ValueError("no demonstration given")
        out = []
        for i, (ti, Yi) in enumerate(pairs):
            tag = "" if len(pairs) == 1 else f" (demo {i})"
            ti = as_finite_array(f"t{tag}", ti, ndim=1)
            Yi = as_finite_array(f"Y{tag}", Yi)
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
            F += b0[:, None] * self.goal_gate(s)
        else:
            F += b0 * self.goal_gate(s)[:, None]
        return F

    # ------------------------------------------------------------------ rollout
    def rollout(
        self,
        *,
        y0: npt.ArrayLike | None = None,
        goal: npt.ArrayLike | None = None,
        tau: float | None = None,
        dt: float | None = None,
        yd0: npt.ArrayLike | None = None,
        duration: float | None = None,
        derivatives: bool = True,
    ) -> Trajectory:
        """Open-loop rollout on ``t = 0, dt, ..., duration`` (default ``duration = tau``).

        ``y0``/``goal``/``tau`` default to the demonstration's; ``dt`` defaults to 1 ms;
        ``yd0`` (dy/dt at t = 0) to zero. Unpacks as ``t, Y, Yd, Ydd``. With
        ``derivatives=False`` only the positions are computed (``yd`` and ``ydd`` are None):
        about half the work, for callers that need just the path.
        """
        from scipy.signal import lfilter  # noqa: PLC0415 - scipy.signal takes ~1 s to import, and the CLI and
        # the goal checks import this module without rolling out
        self.require_fitted()
        assert self.y0 is not None and self.goal is not None and self.tau is not None
        y0 = self.y0 if y0 is None else as_vector("y0", y0, self.n_dims)
        goal = self.goal if goal is None else as_vector("goal", goal, self.n_dims)
        tau = self.tau if tau is None else as_positive("tau", tau)
        dt = 1e-3 if dt is None else as_positive("dt", dt)
        duration = tau if duration is None else as_positive("duration", duration)
        yd0 = np.zeros(self.n_dims) if yd0 is None else as_vector("yd0", yd0, self.n_dims)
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
        # (n_dims, n): the single group's own arrays, or filled group by group
        YT: np.ndarray | None = None
        VT: np.ndarray | None = None
        if not single:
            YT = np.empty((self.n_dims, n))
            VT = np.empty((self.n_dims, n))
        for gi, (Kg, Dg) in enumerate(self._gain_groups):
            dims = self._group_dims[gi]
            Fg = FT if single else FT[dims]
            Fn = Fg[:, :n]
            p11, p12, p21, p22, a0, a1, b0, b1 = foh_coefficients(Kg, Dg, h)
            # w_k = x_k - G1 u_k obeys w_{k+1} = Phi w_k + Gh u_k (no direct term),
            # G1 = [a1, b1], Gh = Phi G1 + [a0, b0]
            gh0 = p11 * a1 + p12 * b1 + a0
            gh1 = p21 * a1 + p22 * b1 + b0
            w0z = (z0[dims] - a1 * Fg[:, 0])[:, None]
            w0v = (v0[dims] - b1 * Fg[:, 0])[:, None]
            e11, e12, e21, e22 = expm_spring_damper(Kg, Dg, hk)
            # forced part (zero initial state, input delayed by one sample): numerator of
            # C (qI - Phi)^-1 Gh for C = [1, 0]
            a = np.array([1.0, -(p11 + p22), p11 * p22 - p12 * p21])
            bz = np.array([0.0, gh0, p12 * gh1 - p22 * gh0])
            wz = lfilter(bz, a, Fg if derivatives else Fn, axis=-1)  # (m, n [+ 1])
            Yg = np.multiply(w0z, e11)
            Yg += w0v * e12
            Yg += wz[:, :n]
            Yg += a1 * Fn
            Yg += goal[dims][:, None]
            if single:
                YT = Yg
            else:
                assert YT is not None  # allocated above when not single
                YT[dims] = Yg
            if not derivatives:
                continue
            if p12 > 1e-5:  # forced v_k = (z_{k+1} - p11 z_k - gh0 u_k) / p12
                Vg = np.multiply(wz[:, :n], -p11 / p12)
                Vg += (1.0 / p12) * wz[:, 1:]
                Vg += (b1 - gh0 / p12) * Fn
            else:           # tiny dt/tau: that difference loses digits, filter v directly
                bv = np.array([0.0, gh1, p21 * gh0 - p11 * gh1])
                Vg = lfilter(bv, a, Fn, axis=-1)
                Vg += b1 * Fn
            # + homogeneous part exp(A t_k / tau) w0, closed form
            Vg += w0z * e21
            Vg += w0v * e22
            if single:
                VT = Vg
            else:
                assert VT is not None  # allocated above when not single
                VT[dims] = Vg
        assert YT is not None  # the loop ran over at least one gain group
        if not derivatives:
            return Trajectory(t, YT.T, None, None, s)
        assert VT is not None  # computed with the derivatives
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
    def reset(self, y0: npt.ArrayLike | None = None, goal: npt.ArrayLike | None = None,
              tau: float | None = None, yd0: npt.ArrayLike | None = None) -> None:
        """Start online execution at ``y0`` (default: demo start) with velocity ``yd0``."""
        self.require_fitted()
        assert self.y0 is not None and self.goal is not None and self.tau is not None
        y0 = self.y0.copy() if y0 is None else as_vector("y0", y0, self.n_dims)
        goal = self.goal.copy() if goal is None else as_vector("goal", goal, self.n_dims)
        tau = self.tau if tau is None else as_positive("tau", tau)
        yd0 = np.zeros(self.n_dims) if yd0 is None else as_vector("yd0", yd0, self.n_dims)
        self._online = OnlineState(self, y0, yd0, goal, tau)

    def set_goal(self, goal: npt.ArrayLike) -> None:
        """Change the goal during online execution (filtered: no jump in acceleration)."""
        self.online.set_goal(as_vector("goal", goal, self.n_dims))

    def set_tau(self, tau: float) -> None:
        """Change the duration during online execution (filtered)."""
        st = self.online
        st.tau_target = as_positive("tau", tau)

    @property
    def online(self) -> OnlineState:
        """The state of online execution (started by :meth:`reset`; RuntimeError before)."""
        if self._online is None:
            raise RuntimeError("call reset() before step()")
        return self._online

    def step(self, dt: float, error: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance online execution by ``dt`` seconds; returns views ``(y, yd, ydd)``.

        ``error`` (>= 0, e.g. tracking error norm in rad) slows the phase (phase stopping). The
        returned arrays are reused by the next call: copy them to keep them.
        """
        st = self.online
        st.advance(dt, error)
        return st.y, st.yd, st.ydd

    # ------------------------------------------------------------------ model file
    def to_dict(self) -> dict[str, Any]:
        self.require_fitted()
        assert self.weights is not None and self.y0 is not None and self.goal is not None
        assert self.amplitude is not None  # set with the weights, by fit() or from_dict()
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
            W = as_finite_array(f"{where}: weights", d["weights"], ndim=2)
            if W.shape != (dmp.n_dims, dmp.n_basis):
                raise ValueError(f"{where}: weights must be {dmp.n_dims} x {dmp.n_basis}, got {W.shape}")
            dmp.weights = W.T.copy()
            dmp.y0 = as_vector(f"{where}: demo.y0", demo["y0"], dmp.n_dims)
            dmp.goal = as_vector(f"{where}: demo.goal", demo["goal"], dmp.n_dims)
            dmp.tau = as_positive(f"{where}: demo.tau", demo["tau"])
            dmp.amplitude = as_vector(f"{where}: demo.amplitude", demo["amplitude"], dmp.n_dims)
            guarded = np.asarray(demo["guarded"], dtype=bool)
            if guarded.shape != (dmp.n_dims,):
                raise ValueError(f"{where}: demo.guarded must have {dmp.n_dims} entries")
            dmp.guarded = guarded
            basis = d["basis"]
            c = as_vector(f"{where}: basis.centres", basis["centres"], dmp.n_basis)
            h = as_vector(f"{where}: basis.widths", basis["widths"], dmp.n_basis)
            if not (np.allclose(c, dmp.basis.centres, rtol=1e-9) and np.allclose(h, dmp.basis.widths, rtol=1e-9)):
                raise ValueError(f"{where}: basis does not match n_basis/alpha_s/basis_overlap")
        except KeyError as exc:
            raise ValueError(f"{where}: missing field {exc}") from None
        except (TypeError, AttributeError) as exc:
            raise ValueError(f"{where}: malformed field: {exc}") from None
        return dmp

    def save(self, path: str | Path) -> None:
        write_model(path, MODEL_FORMAT_DMP, {"dmp": self.to_dict()}, EQUATIONS_TEXT)

    @classmethod
    def load(cls, path: str | Path) -> "DMP":
        doc = read_model(path, MODEL_FORMAT_DMP)
        return cls.from_dict(doc.get("dmp", {}) or {}, where=f"{path}")
