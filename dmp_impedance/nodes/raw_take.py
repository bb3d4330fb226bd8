"""Taking queued messages of a subscription as CDR bytes, without a trip through the executor.

rclpy has no public call for this: :func:`take_serialized` is the package's one use of the
private ``Subscription.handle.take_message(type, raw=True)`` (with the handle held, so it cannot
be destroyed under the call). fake_baxter's physics thread polls its joint commands with it,
and bag_recorder drains its queues (in a callback, and once more at close).
"""
from __future__ import annotations

from typing import Any, Iterator

from rclpy.subscription import Subscription


def take_serialized(sub: Subscription, limit: int | None = None) -> Iterator[tuple[bytes, dict[str, Any]]]:
    """Yield the messages queued on ``sub`` (oldest first) as ``(CDR bytes, info)`` until the
    queue is empty or ``limit`` were taken. ``info`` holds ``source_timestamp`` and
    ``received_timestamp`` [ns], as rclpy's raw callbacks get it."""
    handle = sub.handle
    msg_type = sub.msg_type
    taken = 0
    while limit is None or taken < limit:
        with handle:
            got = handle.take_message(msg_type, True)
        if got is None:
            return
        taken += 1
        yield got
