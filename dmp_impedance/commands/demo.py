"""``dmp-impedance demo``: the paper's experiment end to end, over real ROS 2 processes.

Demonstration (teleoperated cut + sEMG co-contraction) recorded to an MCAP bag -> DMP training
from that bag -> generalisation of the stiffness goal to the goal files (default
config/goals/cut_{demo,firm,hard}.yaml: 0.65 demonstrated, 0.8, 0.9) -> execution of each in
torque mode on a new, harder object -> summary table, summary.json, figures, model and bags in
--out. The nodes run as processes on an isolated ROS domain.

The simulation runs in deterministic lockstep (docs/LOCKSTEP.md): it advances only when the
nodes that command the robot have answered each step, so two runs give the same numbers bit for
bit whatever the load. --realtime runs it against the wall clock instead, asynchronous like
Baxter (the results then vary slightly with timing). In lockstep each trial's loop (fake_baxter,
impedance_bridge, dmp_planner) runs composed in one process (docs/LOCKSTEP.md#process-layout;
about twice as fast); --separate-processes runs one process each, with the same results.

--demos N records N demonstrations (bags/demonstration_<i>): the first by the nominal tutor, the
others with the tutor's motion duration and start scaled by seeded factors in [0.92, 1.08] and
their own sEMG noise seeds; one model learns all of them, and summary.json, the printed summary
and demonstrations.png report the learned stiffness profile against the demonstrations' spread.

--offline skips ROS: it learns the built-in demonstration arrays directly and only plans.
"""
from __future__ import annotations

import argparse
import json
import shutil
import signal
import time
from pathlib import Path
from types import FrameType

from dmp_impedance.cli import CliError
from dmp_impedance.resources import config_path

# numpy/scipy-heavy modules are imported inside the functions: `dmp-impedance --help` and the
# other subcommands should not pay for them.

DEFAULT_GOALS = ("cut_demo.yaml", "cut_firm.yaml", "cut_hard.yaml")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the paper's experiment end to end with defaults",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("dmp_impedance_demo"),
                   help="output directory (default: ./dmp_impedance_demo)")
    p.add_argument("--params", type=Path, action="append", default=None, metavar="FILE",
                   help="goal parameter file (repeatable; default: config/goals/cut_{demo,firm,hard}.yaml)")
    p.add_argument("--object", default="hard_object",
                   help="object of the trials: a name in config/objects/ or a YAML file (hard_object)")
    p.add_argument("--demo-object", default="demo_object", help="object of the demonstration (demo_object)")
    p.add_argument("--duration", type=float, default=9.0,
                   help="length of the demonstration incl. 1 s rest before and after the motion [s] (9)")
    p.add_argument("--demos", type=int, default=1, metavar="N",
                   help="demonstrations to record and train on (1; more: varied tutor timing and sEMG seeds)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID for all nodes (default: a free-ish id from the process id)")
    p.add_argument("--realtime", action="store_true",
                   help="simulate against the wall clock (asynchronous, like Baxter) instead of in lockstep")
    p.add_argument("--separate-processes", action="store_true",
                   help="lockstep: run each trial's fake_baxter, impedance_bridge and dmp_planner as separate "
                        "processes instead of composed in one (the same results, slower; real time always "
                        "runs separate processes)")
    p.add_argument("--lockstep-priority", type=int, default=50, metavar="P",
                   help="lockstep: SCHED_FIFO priority 1..99 of each trial's physics thread, which runs as "
                        "fast as it can and then holds a core against every other process (0: normal "
                        "scheduling, for a machine that does other work meanwhile; default 50)")
    p.add_argument("--offline", action="store_true", help="no ROS: learn the built-in arrays and plan only")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing --out directory of an earlier run (default: refuse)")
    p.add_argument("--json", action="store_true",
                   help="print summary.json on stdout (the progress and the table go to stderr)")
    p.set_defaults(func=run)


def goal_files(args: argparse.Namespace) -> list[Path]:
    files = args.params or [config_path("goals", name) for name in DEFAULT_GOALS]
    for f in files:
        if not Path(f).is_file():
            raise CliError(f"goal file not found: {f}")
    return [Path(f) for f in files]


#: what an output directory of `demo` holds (only such a directory is replaced by --overwrite)
OUTPUT_MARKERS = ("summary.json", "model.yaml", "bags", "logs", "params")


def prepare_out(out: Path, overwrite: bool) -> None:
    """Give the run a fresh ``out``: refuse an existing non-empty directory (its old logs would
    mix with the new ones) unless ``overwrite``, which replaces only an earlier run's output."""
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {out} exists and is not a directory")
    if not out.is_dir() or not any(out.iterdir()):
        return
    if not overwrite:
        raise CliError(f"--out {out} already holds files (an earlier run?): choose another directory "
                       "or pass --overwrite to replace it")
    if not any((out / m).exists() for m in OUTPUT_MARKERS):
        raise CliError(f"--out {out} does not look like the output of dmp-impedance demo (none of "
                       f"{', '.join(OUTPUT_MARKERS)}): not replacing it")
    shutil.rmtree(out)


def run(args: argparse.Namespace) -> int:
    prepare_out(args.out, args.overwrite)
    if args.offline:
        return run_offline(args)
    return run_experiment(args)


