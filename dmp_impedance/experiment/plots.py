"""Figures in the style of the paper's Fig. 5 (matplotlib, Agg backend; no ROS imports)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.layout_engine import ConstrainedLayoutEngine

if TYPE_CHECKING:
    from dmp_impedance.experiment.spread import Spread


@dataclass
class Trace:
    """One trial's signals on a common time axis ``t`` [s]. Optional ones are skipped if empty."""

    label: str
    t: np.ndarray
    indicator: np.ndarray                       # stiffness indicator p [-]
    z: np.ndarray | None = None                 # endpoint z [m]
    fz: np.ndarray | None = None                # contact force along z [N]
    depth: np.ndarray | None = None             # cut depth [m]
    t_signals: np.ndarray | None = None         # time axis of z/fz/depth if it differs from t
    extra: dict = field(default_factory=dict)


def _save(fig: Any, note: str | None, path: str | Path) -> Path:
    """Put ``note`` (small, at the bottom) under the figure, save it at 110 dpi, close it."""
    if note:
        fig.text(0.01, 0.0, note, fontsize=7, va="bottom", ha="left", wrap=True)
        engine = fig.get_layout_engine()
        assert isinstance(engine, ConstrainedLayoutEngine)  # subplots(constrained_layout=True)
        engine.set(rect=(0, 0.04, 1, 0.96))
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

def plot_fig5(traces: Sequence[Trace], path: str | Path, title: str = "", *, thickness: float | None = None,
              note: str = "") -> Path:
    """Stiffness indicator profiles, endpoint z, z force and cut depth, one colour per trial.

    ``thickness`` [m] draws the block thickness on the depth panel (reaching it = cut through);
    a trace's ``extra["outcome"]`` (e.g. "stalled at 38.2 mm") is written at its end; ``note``
    goes under the figure (e.g. what ends a trial).
    """
    panels = [("indicator", "stiffness indicator p [-]", 1.0)]
    if any(tr.z is not None for tr in traces):
        panels.append(("z", "endpoint z [cm]", 100.0))
    if any(tr.fz is not None for tr in traces):
        panels.append(("fz", "z force [N]", 1.0))
    if any(tr.depth is not None for tr in traces):
        panels.append(("depth", "cut depth [mm]", 1000.0))
    fig, axes = plt.subplots(len(panels), 1, figsize=(7.5, 2.3 * len(panels)), sharex=True,
                             constrained_layout=True)
    axes = np.atleast_1d(axes)
    for ax, (key, ylabel, scale) in zip(axes, panels):
        for i, tr in enumerate(traces):
            y = getattr(tr, key)
            if y is None or len(y) == 0:
                continue
            tt = tr.t if key == "indicator" or tr.t_signals is None else tr.t_signals
            ax.plot(tt, np.asarray(y) * scale, color=f"C{i}", label=tr.label, lw=1.5)
            if key == "depth" and tr.extra.get("outcome") and len(tt):
                ax.annotate(str(tr.extra["outcome"]), (tt[-1], float(np.asarray(y)[-1]) * scale),
                            textcoords="offset points", xytext=(-4, -11 - 9 * i), ha="right",
                            color=f"C{i}", fontsize=8)
        if key == "depth" and thickness is not None:
            ax.axhline(thickness * scale, color="k", ls="--", lw=1.0)
            ax.annotate("block thickness: cut through", (0.01, thickness * scale), xycoords=("axes fraction", "data"),
                        textcoords="offset points", xytext=(0, 3), fontsize=8)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    return _save(fig, note, path)


@dataclass
class PhasePanel:
    """One object's phase diagram: final depth / thickness over goal indicator x toughness."""

    title: str
    goals: np.ndarray                   # (n_p,) indicator
    toughness: np.ndarray               # (n_g,) J/m^2
    progress: np.ndarray                # (n_g, n_p) final depth / thickness in [0, 1]
    success: np.ndarray                 # (n_g, n_p) bool
    own_toughness: float                # the object's toughness [J/m^2]
    marked_goals: Sequence[float] = ()


