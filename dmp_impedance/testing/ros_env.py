"""An isolated DDS domain for each test or benchmark run.

Every ROS process of a test runs on its own ``ROS_DOMAIN_ID`` with discovery limited to this
host, so parallel runs (and other sessions on the machine) never cross-talk. Tests take domains
20..99: clear of the default domain 0 and of the demo's 100..199.

Under pytest-xdist (``pytest -n N``; the worker ``gwK`` of N has ``PYTEST_XDIST_WORKER=gwK`` and
``PYTEST_XDIST_WORKER_COUNT=N`` in its environment, and so have its children) worker K takes only
the ids 20 + K + N*j: two workers never share a domain, however many each uses. The first of
them, 20 + K (:func:`default_domain`), is the worker's default (``test/conftest.py`` puts it in the
worker's environment: a child started without an isolated environment of its own sits there);
:func:`next_domain` never hands it out, so no test's domain holds such a child of its worker or
of another one.
"""
from __future__ import annotations

import itertools
import os
import random

FIRST, COUNT = 20, 80   # test domains FIRST .. FIRST + COUNT - 1


def worker_slot(environ: dict[str, str] | None = None) -> tuple[int, int]:
    """(index K, count N) of this pytest-xdist worker; (0, 1) outside xdist."""
    e = os.environ if environ is None else environ
    name, count = e.get("PYTEST_XDIST_WORKER", ""), e.get("PYTEST_XDIST_WORKER_COUNT", "")
    if not (name.startswith("gw") and name[2:].isdigit() and count.isdigit() and int(count) > 0):
        return 0, 1
    k, n = int(name[2:]), int(count)
    if not 0 <= k < n <= COUNT // 2:   # each worker: its default and at least one test domain
        raise RuntimeError(f"pytest-xdist worker {name} of {count}: at most {COUNT // 2} workers have test domains")
    return k, n


def default_domain(environ: dict[str, str] | None = None) -> int:
    """This worker's default domain id, 20 + K (20 outside pytest-xdist): reserved, never a test's."""
    k, _ = worker_slot(environ)
    return FIRST + k


def domains_for_tests(environ: dict[str, str] | None = None) -> list[int]:
    """Every domain id that :func:`next_domain` may hand out in this worker: 20 + K + N*j, j >= 1."""
    k, n = worker_slot(environ)
    return [FIRST + k + n * j for j in range(1, COUNT // n)]


_domains = itertools.count(random.Random(os.getpid()).randrange(0, COUNT))


def next_domain() -> int:
    """The next test domain id of this worker's share (:func:`domains_for_tests`, in turn, the start
    drawn per process)."""
    share = domains_for_tests()
    return share[next(_domains) % len(share)]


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
