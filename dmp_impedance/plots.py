"""Figures in the style of the paper's Fig. 5 (matplotlib, Agg backend; no ROS imports)."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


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


def plot_fig5(traces: Sequence[Trace], path: str | Path, title: str = "") -> Path:
    """Stiffness indicator profiles, endpoint z, z force and cut depth, one colour per trial."""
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
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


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
    fig.colorbar(im, ax=axes[0].tolist(), label="final depth / thickness (white line: cut through)")
    if title:
        fig.suptitle(title)
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
