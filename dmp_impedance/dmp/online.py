"""Online changes (:meth:`DMP.step`): goal and tau can change at any time; the values used by the
equations follow the requested ones through first-order filters (time constants
``goal_filter_time`` and ``tau_filter_time``), so ``y``, ``dy/dt`` and ``d2y/dt2`` stay continuous.
Phase stopping (temporal coupling): a tracking-error input ``e >= 0`` slows phase and dynamics
together, ``tau_eff = tau * (1 + phase_stop_gain * e)`` (passed through the same tau filter), i.e.
``tau_eff ds/dt = -alpha_s s``, ``tau_eff dy/dt = v``, ``tau_eff dv/dt = ...``; with a constant error
the path is the same, traversed more slowly, and it resumes when the error vanishes.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from dmp_impedance.dmp.discretization import foh_coefficients

if TYPE_CHECKING:
    from dmp_impedance.dmp.dmp import DMP


class OnlineState:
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
        # bound once: DMP.reset() checked require_fitted(), and a new fit() drops this state
        assert dmp.weights is not None
        self.weights: np.ndarray = dmp.weights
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
        np.multiply(self.weights, self.a1, out=self.W1[:, : self.n])
        self.W1[:, self.n] = 1.0

    def _forcing_at(self, s: float, out: np.ndarray) -> None:
        """``out = a1 * f(s) + b0 * gamma(s)`` (gamma: :meth:`DMP.goal_gate`)."""
        poly = self.poly
        poly[1] = s
        poly[2] = s * s
        np.dot(poly, self.E, out=self.buf)
        np.exp(self.buf, out=self.buf)
        np.dot(self.buf, self.W1, out=self.fw)
        np.multiply(self.fw_head, s / max(float(self.fw[self.n]), 1e-300), out=out)
        if self.has_pastor:
            np.multiply(self.b0, self.dmp.goal_gate(s), out=self.tmp)
            out += self.tmp

    def _coefficients(self, h: float, tau: float) -> None:
        """Build ``M`` (rows: y, v, dy/dt, d2y/dt2 of the next sample) for each gain group."""
        for gi, (_, K, D) in enumerate(self.groups):
            p11, p12, p21, p22, a0, a1, b0, b1 = foh_coefficients(K, D, h)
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
