"""Shared pytest fixtures, on top of ``dmp_impedance.testing`` (domains, processes, probe node).

Every test that starts ROS nodes runs on its own DDS domain with discovery limited to this
host, so parallel runs (and other sessions on the machine) never cross-talk.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

from dmp_impedance.resources import apply_dds_profile
from dmp_impedance.testing import processes
from dmp_impedance.testing.ros_env import isolated_env, next_domain

# Every ROS process of the tests (this one's in-process nodes and every child, which inherit the
# environment) runs with the package's Fast DDS profile, as the nodes do by default; set before
# any participant exists (Fast DDS reads the file once per process).
apply_dds_profile()

# A child that a test starts without an isolated environment of its own (a CLI that fails before
# any node, say) would sit on domain 0 (the demo: 100 + pid % 100), where another pytest-xdist
# worker's child could be too: default both to a domain of this worker's share
# (dmp_impedance.testing.ros_env). Tests that want a domain of their own still take one.
for _key in ("ROS_DOMAIN_ID", "DMP_IMPEDANCE_DOMAIN_ID"):
    os.environ.setdefault(_key, str(next_domain()))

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
# collection order set here. The two stacks that take more than a core each (HEAVY) must never run
# beside a module whose nodes run in real time (REALTIME): on two cores such a stack is starved
# (a 100 Hz stream was seen at 24 Hz beside test_faults), beside a busy loop (the lockstep demo,
# another real-time stack) it is not. A lock held for the whole module (cpu_share: fcntl.flock,
# HEAVY exclusive, REALTIME shared) makes sure of it; the order keeps the waits for it short:
# test_faults beside the modules without nodes, then test_fuzz beside the lockstep demo (both at
# once took the demo from ~110 s to 177 s), then the REALTIME modules, longest first.
# Outside pytest-xdist none of this applies. The order changes no result.
HEAVY = ("test_faults", "test_fuzz", "test_demo_e2e", "test_lockstep_loop")
# (the last two: the lockstep demo's composed loop takes a full core without pause; beside it and
# one busy loop, test_fuzz's timed recovery checks and a test_faults resume failed, 2026-12-17;
# test_fuzz alone beside a busy loop passed)
#: modules whose nodes run in real time (their assertions need the machine to keep up), longest first
REALTIME = ("test_ros_cli", "test_bag_nodes", "test_planner_bridge", "test_emg_nodes", "test_launch_files",
            "test_lsl", "test_fake_baxter", "test_markers", "test_packaging", "test_command_ownership",
            "test_ros2_control_output", "test_safety_bounds", "test_bag_filter", "test_lockstep")
#: the collection order: groups of modules (in the listed order inside a group); the modules
#: named nowhere (no nodes, seconds each) go where None is
ORDER = ((HEAVY[0],), ("test_cut_prediction", "test_demo_inputs", "test_several_demos", "test_security", None),
         (HEAVY[1], HEAVY[2], HEAVY[3]), REALTIME)


def _xdist_worker() -> bool:
    return bool(os.environ.get("PYTEST_XDIST_WORKER"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist: the modules in ORDER (stable sort)."""
    if not _xdist_worker():
        return
    rank = {name: (g, i) for g, names in enumerate(ORDER) for i, name in enumerate(names)}
    items.sort(key=lambda item: rank.get(item.path.stem, rank[None]))


@pytest.fixture(scope="module", autouse=True)
def cpu_share(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """Under pytest-xdist, the module holds the lock ``cpu.lock`` (in the run's base directory,
    shared by the workers) exclusively if it is HEAVY, shared if it is REALTIME, for all its
    tests (set up before, torn down after its other module fixtures)."""
    stem = request.path.stem
    if not _xdist_worker() or (stem not in HEAVY and stem not in REALTIME):
        yield
        return
    import fcntl

    with open(tmp_path_factory.getbasetemp().parent / "cpu.lock", "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX if stem in HEAVY else fcntl.LOCK_SH)
        yield
