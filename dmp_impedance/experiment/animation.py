"""A trial as an animated GIF (matplotlib FuncAnimation + PillowWriter; no ROS imports).

The scene of each frame is a list of :class:`dmp_impedance.robot.markers.Shape` (from the bag's
``/robot/markers``, or rebuilt from its joint states with the same geometry) drawn in a side view
of the base frame, x (forward) against z (up): the arm links and joints, the knife blade, the
block with its cut, the contact force arrow (0.01 m/N) and the stiffness ellipsoid's shadow on the
x-z plane. Beside it, if the bag has them, the stiffness indicator p, the joint stiffness of s1 and
the contact force / cut depth over time with a cursor at the frame's instant.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.animation import FuncAnimation, PillowWriter
from matplotlib.patches import Ellipse, FancyArrow, Polygon

from dmp_impedance.robot import markers as mk
from dmp_impedance.robot.markers import Shape, rotation_from_quaternion

_XZ = [0, 2]


@dataclass
class Series:
    """One signal over time for the side panel: ``t`` [s] (trial time), values, axis label."""

    label: str
    t: np.ndarray
    y: np.ndarray
    color: str = "C0"


@dataclass
class Movie:
    """The frames to draw: trial time [s] and scene per frame, and the side-panel signals (one
    list per panel)."""

    t: np.ndarray
    scenes: list[list[Shape]]
    panels: list[list[Series]] = field(default_factory=list)
    title: str = ""


def box_corners(s: Shape) -> np.ndarray:
    """The 8 corners (8, 3) of a CUBE shape."""
    R = rotation_from_quaternion(s.orientation)
    half = 0.5 * np.asarray(s.scale)
    signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], dtype=float)
    return s.position + (signs * half) @ R.T


def hull_2d(points: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise) of 2-D points (Andrew's monotone chain)."""
    pts = sorted(map(tuple, np.round(points, 12)))
    if len(pts) <= 2:
        return np.array(pts)

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def ellipse_shadow(s: Shape) -> tuple[np.ndarray, float, float, float]:
    """The x-z projection of a SPHERE shape (an ellipsoid): centre, width, height, angle [deg]."""
    R = rotation_from_quaternion(s.orientation)
    A = R @ np.diag((0.5 * np.asarray(s.scale)) ** 2) @ R.T     # x^T A^-1 x <= 1
    w, V = np.linalg.eigh(A[np.ix_(_XZ, _XZ)])
    w = np.sqrt(np.maximum(w, 0.0))
    angle = float(np.degrees(np.arctan2(V[1, 1], V[0, 1])))
    return s.position[_XZ], 2 * float(w[1]), 2 * float(w[0]), angle


def scene_limits(scenes: Sequence[Sequence[Shape]]) -> tuple[tuple[float, float], tuple[float, float]]:
    pts = [s.points[:, _XZ] for sc in scenes for s in sc if s.ns == "arm" and len(s.points)]
    pts += [box_corners(s)[:, _XZ] for sc in scenes[:1] for s in sc if s.ns == "block" and s.visible]
    allp = np.vstack(pts) if pts else np.zeros((1, 2))
    lo, hi = allp.min(axis=0) - 0.08, allp.max(axis=0) + 0.08
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def draw_scene(ax: plt.Axes, scene: Sequence[Shape]) -> list:
    """Draw one scene on ``ax`` (x-z); returns the artists (removed before the next frame)."""
    out: list = []
    by = {s.ns: s for s in scene}
    for ns in ("block", "cut", "knife"):
        s = by.get(ns)
        if s is not None and s.visible:
            c = mk.COLORS[ns]
            poly = Polygon(hull_2d(box_corners(s)[:, _XZ]), closed=True, facecolor=c[:3],
                           alpha=max(c[3], 0.35) if ns != "knife" else 0.9, edgecolor="k", lw=0.5,
                           zorder={"block": 1, "cut": 2, "knife": 4}[ns])
            out.append(ax.add_patch(poly))
    s = by.get("stiffness")
    if s is not None and s.visible:
        centre, w, h, angle = ellipse_shadow(s)
        out.append(ax.add_patch(Ellipse(tuple(centre), w, h, angle=angle, facecolor=mk.COLORS["stiffness"][:3],
                                        alpha=0.25, edgecolor="C0", zorder=0.5)))
    s = by.get("arm")
    if s is not None and len(s.points):
        (line,) = ax.plot(s.points[:, 0], s.points[:, 2], "-", color=mk.COLORS["arm"][:3], lw=4,
                          solid_capstyle="round", zorder=5)
        out.append(line)
    s = by.get("joints")
    if s is not None and len(s.points):
        (dots,) = ax.plot(s.points[:, 0], s.points[:, 2], "o", color=mk.COLORS["joints"][:3], ms=4, zorder=6)
        out.append(dots)
    s = by.get("force")
    if s is not None and s.visible and len(s.points) == 2:
        a, b = s.points[0][_XZ], s.points[1][_XZ]
        d = b - a
        if np.hypot(*d) > 1e-4:
            out.append(ax.add_patch(FancyArrow(a[0], a[1], d[0], d[1], width=0.004, head_width=0.015,
                                               head_length=min(0.015, 0.5 * float(np.hypot(*d))),
                                               length_includes_head=True, color=mk.COLORS["force"][:3],
                                               zorder=7)))
    return out


def render_gif(movie: Movie, path: str | Path, *, fps: int = 10, size: tuple[int, int] = (640, 360),
               dpi: int = 80) -> Path:
    """Write ``movie`` as a GIF of ``len(movie.t)`` frames, ``size`` pixels (width, height)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(movie.scenes)
    if n == 0:
        raise ValueError("nothing to animate: no frames")
    fig = plt.figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    panels = [p for p in movie.panels if p]
    if panels:
        gs = fig.add_gridspec(len(panels), 2, width_ratios=(1.6, 1.0), left=0.08, right=0.97, bottom=0.1,
                              top=0.9, wspace=0.3, hspace=0.15)
        ax = fig.add_subplot(gs[:, 0])
        side = [fig.add_subplot(gs[i, 1]) for i in range(len(panels))]
    else:
        ax = fig.add_axes((0.1, 0.1, 0.85, 0.8))
        side = []
    (xl, zl) = scene_limits(movie.scenes)
    ax.set_xlim(*xl)
    ax.set_ylim(*zl)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("base x [m]", fontsize=7)
    ax.set_ylabel("base z [m]", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.grid(alpha=0.3)
    cursors = []
    for a, series in zip(side, panels):
        for s in series:
            a.plot(s.t, s.y, color=s.color, lw=1.0, label=s.label)
        a.tick_params(labelsize=6)
        a.legend(fontsize=6, loc="upper left", frameon=False)
        cursors.append(a.axvline(float(movie.t[0]), color="k", lw=0.8))
    for a in side[:-1]:
        a.tick_params(labelbottom=False)
    if side:
        side[-1].set_xlabel("t [s]", fontsize=7)
    clock = ax.set_title("", fontsize=8)
    drawn: list = []

    def update(i: int) -> list:
        for artist in drawn:
            artist.remove()
        drawn[:] = draw_scene(ax, movie.scenes[i])
        t = float(movie.t[i])
        for c in cursors:
            c.set_xdata([t, t])
        clock.set_text(f"{movie.title}   t = {t:5.2f} s   ({i + 1}/{n})".strip())
        return drawn + cursors + [clock]

    anim = FuncAnimation(fig, update, frames=n, blit=False, repeat=False)
    anim.save(str(path), writer=PillowWriter(fps=fps), dpi=dpi)
    plt.close(fig)
    return path
