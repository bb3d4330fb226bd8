"""rclpy messages <-> CDR bytes that every bag reader accepts (canonical CDR when needed)."""
from __future__ import annotations

import functools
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


@functools.lru_cache(maxsize=1)
def _cdr_typestore() -> Any:
    """An empty ``rosbags`` type store; :func:`_typestore_for` adds each type on its first use.

    rosbags' built-in Jazzy store imports the stores of seven ROS 2 releases (hundreds of
    dataclasses, ~0.08 CPU-s); a node building a few message templates at start-up needs five
    types (~4 ms each from their definitions)."""
    from rosbags.typesys import Stores, get_typestore  # noqa: PLC0415

    return get_typestore(Stores.EMPTY)


def _typestore_for(full: str) -> Any:
    """The :func:`_cdr_typestore` with ``full`` (``pkg/msg/Type``) and the types it uses registered,
    from the same complete definition that a bag's schema holds (:func:`msgdefs.message_definition`:
    the installed ``.msg`` files, rosbags' Jazzy definitions where a file is missing)."""
    ts = _cdr_typestore()
    if full not in ts.fielddefs:
        from rosbags.typesys import get_types_from_msg  # noqa: PLC0415

        _, text = msgdefs.message_definition(full)
        ts.register(get_types_from_msg(text, full))
    return ts


def canonical_cdr(type_name: str, data: bytes) -> bytes:
    """Canonical CDR of the message in ``data``: trailing junk dropped, padding bytes zeroed.

    The message is decoded with a ``rosbags`` type store that knows the type from its Jazzy
    definition (:func:`_typestore_for`; after cutting up to 8 trailing bytes if needed) and
    encoded again, which gives deterministic bytes identical to what ``rosbags`` and
    ``mcap_ros2`` write. Field values are unchanged.
    """
    full = msgdefs.normalize_type_name(type_name)
    try:
        ts = _typestore_for(full)
    except (msgdefs.DefinitionNotFound, ValueError) as exc:
        raise BagError(f"no message definition for {full}: {exc}") from None
    for cut in range(0, min(len(data), 8) + 1):
        try:
            obj = ts.deserialize_cdr(data[:len(data) - cut], full)
        except Exception:  # noqa: BLE001 - size mismatch: try a shorter buffer
            continue
        return bytes(ts.serialize_cdr(obj, full))
    raise BagError(f"CDR buffer of {len(data)} bytes is not a valid {full}")
