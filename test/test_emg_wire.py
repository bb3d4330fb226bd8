"""The estimator's chunk codec on serialized bytes (:class:`dmp_impedance.nodes.emg_msgs.ChunkReader`)
against rclpy's (de)serialization, which stays the reference. No processes."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image

from dmp_impedance.nodes.emg_msgs import ChunkReader, chunk_to_image, image_to_chunk, stamp_ns


def _image(rows: int, cols: int, ns: int, frame_id: str = "emg", seed: int = 0) -> Image:
    return chunk_to_image(np.random.default_rng(seed).normal(size=(rows, cols)), ns, frame_id)


@pytest.mark.parametrize("frame_id", ["", "e", "emg", "abcd", "a much longer frame id"])
@pytest.mark.parametrize("shape", [(1, 1), (20, 4), (7, 3), (200, 8)])
def test_reader_agrees_with_rclpy(frame_id: str, shape: tuple[int, int]) -> None:
    reader = ChunkReader()
    for i, ns in enumerate((0, 1_700_000_000_123_456_789, 5, 2 ** 31 * 1_000_000_000 - 1)):
        raw = serialize_message(_image(*shape, ns, frame_id, seed=i))
        ref = deserialize_message(raw, Image)
        got = reader.read(raw)          # the first read is a full one, the others use the layout
        assert got is not None
        assert got.stamp_ns == stamp_ns(ref.header.stamp) == ns
        assert (got.height, got.width, got.step, got.encoding, got.is_bigendian) == \
            (ref.height, ref.width, ref.step, ref.encoding, ref.is_bigendian)
        assert bytes(got.data) == bytes(ref.data)
        np.testing.assert_array_equal(image_to_chunk(got), image_to_chunk(ref))
        # with_data: the message with the same header and layout and other samples (rclpy's
        # padding bytes are arbitrary: compared field by field)
        values = np.random.default_rng(100 + i).normal(size=shape)
        out = got.with_data(values)
        assert len(out) == len(raw) and out[:got.data_offset] == raw[:got.data_offset]
        back = deserialize_message(out, Image)
        assert back.header == ref.header and stamp_ns(back.header.stamp) == ns
        assert (back.height, back.width, back.step, back.encoding, back.is_bigendian) == \
            (ref.height, ref.width, ref.step, ref.encoding, 0)
        assert bytes(back.data) == values.astype("<f8").tobytes()


def test_reader_leaves_everything_else_to_rclpy() -> None:
    reader = ChunkReader()
    good = serialize_message(_image(20, 4, 123))
    assert reader.read(good) is not None
    cases = {}
    msg = _image(20, 4, 123)
    msg.is_bigendian = 1
    cases["big-endian"] = serialize_message(msg)
    msg = _image(20, 4, 123)
    msg.encoding = "32FC1"
    cases["encoding"] = serialize_message(msg)
    msg = _image(20, 4, 123)
    msg.encoding = "64FC1x"
    cases["longer encoding"] = serialize_message(msg)
    cases["trailing bytes"] = good + b"\0" * 8
    cases["truncated"] = good[:-8]
    cases["big-endian CDR"] = b"\x00\x00" + good[2:]
    cases["empty"] = b""
    cases["header only"] = good[:10]
    bad_frame = bytearray(serialize_message(_image(20, 4, 123, frame_id="emg")))
    bad_frame[16] = 0xFF                                   # not UTF-8
    cases["frame_id not UTF-8"] = bytes(bad_frame)
    nul_frame = bytearray(bad_frame)
    nul_frame[16] = 0                                      # a NUL inside the string
    cases["NUL in frame_id"] = bytes(nul_frame)
    for what, raw in cases.items():
        assert ChunkReader().read(raw) is None, what       # a full read
        assert reader.read(raw) is None, what              # after the layout of `good` was learnt
    # a message of the same length whose layout bytes differ is read in full, not with the old layout
    other = serialize_message(_image(20, 4, 456, frame_id="xyz"))
    got = reader.read(other)
    assert got is not None and got.stamp_ns == 456
    assert reader.read(good) is not None and reader.read(good).stamp_ns == 123
    wide = serialize_message(_image(10, 8, 789))           # same data size, other height / width
    got = reader.read(wide)
    assert got is not None and (got.height, got.width) == (10, 8)
