"""Test domains (dmp_impedance.testing.ros_env): workers never share one, and the default domain
of a worker's children is no test's domain."""
from __future__ import annotations

import os

import pytest

from dmp_impedance.testing.ros_env import FIRST, COUNT, default_domain, domains_for_tests, next_domain, worker_slot


def _worker(k: int, n: int) -> dict[str, str]:
    return {"PYTEST_XDIST_WORKER": f"gw{k}", "PYTEST_XDIST_WORKER_COUNT": str(n)}


@pytest.mark.parametrize("n", [1, 2, 3, 8, COUNT // 2])
def test_workers_have_disjoint_domains_and_each_default_is_no_tests_domain(n: int) -> None:
    envs = [_worker(k, n) for k in range(n)] if n > 1 else [{}]
    defaults = [default_domain(e) for e in envs]
    shares = [set(domains_for_tests(e)) for e in envs]
    everything = set(defaults).union(*shares)
    assert everything <= set(range(FIRST, FIRST + COUNT))
    assert len(everything) == len(defaults) + sum(len(s) for s in shares)   # all disjoint
    assert all(len(s) >= COUNT // n - 1 for s in shares)


def test_worker_slot_reads_the_xdist_variables() -> None:
    assert worker_slot({}) == (0, 1)
    assert worker_slot(_worker(1, 2)) == (1, 2)
    assert worker_slot({"PYTEST_XDIST_WORKER": "master"}) == (0, 1)
    for bad in (_worker(2, 2), _worker(0, COUNT // 2 + 1)):
        with pytest.raises(RuntimeError):
            worker_slot(bad)
    assert domains_for_tests(_worker(COUNT // 2 - 1, COUNT // 2)) == [FIRST + COUNT - 1]


def test_this_process_defaults_to_its_reserved_domain_and_hands_out_others() -> None:
    """test/conftest.py put the worker's default in its environment (whatever was inherited), and
    the test domains of this process never equal it."""
    assert os.environ["ROS_DOMAIN_ID"] == os.environ["DMP_IMPEDANCE_DOMAIN_ID"] == str(default_domain())
    handed = {next_domain() for _ in range(2 * COUNT)}
    assert default_domain() not in handed
    assert handed == set(domains_for_tests())
