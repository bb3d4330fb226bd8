"""``dmp-impedance train BAG [BAG ...] --out model.yaml``: learn a skill from demonstration bags offline.

Reads ``/robot/joint_states`` (left-arm joints) and the estimator's stiffness stream, aligns,
smooths and trims them (see :mod:`dmp_impedance.experiment.training`) and fits the trajectory + stiffness
DMP. The same code runs inside ``dmp_planner`` when it is given ``demo_bag``.

Several bags (demonstrations of any durations) train one model on all of them: its start, goal
and duration are the means over the demonstrations (docs/DMP.md, "Several demonstrations"); the
bags must have the same joints and stiffness dimensions. The output then also reports the
stiffness profile's spread over the demonstrations and the learned profile's distance to their mean.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from dmp_impedance import topics
from dmp_impedance.bags.errors import BagError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="learn a model from a demonstration bag", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", type=Path, nargs="+", metavar="BAG",
                   help="demonstration bag directory or .mcap file (several: one model learns them all)")
    p.add_argument("--out", type=Path, required=True, help="model YAML to write")
    p.add_argument("--n-basis", type=int, default=50, help="basis functions per dimension (50)")
    p.add_argument("--stiffness-topic", default=topics.STIFFNESS_INDICATOR,
                   help=f"stiffness stream ({topics.STIFFNESS_INDICATOR}, or {topics.STIFFNESS_JOINT})")
    p.add_argument("--speed-threshold", type=float, default=None, help="motion detection [rad/s] (0.02)")
    p.add_argument("--margin", type=float, default=None, help="rest kept around the motion [s] (0.3)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dmp_impedance.cli import CliError
    from dmp_impedance.experiment.training import (MARGIN_S, SPEED_THRESHOLD, demonstration_from_bag, train,
                                                    train_several)

    if args.n_basis < 2:
        raise CliError("--n-basis must be >= 2")
    try:
        demos = [demonstration_from_bag(
            bag, stiffness_topic=args.stiffness_topic,
            speed_threshold=SPEED_THRESHOLD if args.speed_threshold is None else args.speed_threshold,
            margin_s=MARGIN_S if args.margin is None else args.margin) for bag in args.bags]
        skill = train(demos[0], n_basis=args.n_basis) if len(demos) == 1 else \
            train_several(demos, n_basis=args.n_basis)
    except BagError as exc:
        raise CliError(str(exc)) from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    skill.save(args.out)
    rmse = skill.dmp.fit_rmse
    assert rmse is not None  # set by train()'s fit
    if len(demos) == 1:
        demo = demos[0]
        print(f"learned {skill.n_joints} joints + {skill.n_stiffness} stiffness from {len(demo.t)} samples "
              f"({demo.t[-1]:.2f} s, bag window {demo.trimmed[0]:.2f}..{demo.trimmed[1]:.2f} s); "
              f"forcing fit rmse max {rmse.max():.3g}; wrote {args.out}")
        return 0
    from dmp_impedance.experiment.spread import skill_spread

    durations = ", ".join(f"{d.t[-1]:.2f}" for d in demos)
    k, q = skill_spread(demos, skill)
    print(f"learned {skill.n_joints} joints + {skill.n_stiffness} stiffness from {len(demos)} demonstrations "
          f"({sum(len(d.t) for d in demos)} samples; {durations} s; model tau {skill.tau:.2f} s = their mean); "
          f"forcing fit rmse max {rmse.max():.3g}; wrote {args.out}")
    print(k.describe("stiffness") + "; " + q.describe("joints", " rad"))
    return 0

