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


# --------------------------------------------------------------------------- pytest-xdist order
#: the modules that take longest (their own figures: about 30 s and more of one core each), run
#: first on pytest-xdist workers so that none of them starts last and leaves the other core idle.
#: `tools/run.sh test` distributes whole files (--dist loadfile: a module's fixtures are set up on
#: one worker, once) in this order; the order changes no result.
LONGEST_FIRST = ("test_demo_e2e", "test_fuzz", "test_faults", "test_bag_nodes", "test_ros_cli",
                 "test_planner_bridge", "test_emg_nodes", "test_launch_files", "test_lsl")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under pytest-xdist, the modules of :data:`LONGEST_FIRST` first (stable sort)."""
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.stem, len(rank)))
