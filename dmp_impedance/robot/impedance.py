r"""Joint impedance law for Baxter's torque mode, damping design and safety clamps (no ROS).

Control law (per joint ``j``, every control period ``dt``)::

    q_d*   = q_d + qd_d * clip(t - t_sp, 0, max_extrapolation)     setpoint advanced to now
    K      = clip(K_prev + clip(K_cmd - K_prev, -r dt, r dt), K_min, K_max)   rate-limited stiffness
    D      = 2 * zeta * sqrt(K * M_jj(q))       (or fixed per-joint damping, N m s/rad)
    tau    = clip(K (q_d* - q) + D (qd_d - qd), -tau_max, tau_max)

``M_jj`` is the diagonal of the arm's joint-space inertia (Pinocchio CRBA, rotor inertia
included), refreshed every ``inertia_period`` control cycles. Gravity is not in the law: Baxter
(and ``fake_baxter``) add gravity compensation to torque-mode commands while enabled. The
stiffness bounds, rate limit and safe stiffness come from the one mapping file
(``config/stiffness_mapping.yaml``, :mod:`dmp_impedance.robot.stiffness_map`).

Safety: any non-finite input makes :meth:`JointImpedanceLaw.torque` return ``None`` (the caller
must not command); the torque is always finite and within ``[-tau_max, tau_max]``.
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np

from dmp_impedance.robot.stiffness_map import StiffnessMapping

# the hot path (every control period) uses ufuncs with output buffers and reductions without
# ndarray.all()'s / np.clip's Python-level wrappers (~1-3 us each here); np.clip(x, lo, hi) is
# maximum then minimum, so the results are the same bit for bit
_all = np.logical_and.reduce


class JointImpedanceLaw:
    """Stateful joint impedance law with rate-limited, clamped stiffness (preallocated)."""

    def __init__(
        self,
        mapping: StiffnessMapping,
        effort_limit: np.ndarray,
        *,
        damping_ratio: float = 0.7,
        damping: np.ndarray | None = None,
        inertia_diag: Callable[[np.ndarray], np.ndarray] | None = None,
        inertia_period: int = 10,
        max_extrapolation: float = 0.02,
    ) -> None:
        n = mapping.n_joints
        self.n = n
        self.mapping = mapping
        self.k_min, self.k_max = mapping.k_min.astype(float), mapping.k_max.astype(float)
        self.k_safe = mapping.k_safe.astype(float)
        self.max_rate = mapping.max_rate.astype(float)
        self.tau_max = np.asarray(effort_limit, dtype=float).copy()
        if self.tau_max.shape != (n,) or np.any(self.tau_max <= 0) or not np.all(np.isfinite(self.tau_max)):
            raise ValueError(f"effort_limit needs {n} finite positive values")
        if not (math.isfinite(damping_ratio) and damping_ratio >= 0):
            raise ValueError(f"damping_ratio must be finite and >= 0, got {damping_ratio}")
        self.damping_ratio = float(damping_ratio)
        self.fixed_damping = None if damping is None or len(damping) == 0 else np.asarray(damping, float)
        if self.fixed_damping is not None and (self.fixed_damping.shape != (n,) or
                                               np.any(self.fixed_damping < 0) or
                                               not np.all(np.isfinite(self.fixed_damping))):
            raise ValueError(f"damping needs {n} finite values >= 0 (or none)")
        if self.fixed_damping is None and inertia_diag is None:
            raise ValueError("damping_ratio design needs the arm's inertia (inertia_diag)")
        self.inertia_diag = inertia_diag
        self.inertia_period = max(1, int(inertia_period))
        self.max_extrapolation = float(max_extrapolation)
        # state
        self.K = self.k_safe.copy()
        self.D = np.zeros(n)
        self.M = np.ones(n)
        self._cycle = 0
        # work buffers
        self._e = np.empty(n)
        self._ed = np.empty(n)
        self._tmp = np.empty(n)
        self._step = np.empty(n)
        self._nstep = np.empty(n)
        self._neg_tau_max = -self.tau_max
        self.tau = np.zeros(n)

    def reset(self, k: np.ndarray | None = None) -> None:
        """Set the current stiffness (default: the safe stiffness) without rate limiting."""
        self.K[:] = self.k_safe if k is None else np.clip(k, self.k_min, self.k_max)
        self._cycle = 0

    def update_stiffness(self, k_cmd: np.ndarray, dt: float) -> np.ndarray:
        """Move ``K`` toward ``k_cmd`` by at most ``max_rate * dt``; clamp to the bounds."""
        tmp, step, nstep, K = self._tmp, self._step, self._nstep, self.K
        np.maximum(k_cmd, self.k_min, out=tmp)
        np.minimum(tmp, self.k_max, out=tmp)
        tmp -= K
        np.multiply(self.max_rate, dt, out=step)
        np.negative(step, out=nstep)
        np.maximum(tmp, nstep, out=tmp)
        np.minimum(tmp, step, out=tmp)
        K += tmp
        np.maximum(K, self.k_min, out=K)
        np.minimum(K, self.k_max, out=K)
        return K

    def torque(self, q: np.ndarray, qd: np.ndarray, q_d: np.ndarray, qd_d: np.ndarray,
               k_cmd: np.ndarray, dt: float, lead: float = 0.0) -> np.ndarray | None:
        """Torque [N m] for the measured ``q`` [rad], ``qd`` [rad/s], setpoint ``q_d``, ``qd_d``,
        commanded stiffness ``k_cmd`` [N m/rad], control period ``dt`` [s] and ``lead`` = time
        since the setpoint's stamp [s]. Returns a view of the internal buffer, or ``None`` when
        any input is not finite."""
        if not (math.isfinite(dt) and math.isfinite(lead) and _all(np.isfinite(q)) and _all(np.isfinite(qd))
                and _all(np.isfinite(q_d)) and _all(np.isfinite(qd_d)) and _all(np.isfinite(k_cmd))):
            return None
        K = self.update_stiffness(k_cmd, dt)
        if self.fixed_damping is not None:
            self.D[:] = self.fixed_damping
        else:
            if self._cycle % self.inertia_period == 0:
                inertia_diag = self.inertia_diag
                assert inertia_diag is not None  # __init__: required without fixed damping
                m = inertia_diag(q)
                if _all(np.isfinite(m)):
                    np.maximum(m, 1e-6, out=self.M)
            np.multiply(K, self.M, out=self.D)
            np.sqrt(self.D, out=self.D)
            self.D *= 2.0 * self.damping_ratio
        self._cycle += 1
        e, ed = self._e, self._ed
        np.multiply(qd_d, min(max(lead, 0.0), self.max_extrapolation), out=e)
        e += q_d
        e -= q
        np.subtract(qd_d, qd, out=ed)
        np.multiply(K, e, out=self.tau)
        ed *= self.D
        self.tau += ed
        np.maximum(self.tau, self._neg_tau_max, out=self.tau)
        np.minimum(self.tau, self.tau_max, out=self.tau)
        return self.tau


def critical_damping(K: np.ndarray, M_diag: np.ndarray, ratio: float = 1.0) -> np.ndarray:
    """``D = 2 ratio sqrt(K M)`` per joint (decoupled approximation) [N m s/rad]."""
    return 2.0 * ratio * np.sqrt(np.asarray(K) * np.asarray(M_diag))
