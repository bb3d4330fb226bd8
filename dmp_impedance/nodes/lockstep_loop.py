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
and here one thread runs every node, fake_baxter's physics thread
(:class:`~dmp_impedance.nodes.fake_baxter.FakeBaxter` ``physics_nodes``): it takes the planner's
and the bridge's lockstep inputs itself after each step (``polled``:
:class:`~dmp_impedance.nodes.lockstep_link.LockstepInputs`; a tick published by a step is taken in
the same thread right after it), and its executor spins every node for the rest (the command,
timers, /clock, services), without a thread switch or a contended GIL. The results are those of
separate processes bit for bit (lockstep: nothing depends on timing); measured figures in
benchmarks/LOCKSTEP_RESULTS.md.

With parameter rules for ``bag_recorder`` (``-p bag_recorder:output:=BAG ...``; the demo's trials)
the trial's recorder is composed too: its node in this process (the loop's publications reach it
intraprocess instead of through shared memory to another process), spun by a thread of its own
that takes every queued sample every ``batch_period`` (:func:`~dmp_impedance.nodes.bag_recorder.
spin_polled`); it is closed last, after every publisher, so its bag holds every sample they sent.

SIGINT/SIGTERM end the process gracefully (the physics thread stops first, so no callback runs
after it; then every node is closed, the latest built first); so does the physics thread's
death (exit code 1, its traceback on stderr). SROS2: the process has one enclave,
``/dmp_impedance/lockstep_loop``.
"""
from __future__ import annotations

import sys
import threading
from typing import Sequence

from dmp_impedance.bags.errors import BagError
from dmp_impedance.nodes.bag_recorder import BagRecorder, spin_polled
from dmp_impedance.nodes.dmp_planner import DmpPlanner
from dmp_impedance.nodes.fake_baxter import FakeBaxter, physics_alive
from dmp_impedance.nodes.impedance_bridge import ImpedanceBridge
from dmp_impedance.nodes.params import ParamNode, help_text
from dmp_impedance.nodes.periodic import name_native_thread
from dmp_impedance.nodes.runtime import SPIN_TIMEOUT_S, STOP_REQUESTED, keep_spinning, run_nodes

NAME = "lockstep_loop"
#: the composed nodes, in the order they are built (fake_baxter last: its physics thread, started
#: by its constructor, spins the others)
NODES = (ImpedanceBridge, DmpPlanner, FakeBaxter)


def with_recorder(argv: Sequence[str]) -> bool:
    """Whether the command line composes the bag recorder too: a ``bag_recorder:`` parameter rule."""
    return any(a.startswith(f"{BagRecorder.NODE_NAME}:") for a in argv)


def build(nodes: list[ParamNode]) -> None:
    """The loop's nodes, appended to ``nodes`` as each is built: the recorder if the command line
    composes it (first: closed last), the bridge, the planner, and fake_baxter, whose physics
    thread spins the bridge and the planner."""
    if with_recorder(sys.argv):
        nodes.append(BagRecorder())
    loop = len(nodes)
    nodes.append(ImpedanceBridge(polled=True))
    nodes.append(DmpPlanner(polled=True))
    # the planner first: the physics thread takes its tick before the bridge's inputs, so one pass
    # takes a step's whole exchange (LockstepInputs.poll)
    nodes.append(FakeBaxter(physics_nodes=tuple(reversed(nodes[loop:]))))


def _record(node: BagRecorder, failed: list[str]) -> None:
    """The composed recorder's thread (:func:`spin_polled`); a failed write ends it with one line
    (and ``failed`` names the bag), as the recorder's own process would."""
    name_native_thread()
    try:
        spin_polled(node)
    except BagError as exc:
        failed.append(str(node.output))
        print(f"[bag_recorder] error: recording to {node.output} stopped: {exc}; every finished chunk "
              f"is kept (`dmp-impedance bag reindex {node.output}`)", file=sys.stderr, flush=True)


def wait(nodes: list[ParamNode]) -> None:
    """The main thread's part: run the composed recorder's thread (if any), then wait until a stop
    is requested, a node has finished, or the physics thread or the recorder's thread ended (an
    error: raised). The recorder's thread has ended when this returns."""
    fb = nodes[-1]
    assert isinstance(fb, FakeBaxter)
    recorder: threading.Thread | None = None
    failed: list[str] = []
    if isinstance(nodes[0], BagRecorder):
        recorder = threading.Thread(target=_record, args=(nodes[0], failed), name="bag_recorder", daemon=True)
        recorder.start()
    try:
        while all(keep_spinning(n) for n in nodes):
            if not physics_alive(fb):
                raise RuntimeError("fake_baxter's physics thread ended (see its traceback above)")
            if recorder is not None and not recorder.is_alive():
                why = f"a write to {failed[0]} failed" if failed else "see its traceback above"
                raise RuntimeError(f"the recorder's thread ended ({why})")
            STOP_REQUESTED.wait(SPIN_TIMEOUT_S)
    finally:
        if recorder is not None:
            STOP_REQUESTED.set()   # (also when the loop ends otherwise): the thread's loop ends
            recorder.join()


def help_for(exe: str) -> str:
    """``--help``: this module's usage, then each composed node's parameters."""
    head = (__doc__ or "").split("\n\n", 2)
    return "\n\n".join([f"{exe}: {head[0].strip()}", head[1].strip(),
                        *(help_text(cls, cls.NODE_NAME) for cls in (*NODES, BagRecorder))])


def main(argv: Sequence[str] | None = None) -> None:
    sys.exit(run_nodes(build, argv, name=NAME, help_for=help_for, spin=wait, graceful=True))


if __name__ == "__main__":
    main()
