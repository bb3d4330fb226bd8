"""Shared pytest fixtures, on top of ``dmp_impedance.testing`` (domains, processes, probe node).

Every test that starts ROS nodes runs on its own DDS domain with discovery limited to this
host, so parallel runs (and other sessions on the machine) never cross-talk.
"""
from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import pytest

from dmp_impedance.resources import apply_dds_profile
from dmp_impedance.testing import processes
from dmp_impedance.testing.ros_env import default_domain, isolated_env, next_domain

# Every ROS process of the tests (this one's in-process nodes and every child, which inherit the
# environment) runs with the package's Fast DDS profile, as the nodes do by default; set before
# any participant exists (Fast DDS reads the file once per process).
apply_dds_profile()

# A child that a test starts without an isolated environment of its own (a CLI that fails before
# any node, say) would sit on domain 0 (the demo: 100 + pid % 100), or on whatever the process
# that started the workers left in their environment, where another pytest-xdist worker's child
# or test could be too: both are set to this worker's reserved default domain, which no test's
# domain equals (dmp_impedance.testing.ros_env.default_domain). Set, not defaulted: a value
# inherited from the pytest process (its own conftest import) or the shell is no worker's own.
for _key in ("ROS_DOMAIN_ID", "DMP_IMPEDANCE_DOMAIN_ID"):
    os.environ[_key] = str(default_domain())

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
# kept for test_faults.py / test_demo_e2e.py (lockstep branch), which import them from here
executable = processes.executable
start_process = processes.start_process
_next_domain = next_domain


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment for this test's ROS processes: a fresh domain id, localhost-only discovery.

    The fixture also applies it to this process (for in-process rclpy contexts).
    """
    env = isolated_env()
    env["MPLBACKEND"] = "Agg"
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(key, env[key])
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    return env


# --------------------------------------------------------------------------- cutting task fixtures
@pytest.fixture(scope="session")
def hard():
    """The trial object (config/objects/hard_object.yaml)."""
    from dmp_impedance.robot.task import CuttingObject

    return CuttingObject.load("hard_object")


@pytest.fixture(scope="session")
def demo():
    """The demonstration object (config/objects/demo_object.yaml)."""
    from dmp_impedance.robot.task import CuttingObject

    return CuttingObject.load("demo_object")


# --------------------------------------------------------------------------- pytest-xdist workers
# `tools/run.sh test` runs the suite on two pytest-xdist workers, whole modules each (--dist
# loadfile: a module's fixtures are set up once, on one worker; pytest-xdist 3.8's loadgroup does
# not group under pytest 9, which names items by `_id`), the workers taking modules in the
# collection order set here. Which modules may run side by side (two cores):
# * test_faults (EXCLUSIVE: kills and restarts a whole real-time stack, more than a core) beside no
#   other module with nodes: its resume failed beside the composed lockstep loop and a busy loop;
# * test_fuzz (FUZZ: six real-time nodes and a fuzzer, ~1.5 cores) beside no REALTIME module (on
#   two cores a real-time stack beside it is starved: a 100 Hz stream was seen at 24 Hz beside
#   such a stack) but beside the LOCKSTEP modules: its checks that wait for the nodes end on
#   the nodes' answers (dmp_impedance.testing.fuzz.harness), and a lockstep run keeps its result
#   whatever its share of the machine (simulated time);
# * LOCKSTEP (the composed lockstep loop takes a full core) and REALTIME beside each other.
# Two locks held for the whole module (cpu_share, fcntl.flock in the run's base directory) make
# sure of it: ``cpu.lock`` exclusively by EXCLUSIVE, shared by all others with nodes;
# ``rt.lock`` exclusively by FUZZ, shared by REALTIME (always in this order: no deadlock). The
# order keeps the waits short: test_faults and test_fuzz while the other worker runs the modules
# without nodes (no lock, about as long together), then the LOCKSTEP and REALTIME modules,
# longest first. Outside pytest-xdist none of this applies. The order changes no result.
EXCLUSIVE = ("test_faults",)
FUZZ = ("test_fuzz",)
LOCKSTEP = ("test_demo_e2e", "test_lockstep_loop")
#: modules whose nodes run in real time (their assertions need the machine to keep up), longest first
#: (their walls in the suite, 2026-12-18 session 14)
REALTIME = ("test_ros_cli", "test_emg_nodes", "test_launch_files", "test_bag_nodes", "test_planner_bridge",
            "test_command_ownership", "test_fake_baxter", "test_packaging", "test_lsl", "test_markers",
            "test_ros2_control_output", "test_lockstep", "test_safety_bounds", "test_bag_filter")
#: the collection order: groups of modules (in the listed order inside a group); the modules
#: named nowhere (no nodes, seconds each) go where None is
#: (pytest-xdist hands each worker one module, then the next one whenever its module has at most
#: two tests left: the first worker starts test_faults, the second runs the modules without a
#: lock meanwhile (test_cut_prediction and the others, ~45 s together against test_faults' ~46 s,
#: measured 2026-12-17) and then test_fuzz, while the first goes on with the LOCKSTEP modules,
#: which may run beside test_fuzz)
ORDER = (EXCLUSIVE + ("test_cut_prediction",),
         ("test_demo_inputs", "test_several_demos", "test_security", None),
         FUZZ + LOCKSTEP[:1] + REALTIME[:2] + LOCKSTEP[1:] + REALTIME[2:])


def _xdist_worker() -> bool:
    return bool(os.environ.get("PYTEST_XDIST_WORKER"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist: the modules in ORDER (stable sort)."""
    if not _xdist_worker():
        return
    rank = {name: (g, i) for g, names in enumerate(ORDER) for i, name in enumerate(names)}
    items.sort(key=lambda item: rank.get(item.path.stem, rank[None]))


