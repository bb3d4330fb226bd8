"""How the learned profile compares with the spread of several demonstrations (no ROS imports).

Demonstrations of different durations are compared on the **phase** in its linear form, the
normalised time ``u = (t - t_0) / T`` in [0, 1] (the DMP's phase is ``s = exp(-alpha_s u)``, so
equal ``u`` is equal ``s``): each signal is resampled linearly onto ``n`` equidistant ``u``.
Over the demonstrations, at each ``u``: the mean and the sample standard deviation (``ddof=1``);
the **band** is ``mean +- std``. The learned profile (the model reproduced at its own, mean, tau
from its own, mean, start to its mean goal) is resampled the same way and reported as

* ``learned_rms_to_mean``: RMS over ``u`` (and dimensions) of ``learned - mean``;
* ``demo_rms_to_mean``: the same for each demonstration (how far a single demonstration is from
  the mean), and their mean ``demo_rms_to_mean_mean``: a learned profile closer to the mean
  than a typical demonstration averages the repetitions instead of following one of them;
* ``within_band``: the fraction of samples where ``|learned - mean| <= std + tol``;
* ``std_mean`` / ``std_max``: the band's mean and largest half-width.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import numpy.typing as npt

PHASE_SAMPLES = 101   # u = 0, 0.01, ..., 1


def resample_on_phase(t: npt.ArrayLike, x: npt.ArrayLike, n: int = PHASE_SAMPLES) -> np.ndarray:
    """``x`` (N,) or (N, d) sampled at times ``t`` (N,), linearly resampled at ``n`` equidistant
    normalised times ``u = (t - t_0) / (t_end - t_0)`` in [0, 1] -> (n, d)."""
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if t.ndim != 1 or x.ndim != 2 or len(t) != len(x) or len(t) < 2:
        raise ValueError(f"resample_on_phase: need t (N,) and x (N, d), N >= 2; got {t.shape}, {x.shape}")
    if n < 2:
        raise ValueError(f"resample_on_phase: n must be >= 2, got {n}")
    span = t[-1] - t[0]
    if not span > 0:
        raise ValueError("resample_on_phase: the signal has zero duration")
    u = (t - t[0]) / span
    grid = np.linspace(0.0, 1.0, n)
    return np.column_stack([np.interp(grid, u, x[:, j]) for j in range(x.shape[1])])


@dataclass
class Spread:
    """Demonstrations (n_demos, n, d), their mean and std (n, d) and the learned profile (n, d)
    on the normalised time ``u`` (n,); ``tol`` widens the band for :attr:`within_band`."""

    u: np.ndarray
    demos: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    learned: np.ndarray
    tol: float = 0.0

    @property
    def learned_rms_to_mean(self) -> float:
        return float(np.sqrt(np.mean((self.learned - self.mean) ** 2)))

    @property
    def demo_rms_to_mean(self) -> list[float]:
        return [float(np.sqrt(np.mean((d - self.mean) ** 2))) for d in self.demos]

    @property
    def within_band(self) -> float:
        return float(np.mean(np.abs(self.learned - self.mean) <= self.std + self.tol))

    def describe(self, what: str, unit: str = "") -> str:
        """One line for people: the band, the learned profile against the mean."""
        st = self.stats(3)
        return (f"{what}: demonstrations' std {st['std_mean']:.3g}{unit} (max {st['std_max']:.3g}), learned "
                f"RMS to their mean {st['learned_rms_to_mean']:.3g}{unit} (a demonstration's "
                f"{st['demo_rms_to_mean_mean']:.3g}), {100 * self.within_band:.0f} % within mean +- std")

    def stats(self, digits: int = 5) -> dict[str, Any]:
        """The summary numbers (rounded to ``digits`` significant digits) for summary.json."""
        def r(v: float) -> float:
            return float(f"{v:.{digits}g}")
        demo_rms = self.demo_rms_to_mean
        return {
            "n_demonstrations": int(self.demos.shape[0]),
            "phase_samples": int(len(self.u)),
            "std_mean": r(float(np.mean(self.std))),
            "std_max": r(float(np.max(self.std))),
            "learned_rms_to_mean": r(self.learned_rms_to_mean),
            "demo_rms_to_mean": [r(v) for v in demo_rms],
            "demo_rms_to_mean_mean": r(float(np.mean(demo_rms))),
            "within_band": r(self.within_band),
            "band_tolerance": self.tol,
        }


def spread(demos: Sequence[tuple[npt.ArrayLike, npt.ArrayLike]], learned: tuple[npt.ArrayLike, npt.ArrayLike],
           *, n: int = PHASE_SAMPLES, tol: float = 0.0) -> Spread:
    """The :class:`Spread` of ``demos`` (``(t_i, x_i)`` pairs, any durations) around their mean
    and of ``learned`` (``(t, x)``) against it, on the normalised time."""
    if len(demos) < 1:
        raise ValueError("spread: no demonstration given")
    stack = np.stack([resample_on_phase(t, x, n) for t, x in demos])
    lt, lx = learned
    lrn = resample_on_phase(lt, lx, n)
    if lrn.shape[1] != stack.shape[2]:
        raise ValueError(f"spread: the learned profile has {lrn.shape[1]} dimensions, the "
                         f"demonstrations {stack.shape[2]}")
    mean = stack.mean(axis=0)
    std = stack.std(axis=0, ddof=1) if len(stack) > 1 else np.zeros_like(mean)
    return Spread(np.linspace(0.0, 1.0, n), stack, mean, std, lrn, float(tol))


def skill_spread(demos: Sequence[Any], skill: Any, *, n: int = PHASE_SAMPLES, dt: float = 0.01
                 ) -> tuple[Spread, Spread]:
    """Stiffness and joint :class:`Spread` of training demonstrations (``Demonstration``:
    ``t``, ``q``, ``k``) around a skill trained on them (an ``ImpedanceDMP``), reproduced with
    its defaults: mean start, mean goal, mean tau. Returns ``(stiffness, joints)``."""
    plan = skill.rollout(dt=dt, derivatives=False)
    k = spread([(d.t, np.clip(d.k, skill.k_min, skill.k_max)) for d in demos], (plan.t, plan.k), n=n)
    q = spread([(d.t, d.q) for d in demos], (plan.t, plan.q), n=n)
    return k, q
