"""The CPU wake-up latency request (Linux PM QoS) that the 1 kHz nodes hold while they run."""
from __future__ import annotations

import os
import struct
from pathlib import Path

import pytest

from dmp_impedance.nodes.cpu_wakeup import CPU_WAKEUP_PARAM, PM_QOS_DEVICE, CpuWakeupLatency
from dmp_impedance.testing.processes import open_files


class Log:
    """Collects what a node logger would print."""

    def __init__(self) -> None:
        self.lines: list[tuple[str, str]] = []

    def info(self, text: str) -> None:
        self.lines.append(("info", text))

    def warning(self, text: str) -> None:
        self.lines.append(("warning", text))


def test_request_writes_the_value_and_holds_the_file_until_closed(tmp_path: Path) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    log = Log()
    req = CpuWakeupLatency(25, log, "fake_baxter", path=str(dev))
    assert req.held and req.microseconds == 25
    assert struct.unpack("=i", dev.read_bytes()) == (25,)       # the kernel's binary form
    assert str(dev) in open_files(os.getpid())
    assert [lvl for lvl, _ in log.lines] == ["info"] and "25 us" in log.lines[0][1]
    req.close()
    req.close()                                                   # idempotent
    assert not req.held and str(dev) not in open_files(os.getpid())


def test_negative_value_makes_no_request(tmp_path: Path) -> None:
    dev = tmp_path / "cpu_dma_latency"
    dev.write_bytes(b"")
    log = Log()
    with CpuWakeupLatency(-1, log, path=str(dev)) as req:
        assert not req.held and str(dev) not in open_files(os.getpid())
    assert dev.read_bytes() == b"" and log.lines == []


def test_missing_device_is_one_warning_and_no_request(tmp_path: Path) -> None:
    log = Log()
    req = CpuWakeupLatency(0, log, path=str(tmp_path / "absent"))
    assert not req.held
    assert len(log.lines) == 1 and log.lines[0][0] == "warning"
    assert "not applied" in log.lines[0][1] and "absent" in log.lines[0][1]


def test_the_real_device_is_held_where_it_may_be_written() -> None:
    """On this machine (root, as in CI) the device is written; elsewhere the request fails
    cleanly. Either way the state matches the device's permission."""
    writable = os.access(PM_QOS_DEVICE, os.W_OK)
    with CpuWakeupLatency(0, Log()) as req:
        assert req.held == writable
        assert (PM_QOS_DEVICE in open_files(os.getpid())) == writable
    assert PM_QOS_DEVICE not in open_files(os.getpid())


@pytest.mark.parametrize("value, ok", [(-1, True), (0, True), (1_000_000, True), (-2, False),
                                       (1_000_001, False)])
def test_parameter_is_validated(value: object, ok: bool) -> None:
    problem = CPU_WAKEUP_PARAM.validate(value)
    assert (problem is None) == ok, problem
    assert CPU_WAKEUP_PARAM.read_only and CPU_WAKEUP_PARAM.default == 0
