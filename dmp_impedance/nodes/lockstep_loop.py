"""The lockstep loop of a trial in one process: ``fake_baxter``, ``impedance_bridge`` and
``dmp_planner`` composed (ROS 2's "composing multiple nodes in a single process").

    python -m dmp_impedance.nodes.lockstep_loop --ros-args \\
        -p fake_baxter:lockstep:=true -p impedance_bridge:lockstep:=true ... --params-file GOAL.yaml

The same node classes as their own executables, with their parameters by node name: a rule
``-p <node>:<name>:=<value>`` applies to that node alone, a parameter file's section ``<node>:``
likewise (an unqualified ``-p name:=value`` would apply to all three). Only in lockstep
(docs/LOCKSTEP.md); real time runs the nodes as separate processes.

Why: a lockstep step is a serial chain, fake_baxter -> impedance_bridge (-> dmp_planner every 5th
step) -> fake_baxter. As separate processes every link is a Fast DDS delivery through shared
memory plus the wake-up of another process's executor, and the three CPU-bound processes share
two cores. In one process there is one rclpy context (one DDS participant): Fast DDS delivers a
message between a writer and a reader of the same process intraprocess, in the writer's thread,
and here every node is spun by one executor, fake_baxter's physics thread's
(:class:`~dmp_impedance.nodes.fake_baxter.FakeBaxter` ``physics_nodes``): a tick published by a
step is taken by the bridge in the same thread, its command by the step after it, without a
thread switch or a contended GIL. The results are those of separate processes bit for bit
(lockstep: nothing depends on timing); measured figures in benchmarks/LOCKSTEP_RESULTS.md.

SIGINT/SIGTERM end the process gracefully (the physics thread stops first, so no callback runs
after it; then every node is closed, the latest built first); so does the physics thread's
death (exit code 1, its traceback on stderr). SROS2: the process has one enclave,
``/dmp_impedance/lockstep_loop``.
"""
from __future__ import annotations

import sys
from typing import Sequence

from dmp_impedance.nodes.dmp_planner import DmpPlanner
from dmp_impedance.nodes.fake_baxter import FakeBaxter, physics_alive
from dmp_impedance.nodes.impedance_bridge import ImpedanceBridge
from dmp_impedance.nodes.params import ParamNode, help_text
from dmp_impedance.nodes.runtime import SPIN_TIMEOUT_S, STOP_REQUESTED, keep_spinning, run_nodes

NAME = "lockstep_loop"
#: the composed nodes, in the order they are built (fake_baxter last: its physics thread, started
#: by its constructor, spins the others)
NODES = (ImpedanceBridge, DmpPlanner, FakeBaxter)


def build(nodes: list[ParamNode]) -> None:
    """The loop's nodes, appended to ``nodes`` as each is built: the bridge, the planner, and
    fake_baxter, whose physics thread spins all three."""
    nodes.append(ImpedanceBridge())
    nodes.append(DmpPlanner())
    nodes.append(FakeBaxter(physics_nodes=tuple(nodes)))


def wait(nodes: list[ParamNode]) -> None:
    """The main thread's part: wait until a stop is requested, a node has finished or the
    physics thread ended (which is an error: raised)."""
    fb = nodes[-1]
    assert isinstance(fb, FakeBaxter)
    while all(keep_spinning(n) for n in nodes):
        if not physics_alive(fb):
            raise RuntimeError("fake_baxter's physics thread ended (see its traceback above)")
        STOP_REQUESTED.wait(SPIN_TIMEOUT_S)


def help_for(exe: str) -> str:
    """``--help``: this module's usage, then each composed node's parameters."""
    head = (__doc__ or "").split("\n\n", 2)
    return "\n\n".join([f"{exe}: {head[0].strip()}", head[1].strip(),
                        *(help_text(cls, cls.NODE_NAME) for cls in NODES)])


def main(argv: Sequence[str] | None = None) -> None:
    sys.exit(run_nodes(build, argv, name=NAME, help_for=help_for, spin=wait, graceful=True))


if __name__ == "__main__":
    main()
