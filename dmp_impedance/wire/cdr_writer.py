"""Hand-written CDR encoders for fake_baxter's variable-layout status messages.

rclpy converts a message object to its C struct field by field before it serializes it: for
fake_baxter's 7-marker ``visualization_msgs/MarkerArray`` (30 Hz) ~360 us per message on this
machine, for the 36-value ``diagnostic_msgs/DiagnosticStatus`` of ``/robot/state`` (10 Hz)
~150 us. Their layouts change with the values (strings, point counts), so the fixed
:class:`dmp_impedance.wire.cdr.MessageTemplate` does not fit; these encoders write the bytes
directly (``Publisher.publish`` takes serialized ``bytes``). Encoding as in
:mod:`dmp_impedance.wire.cdr` (XCDR1 little-endian, alignment relative to the end of the 4-byte
encapsulation header, an empty sequence adds no padding), with zero padding: the bytes are the
canonical encoding of :func:`dmp_impedance.wire.serialization.encode` (the tests compare them
byte for byte). No rclpy.
"""
from __future__ import annotations

import struct
from typing import Any, Sequence

import numpy as np

__all__ = ["diagnostic_status_cdr", "marker_array_cdr"]

_HEADER = b"\x00\x01\x00\x00"       # encapsulation CDR_LE
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_ID_TYPE_ACTION = struct.Struct("<iii")
_POSE_SCALE_COLOR_TAIL = struct.Struct("<10d4f")   # pose (7), scale (3) float64, color float32
_ZEROS = bytes(8)
#: a Marker's fields between ``color`` and ``text`` when they are empty/zero: lifetime (0, 0),
#: frame_locked false; then (after ``points``) colors [], texture_resource "", texture (stamp 0,
#: frame_id "", format "", data []), uv_coordinates []; all 4-byte aligned after ``points``
_LIFETIME_LOCKED = struct.pack("<iI?", 0, 0, False)
_AFTER_POINTS = (_U32.pack(0) + _U32.pack(1) + b"\x00" + bytes(3)      # colors [], texture_resource ""
                 + _STAMP.pack(0, 0) + _U32.pack(1) + b"\x00" + bytes(3)   # texture.header
                 + _U32.pack(1) + b"\x00" + bytes(3)                    # texture.format ""
                 + _U32.pack(0) + _U32.pack(0))                         # texture.data [], uv []
#: after ``text`` (4-byte aligned): mesh_resource "", mesh_file ("", []), mesh_use_embedded_materials
_AFTER_TEXT = _U32.pack(1) + b"\x00" + bytes(3) + _U32.pack(1) + b"\x00" + bytes(3) + _U32.pack(0) + b"\x00"


#: the CDR bytes of the KeyValue pairs seen, each padded to a multiple of 4 (a KeyValue starts
#: 4-aligned, so its bytes do not depend on where it is), with that padding's length: a status
#: repeats most of its pairs; at most _PAIRS_MAX remembered (then forgotten all at once)
_PAIRS: dict[tuple[str, str], tuple[bytes, int]] = {}
_PAIRS_MAX = 512


def _string(out: bytearray, s: bytes) -> None:
    """Append a CDR string (4-aligned uint32 length with the NUL, bytes, NUL)."""
    pad = -(len(out) - 4) % 4
    if pad:
        out += _ZEROS[:pad]
    out += _U32.pack(len(s) + 1)
    out += s
    out += b"\x00"


def _align(out: bytearray, n: int) -> None:
    pad = -(len(out) - 4) % n
    if pad:
        out += _ZEROS[:pad]


def _pair(k: str, v: str) -> tuple[bytes, int]:
    """One KeyValue from a 4-aligned offset: (its bytes padded to a multiple of 4, the padding)."""
    kb, vb = k.encode(), v.encode()
    out = _U32.pack(len(kb) + 1) + kb + b"\x00"
    out += _ZEROS[:-len(out) % 4]
    out += _U32.pack(len(vb) + 1) + vb + b"\x00"
    pad = -len(out) % 4
    return out + _ZEROS[:pad], pad


def diagnostic_status_cdr(level: int, name: str, message: str, hardware_id: str,
                          values: Sequence[tuple[str, str]]) -> bytes:
    """CDR bytes of ``diagnostic_msgs/DiagnosticStatus`` (``level`` a byte; ``values`` the
    KeyValue pairs in order). The pairs' bytes come from :data:`_PAIRS` (fake_baxter's
    /robot/state: 32 pairs at 10 Hz, most of them as in the status before), joined once."""
    out = bytearray(_HEADER)
    out.append(level & 0xFF)
    _string(out, name.encode())
    _string(out, message.encode())
    _string(out, hardware_id.encode())
    _align(out, 4)
    out += _U32.pack(len(values))
    if not values:
        return bytes(out)
    pairs = _PAIRS
    parts = []
    pad = 0
    for kv in values:
        got = pairs.get(kv)
        if got is None:
            got = _pair(*kv)
            if len(pairs) >= _PAIRS_MAX:
                pairs.clear()
            pairs[kv] = got
        parts.append(got[0])
        pad = got[1]
    out += b"".join(parts)
    # the last pair's padding is not part of the message (nothing aligned follows it)
    return bytes(out[:len(out) - pad]) if pad else bytes(out)


def marker_array_cdr(sec: int, nanosec: int, frame_id: str, layout: Sequence[tuple[str, int]],
                     shapes: Sequence[Any], add: int = 0, delete: int = 2) -> bytes:
    """CDR bytes of ``visualization_msgs/MarkerArray``: one Marker per ``(ns, type)`` of
    ``layout`` (id 0, header ``(sec, nanosec, frame_id)``) from the shape at the same index
    (:class:`dmp_impedance.robot.markers.Shape`: ``visible`` -> action ``add``/``delete``,
    ``position``, ``orientation`` (x y z w), ``scale`` [m], ``color`` (r g b a), ``points``
    (n, 3) [m], ``text``); every other field empty or zero."""
    out = bytearray(_HEADER)
    out += _U32.pack(len(layout))
    head = _STAMP.pack(sec, nanosec)
    frame = frame_id.encode()
    for (ns, kind), s in zip(layout, shapes):
        _align(out, 4)
        out += head
        _string(out, frame)
        _string(out, ns.encode())
        _align(out, 4)
        out += _ID_TYPE_ACTION.pack(0, kind, add if s.visible else delete)
        _align(out, 8)
        out += _POSE_SCALE_COLOR_TAIL.pack(*s.position.tolist(), *s.orientation.tolist(), *s.scale.tolist(),
                                           *s.color)
        out += _LIFETIME_LOCKED
        _align(out, 4)
        pts = s.points
        n = len(pts)
        out += _U32.pack(n)
        if n:
            _align(out, 8)
            out += np.ascontiguousarray(pts, dtype="<f8").tobytes()
        _align(out, 4)
        out += _AFTER_POINTS
        _string(out, s.text.encode())
        _align(out, 4)
        out += _AFTER_TEXT
    return bytes(out)
