"""Message conventions of the sEMG streams (shared by emg_publisher, stiffness_estimator, calibrate).

* chunks: ``sensor_msgs/Image``, encoding ``64FC1``, ``height`` = samples, ``width`` = channels,
  ``step = 8*width``, little-endian row-major float64, ``header.stamp`` = time of the FIRST
  sample, ``header.frame_id = "emg"``;
* stream info (latched ``<topic>/info``): ``diagnostic_msgs/DiagnosticStatus`` with key/values
  ``sample_rate_hz``, ``channel_names`` (comma separated), ``pairs`` (e.g. ``0-1,2-3``),
  ``units``, plus ``chunk_size``, ``full_scale`` (0 = unknown) and ``source``.

:class:`ChunkReader` reads a chunk from its serialized bytes (the estimator's raw subscription)
without building a message object; :func:`image_layout_error` and :func:`image_to_chunk` take
either.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any, Protocol, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from sensor_msgs.msg import Image

ENCODING = "64FC1"
FRAME_ID = "emg"


def time_msg(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def chunk_to_image(chunk: np.ndarray, first_sample_ns: int, frame_id: str = FRAME_ID) -> Image:
    """``(n_samples, n_channels)`` float64 chunk -> Image 64FC1 (row-major, little-endian)."""
    arr = np.ascontiguousarray(chunk, dtype="<f8")
    msg = Image()
    msg.header.stamp = time_msg(first_sample_ns)
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(arr.shape[0]), int(arr.shape[1])
    msg.encoding = ENCODING
    msg.is_bigendian = 0
    msg.step = 8 * msg.width
    msg.data = arr.tobytes()
    return msg


class ChunkLike(Protocol):
    """What :func:`image_layout_error` and :func:`image_to_chunk` read: an ``Image`` or a :class:`RawChunk`."""

    encoding: str
    height: int
    width: int
    step: int
    is_bigendian: int
    data: Any


def image_layout_error(msg: ChunkLike, n_channels: int | None = None) -> str | None:
    """Why ``msg`` is not a valid sEMG chunk (with ``n_channels`` columns), or ``None``."""
    if msg.encoding != ENCODING:
        return f"encoding '{msg.encoding}', expected '{ENCODING}'"
    if msg.height < 1 or msg.width < 1:
        return f"empty chunk {msg.height}x{msg.width}"
    if n_channels is not None and msg.width != n_channels:
        return f"{msg.width} channels, expected {n_channels}"
    if msg.step != 8 * msg.width:
        return f"step {msg.step}, expected {8 * msg.width}"
    if len(msg.data) != msg.height * msg.step:
        return f"{len(msg.data)} data bytes, expected {msg.height * msg.step}"
    return None


def image_to_chunk(msg: ChunkLike) -> np.ndarray:
    """Image 64FC1 -> ``(height, width)`` float64 array (validate with :func:`image_layout_error`)."""
    dt = ">f8" if msg.is_bigendian else "<f8"
    arr = np.frombuffer(msg.data, dtype=dt).reshape(msg.height, msg.width)
    return arr.astype(np.float64) if msg.is_bigendian else arr


_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")       # builtin_interfaces/Time: int32 sec, uint32 nanosec
_CDR_LE = b"\x00\x01"               # encapsulation CDR_LE; alignment is relative to the 4 bytes after it
_ENC = ENCODING.encode()


class RawChunk:
    """An sEMG chunk read from its serialized ``sensor_msgs/Image`` bytes (:class:`ChunkReader`).

    The fields :func:`image_layout_error` and :func:`image_to_chunk` read, the stamp of the
    first sample [ns], and where the sample bytes are in ``buf``: ``buf[:data_offset]`` is the
    whole message before them (header, layout fields, the data length), and nothing follows them.
    """

    __slots__ = ("buf", "stamp_ns", "height", "width", "step", "data_offset", "data")
    encoding = ENCODING
    is_bigendian = 0

    def __init__(self, buf: bytes, stamp_ns: int, height: int, width: int, step: int, data_offset: int,
                 count: int) -> None:
        self.buf, self.stamp_ns = buf, stamp_ns
        self.height, self.width, self.step = height, width, step
        self.data_offset = data_offset
        self.data = memoryview(buf)[data_offset:data_offset + count]

    def with_data(self, values: np.ndarray) -> bytes:
        """The serialized Image of the same header and layout with ``values`` (float64, as many
        bytes as the chunk's data) as its data: e.g. the envelope of this chunk."""
        return self.buf[:self.data_offset] + np.ascontiguousarray(values, dtype="<f8").tobytes()


class ChunkReader:
    """Reads the serialized ``sensor_msgs/Image`` of an sEMG chunk without a message object.

    Deliberately narrow, as :class:`dmp_impedance.wire.cdr.JointStateReader`: only plain
    little-endian XCDR1 bytes of a ``64FC1`` little-endian chunk whose data end the buffer exactly,
    with a UTF-8 frame_id without NUL, are read; anything else returns ``None`` and the caller
    deserializes with rclpy (which stays the reference, layout errors included). A steady stream
    costs one comparison: after a full read, the bytes between the stamp and the samples (frame_id,
    height, width, encoding, is_bigendian, step, the data length) and the total length are
    remembered; a message with the same ones has the same layout.
    """

    __slots__ = ("_layout",)

    def __init__(self) -> None:
        # (length, bytes from offset 12 to the data, height, width, step, data offset, data count)
        self._layout: tuple[int, bytes, int, int, int, int, int] | None = None

    def read(self, buf: bytes) -> RawChunk | None:
        """The chunk in ``buf``, or None (not certain: deserialize with rclpy)."""
        lay = self._layout
        if lay is not None and len(buf) == lay[0] and buf.startswith(lay[1], 12) and buf[:2] == _CDR_LE:
            sec, nsec = _STAMP.unpack_from(buf, 4)
            return RawChunk(buf, sec * 1_000_000_000 + nsec, lay[2], lay[3], lay[4], lay[5], lay[6])
        try:
            return self._read(buf)
        except (struct.error, ValueError, IndexError):
            return None

    def _read(self, buf: bytes) -> RawChunk | None:
        if buf[:2] != _CDR_LE or len(buf) < 16:
            return None
        end = len(buf) - 4                               # relative offsets: from byte 4
        sec, nsec = _STAMP.unpack_from(buf, 4)
        length = _U32.unpack_from(buf, 12)[0]            # frame_id: uint32 length incl. NUL, bytes
        if length == 0 or 12 + length > end:
            return None
        frame = buf[16:15 + length]
        if buf[15 + length] != 0 or b"\x00" in frame:
            return None
        frame.decode()                                   # rclpy refuses non-UTF-8 (ValueError: fallback)
        r = (12 + length + 3) & ~3
        height, width, length = struct.unpack_from("<III", buf, 4 + r)
        r += 12
        if length != len(_ENC) + 1 or r + length > end or buf[4 + r:4 + r + length] != _ENC + b"\x00":
            return None
        r += length
        is_bigendian = buf[4 + r]
        r += 1
        r = (r + 3) & ~3
        step = _U32.unpack_from(buf, 4 + r)[0]
        r = (r + 4 + 3) & ~3
        count = _U32.unpack_from(buf, 4 + r)[0]
        r += 4
        if is_bigendian != 0 or r + count != end:
            return None
        offset = 4 + r
        self._layout = (len(buf), buf[12:offset], height, width, step, offset, count)
        return RawChunk(buf, sec * 1_000_000_000 + nsec, height, width, step, offset, count)


@dataclass
class StreamInfo:
    """Content of a ``<topic>/info`` message."""

    sample_rate_hz: float
    channel_names: list[str]
    pairs: str = ""
    units: str = ""
    chunk_size: int = 0
    full_scale: float = 0.0
    source: str = ""
    extra: dict[str, str] = field(default_factory=dict)

    def to_msg(self, name: str, message: str = "", hardware_id: str = FRAME_ID) -> DiagnosticStatus:
        values = {
            "sample_rate_hz": repr(float(self.sample_rate_hz)),
            "channel_names": ",".join(self.channel_names),
            "pairs": self.pairs,
            "units": self.units,
            "chunk_size": str(int(self.chunk_size)),
            "full_scale": repr(float(self.full_scale)),
            "source": self.source,
            **self.extra,
        }
        return DiagnosticStatus(level=DiagnosticStatus.OK, name=name, message=message or self.source,
                                hardware_id=hardware_id,
                                values=[KeyValue(key=k, value=v) for k, v in values.items()])

    @classmethod
    def from_msg(cls, msg: DiagnosticStatus) -> "StreamInfo":
        """Parse; raises ``ValueError`` for a missing/invalid rate or channel list."""
        kv = {v.key: v.value for v in msg.values}
        try:
            fs = float(kv["sample_rate_hz"])
        except (KeyError, ValueError):
            raise ValueError("stream info without a valid 'sample_rate_hz'") from None
        names = [n.strip() for n in kv.get("channel_names", "").split(",") if n.strip()]
        if not (fs > 0) or not names:
            raise ValueError("stream info needs sample_rate_hz > 0 and channel_names")
        known = {"sample_rate_hz", "channel_names", "pairs", "units", "chunk_size", "full_scale", "source"}
        try:
            full_scale = float(kv.get("full_scale", "0") or 0)
            chunk = int(kv.get("chunk_size", "0") or 0)
        except ValueError:
            full_scale, chunk = 0.0, 0
        return cls(sample_rate_hz=fs, channel_names=names, pairs=kv.get("pairs", ""), units=kv.get("units", ""),
                   chunk_size=chunk, full_scale=full_scale, source=kv.get("source", ""),
                   extra={k: v for k, v in kv.items() if k not in known})


def key_values(values: dict[str, object]) -> list[KeyValue]:
    return [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]


def joint_state(names: Sequence[str], values: np.ndarray, ns: int, frame_id: str = ""):
    """``sensor_msgs/JointState`` named vector (values in ``position``)."""
    from sensor_msgs.msg import JointState  # noqa: PLC0415

    msg = JointState()
    msg.header.stamp = time_msg(ns)
    msg.header.frame_id = frame_id
    msg.name = list(names)
    msg.position = [float(v) for v in values]
    return msg
