"""``dmp-impedance generalize MODEL --params goals.yaml --out plan.csv``: plan for a new goal.

The goal file is the planner's parameter file (``dmp_planner: ros__parameters:`` with
``joint_goal``, ``stiffness_goal``, ``tau``); it is validated exactly as the node does. The CSV
has one row per sample: ``t, q_<joint>..., qd_<joint>..., k_<name>...``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("generalize", help="plan a learned skill for a new goal", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", type=Path, help="model YAML (dmp-impedance train / dmp_planner)")
    p.add_argument("--params", type=Path, required=True, help="goal parameter file")
    p.add_argument("--out", type=Path, required=True, help="plan CSV to write")
    p.add_argument("--dt", type=float, default=0.01, help="sample period of the plan [s] (0.01)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dmp_impedance.robot.baxter import POSITION_LOWER, POSITION_UPPER
    from dmp_impedance.cli import CliError
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
    from dmp_impedance.experiment.goals import goal_problem, load_goal_file

    if not (args.dt > 0 and np.isfinite(args.dt)):
        raise CliError("--dt must be > 0")
    skill = ImpedanceDMP.load(args.model)
    goal = load_goal_file(args.params)
    limits = (POSITION_LOWER, POSITION_UPPER) if skill.n_joints == 7 else None
    reason = goal_problem(skill, goal.joint_goal, goal.stiffness_goal, goal.tau, limits)
    if reason:
        raise CliError(f"{args.params}: {reason}")
    plan = skill.rollout(dt=args.dt, **goal.rollout_kwargs())
    assert plan.qd is not None  # rollout(derivatives=True), the default
    header = ",".join(["t"] + [f"q_{n}" for n in skill.joint_names] + [f"qd_{n}" for n in skill.joint_names]
                      + [f"k_{n}" for n in skill.stiffness_names])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(args.out, np.column_stack([plan.t, plan.q, plan.qd, plan.k]), delimiter=",", header=header,
               comments="", fmt="%.9g")
    print(f"plan '{goal.label}': {len(plan.t)} samples over {plan.t[-1]:.2f} s, final stiffness "
          f"{np.round(plan.k[-1], 4).tolist()} {skill.stiffness_units}; wrote {args.out}")
    return 0