def _locks(stem: str) -> list[tuple[str, int]]:
    """The locks (file name, fcntl mode) module ``stem`` holds, in the order it takes them."""
    import fcntl

    if stem in EXCLUSIVE:
        return [("cpu.lock", fcntl.LOCK_EX)]
    if stem in FUZZ:
        return [("cpu.lock", fcntl.LOCK_SH), ("rt.lock", fcntl.LOCK_EX)]
    if stem in LOCKSTEP:
        return [("cpu.lock", fcntl.LOCK_SH)]
    if stem in REALTIME:
        return [("cpu.lock", fcntl.LOCK_SH), ("rt.lock", fcntl.LOCK_SH)]
    return []


@pytest.fixture(scope="module", autouse=True)
def cpu_share(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """Under pytest-xdist, the module holds its locks (_locks) for all its tests (set up before,
    torn down after its other module fixtures)."""
    locks = _locks(request.path.stem) if _xdist_worker() else []
    log = os.environ.get("DMP_IMPEDANCE_SUITE_LOG")
    t0, cpu0 = time.time(), _cpu()
    if not locks:
        yield
        _log_module(log, request.path.stem, t0, t0, cpu0)
        return
    import contextlib
    import fcntl

    base = tmp_path_factory.getbasetemp().parent
    with contextlib.ExitStack() as stack:
        for name, mode in locks:
            fh = stack.enter_context(open(base / name, "a"))
            fcntl.flock(fh, mode)
        t1 = time.time()
        yield
    _log_module(log, request.path.stem, t0, t1, cpu0)


def _cpu() -> tuple[float, float]:
    """CPU seconds (user + system) of this process and of its children waited for."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def _log_module(log: str | None, stem: str, t0: float, t1: float, cpu0: tuple[float, float]) -> None:
    """With DMP_IMPEDANCE_SUITE_LOG set: one line per module to that file (worker, module, the
    wall times of the fixture's start, of its locks taken and of its end, seconds since the epoch;
    the CPU seconds of the worker and of its children waited for meanwhile)."""
    if not log:
        return
    worker = os.environ.get("PYTEST_XDIST_WORKER", "-")
    cpu = _cpu()
    with open(log, "a") as fh:
        fh.write(f"{worker} {stem} {t0:.3f} {t1:.3f} {time.time():.3f}"
                 f" {cpu[0] - cpu0[0]:.2f} {cpu[1] - cpu0[1]:.2f}\n")
