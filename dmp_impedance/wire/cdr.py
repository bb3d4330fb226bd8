"""Direct access to serialized (CDR) messages on the fake Baxter's 1 kHz physics thread.

Why this is hand-written: rclpy converts every message between its C struct and a Python object
field by field. On this machine a 7-joint JointState costs ~39 us per ``take_message`` against
~11 us for taking it as bytes (``raw=True``), and publishing a message object ~6 us against
~1.4 us for publishing its bytes; on a physics thread woken every millisecond (where every cost
is 3-5x its tight-loop figure: caches are cold after each sleep) these conversions were the
largest part of the node's CPU use. rclpy takes and publishes serialized bytes, so:

* :class:`JointStateReader` pulls the joint-name section and the three value arrays out of a
  taken JointState as numpy views (no copies, no message object). It is deliberately narrow:
  anything it is not certain about (big-endian data, another encapsulation, truncated bytes,
  a string without its NUL) returns ``None`` and the caller deserializes with rclpy, which stays the
  reference; the tests check that the two agree value for value on generated messages.
* :class:`MessageTemplate` holds the exact bytes of one serialized message whose only
  variable parts are a stamp and float64 blocks; it finds those parts by their sentinel values
  in the sample, writes new values in place and hands out the bytes to publish (the tests check
  them byte for byte against the serialization of the same message).

Encoding (OMG CDR, XCDR1, as written by Fast CDR for rmw_fastrtps): a 4-byte encapsulation header
``00 01 00 00`` (CDR little-endian), then the fields in declaration order; every primitive is
aligned to its own size relative to the first byte after the header (float64 to 8); a string is
a uint32 length that counts the terminating NUL, then its bytes; a sequence is a uint32 element
count, then the elements (an empty sequence adds no alignment padding)::

    JointState = std_msgs/Header header      # int32 sec, uint32 nanosec, string frame_id
                 string[] name
                 float64[] position, velocity, effort
    JointTrajectory = std_msgs/Header header
                      string[] joint_names
                      JointTrajectoryPoint[] points   # float64[] positions, velocities,
                                                      # accelerations, effort;
                                                      # builtin_interfaces/Duration time_from_start

:class:`JointTrajectoryReader` reads the first point of a JointTrajectory (the bridge's setpoint)
the same way.
"""
from __future__ import annotations

import struct
from typing import Any

import numpy as np

__all__ = ["JointStateReader", "JointTrajectoryReader", "MessageTemplate"]

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")                  # builtin_interfaces/Time: int32 sec, uint32 nanosec
_CDR_LE = b"\x00\x01"          # encapsulation kind CDR_LE (PLAIN_CDR, little-endian)
_HEADER = 4                    # encapsulation header bytes; alignment is relative to its end
_EMPTY = np.zeros(0)
_EMPTY.flags.writeable = False


