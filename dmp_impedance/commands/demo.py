"""``dmp-impedance demo``: the main job.

Offline stage (this module): learn the built-in cutting demonstration (joint trajectory + the
tutor's stiffness indicator) as one ImpedanceDMP, generalise the stiffness goal to the goal
files (``config/goals/cut_*.yaml``: 0.65 demonstrated, 0.8, 0.9), and write the model, the
plans (CSV), a summary and a figure of the stiffness profiles and the planned knife height.
"""
from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from dmp_impedance.cli import CliError
from dmp_impedance.goals import Goal, goal_problem, load_goal_file
from dmp_impedance.resources import config_path

DEFAULT_GOALS = ("cut_demo.yaml", "cut_firm.yaml", "cut_hard.yaml")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the paper's experiment end to end with defaults",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("dmp_impedance_demo"),
                   help="output directory (default: ./dmp_impedance_demo)")
    p.add_argument("--params", type=Path, action="append", default=None, metavar="FILE",
                   help="goal parameter file (repeatable; default: config/goals/cut_{demo,firm,hard}.yaml)")
    p.set_defaults(func=run)


def goal_files(args: argparse.Namespace) -> list[Path]:
    files = args.params or [config_path("goals", name) for name in DEFAULT_GOALS]
    for f in files:
        if not Path(f).is_file():
            raise CliError(f"goal file not found: {f}")
    return [Path(f) for f in files]


def run(args: argparse.Namespace) -> int:
    from dmp_impedance.baxter import LeftArm, POSITION_LOWER, POSITION_UPPER
    from dmp_impedance.demonstration import CutDemonstration
    from dmp_impedance.dmp import ImpedanceDMP
    from dmp_impedance.plots import Trace, plot_fig5

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    files = goal_files(args)
    goals: list[Goal] = [load_goal_file(f) for f in files]
    (out / "params").mkdir(exist_ok=True)
    for f in files:
        shutil.copy2(f, out / "params" / f.name)

    arm = LeftArm()
    demo = CutDemonstration()
    t0 = time.perf_counter()
    t, q, p = demo.sample(1000.0, arm)
    skill = ImpedanceDMP(7, 1, 50, joint_names=list(arm.joint_names),
                         stiffness_names=["stiffness_indicator"]).fit(t, q, p)
    skill.save(out / "model.yaml")
    print(f"[demo] learned {skill.n_joints} joints + {skill.n_stiffness} stiffness from a "
          f"{t[-1]:.1f} s demonstration ({1e3 * (time.perf_counter() - t0):.0f} ms)")

    traces, rows = [], []
    for goal, f in zip(goals, files):
        reason = goal_problem(skill, goal.joint_goal, goal.stiffness_goal, goal.tau,
                              (POSITION_LOWER, POSITION_UPPER))
        if reason:
            raise CliError(f"{f}: {reason}")
        plan = skill.rollout(dt=1e-3, **goal.rollout_kwargs())
        z = np.array([arm.fk(qq)[2, 3] for qq in plan.q[::10]])
        traces.append(Trace(goal.label, plan.t, plan.k[:, 0], z=z, t_signals=plan.t[::10]))
        csv = out / f"plan_{f.stem}.csv"
        header = "t," + ",".join(skill.joint_names) + ",stiffness_indicator"
        np.savetxt(csv, np.column_stack([plan.t, plan.q, plan.k]), delimiter=",",
                   header=header, comments="", fmt="%.9g")
        rows.append({"goal_file": f.name, "label": goal.label,
                     "goal_stiffness_indicator": float(plan.k[-1, 0]),
                     "peak_stiffness_indicator": float(plan.k[:, 0].max()),
                     "duration_s": float(plan.t[-1]), "plan_csv": csv.name})
    fig = plot_fig5(traces, out / "stiffness_profiles.png",
                    title="Stiffness indicator generalised to new goals (one phase, one tau)")
    summary = {"stage": "offline generalisation", "model": "model.yaml", "figure": fig.name,
               "trials": rows}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(f"{'goal file':<18}{'goal p':>8}{'peak p':>8}{'duration':>10}")
    for r in rows:
        print(f"{r['goal_file']:<18}{r['goal_stiffness_indicator']:>8.3f}"
              f"{r['peak_stiffness_indicator']:>8.3f}{r['duration_s']:>9.2f}s")
    print(f"[demo] wrote {out}/model.yaml, summary.json, {fig.name}, plan_*.csv")
    return 0
