"""``dmp-impedance predict --object FILE --goals 0.65 0.8 0.9``: the cut, predicted offline.

For each stiffness-indicator goal the skill (``--model``, default: the built-in demonstration,
as ``demo --offline``) is generalised to that goal, mapped to joint stiffness through
``--mapping`` (default: config/stiffness_mapping.yaml) and executed in the 1 kHz torque-mode
simulation of the arm with the cutting task (dmp_impedance.cut_prediction). The static
prediction (force balance at the end posture) is reported beside it. ``--json`` prints
``{"trials": [{"goal", "success", "final_depth_m", "peak_force_z_n", ...}, ...]}``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Sequence


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("predict", help="predict the cut for stiffness goals offline (seconds)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--object", default="hard_object",
                   help="object: a name in config/objects/ or a YAML file (hard_object)")
    p.add_argument("--goals", type=float, nargs="+", default=[0.65, 0.8, 0.9], metavar="P",
                   help="stiffness-indicator goals (0.65 0.8 0.9)")
    p.add_argument("--mapping", type=Path, default=None, help="stiffness mapping file (config/stiffness_mapping.yaml)")
    p.add_argument("--model", type=Path, default=None, help="model YAML (default: learn the built-in demonstration)")
    p.add_argument("--hold", type=float, default=2.0, help="hold of the final posture after the plan [s] (2)")
    p.add_argument("--baselines", action="store_true",
                   help="also run constant-stiffness baselines (k_min, demonstrated mean, k_max)")
    p.add_argument("--ellipses", type=Path, default=None, metavar="PNG",
                   help="also draw the endpoint stiffness ellipses (paper eq. 7) at the cut pose per goal")
    p.add_argument("--figure", type=Path, default=None, metavar="PNG",
                   help="draw depth and force over time of every trial (and baseline)")
    p.add_argument("--json", action="store_true", help="print the result as JSON on stdout")
    p.set_defaults(func=run)


def load_inputs(obj_names: Sequence[str], mapping: Path | None, model: Path | None):
    """``(objects, mapping, skill)``, each validated (one-line ValueError on a bad file); the skill
    is loaded, or learned from the built-in demonstration, once."""
    from dmp_impedance.cut_prediction import offline_skill
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
    from dmp_impedance.robot.stiffness_map import load_mapping
    from dmp_impedance.robot.task import CuttingObject

    objects = [CuttingObject.load(name) for name in obj_names]
    m = load_mapping(mapping)
    skill = ImpedanceDMP.load(model) if model is not None else offline_skill()
    if skill.n_joints != 7 or skill.n_stiffness != 1:
        raise ValueError(f"model {model}: needs 7 joints and one stiffness indicator")
    return objects, m, skill


def draw_ellipses(path: Path, obj, skill, mapping, goals) -> None:
    """Endpoint stiffness (eq. 7, CCT with the contact force at the bottom) at the cut pose per goal."""
    import numpy as np

    from dmp_impedance.robot.baxter import LeftArm
    from dmp_impedance.cut_prediction import plan_cut, quasi_static_cut
    from dmp_impedance.experiment.plots import plot_stiffness_ellipses

    arm = LeftArm()
    q_end = plan_cut(skill, mapping, goals[0])[1][-1]
    ks = {}
    for label, k in ([("k_min", mapping.k_min)] + [(f"p = {g:.2f}", mapping.stiffness(g)) for g in goals]
                     + [("k_max", mapping.k_max)]):
        st = quasi_static_cut(arm, obj, q_end, k)
        # the force of the block on the knife, pressed to the bottom (held at the kerf entry)
        wrench = np.array([st.along_edge_force_n, st.lateral_force_n, st.force_available_n])
        Kx = arm.cartesian_stiffness(q_end, k, wrench=wrench)[:3, :3]
        Kx = 0.5 * (Kx + Kx.T)
        ks[f"{label}: eig {', '.join(f'{v:.0f}' for v in np.linalg.eigvalsh(Kx))} N/m"] = Kx
    plot_stiffness_ellipses(ks, path, title="Endpoint stiffness at the cut pose, K_x = J+T (K_j - K_g) J+ "
                            "(paper eq. 7, contact force at the bottom; translational block: orientation held)")
    print(f"wrote {path}")


def run(args: argparse.Namespace) -> int:
    from dmp_impedance.cli import CliError
    from dmp_impedance.cut_prediction import constant_baselines, predict_trial

    for g in args.goals:
        if not (math.isfinite(g) and 0.0 <= g <= 1.0):
            raise CliError(f"--goals: indicator {g} outside [0, 1]")
    if not (math.isfinite(args.hold) and 0.0 <= args.hold <= 30.0):
        raise CliError("--hold must be in [0, 30] s")
    (obj,), mapping, skill = load_inputs([args.object], args.mapping, args.model)
    trials = [predict_trial(obj, skill, mapping, g, hold=args.hold) for g in args.goals]
    baselines = constant_baselines(obj, skill, mapping, hold=args.hold) if args.baselines else []
    if args.ellipses:
        draw_ellipses(args.ellipses, obj, skill, mapping, args.goals)
    if args.figure:
        from dmp_impedance.experiment.plots import plot_profiles_outcomes

        rows = [(f"p = {r['goal']:.2f}", r) for r in trials] + [(r["profile"], r) for r in baselines]
        plot_profiles_outcomes([(label, r["series"]["t"], r["series"]["depth"], r["series"]["force_z"],
                                 r["success"]) for label, r in rows], args.figure, obj.block.thickness,
                               title=f"{obj.name} ({obj.material.material_class}): generalised goals and "
                                     f"constant-stiffness baselines (offline, 1 kHz)")
        print(f"wrote {args.figure}")
    for r in trials + baselines:
        r.pop("series", None)
    if args.json:
        out = {"object": obj.name, "material_class": obj.material.material_class,
               "mapping": mapping.source, "trials": trials}
        if baselines:
            out["baselines"] = baselines
        json.dump(out, sys.stdout, indent=2)
        print()
        return 0
    print(f"{obj.name} ({obj.material.material_class}), {1e3 * obj.block.thickness:.0f} mm; "
          f"mapping {mapping.source}")
    print("depth, peak Fz: 1 kHz simulation of the generalised plan; F/R, static mm: its quasi-static "
          "evolution (no inertia); kz: vertical endpoint stiffness, knife held in its kerf; kerf: largest "
          "offset across the kerf; slip: slide along the edge")
    print(f"{'goal':>5} {'outcome':>12} {'depth mm':>9} {'peak Fz N':>10} {'F/R static':>11} "
          f"{'static mm':>10} {'kz N/m':>7} {'kerf mm':>8} {'slip mm':>8}")
    for r in trials:
        print(f"{r['goal']:>5.2f} {'cut through' if r['success'] else 'stalled':>12} "
              f"{1e3 * r['final_depth_m']:>9.1f} {r['peak_force_z_n']:>10.2f} {r['margin']:>11.3f} "
              f"{1e3 * r['static_final_depth_m']:>10.1f} {r['k_z_held_n_per_m']:>7.0f}"
              f" {1e3 * r['max_kerf_offset_m']:>8.2f} {1e3 * r['max_edge_slip_m']:>8.1f}")
    if baselines:
        print(f"{'baseline':<27} {'outcome':>12} {'depth mm':>9} {'F at contact N':>15} {'effort N m s':>13}")
        for r in baselines:
            print(f"{r['profile']:<27} {'cut through' if r['success'] else 'stalled':>12} "
                  f"{1e3 * r['final_depth_m']:>9.1f} {r['peak_force_first_contact_n']:>15.2f} {r['effort_nms']:>13.1f}")
    return 0
