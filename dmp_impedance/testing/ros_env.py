"""An isolated DDS domain for each test or benchmark run.

Every ROS process of a test runs on its own ``ROS_DOMAIN_ID`` with discovery limited to this
host, so parallel runs (and other sessions on the machine) never cross-talk. Tests take domains
20..99: clear of the default domain 0 and of the demo's 100..199.
"""
from __future__ import annotations

import itertools
import os
import random

_domains = itertools.count(random.Random(os.getpid()).randrange(0, 80))


def next_domain() -> int:
    """The next test domain id, 20..99 (the start is drawn per process)."""
    return 20 + next(_domains) % 80


def isolated_env(domain: int | None = None, base: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of ``base`` (default: this process's environment) on ``domain`` (default: the next
    test domain), localhost-only discovery, unbuffered Python output."""
    env = dict(os.environ if base is None else base)
    env["ROS_DOMAIN_ID"] = str(next_domain() if domain is None else domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_LOCALHOST_ONLY", None)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def apply_to_process(env: dict[str, str]) -> None:
    """Put this process's in-process rclpy contexts on ``env``'s domain and discovery range."""
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    os.environ.pop("ROS_LOCALHOST_ONLY", None)
