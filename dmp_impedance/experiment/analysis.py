"""Outcome of a trial from its bag (:func:`analyse_trial` -> :class:`TrialResult`): success,
final depth, peak z force, duration, and the time series of the figures."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dmp_impedance import topics
from dmp_impedance.experiment.goals import Goal


@dataclass
class TrialResult:
    goal_file: str
    label: str
    goal_stiffness_indicator: float
    success: bool
    final_depth_m: float
    thickness_m: float
    peak_force_z_n: float
    duration_s: float
    bag: str
    series: dict[str, Any] = field(default_factory=dict, repr=False)
    #: the same plan in the offline 1 kHz simulation (dmp_impedance.cut_prediction)
    offline_success: bool | None = None
    offline_final_depth_m: float = math.nan


def bag_series(bag: Path, topic: str, names: Sequence[str] | None = None
            ) -> tuple[np.ndarray, list[str], np.ndarray]:
    """(stamps [s], names, values (M, n)) of a JointState named-vector topic in a bag; the
    columns are ``names`` (default: those of the first message), looked up by name."""
    return bag_series_many(bag, {topic: names})[topic]


def bag_series_many(bag: Path, wanted: dict[str, Sequence[str] | None]
                    ) -> dict[str, tuple[np.ndarray, list[str], np.ndarray]]:
    """:func:`bag_series` of each topic of ``wanted`` (topic -> names, None: those of its first
    message) in one pass over the bag (each pass decompresses every chunk that holds one of them)."""
    from dmp_impedance.bags.reader import read_messages
    from dmp_impedance.wire.msgdefs import jazzy_typestore

    ts = jazzy_typestore()   # built once per process
    acc: dict[str, tuple[list[float], list[str], list[np.ndarray]]] = {
        topic: ([], list(names) if names else [], []) for topic, names in wanted.items()}
    for topic, type_name, _, data in read_messages(bag, list(wanted)):
        t, names, rows = acc[topic]
        m: Any = ts.deserialize_cdr(data, type_name)
        msg_names = list(m.name)
        if not names:
            names.extend(msg_names)
        if len(m.position) != len(msg_names) or not set(names) <= set(msg_names):
            continue
        t.append(m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec)
        rows.append(np.asarray(m.position, dtype=float)[[msg_names.index(n) for n in names]])
    out = {}
    for topic, (t, names, rows) in acc.items():
        out[topic] = ((np.asarray(t), names, np.vstack(rows)) if rows else
                      (np.zeros(0), names, np.zeros((0, len(names)))))
    return out


def analyse_trial(bag: Path, goal: Goal, goal_file: Path, t_start: float,
                  settle: float | None = None) -> TrialResult:
    """Outcome of one trial bag; t = 0 at the plan's first setpoint. With ``settle``, the trial
    ends ``settle`` s (sim time) after the plan's phase ran out (the first /dmp/progress of 1),
    whatever was recorded after that (the recording stops at a wall-clock moment)."""
    wanted: dict[str, Sequence[str] | None] = {topics.TASK_STATE: None, topics.PLAN_STIFFNESS_INDICATOR: None}
    if settle is not None:
        wanted[topics.PLAN_PROGRESS] = ["progress"]
    got = bag_series_many(bag, wanted)   # one pass over the bag
    tt, names, task = got[topics.TASK_STATE]
    if len(tt) == 0:
        raise RuntimeError(f"trial bag {bag} holds no {topics.TASK_STATE} messages")
    col = {n: i for i, n in enumerate(names)}
    tp, _, p = got[topics.PLAN_STIFFNESS_INDICATOR]
    t0 = tp[0] if len(tp) else t_start
    if settle is not None:
        tg, _, prog = got[topics.PLAN_PROGRESS]
        done = tg[prog[:, 0] >= 1.0] if len(tg) else tg
        if len(done):
            end = done[0] + settle + 1e-6
            tt, task = tt[tt <= end], task[tt <= end]
            tp, p = tp[tp <= end], p[tp <= end]
    success = bool(task[-1, col["success"]] > 0.5)
    keep = tt - t0 >= -1.0          # 1 s before the plan starts, for the figures
    tt, task = tt[keep], task[keep]
    force = task[:, col["force_z"]]
    series = {
        "t_task": (tt - t0).tolist(), "tip_z": task[:, col["tip_z"]].tolist(), "force_z": force.tolist(),
        "depth": task[:, col["depth"]].tolist(), "t_plan": (tp - t0).tolist(),
        "indicator": p[:, 0].tolist() if len(tp) else [],
    }
    return TrialResult(
        goal_file=goal_file.name, label=goal.label,
        goal_stiffness_indicator=float(goal.stiffness_goal[0]) if goal.stiffness_goal else math.nan,
        success=success, final_depth_m=float(task[-1, col["depth"]]),
        thickness_m=float(task[-1, col["thickness"]]),
        peak_force_z_n=float(np.max(np.abs(force))) if len(force) else 0.0,
        duration_s=float(tt[-1] - t0), bag=str(bag.name), series=series)
