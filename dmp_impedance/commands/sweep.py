"""``dmp-impedance sweep``: a phase diagram of the cut over goal indicator x material toughness.

For each object (default: the demonstration's and the trials' objects) the static force balance
of dmp_impedance.cut_prediction (knife held in its kerf, joint springs of the mapping at the
goal indicator about the plan's end posture) gives the final depth on a grid of goal indicator
x toughness G_c, every other material value as in the object file. The white line is the
success boundary: above it the arm is too compliant for that material. The shipped objects and
the goals 0.65, 0.8, 0.9 are marked. ``--json`` writes the grid as well.
"""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="phase diagram: success over goal indicator x toughness (offline)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["demo_object", "hard_object"], metavar="OBJ",
                   help="objects (names in config/objects/ or YAML files)")
    p.add_argument("--mapping", type=Path, default=None, help="stiffness mapping file")
    p.add_argument("--goals", type=int, default=20, help="grid points along the indicator (20)")
    p.add_argument("--toughness", type=int, default=20, help="grid points along the toughness (20)")
    p.add_argument("--p-range", type=float, nargs=2, default=[0.3, 1.0], metavar=("LO", "HI"))
    p.add_argument("--g-range", type=float, nargs=2, default=[0.3, 300.0], metavar=("LO", "HI"),
                   help="toughness range [J/m^2], log-spaced (0.3 300)")
    p.add_argument("--out", type=Path, default=Path("phase_diagram.png"), help="figure (phase_diagram.png)")
    p.add_argument("--json", type=Path, default=None, help="also write the grid to this JSON file")
    p.add_argument("--jobs", type=int, default=2, help="worker processes (2)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from concurrent.futures import ProcessPoolExecutor

    import numpy as np
    from rich.progress import Progress

    from dmp_impedance.cli import CliError
    from dmp_impedance.commands.predict import load_inputs
    from dmp_impedance.cut_prediction import phase_row, plan_cut
    from dmp_impedance.experiment.plots import PhasePanel, plot_phase_diagram

    if not (2 <= args.goals <= 200 and 2 <= args.toughness <= 200 and 1 <= args.jobs <= 16):
        raise CliError("--goals and --toughness must be in [2, 200], --jobs in [1, 16]")
    lo, hi = args.p_range
    glo, ghi = args.g_range
    if not (0.0 <= lo < hi <= 1.0 and 0.0 < glo < ghi and math.isfinite(ghi)):
        raise CliError("need 0 <= p LO < HI <= 1 and 0 < toughness LO < HI")
    goals = np.linspace(lo, hi, args.goals)
    tough = np.geomspace(glo, ghi, args.toughness)
    objects, mapping, skill = load_inputs(args.objects, args.mapping, None)
    _, q, _ = plan_cut(skill, mapping, 0.65)
    q_end = q[-1]
    panels, grid = [], {}
    with Progress(transient=False) as progress, ProcessPoolExecutor(args.jobs) as pool:
        for obj in objects:
            task = progress.add_task(f"{obj.name}", total=len(tough))
            succ = np.zeros((len(tough), len(goals)), dtype=bool)
            depth = np.zeros((len(tough), len(goals)))
            jobs = [(obj, mapping, q_end, goals, g) for g in tough]
            for i, (s, d) in enumerate(pool.map(phase_row, jobs)):
                succ[i], depth[i] = s, d
                progress.update(task, advance=1)
            panels.append(PhasePanel(f"{obj.name}: {obj.material.material_class}, "
                                     f"{1e3 * obj.block.thickness:.0f} mm", goals, tough,
                                     depth / obj.block.thickness, succ, obj.material.toughness,
                                     (0.65, 0.8, 0.9)))
            grid[obj.name] = {"toughness": tough.tolist(), "goals": goals.tolist(),
                              "success": succ.tolist(), "final_depth_m": depth.tolist(),
                              "own_toughness": obj.material.toughness}
    fig = plot_phase_diagram(panels, args.out, title="Where the joint impedance cuts through "
                             "(static force balance, knife held in its kerf)")
    for obj in objects:
        g = grid[obj.name]
        need = []
        for i, G in enumerate(g["toughness"]):
            ok = [p for p, s in zip(goals, g["success"][i]) if s]
            need.append(f"{G:.3g}:{ok[0]:.2f}" if ok else f"{G:.3g}:none")
        print(f"{obj.name}: lowest goal that cuts through, by toughness [J/m^2]: " + ", ".join(need[::4]))
    if args.json:
        args.json.write_text(json.dumps(grid))
    print(f"wrote {fig}" + (f" and {args.json}" if args.json else ""))
    return 0
