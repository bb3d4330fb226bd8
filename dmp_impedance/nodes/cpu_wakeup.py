"""Keep the CPUs awake enough for a 1 kHz loop: a Linux PM QoS CPU latency request.

A thread that sleeps until its next 1 ms deadline is woken by a timer interrupt on a CPU that is
usually idle by then. How long that CPU takes to come back depends on the idle state it chose:
the kernel's cpuidle governor picks states whose exit latency fits every open *CPU latency
request* (Documentation/power/pm_qos_interface.rst: a process opens ``/dev/cpu_dma_latency``,
writes a 32-bit value in microseconds, and the request holds while the file stays open; closing
it, or the process ending, withdraws it). With 0 only the polling state is left: an idle CPU
spins instead of halting. This is what ``cyclictest`` asks for by default (``--latency 0``) and
what real-time setups for ros2_control prescribe (disable deep C-states).

On a virtual machine the effect is large, because a halted vCPU goes back to the hypervisor and
its wake-up is an inter-processor interrupt through the host. Measured on this project's 2-core
VM (cpuidle driver ``haltpoll``; benchmarks/REALTIME_RESULTS.md, session 10): a bare 1 kHz
SCHED_FIFO loop's wake-up lateness p99 0.27-0.33 ms -> 0.03-0.19 ms; fake_baxter's CPU per 1 ms
step falls too (a CPU that does not halt keeps its caches and its frequency).

The price: an idle CPU spins (power, heat; on a VM the host's core stays busy) while the node
runs. The request needs write access to the device (root or a udev rule, see docs/REALTIME.md);
without it the node logs one warning and runs as before. A value ``< 0`` makes no request.
"""
from __future__ import annotations

import os
import struct
from typing import Any

from dmp_impedance.nodes.params import Param

#: the kernel's PM QoS CPU latency device (Documentation/power/pm_qos_interface.rst)
PM_QOS_DEVICE = "/dev/cpu_dma_latency"


class CpuWakeupLatency:
    """A CPU latency request of ``microseconds`` [us] held while this object is open.

    ``microseconds < 0``: no request (``held`` False, nothing logged). Otherwise the device at
    ``path`` is opened and the value written as a native 32-bit integer; ``held`` says whether
    that worked. A failure (no device, no permission) is one warning on ``logger``.
    """

    def __init__(self, microseconds: int, logger: Any = None, what: str = "node",
                 path: str = PM_QOS_DEVICE) -> None:
        self.microseconds = int(microseconds)
        self._fd: int | None = None
        if self.microseconds < 0:
            return
        fd: int | None = None
        try:
            fd = os.open(path, os.O_WRONLY | os.O_CLOEXEC)
            os.write(fd, struct.pack("=i", min(self.microseconds, 2**31 - 1)))
        except OSError as exc:
            if fd is not None:
                os.close(fd)
            if logger is not None:
                logger.warning(f"cpu_wakeup_latency_us {self.microseconds} not applied "
                               f"({path}: {exc.strerror}); CPUs may enter deep idle states")
            return
        self._fd = fd
        if logger is not None:
            logger.info(f"{what}: CPU wake-up latency request {self.microseconds} us held "
                        f"({path})")

    @property
    def held(self) -> bool:
        """Whether the request is in force (the device is open with the value written)."""
        return self._fd is not None

    def close(self) -> None:
        """Withdraw the request (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> "CpuWakeupLatency":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def node_cpu_wakeup(node: Any) -> CpuWakeupLatency:
    """The request of a node that declares :data:`CPU_WAKEUP_PARAM` (its value, its logger, its
    ``NODE_NAME``); the node closes it in its ``close()``."""
    return CpuWakeupLatency(int(node.params[CPU_WAKEUP_PARAM.name]), node.get_logger(), node.NODE_NAME)


#: the parameter of every node with a 1 kHz loop (impedance_bridge, fake_baxter, stiffness_estimator)
CPU_WAKEUP_PARAM = Param(
    "cpu_wakeup_latency_us", 0, "CPU wake-up latency request held while the node runs (Linux PM QoS, "
    f"{PM_QOS_DEVICE}): 0 = idle CPUs poll instead of halting, as cyclictest asks; needs write access to "
    "the device (root), else a warning; -1 = no request (docs/REALTIME.md)", min=-1, max=1_000_000,
    unit="us", read_only=True)
