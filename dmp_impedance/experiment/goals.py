"""Generalisation goals: read from ROS parameter files and validated against a learned skill.

No ROS imports. A goal file is a standard parameter file for ``dmp_planner``::

    dmp_planner:
      ros__parameters:
        goal_label: "p=0.9"
        stiffness_goal: [0.9]  # one indicator value, or one N m/rad value per joint
        joint_goal: []         # rad, one per joint; [] = the demonstrated goal
        tau: 0.0               # s; 0.0 = the demonstrated duration

The node declares the same names as parameters, so one file serves ``--params-file`` and
``dmp-impedance generalize --params``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
from dmp_impedance.suggest import closest_hint
from dmp_impedance.yaml_files import read_yaml_mapping

NODE_KEY = "dmp_planner"


@dataclass
class Goal:
    """A validated goal. Empty ``joint_goal``/``stiffness_goal`` and ``tau = 0`` mean 'as demonstrated'."""

    label: str = ""
    joint_goal: list[float] = field(default_factory=list)
    stiffness_goal: list[float] = field(default_factory=list)
    tau: float = 0.0

    def rollout_kwargs(self) -> dict[str, Any]:
        return {
            "q_goal": np.asarray(self.joint_goal) if self.joint_goal else None,
            "k_goal": np.asarray(self.stiffness_goal) if self.stiffness_goal else None,
            "tau": self.tau if self.tau > 0 else None,
        }


def goal_problem(skill: ImpedanceDMP, joint_goal: Sequence[float], stiffness_goal: Sequence[float],
                 tau: float, joint_limits: tuple[np.ndarray, np.ndarray] | None = None) -> str | None:
    """Reason why a goal is not acceptable for ``skill`` (or ``None``): lengths, finite values,
    joint limits, stiffness bounds, tau >= 0."""
    jg = list(joint_goal)
    kg = list(stiffness_goal)
    if jg and len(jg) != skill.n_joints:
        return f"joint_goal needs {skill.n_joints} values (or none), got {len(jg)}"
    if kg and len(kg) != skill.n_stiffness:
        if skill.n_stiffness == 1:
            return (f"stiffness_goal needs 1 value (or none), got {len(kg)}: this skill's stiffness is the "
                    "co-contraction indicator p (dimensionless); per-joint goals in N m/rad need a skill "
                    "trained on per-joint stiffness (dmp_planner stiffness_topic:=/stiffness/joint)")
        return (f"stiffness_goal needs {skill.n_stiffness} values in {skill.stiffness_units}, one per joint "
                f"(or none), got {len(kg)}")
    for name, vals in (("joint_goal", jg), ("stiffness_goal", kg)):
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in vals):
            return f"{name} must contain finite numbers, got {vals}"
    if not (isinstance(tau, (int, float)) and math.isfinite(tau) and tau >= 0.0):
        return f"tau must be finite and > 0 (0 = demonstrated), got {tau}"
    if jg and joint_limits is not None:
        lo, hi = joint_limits
        q = np.asarray(jg)
        bad = np.flatnonzero((q < lo) | (q > hi))
        if bad.size:
            i = int(bad[0])
            return (f"joint_goal[{i}] = {q[i]:.4f} rad ({skill.joint_names[i]}) outside the joint "
                    f"limits [{lo[i]:.4f}, {hi[i]:.4f}]")
    if kg:
        k = np.asarray(kg)
        bad = np.flatnonzero((k < skill.k_min) | (k > skill.k_max))
        if bad.size:
            i = int(bad[0])
            units = "(indicator, dimensionless)" if skill.stiffness_units == "1" else skill.stiffness_units
            return (f"stiffness_goal[{i}] = {k[i]} outside the stiffness bounds "
                    f"[{skill.k_min[i]}, {skill.k_max[i]}] {units}")
    return None


#: every parameter dmp_planner declares (a goal file is its parameter file); test_goals checks this
#: list against the node's declarations
PLANNER_PARAMETERS = ("model_path", "demo_bag", "model_out", "stiffness_topic", "n_basis", "mapping_file",
                      "goal_label", "joint_goal", "stiffness_goal", "tau", "setpoint_rate",
                      "phase_stop_threshold", "phase_stop_gain", "state_timeout", "autostart", "lockstep",
                      "use_sim_time")


def load_goal_file(path: str | Path) -> Goal:
    """Read one goal parameter file (``dmp_planner: ros__parameters: ...`` or ``/**:``)."""
    p = Path(path)
    doc = read_yaml_mapping(p, "goal file")
    section = doc.get(NODE_KEY, doc.get("/**", doc.get(f"/{NODE_KEY}")))
    if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
        raise ValueError(f"{p}: expected '{NODE_KEY}: ros__parameters: ...'")
    params = section["ros__parameters"]
    for key in params:
        if key not in PLANNER_PARAMETERS:
            raise ValueError(f"{p}: unknown parameter '{key}' for {NODE_KEY}{closest_hint(key, PLANNER_PARAMETERS)}")
    return Goal(
        label=str(params.get("goal_label", p.stem)),
        joint_goal=_floats(params.get("joint_goal", []), p, "joint_goal"),
        stiffness_goal=_floats(params.get("stiffness_goal", []), p, "stiffness_goal"),
        tau=_float(params.get("tau", 0.0), p, "tau"),
    )


def _floats(value: Any, p: Path, name: str) -> list[float]:
    if value is None:
        return []
    if not isinstance(value, list):
        value = [value]
    try:
        return [float(v) for v in value]
    except (TypeError, ValueError):
        raise ValueError(f"{p}: {name} must be a list of numbers, got {value!r}") from None


def _float(value: Any, p: Path, name: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{p}: {name} must be a number, got {value!r}") from None
