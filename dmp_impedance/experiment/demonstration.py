"""The built-in cutting demonstration: what the human tutor does in the paper's experiment.

No ROS imports. A vertical cut with Baxter's left gripper (the knife tip, pointing down):
rest above the block, approach, cut down through the block and a little past its bottom,
rest. The joint trajectory comes from inverse kinematics of a straight vertical line in the
base frame with a minimum-jerk timing law; the tutor's co-contraction (stiffness indicator
``p``, dimensionless in [0, 1]) rises from a relaxed level while approaching, peaks during the
cut and settles at the terminal value (0.65 in the paper).

Used by the interim ``dmp-impedance demo`` (learn directly from these arrays), by the
teleoperation stand-in that drives ``fake_baxter`` in position mode, and as the activation
profile of the synthetic sEMG of ``emg_publisher``. :func:`tutor_variations` gives the seeded
repetitions of ``dmp-impedance demo --demos N``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dmp_impedance.robot.baxter import NEUTRAL, LeftArm


def min_jerk(x: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 10x^3 - 15x^4 + 6x^5 on x in [0, 1] (clipped outside)."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x * x)


@dataclass(frozen=True)
class CutDemonstration:
    """Parameters of the demonstrated cut (base frame, metres, seconds).

    The knife tip moves from ``z_start`` down to ``z_end`` at ``(x, y)`` between ``t_rest`` and
    ``duration - t_rest``; ``p_rest`` -> peak ``p_peak`` -> terminal ``p_goal`` indicator.
    """

    x: float = 0.65
    y: float = 0.60
    z_start: float = 0.10
    z_end: float = -0.07
    duration: float = 8.0
    t_rest: float = 0.5
    p_rest: float = 0.2
    p_peak: float = 0.7
    p_goal: float = 0.65

    def timing(self, t: np.ndarray) -> np.ndarray:
        """Progress of the motion in [0, 1] at times ``t``."""
        span = self.duration - 2.0 * self.t_rest
        return min_jerk((np.asarray(t) - self.t_rest) / span)

    def tip_height(self, t: np.ndarray) -> np.ndarray:
        """Knife-tip height z(t) [m]."""
        return self.z_start + (self.z_end - self.z_start) * self.timing(t)

    def indicator(self, t: np.ndarray) -> np.ndarray:
        """Tutor's stiffness indicator p(t): relaxed, rising into the cut, peak, terminal value."""
        x = self.timing(t)
        rise = min_jerk(x / 0.45)                        # reaches the terminal level early in the cut
        bump = np.sin(np.pi * np.clip((x - 0.3) / 0.6, 0.0, 1.0)) ** 2  # co-contraction peak mid-cut
        return self.p_rest + (self.p_goal - self.p_rest) * rise + (self.p_peak - self.p_goal) * bump

    def joint_trajectory(self, t: np.ndarray, arm: LeftArm | None = None,
                         n_waypoints: int = 41) -> np.ndarray:
        """Joint positions (len(t), 7) [rad] along the vertical cut, knife pointing down."""
        arm = arm or LeftArm()
        t = np.asarray(t, dtype=float)
        tw = np.linspace(0.0, self.duration, n_waypoints)
        zw = self.tip_height(tw)
        R = np.diag([1.0, -1.0, -1.0])  # gripper z axis pointing down (-z of base)
        q_prev = NEUTRAL.copy()
        qw = np.empty((n_waypoints, 7))
        for i, z in enumerate(zw):
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = (self.x, self.y, z)
            q, ok = arm.inverse_kinematics(T, q_prev, free_yaw=True, iterations=500)
            if not ok:
                raise ValueError(f"cut demonstration: no IK solution at z = {z:.3f} m "
                                 f"(x = {self.x}, y = {self.y}); move the block into reach")
            qw[i] = q
            q_prev = q
        # clamped spline: zero velocity at both ends, as the timing law
        from scipy.interpolate import CubicSpline  # noqa: PLC0415 - ~0.35 s of CPU to import, only here

        return CubicSpline(tw, qw, axis=0, bc_type="clamped")(t)

    def sample(self, rate_hz: float = 1000.0, arm: LeftArm | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(t, q, p)`` sampled at ``rate_hz``: times (N,), joints (N, 7), indicator (N, 1)."""
        n = int(round(self.duration * rate_hz)) + 1
        t = np.linspace(0.0, self.duration, n)
        return t, self.joint_trajectory(t, arm), self.indicator(t)[:, None]


#: half-width of the tutor's repetition variability: each factor is drawn uniformly from
#: [1 - TUTOR_VARIATION, 1 + TUTOR_VARIATION] (standard deviation 0.08 / sqrt(3) = 4.6 %)
TUTOR_VARIATION = 0.08


@dataclass(frozen=True)
class TutorVariation:
    """How one repetition of the demonstration differs from the nominal tutor.

    ``duration_scale`` scales the motion (``duration - 2 t_rest``: the cut is faster or slower),
    ``start_scale`` the rest before it (the tutor starts a little earlier or later; the same rest
    follows the motion), ``emg_seed`` is the seed of the synthetic sEMG noise (``emg_publisher``'s
    ``seed``). Repetition 1 is the nominal tutor (factors exactly 1, the base seed), so
    ``--demos N`` extends ``--demos 1`` by N - 1 varied repetitions.
    """

    index: int
    duration_scale: float = 1.0
    start_scale: float = 1.0
    emg_seed: int = 1

    def apply(self, demo: CutDemonstration) -> CutDemonstration:
        """``demo`` with this repetition's timing (same path, same stiffness profile shape)."""
        if self.duration_scale == 1.0 and self.start_scale == 1.0:
            return demo
        from dataclasses import replace  # noqa: PLC0415

        motion = (demo.duration - 2.0 * demo.t_rest) * self.duration_scale
        t_rest = demo.t_rest * self.start_scale
        return replace(demo, duration=round(motion + 2.0 * t_rest, 6), t_rest=round(t_rest, 6))


def tutor_variations(n: int, seed: int = 1, spread: float = TUTOR_VARIATION) -> list[TutorVariation]:
    """The ``n`` repetitions of a run: 1 nominal, then ``n - 1`` with seeded timing factors.

    Deterministic in ``(seed, index)`` (``numpy.random.default_rng([seed, index])``), so the
    i-th repetition is the same whatever ``n``; the sEMG seed of repetition ``i`` is
    ``seed + i - 1``. Timing factors are uniform in ``[1 - spread, 1 + spread]``: a scale, not
    an offset, because the variability of a human's movement time grows in proportion to the
    movement time (Schmidt et al., "Motor-output variability", Psychol. Rev. 86(5), 1979).
    """
    if int(n) != n or n < 1:
        raise ValueError(f"the number of demonstrations must be a positive integer, got {n!r}")
    if not 0.0 <= spread < 1.0:
        raise ValueError(f"the timing spread must be in [0, 1), got {spread!r}")
    out = [TutorVariation(1, 1.0, 1.0, int(seed))]
    for i in range(2, int(n) + 1):
        d, s = np.random.default_rng([int(seed), i]).uniform(1.0 - spread, 1.0 + spread, 2)
        out.append(TutorVariation(i, round(float(d), 4), round(float(s), 4), int(seed) + i - 1))
    return out
