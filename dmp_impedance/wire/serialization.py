"""rclpy messages <-> CDR bytes that every bag reader accepts (canonical CDR when needed)."""
from __future__ import annotations

from typing import Any

from dmp_impedance.bags.errors import BagError
from dmp_impedance.wire import msgdefs
from dmp_impedance.wire.message_types import message_class


def decode(type_name: str, data: bytes) -> Any:
    """Deserialize CDR ``data`` into an rclpy message object of ``type_name`` (needs rclpy)."""
    from rclpy.serialization import deserialize_message  # noqa: PLC0415

    return deserialize_message(data, message_class(type_name))



def encode(msg: Any, canonical: bool = False) -> bytes:
    """CDR bytes of an rclpy message that every bag reader accepts.

    ``rclpy.serialization.serialize_message`` over-sizes the buffer (junk bytes at the end)
    when a message has empty sequences, e.g. ``JointState`` with ``effort=[]``; ``rosbags``
    rejects such buffers. Messages with an empty sequence anywhere (or every message with
    ``canonical``: zeroed padding, deterministic bytes) are therefore re-encoded by
    :func:`canonical_cdr` (slow path, ~50 us); all others are returned as serialized (fast
    path: the bytes a publisher would send).
    """
    from rclpy.serialization import serialize_message  # noqa: PLC0415

    data = serialize_message(msg)
    if not canonical and not _has_empty_sequence(msg):
        return data
    return canonical_cdr(_rclpy_type_name(msg), data)


def _has_empty_sequence(msg: Any) -> bool:
    """True when any sequence field of an rclpy message (recursively) is empty."""
    fields = msg.get_fields_and_field_types()
    for name, typ in fields.items():
        value = getattr(msg, name)
        if hasattr(value, "get_fields_and_field_types"):
            if _has_empty_sequence(value):
                return True
        elif typ.startswith("sequence<"):
            if len(value) == 0:
                return True
            if "/" in typ and any(_has_empty_sequence(v) for v in value):
                return True
        elif "/" in typ and "[" in typ and any(_has_empty_sequence(v) for v in value):  # fixed array of messages
            return True
    return False


def _rclpy_type_name(msg: Any) -> str:
    mod = type(msg).__module__.split(".")  # e.g. sensor_msgs.msg._joint_state
    return f"{mod[0]}/{mod[1]}/{type(msg).__name__}"


def canonical_cdr(type_name: str, data: bytes) -> bytes:
    """Canonical CDR of the message in ``data``: trailing junk dropped, padding bytes zeroed.

    The message is decoded with the ``rosbags`` Jazzy type store (after cutting up to 8
    trailing bytes if needed) and encoded again, which gives deterministic bytes identical to
    what ``rosbags`` and ``mcap_ros2`` write. Field values are unchanged.
    """
    ts = msgdefs.jazzy_typestore()
    full = msgdefs.normalize_type_name(type_name)
    for cut in range(0, min(len(data), 8) + 1):
        try:
            obj = ts.deserialize_cdr(data[:len(data) - cut], full)
        except Exception:  # noqa: BLE001 - size mismatch: try a shorter buffer
            continue
        return bytes(ts.serialize_cdr(obj, full))
    raise BagError(f"CDR buffer of {len(data)} bytes is not a valid {full}")
