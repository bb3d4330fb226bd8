"""What an experiment runs and how its processes start: :class:`ExperimentConfig`, the command
line of each node (with the per-executable prefixes of distributed runs) and the children's ROS
environment (one isolated domain, the package's Fast DDS profile)."""
from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dmp_impedance.resources import apply_dds_profile


@dataclass
class ExperimentConfig:
    """What to run. Objects are names in ``config/objects/`` or YAML paths."""

    out: Path
    goal_files: list[Path]
    demo_object: str = "demo_object"
    trial_object: str = "hard_object"
    demo_duration: float = 9.0          # s, including t_rest before and after the motion
    demo_rest: float = 1.0              # s of rest before/after the motion (the envelope settles)
    settle: float = 1.5
    seed: int = 1
    #: demonstrations recorded and trained on (> 1: seeded tutor timing, sEMG seeds seed, seed + 1, ...)
    n_demos: int = 1
    domain_id: int | None = None
    #: deterministic lockstep simulation (dmp_impedance.lockstep); False: real time, as on Baxter
    lockstep: bool = True
    #: lockstep: run a trial's loop (fake_baxter, impedance_bridge, dmp_planner) as separate
    #: processes instead of composed in one (dmp_impedance.nodes.lockstep_loop; the same results,
    #: faster); real time always runs separate processes
    separate_processes: bool = False
    #: lockstep: SCHED_FIFO priority (1..99) of a trial's physics thread, the serial chain of every
    #: step (the whole loop when composed); 0 = normal scheduling. The thread computes as fast as
    #: it can: at a real-time priority it holds a core against every normal process of the
    #: machine (RT throttling leaves them 5 %), so give it on a machine that runs the demo alone
    #: (measured: wall/sim 0.38-0.52 with 50 against 0.43-0.54 with 0, REALTIME_RESULTS.md
    #: "Session 12"). The test suite runs its demos with 0 beside other tests' real-time nodes.
    lockstep_priority: int = 50
    exe_dir: Path | None = None          # where the console scripts are (default: next to python)
    #: executable name -> command prefix, e.g. {"fake_baxter": ["ip", "netns", "exec", "robot"]}
    #: (distributed runs, see benchmarks/distributed_demo.sh); default from $DMP_IMPEDANCE_NODE_PREFIX
    node_prefix: dict[str, list[str]] = field(default_factory=lambda: node_prefix_from_env(os.environ))


def node_prefix_from_env(environ: Any) -> dict[str, list[str]]:
    """Per-executable command prefixes from ``DMP_IMPEDANCE_NODE_PREFIX``.

    Format: ``"name[,name...]=prefix command[;name...=prefix]"``, e.g.
    ``"fake_baxter,impedance_bridge=ip netns exec robot"`` (the prefix is split like a shell
    would); unset or empty = no prefix (every node is started directly, as before).
    """
    import shlex

    out: dict[str, list[str]] = {}
    for group in environ.get("DMP_IMPEDANCE_NODE_PREFIX", "").split(";"):
        if not group.strip():
            continue
        names, sep, prefix = group.partition("=")
        if not sep:
            raise ValueError(f"DMP_IMPEDANCE_NODE_PREFIX: '{group}' is not 'names=prefix'")
        for name in names.split(","):
            if name.strip():
                out[name.strip()] = shlex.split(prefix)
    return out


def node_command(cfg: ExperimentConfig, name: str) -> list[str]:
    """Start of the command line of executable ``name``: its prefix (if any) + its path."""
    return [*cfg.node_prefix.get(name, []), executable_path(cfg, name)]


#: the composed lockstep loop of a trial (:mod:`dmp_impedance.nodes.lockstep_loop`) and its nodes
LOOP_NAME = "lockstep_loop"
LOOP_NODES = ("fake_baxter", "impedance_bridge", "dmp_planner")


def loop_command(cfg: ExperimentConfig) -> list[str]:
    """Start of the command line of the composed loop: the loop nodes' common prefix (if any;
    ``DMP_IMPEDANCE_NODE_PREFIX`` may name ``lockstep_loop`` itself) + this Python running the
    module (no console script needed)."""
    prefix = cfg.node_prefix.get(LOOP_NAME, cfg.node_prefix.get(LOOP_NODES[0], []))
    return [*prefix, sys.executable, "-m", f"dmp_impedance.nodes.{LOOP_NAME}"]


def composable(cfg: ExperimentConfig) -> bool:
    """Whether a trial's loop runs composed: lockstep, not ``separate_processes``, and the loop
    nodes without distinct command prefixes (a distributed run puts them in different places)."""
    prefixes = {tuple(cfg.node_prefix.get(n, [])) for n in LOOP_NODES}
    return cfg.lockstep and not cfg.separate_processes and len(prefixes) == 1


def composed_ros_args(per_node: dict[str, list[str]]) -> list[str]:
    """One ``--ros-args`` section for nodes composed in one process from each node's own
    (``-p name:=value`` and ``--params-file FILE`` items): every parameter rule qualified by its
    node's name (``-p node:name:=value``), and each parameter file's section for that node
    (``node``, ``/node`` or ``/**``, as :func:`~dmp_impedance.experiment.setups.node_section`
    reads it) as such rules, so a file's ``/**`` section still reaches only the node it was given to."""
    import yaml

    from dmp_impedance.experiment.setups import node_section

    out = ["--ros-args"]
    for node, args in per_node.items():
        i = 0
        while i < len(args):
            kind, value = args[i], args[i + 1] if i + 1 < len(args) else ""
            if kind == "-p":
                out += ["-p", f"{node}:{value}"]
            elif kind == "--params-file":
                for name, v in node_section(Path(value), node).items():
                    if v != []:   # an empty list is no override at all (rclpy cannot type it)
                        text = yaml.safe_dump(v, default_flow_style=True, width=1 << 30).strip()
                        out += ["-p", f"{node}:{name}:={text.removesuffix(chr(10) + '...')}"]
            else:
                raise ValueError(f"{node}: cannot compose the argument {kind!r} (only -p and --params-file)")
            i += 2
    return out


def executable_path(cfg: ExperimentConfig, name: str) -> str:
    """Path of the console script ``name``: in ``cfg.exe_dir`` (default: next to python), else on PATH."""
    base = cfg.exe_dir or Path(sys.executable).parent
    path = Path(base) / name
    if not path.exists():
        found = shutil.which(name)
        if found is None:
            raise FileNotFoundError(f"executable {name} not found in {base} or on PATH")
        return found
    return str(path)


def ros_environment(domain_id: int | None, lockstep: bool = False) -> dict[str, str]:
    """The environment of every child: one isolated domain, discovery limited to this host, the
    package's Fast DDS profile (``lockstep``: the lockstep run's, whose writer heartbeat is 50 ms;
    :func:`dmp_impedance.resources.apply_dds_profile`) unless the user chose a profiles file."""
    env = dict(os.environ)
    if domain_id is None:
        domain_id = int(env.get("DMP_IMPEDANCE_DOMAIN_ID", 0)) or 100 + os.getpid() % 100
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    apply_dds_profile(env, lockstep)   # the package's Fast DDS profile unless the user chose one
    return env