def run_experiment(args: argparse.Namespace) -> int:
    from rich.console import Console

    from rich.progress import BarColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
    from rich.table import Table

    from dmp_impedance.experiment.config import ExperimentConfig
    from dmp_impedance.experiment.run import Experiment
    from dmp_impedance.experiment.supervisor import ChildDied

    files = goal_files(args)
    if not (3.0 <= args.duration <= 120):
        raise CliError("--duration must be in [3, 120] s")
    if not (1 <= args.demos <= 20):
        raise CliError("--demos must be in [1, 20]")
    if not (0 <= args.lockstep_priority <= 99):
        raise CliError(f"--lockstep-priority must be in [0, 99] (0: normal scheduling), got {args.lockstep_priority}")
    # --json: the summary alone on stdout, everything for people on stderr. Not a terminal (a log
    # file, CI): plain lines, no wrapping at 80 columns, no progress bars (one line a phase).
    console = Console(stderr=args.json, soft_wrap=True)
    if not console.is_terminal:   # rich would lay the table out for 80 columns
        console = Console(stderr=args.json, soft_wrap=True, width=160)
    cfg = ExperimentConfig(out=args.out, goal_files=files, demo_object=args.demo_object,
                           trial_object=args.object, demo_duration=args.duration, domain_id=args.domain_id,
                           lockstep=not args.realtime, n_demos=args.demos,
                           separate_processes=args.separate_processes, lockstep_priority=args.lockstep_priority)
    try:   # every input file before any work (not after ~25 s of demonstration and training)
        Experiment(cfg).check_inputs()
    except ValueError as exc:
        raise CliError(str(exc)) from None
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                  TimeElapsedColumn(), console=console, transient=True,
                  disable=not console.is_terminal) as progress:
        tasks: dict[str, TaskID] = {}

        def on_progress(phase: str, done: float, total: float) -> None:
            if phase not in tasks:
                tasks[phase] = progress.add_task(phase, total=total)
                if not console.is_terminal:
                    console.print(f"[demo] {phase} ...")
            progress.update(tasks[phase], completed=done)

        exp = Experiment(cfg, report=lambda m: progress.console.print(f"[demo] {m}"), progress=on_progress)
        progress.console.print(f"[demo] ROS domain {exp.domain}; output in {cfg.out}")
        interrupted = []

        def on_sigint(signum: int, frame: FrameType | None) -> None:
            interrupted.append(signum)
            signal.default_int_handler(signum, frame)

        old_handler = signal.signal(signal.SIGINT, on_sigint)
        try:
            summary = exp.run()
        except ChildDied as exc:
            raise CliError(f"a node died: {exc}") from None
        except KeyboardInterrupt:
            console.print("[demo] interrupted: every node stopped, bags finalised")
            return 130
        except (RuntimeError, FileNotFoundError) as exc:
            if interrupted:   # a KeyboardInterrupt inside rclpy's message conversion comes out as a
                # pybind11 RuntimeError ("Unable to convert call argument ...")
                console.print("[demo] interrupted: every node stopped, bags finalised")
                return 130
            raise CliError(f"{exc} (logs in {cfg.out / 'logs'})") from None
        finally:
            signal.signal(signal.SIGINT, old_handler)
    table = Table(title=f"Cutting {summary['trial_object']} with generalised stiffness")
    for col in ("goal file", "goal p", "outcome", "final depth", "offline depth", "peak |Fz|", "duration"):
        table.add_column(col)
    for r in summary["trials"]:
        table.add_row(r["goal_file"], f"{r['goal_stiffness_indicator']:.2f}",
                      "cut through" if r["success"] else "stalled",
                      f"{1e3 * r['final_depth_m']:.1f} / {1e3 * r['thickness_m']:.0f} mm",
                      f"{1e3 * r['offline_final_depth_m']:.1f} mm", f"{r['peak_force_z_n']:.2f} N",
                      f"{r['duration_s']:.1f} s")
    console.print(table)
    if "spread" in summary:
        sp = summary["spread"]
        for what, key, unit in (("stiffness indicator", "stiffness_indicator", ""), ("joints", "joints_rad", " rad")):
            st = sp[key]
            console.print(f"[demo] {st['n_demonstrations']} demonstrations, {what}: std {st['std_mean']:.3g}{unit} "
                          f"(max {st['std_max']:.3g}); learned RMS to their mean {st['learned_rms_to_mean']:.3g}"
                          f"{unit} (a demonstration's {st['demo_rms_to_mean_mean']:.3g}); "
                          f"{100 * st['within_band']:.0f} % within mean +- std; figure {sp['figure']}")
    console.print(f"[demo] {summary['wall_time_s']:.0f} s; wrote {cfg.out}/summary.json, "
                  f"{summary['figure']}, model.yaml, bags/, logs/, params/")
    if args.json:
        print(json.dumps(summary, indent=2))
    return 0


def run_offline(args: argparse.Namespace) -> int:
    import numpy as np

    from dmp_impedance.robot.baxter import LeftArm, POSITION_LOWER, POSITION_UPPER
    from dmp_impedance.experiment.goals import Goal, goal_problem, load_goal_file
    from dmp_impedance.experiment.demonstration import CutDemonstration
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
    from dmp_impedance.experiment.plots import Trace, plot_fig5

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