def plot_phase_diagram(panels: Sequence[PhasePanel], path: str | Path, title: str = "") -> Path:
    """Success boundary and final depth over goal indicator x material toughness, one panel per object."""
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 4.4), constrained_layout=True,
                             squeeze=False)
    im = None
    for ax, pn in zip(axes[0], panels):
        im = ax.pcolormesh(pn.goals, pn.toughness, pn.progress, shading="nearest", cmap="viridis",
                           vmin=0.0, vmax=1.0)
        if pn.success.any() and not pn.success.all():
            ax.contour(pn.goals, pn.toughness, pn.success.astype(float), levels=[0.5], colors="w",
                       linewidths=2.0)
        ax.set_yscale("log")
        ax.axhline(pn.own_toughness, color="r", lw=1.0, ls="--")
        for g in pn.marked_goals:
            ax.plot([g], [pn.own_toughness], "o", color="r", mfc="w", ms=7)
            ax.annotate(f"{g:.2f}", (g, pn.own_toughness), textcoords="offset points", xytext=(0, 8),
                        ha="center", color="w", fontsize=8)
        ax.set_xlabel("goal stiffness indicator p [-]")
        ax.set_ylabel("toughness G_c [J/m$^2$]")
        ax.set_title(pn.title, fontsize=9)
    assert im is not None  # at least one panel
    fig.colorbar(im, ax=axes[0].tolist(), label="final depth / thickness (white line: cut through)")
    if title:
        fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_stiffness_ellipses(stiffness: dict[str, np.ndarray], path: str | Path, title: str = "") -> Path:
    """Endpoint stiffness ellipses (translational 3x3 blocks [N/m]) in the x-z and y-z planes.

    Each ellipse is the force for a unit-displacement circle, ``f = K_x u`` with ``|u| = 1`` in
    the plane (the other coordinate held), drawn in N/m; one colour per entry of ``stiffness``.
    """
    fig, axes = plt.subplots(1, 2, figsize=(9.5, 4.4), constrained_layout=True)
    ang = np.linspace(0.0, 2.0 * np.pi, 200)
    lim = 0.0
    for ax, (i, j, name) in zip(axes, ((0, 2, "x"), (1, 2, "y"))):
        for c, (label, K) in enumerate(stiffness.items()):
            K2 = np.asarray(K)[np.ix_([i, j], [i, j])]
            u = np.vstack([np.cos(ang), np.sin(ang)])
            f = K2 @ u
            lim = max(lim, float(np.abs(f).max()))
            ax.plot(f[0], f[1], color=f"C{c}", label=label, lw=1.6)
        ax.set_xlabel(f"{name}  [N/m]")
        ax.set_ylabel("z  [N/m]")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_title(f"{name}-z plane", fontsize=9)
    for ax in axes:
        ax.set_xlim(-1.1 * lim, 1.1 * lim)
        ax.set_ylim(-1.1 * lim, 1.1 * lim)
    axes[0].legend(fontsize=8, loc="upper left")
    if title:
        fig.suptitle(title, fontsize=10)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_profiles_outcomes(rows: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray, bool]],
                           path: str | Path, thickness: float, title: str = "") -> Path:
    """Cut depth and vertical force over time, one line per ``(label, t, depth, force, success)``."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 5.6), sharex=True, constrained_layout=True)
    for i, (label, t, depth, force, ok) in enumerate(rows):
        ls = "-" if label.startswith("p =") else "--"
        tag = f"{label} ({'cut through' if ok else 'stalled'})"
        axes[0].plot(t, np.asarray(depth) * 1e3, ls, color=f"C{i}", label=tag, lw=1.5)
        axes[1].plot(t, force, ls, color=f"C{i}", lw=1.2)
    axes[0].axhline(thickness * 1e3, color="k", lw=1.0, ls=":")
    axes[0].set_ylabel("cut depth [mm]")
    axes[1].set_ylabel("z force [N]")
    axes[1].set_xlabel("time from plan start [s]")
    axes[0].legend(fontsize=7, loc="upper left")
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        axes[0].set_title(title, fontsize=9)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_demonstrations(stiffness: "Spread", joints: "Spread", path: str | Path, *,
                        joint_names: Sequence[str] = (), title: str = "", note: str = "") -> Path:
    """Several demonstrations on the normalised time: each demonstration (thin), their mean
    +- std band (shaded), the learned profile (bold) — the stiffness indicator above, the joints
    below as deviations from the demonstrations' mean (mrad; one band per joint)."""
    fig, axes = plt.subplots(2, 1, figsize=(7.5, 6.4), sharex=True, constrained_layout=True)
    u = stiffness.u
    ax = axes[0]
    for i, d in enumerate(stiffness.demos):
        ax.plot(u, d[:, 0], color="0.55", lw=0.8, label="demonstrations" if i == 0 else None)
    m, s = stiffness.mean[:, 0], stiffness.std[:, 0]
    ax.fill_between(u, m - s, m + s, color="C0", alpha=0.25, lw=0,
                    label=f"mean +- std of {len(stiffness.demos)} demonstrations")
    ax.plot(u, m, color="C0", lw=1.0, ls="--", label="their mean")
    ax.plot(u, stiffness.learned[:, 0], color="C3", lw=1.8,
            label=f"learned (mean tau): RMS to the mean {stiffness.learned_rms_to_mean:.4f}, "
                  f"{100 * stiffness.within_band:.0f} % within the band")
    ax.set_ylabel("stiffness indicator p [-]")
    ax.legend(fontsize=7, loc="lower right")
    ax = axes[1]   # joints: the deviation from the demonstrations' mean (the spread is ~mrad)
    for j in range(joints.mean.shape[1]):
        for d in joints.demos:
            ax.plot(u, 1e3 * (d[:, j] - joints.mean[:, j]), color="0.6", lw=0.6)
        ax.fill_between(u, -1e3 * joints.std[:, j], 1e3 * joints.std[:, j], color=f"C{j}", alpha=0.15, lw=0)
        name = joint_names[j] if j < len(joint_names) else f"joint {j}"
        ax.plot(u, 1e3 * (joints.learned[:, j] - joints.mean[:, j]), color=f"C{j}", lw=1.4, label=name)
    ax.set_ylabel("joint - demonstrations' mean [mrad]")
    ax.set_xlabel("normalised time t / T (phase s = exp(-alpha_s t / T))")
    ax.legend(fontsize=7, ncol=4, loc="best",
              title=f"learned (RMS to the mean {1e3 * joints.learned_rms_to_mean:.2f} mrad); grey: "
                    f"demonstrations; bands: +- std", title_fontsize=7)
    for ax in axes:
        ax.grid(alpha=0.3)
    if title:
        axes[0].set_title(title, fontsize=9)
    return _save(fig, note, path)
