"""Discretisation: the transformation system is linear in ``(y, v)`` with input ``F(s(t))``; each step
uses its exact solution with ``F`` interpolated linearly between the step ends (first-order
hold), ``x_{k+1} = Phi x_k + (M0 - M1) F_k + M1 F_{k+1}``, ``Phi = exp(A dt/tau)``. This is exact for
the spring-damper part and agrees with a DOP853 solve of the ODE to ~1e-9 at dt = 1 ms.
:meth:`DMP.rollout` evaluates the same recursion for all samples at once (closed-form homogeneous
part + one IIR filter per gain group for the position; the velocity follows from consecutive
positions of the same recursion); :meth:`DMP.step` advances it online, sample by sample.

This module holds the per-step coefficients of that recursion (closed-form matrix exponential
of the spring-damper and the first-order-hold input matrices); :mod:`dmp_impedance.dmp.dmp`
(batch rollout) and :mod:`dmp_impedance.dmp.online` (online stepping) both evaluate it.
"""
from __future__ import annotations

import math
from typing import Any, overload

import numpy as np
import numpy.typing as npt

from dmp_impedance.typing_aliases import FloatArray


@overload
def expm_spring_damper(K: float, D: float, h: float) -> tuple[float, float, float, float]: ...
@overload
def expm_spring_damper(K: float, D: float, h: npt.NDArray[np.floating[Any]]
                       ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]: ...
def expm_spring_damper(K: float, D: float, h: float | npt.NDArray[np.floating[Any]]
                       ) -> tuple[float | FloatArray, float | FloatArray, float | FloatArray, float | FloatArray]:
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


def foh_coefficients(K: float, D: float, h: float) -> tuple[float, ...]:
    """Exact first-order-hold step of ``x' = A x + B u``, ``A = [[0,1],[-K,-D]]``, ``B = [0,1]``.

    ``h`` is the step in normalised time (dt / tau). Returns the 8 numbers
    ``(p11, p12, p21, p22, a0, a1, b0, b1)`` of
    ``y+ = p11 y + p12 v + a0 u_k + a1 u_{k+1}``, ``v+ = p21 y + p22 v + b0 u_k + b1 u_{k+1}``.
    Plain float arithmetic so that it can be recomputed every control cycle when tau changes.
    """
    p11, p12, p21, p22 = expm_spring_damper(K, D, float(h))
    # A^-1 = [[-D/K, -1/K], [1, 0]];  M0 = A^-1 (Phi - I) B;  M1 = M0 - A^-1 (h Phi - A^-1 (Phi - I)) B / h
    m0y = (-D * p12 - (p22 - 1.0)) / K
    m0v = p12
    r1 = h * p12 - m0y            # (h Phi - A^-1 (Phi - I)) B
    r2 = h * p22 - m0v
    m1y = m0y - (-D * r1 - r2) / K / h
    m1v = m0v - r1 / h
    return p11, p12, p21, p22, m0y - m1y, m1y, m0v - m1v, m1v
