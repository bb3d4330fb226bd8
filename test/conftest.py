"""Shared pytest fixtures.

Every test that starts ROS nodes runs on its own DDS domain with discovery limited to this
host, so parallel runs (and other sessions on the machine) never cross-talk.
"""
from __future__ import annotations

import itertools
import os
import random
import subprocess
import sys
from pathlib import Path

import pytest

from dmp_impedance.resources import apply_dds_profile

# Every ROS process of the tests (this one's in-process nodes and every child, which inherit the
# environment) runs with the package's Fast DDS profile, as the nodes do by default; set before
# any participant exists (Fast DDS reads the file once per process).
apply_dds_profile()

ROOT = Path(__file__).resolve().parent.parent
VENV_BIN = Path(sys.executable).parent
_domains = itertools.count(random.Random(os.getpid()).randrange(0, 80))


def _next_domain() -> int:
    return 20 + next(_domains) % 80  # 20..99: clear of the default domain 0 and of the demo (100..199)


@pytest.fixture
def ros_env(monkeypatch: pytest.MonkeyPatch) -> dict[str, str]:
    """Environment for this test's ROS processes: a fresh domain id, localhost-only discovery.

    The fixture also applies it to this process (for in-process rclpy contexts).
    """
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(_next_domain())
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    env["MPLBACKEND"] = "Agg"
    for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
        monkeypatch.setenv(key, env[key])
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    return env


def executable(name: str) -> str:
    """Path of one of the package's console scripts in the active environment."""
    path = VENV_BIN / name
    if not path.exists():
        raise FileNotFoundError(f"console script {name} not installed in {VENV_BIN}")
    return str(path)


def start_process(args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen:
    """Start a node process with stdout+stderr to ``log`` (read it when a test fails)."""
    fh = open(log, "wb")  # noqa: SIM115 - closed with the process by the caller's fixture
    return subprocess.Popen(args, env=env, stdout=fh, stderr=subprocess.STDOUT,
                            start_new_session=True)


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
