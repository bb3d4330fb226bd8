"""``dmp-impedance train BAG --out model.yaml``: learn a skill from a demonstration bag offline.

Reads ``/robot/joint_states`` (left-arm joints) and the estimator's stiffness stream, aligns,
smooths and trims them (see :mod:`dmp_impedance.experiment.training`) and fits the trajectory + stiffness
DMP. The same code runs inside ``dmp_planner`` when it is given ``demo_bag``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from dmp_impedance import topics
from dmp_impedance.bags.errors import BagError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="learn a model from a demonstration bag", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", type=Path, help="demonstration bag directory or .mcap file")
    p.add_argument("--out", type=Path, required=True, help="model YAML to write")
    p.add_argument("--n-basis", type=int, default=50, help="basis functions per dimension (50)")
    p.add_argument("--stiffness-topic", default=topics.STIFFNESS_INDICATOR,
                   help=f"stiffness stream ({topics.STIFFNESS_INDICATOR}, or {topics.STIFFNESS_JOINT})")
    p.add_argument("--speed-threshold", type=float, default=None, help="motion detection [rad/s] (0.02)")
    p.add_argument("--margin", type=float, default=None, help="rest kept around the motion [s] (0.3)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dmp_impedance.cli import CliError
    from dmp_impedance.experiment.training import MARGIN_S, SPEED_THRESHOLD, demonstration_from_bag, train

    if args.n_basis < 2:
        raise CliError("--n-basis must be >= 2")
    try:
        demo = demonstration_from_bag(
            args.bag, stiffness_topic=args.stiffness_topic,
            speed_threshold=SPEED_THRESHOLD if args.speed_threshold is None else args.speed_threshold,
            margin_s=MARGIN_S if args.margin is None else args.margin)
        skill = train(demo, n_basis=args.n_basis)
    except BagError as exc:
        raise CliError(str(exc)) from None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    skill.save(args.out)
    rmse = skill.dmp.fit_rmse
    assert rmse is not None  # set by train()'s fit
    print(f"learned {skill.n_joints} joints + {skill.n_stiffness} stiffness from {len(demo.t)} samples "
          f"({demo.t[-1]:.2f} s, bag window {demo.trimmed[0]:.2f}..{demo.trimmed[1]:.2f} s); "
          f"forcing fit rmse max {rmse.max():.3g}; wrote {args.out}")
    return 0