class JointStateReader:
    """Reads JointState CDR bytes into ``(name_section, position, velocity, effort)``.

    ``name_section`` is the ``name`` sequence's bytes without alignment padding (count, then each
    length and characters): equal exactly when two messages name the same joints in the same
    order, so it serves as a cache key for an already validated name list. The arrays are read-only
    float64 views into the buffer (valid while it lives).

    A steady stream costs three comparisons (one more per further non-empty array): after a full
    read, its *layout* is remembered (total length and every byte but the stamp and the values:
    frame_id, names, the counts, padding); a message of the same length with the same bytes there
    has the same fields at the same offsets (padding bytes are not guaranteed to be zero: a change
    there only costs a full read).
    """

    __slots__ = ("_layout",)

    def __init__(self) -> None:
        # (length, bytes from offset 12 to the first values, name section, arrays with a
        #  placeholder at each non-empty slot, slot, offset, count of the first non-empty array,
        #  bytes after the last values, further non-empty arrays as (slot, offset, count, offset
        #  of the bytes between the previous values and these, those bytes))
        self._layout: tuple[int, bytes, bytes, list[np.ndarray], int, int, int, bytes,
                            tuple[tuple[int, int, int, int, bytes], ...]] | None = None

    def read(self, buf: bytes) -> tuple[bytes, np.ndarray, np.ndarray, np.ndarray] | None:
        """The name section and the three arrays of ``buf``, or None when the bytes are not plain
        little-endian XCDR1 of a JointState (the caller then uses the full deserializer)."""
        lay = self._layout
        if lay is not None and len(buf) == lay[0] and buf.startswith(lay[1], 12) and buf.endswith(lay[7]):
            more = lay[8]
            if not more:
                arrays = lay[3].copy()
                if lay[6]:
                    arrays[lay[4]] = np.frombuffer(buf, "<f8", lay[6], lay[5])
                return lay[2], arrays[0], arrays[1], arrays[2]
            if all(buf.startswith(gap, at) for _, _, _, at, gap in more):
                arrays = lay[3].copy()
                arrays[lay[4]] = np.frombuffer(buf, "<f8", lay[6], lay[5])
                for slot, offset, count, _, _ in more:
                    arrays[slot] = np.frombuffer(buf, "<f8", count, offset)
                return lay[2], arrays[0], arrays[1], arrays[2]
        try:
            return self._read(buf)
        except (struct.error, ValueError, IndexError):
            return None

    @property
    def layout(self) -> object:
        """The remembered layout (an opaque token; a new object whenever a full read replaces it,
        None before the first): a caller may key what it derived from a read on it."""
        return self._layout

    def values(self, buf: bytes) -> np.ndarray | None:
        """The one non-empty array of ``buf`` (a read-only view; empty if none) when ``buf`` has
        the remembered :attr:`layout` with at most one non-empty array, else None (then
        :meth:`read` it). The steady-stream path without the name section and the tuple of
        :meth:`read`."""
        lay = self._layout
        if (lay is not None and not lay[8] and len(buf) == lay[0] and buf.startswith(lay[1], 12)
                and buf.endswith(lay[7])):
            return np.frombuffer(buf, "<f8", lay[6], lay[5]) if lay[6] else _EMPTY
        return None

    def steady(self) -> tuple[int, bytes, bytes, int, int] | None:
        """What :meth:`values` compares and reads, for a caller that keeps it (the remembered
        :attr:`layout` with at most one non-empty array; None otherwise or before a read):
        ``(length, prefix, suffix, offset, count)``. A message ``buf`` has that layout when
        ``len(buf) == length and buf.startswith(prefix, 12) and buf.endswith(suffix)``; its values
        are then ``np.frombuffer(buf, "<f8", count, offset)`` (``count`` 0: none)."""
        lay = self._layout
        if lay is None or lay[8]:
            return None
        return lay[0], lay[1], lay[7], lay[5], lay[6]

    def _read(self, buf: bytes) -> tuple[bytes, np.ndarray, np.ndarray, np.ndarray] | None:
        if buf[:2] != _CDR_LE:
            return None
        end = len(buf) - _HEADER                      # last relative offset
        # header: stamp (int32 + uint32) then frame_id (uint32 length incl. NUL + bytes)
        length = _U32.unpack_from(buf, _HEADER + 8)[0]
        if length == 0 or 12 + length > end:
            return None
        got = _names(buf, 12 + length, end)           # without the padding (whose bytes are arbitrary)
        if got is None:
            return None
        names, r = got
        arrays: list[np.ndarray] = []
        data = []                                     # (slot, absolute offset, count) of non-empty arrays
        for slot in range(3):                         # position, velocity, effort
            r = (r + 3) & ~3
            count = _U32.unpack_from(buf, _HEADER + r)[0]
            r += 4
            if count == 0:
                arrays.append(_EMPTY)
                continue
            r = (r + 7) & ~7
            if r + 8 * count > end:
                return None
            arrays.append(np.frombuffer(buf, "<f8", count, _HEADER + r))
            data.append((slot, _HEADER + r, count))
            r += 8 * count
        # bytes after the values are ignored, as by rclpy: rmw_serialize sizes its buffer for the
        # worst-case alignment of empty arrays, so its output can end in unused bytes
        slot, offset, count = data[0] if data else (0, len(buf), 0)
        more = []
        after = offset + 8 * count                    # end of the previous values
        for s, o, c in data[1:]:
            more.append((s, o, c, after, buf[after:o]))
            after = o + 8 * c
        # the placeholder (_EMPTY) at a non-empty slot is replaced by read() every time
        template = [_EMPTY if i in (d[0] for d in data) else a for i, a in enumerate(arrays)]
        self._layout = (len(buf), buf[12:offset], names, template, slot, offset, count, buf[after:],
                        tuple(more))
        return names, arrays[0], arrays[1], arrays[2]


def _names(buf: bytes, r: int, end: int) -> tuple[bytes, int] | None:
    """The string sequence at relative offset ``r`` (aligned to 4 here): (its bytes without
    padding, relative offset after it), or None when it is not well formed."""
    r = (r + 3) & ~3
    count = _U32.unpack_from(buf, _HEADER + r)[0]
    if count > (end - r) // 5:                    # every string takes >= 5 bytes
        return None
    pieces = [buf[_HEADER + r:_HEADER + r + 4]]
    r += 4
    for _ in range(count):
        r = (r + 3) & ~3
        length = _U32.unpack_from(buf, _HEADER + r)[0]
        if length == 0 or r + 4 + length > end or buf[_HEADER + r + 3 + length] != 0:
            return None
        pieces.append(buf[_HEADER + r:_HEADER + r + 4 + length])
        r += 4 + length
    return b"".join(pieces), r


