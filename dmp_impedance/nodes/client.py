"""The client side of the nodes, for processes that observe or drive them (the demo's observer,
the test harnesses): spin an executor for a while or until a condition holds, call a Trigger
service. Plain rclpy; no node of the package needs these itself."""
from __future__ import annotations

import time
from typing import Any, Callable

from std_srvs.srv import Trigger


def spin_for(executor: Any, seconds: float, until: Callable[[], bool] | None = None, *,
             step_s: float = 0.01) -> bool:
    """Spin ``executor`` for ``seconds`` [s] or until ``until()`` is true; return ``until()``
    (``True`` without a condition). ``step_s`` [s] bounds each wait for work."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=step_s)
        if until is not None and until():
            return True
    return until() if until is not None else True


def call_trigger(node: Any, executor: Any, service: str, timeout: float) -> tuple[bool, str]:
    """Call the std_srvs/Trigger ``service`` from ``node`` (spun by ``executor``) and wait up to
    ``timeout`` [s] for it to appear and again for the answer: ``(success, message)``, or
    ``(False, reason)`` when it is not available or does not answer."""
    cli = node.create_client(Trigger, service)
    try:
        if not cli.wait_for_service(timeout_sec=timeout):
            return False, f"service {service} not available"
        fut = cli.call_async(Trigger.Request())
        executor.spin_until_future_complete(fut, timeout_sec=timeout)
        if not fut.done() or fut.result() is None:
            return False, f"{service} did not answer"
        return bool(fut.result().success), str(fut.result().message)
    finally:
        node.destroy_client(cli)