class JointTrajectoryReader:
    """Reads JointTrajectory CDR bytes into ``(name_section, positions, velocities, points)`` of
    its first point (``points``: how many it has; with none the arrays are empty).

    As :class:`JointStateReader`: ``name_section`` is the ``joint_names`` sequence without
    padding (a cache key), the arrays are read-only float64 views into the buffer, and anything
    it is not certain about (every point's four arrays and ``time_from_start`` must lie within the
    bytes) returns ``None``: the caller deserializes with rclpy. The header and names of a
    stream repeat: when the bytes from ``frame_id`` to the points are those of the previous
    message, they are not parsed again.
    """

    __slots__ = ("_prefix", "_names", "_points_at")

    def __init__(self) -> None:
        self._prefix = b""          # bytes from offset 12 (frame_id) to the points count
        self._names = b""
        self._points_at = 0         # relative offset of the points count

    def read(self, buf: bytes) -> tuple[bytes, np.ndarray, np.ndarray, int] | None:
        """The name section, the first point's positions and velocities, and the number of
        points of ``buf``; None when the bytes are not plain little-endian XCDR1 of a
        JointTrajectory."""
        try:
            return self._read(buf)
        except (struct.error, ValueError, IndexError):
            return None

    def _read(self, buf: bytes) -> tuple[bytes, np.ndarray, np.ndarray, int] | None:
        if buf[:2] != _CDR_LE:
            return None
        end = len(buf) - _HEADER
        if self._points_at and buf.startswith(self._prefix, 12):
            names, r = self._names, self._points_at
        else:
            length = _U32.unpack_from(buf, _HEADER + 8)[0]      # header: stamp, frame_id
            if length == 0 or 12 + length > end:
                return None
            got = _names(buf, 12 + length, end)
            if got is None:
                return None
            names, r = got
            r = (r + 3) & ~3
            self._prefix, self._names, self._points_at = buf[12:_HEADER + r], names, r
        points = _U32.unpack_from(buf, _HEADER + r)[0]
        r += 4
        if points > (end - r) // 24:                  # every point takes >= 4 counts + a Duration
            return None
        first: list[np.ndarray] = [_EMPTY, _EMPTY]
        for i in range(points):
            for j in range(4):                        # positions, velocities, accelerations, effort
                r = (r + 3) & ~3
                count = _U32.unpack_from(buf, _HEADER + r)[0]
                r += 4
                if count:
                    r = (r + 7) & ~7
                    if r + 8 * count > end:
                        return None
                    if i == 0 and j < 2:
                        first[j] = np.frombuffer(buf, "<f8", count, _HEADER + r)
                    r += 8 * count
            r = ((r + 3) & ~3) + 8                    # time_from_start: int32 sec, uint32 nanosec
            if r > end:
                return None
        return names, first[0], first[1], points


class MessageTemplate:
    """The CDR bytes of a message whose variable parts are one stamp and some float64 blocks.

    ``sample`` is the message serialized by rclpy with sentinel values: ``stamp`` (sec, nanosec)
    in its (only) header stamp and ``blocks[i]`` in the i-th float64 field or array. Each
    sentinel's little-endian bytes must occur exactly once in ``sample`` (use values no other
    field has, e.g. random ones); their offsets are where :meth:`set_stamp` and
    :attr:`blocks` write. ``blocks`` are writable float64 views into the buffer, zero (and the
    stamp 0) until written: assign in place (``t.blocks[0][:] = q``), then publish :meth:`payload`.
    Everything else in the message (names, frame_id, lengths) stays as in the sample.
    """

    __slots__ = ("_buf", "_stamp_at", "blocks")

    def __init__(self, sample: bytes, stamp: tuple[int, int] | None, blocks: list[np.ndarray]) -> None:
        if sample[:2] != _CDR_LE:
            raise ValueError("not little-endian CDR: cannot write values in place")
        self._buf = bytearray(sample)
        self._stamp_at = -1 if stamp is None else self._find(sample, _STAMP.pack(*stamp), 4)
        self.blocks: list[np.ndarray] = []
        for b in blocks:
            values = np.ascontiguousarray(b, dtype="<f8")
            at = self._find(sample, values.tobytes(), 8)
            self.blocks.append(np.frombuffer(self._buf, "<f8", len(values), at))
        for b in self.blocks:                       # located: the sentinels are never handed out
            b.fill(0.0)
        if self._stamp_at >= 0:
            self.set_stamp(0, 0)

    @staticmethod
    def _find(sample: bytes, pattern: bytes, align: int) -> int:
        at = sample.find(pattern)
        if at < 0 or sample.find(pattern, at + 1) >= 0 or (at - _HEADER) % align:
            raise ValueError(f"sentinel {pattern.hex()} not found exactly once, aligned, in the sample")
        return at

    def set_stamp(self, sec: int, nanosec: int) -> None:
        """Write the header stamp."""
        _STAMP.pack_into(self._buf, self._stamp_at, sec, nanosec)

    def payload(self) -> bytes:
        """The current message as bytes (a copy: safe to publish while the template changes)."""
        return bytes(self._buf)

    def filled(self, sec: int, nanosec: int, *values: Any) -> bytes:
        """The message with this stamp and ``values[i]`` written into ``blocks[i]`` (each as
        long as its block), as bytes to publish."""
        self.set_stamp(sec, nanosec)
        for block, v in zip(self.blocks, values):
            block[:] = v
        return bytes(self._buf)
