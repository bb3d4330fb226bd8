"""dmp_impedance.wire.cdr against rclpy's own (de)serialization: the reference for every byte."""
from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dmp_impedance.wire.serialization import encode
from dmp_impedance.wire.cdr import JointStateReader, JointTrajectoryReader, MessageTemplate
from dmp_impedance.wire.templates import TrajectoryPointTemplate, joint_state_template, stamped_template

TS = get_typestore(Stores.ROS2_JAZZY)
_text = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=12)
_floats = st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), max_size=9)


def _msg(frame_id: str, names: list[str], pos: list[float], vel: list[float], eff: list[float],
         sec: int = 7, nanosec: int = 11) -> JointState:
    m = JointState(name=names, position=pos, velocity=vel, effort=eff)
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    return m


def _same(a: np.ndarray, b) -> bool:
    """Bit-for-bit equal float64 arrays (NaN payloads and signed zeros included)."""
    return np.array_equal(np.asarray(a, dtype="<f8").view("<u8"), np.asarray(b, dtype="<f8").view("<u8"))


def _name_section(frame_id: str, names) -> bytes:
    """The name section a fresh JointStateReader reads from another JointState with ``names``
    (other frame_id, stamp and values)."""
    view = JointStateReader().read(serialize_message(_msg(frame_id, list(names), [1.0], [], [], 1, 2)))
    assert view is not None
    return view[0]


@settings(max_examples=300, deadline=None)
@given(frame_id=_text, names=st.lists(_text, max_size=8), pos=_floats, vel=_floats, eff=_floats,
       sec=st.integers(-2**31, 2**31 - 1), nanosec=st.integers(0, 2**32 - 1))
def test_reader_agrees_with_rclpy_on_any_joint_state(frame_id, names, pos, vel, eff, sec, nanosec):
    msg = _msg(frame_id, names, pos, vel, eff, sec, nanosec)
    raw = serialize_message(msg)
    ref = deserialize_message(raw, JointState)
    reader = JointStateReader()
    for _ in range(2):                      # the first read walks the bytes, the second uses the layout memo
        view = reader.read(raw)
        assert view is not None
        section, p, v, e = view
        assert _same(p, ref.position) and _same(v, ref.velocity) and _same(e, ref.effort)
        # the name section depends on the names only (not on padding, frame_id or values)
        assert _name_section(frame_id + "x", ref.name) == section


def test_name_sections_differ_for_different_names_and_the_memo_never_mixes_streams():
    reader = JointStateReader()
    a = serialize_message(_msg("", ["left_s0", "left_s1"], [], [], [1.0, 2.0]))
    b = serialize_message(_msg("", ["left_s0", "left_s1x"], [], [], [1.0, 2.0]))   # same length, other name
    c = serialize_message(_msg("", ["left_s0"], [], [], [3.0]))                       # a prefix of a's names
    d = serialize_message(_msg("", ["left_s0", "left_s1"], [5.0, 6.0], [], []))       # other array filled
    seen = {}
    for raw, expect in ((a, (2, [1.0, 2.0])), (b, (2, [1.0, 2.0])), (c, (2, [3.0])), (a, (2, [1.0, 2.0])),
                        (d, (0, [5.0, 6.0])), (a, (2, [1.0, 2.0]))):
        section, *arrays = reader.read(raw)
        slot, values = expect
        assert arrays[slot].tolist() == values
        assert all(len(x) == 0 for i, x in enumerate(arrays) if i != slot)
        seen.setdefault(raw, section)
        assert seen[raw] == section
    assert len({seen[a], seen[b], seen[c]}) == 3 and seen[a] == seen[d]


def test_values_reads_a_steady_stream_and_only_the_remembered_layout():
    """JointStateReader.values: the one non-empty array of a message with the layout of the last
    full read (same names, frame, counts; any stamp and values), None for any other layout."""
    names = ["s0", "s1", "e0"]
    reader = JointStateReader()
    assert reader.layout is None and reader.values(serialize_message(JointState(name=names, effort=[1.0] * 3))) is None
    first = JointState(name=names, effort=[1.0, 2.0, 3.0])
    reader.read(serialize_message(first))
    token = reader.layout
    for k in range(5):
        msg = JointState(name=names, effort=[0.5 * k, -1e300, float(k)])
        msg.header.stamp.sec, msg.header.stamp.nanosec = 17 + k, 999_999_999 - k
        raw = serialize_message(msg)
        got = reader.values(raw)
        assert got is not None and got.tolist() == [0.5 * k, -1e300, float(k)]
        assert got.tolist() == reader.read(raw)[3].tolist() and reader.layout is token
    for other in (JointState(name=names, velocity=[1.0] * 3), JointState(name=["s0", "s1", "e1"], effort=[1.0] * 3),
                  JointState(name=names, effort=[1.0] * 2), JointState(name=names[:2], effort=[1.0] * 2)):
        assert reader.values(serialize_message(other)) is None
    reader.read(serialize_message(JointState(name=names, velocity=[4.0, 5.0, 6.0])))   # a new layout
    assert reader.layout is not token
    got = reader.values(serialize_message(JointState(name=names, velocity=[7.0, 8.0, 9.0])))
    assert got is not None and got.tolist() == [7.0, 8.0, 9.0]
    assert reader.values(serialize_message(first)) is None


def test_layout_memo_of_several_arrays_follows_every_count():
    """A stream with three non-empty arrays (fake_baxter's joint states) is read through the
    layout memo (the counts between the arrays compared too): values as rclpy's for any stamp and
    values, and a message of the same length with the counts moved between the arrays is read
    afresh, never through the memo; values() is None for such a layout."""
    names = ["a", "b", "c", "d"]
    reader = JointStateReader()
    first = _msg("base", names, [1.0] * 4, [2.0] * 4, [3.0] * 4)
    reader.read(serialize_message(first))
    token = reader.layout
    for k in range(4):
        msg = _msg("base", names, [k, -1e300, 0.5, float("nan")], [-k, 1.0, 2.0, 3.0], [7.0, k, 1e-300, -0.0],
                   sec=20 + k, nanosec=k)
        raw = serialize_message(msg)
        got = reader.read(raw)
        assert reader.layout is token and reader.values(raw) is None
        ref = deserialize_message(raw, JointState)
        assert got[0] == JointStateReader().read(raw)[0]
        for a, b in zip(got[1:], (ref.position, ref.velocity, ref.effort)):
            assert _same(a, b)
    for pos, vel, eff in (([1.0] * 3, [2.0] * 5, [3.0] * 4), ([1.0] * 4, [2.0] * 3, [3.0] * 5),
                          ([1.0] * 5, [2.0] * 4, [3.0] * 3)):
        raw = serialize_message(_msg("base", names, pos, vel, eff))
        assert len(raw) == len(serialize_message(first))
        got = JointStateReader().read(raw)
        memo = JointStateReader()
        memo.read(serialize_message(first))
        again = memo.read(raw)
        assert memo.layout is not None and [a.tolist() for a in again[1:]] == [a.tolist() for a in got[1:]] \
            == [pos, vel, eff]


def test_reader_refuses_what_it_cannot_be_sure_of():
    raw = serialize_message(_msg("base", ["left_s0", "left_s1"], [], [], [1.0, 2.0]))
    raw = raw[:raw.index(np.array([1.0, 2.0]).tobytes()) + 16]    # without rmw_serialize's spare bytes
    reader = JointStateReader()
    assert reader.read(raw)[3].tolist() == [1.0, 2.0]
    assert deserialize_message(raw, JointState).effort.tolist() == [1.0, 2.0]
    big_endian = b"\x00\x00" + raw[2:]
    assert JointStateReader().read(big_endian) is None
    for cut in range(len(raw)):             # every truncation, with and without the layout memo
        assert JointStateReader().read(raw[:cut]) is None
        assert reader.read(raw[:cut]) is None
    # bytes after the message are ignored, as by rclpy's deserializer
    assert deserialize_message(raw + b"\x07" * 16, JointState).effort.tolist() == [1.0, 2.0]
    assert JointStateReader().read(raw + b"\x07" * 16)[3].tolist() == [1.0, 2.0]
    # a name without its NUL terminator
    broken = bytearray(raw)
    broken[raw.index(b"left_s0") + 7] = ord("x")
    assert JointStateReader().read(bytes(broken)) is None
    # a count larger than the bytes
    huge = bytearray(raw)
    huge[raw.index(b"left_s0") - 8:raw.index(b"left_s0") - 4] = (10**6).to_bytes(4, "little")
    assert JointStateReader().read(bytes(huge)) is None


def test_reader_views_are_read_only():
    raw = serialize_message(_msg("", ["a"], [], [], [1.5]))
    _, _, _, e = JointStateReader().read(raw)
    with pytest.raises(ValueError):
        e[0] = 0.0


def _trajectory(frame_id: str, names: list[str], points: list[tuple[list[float], list[float], list[float]]],
                sec: int = 7, nanosec: int = 11) -> JointTrajectory:
    m = JointTrajectory(joint_names=names)
    m.header.frame_id = frame_id
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
    for pos, vel, acc in points:
        pt = JointTrajectoryPoint(positions=pos, velocities=vel, accelerations=acc)
        pt.time_from_start.sec, pt.time_from_start.nanosec = 0, 5_000_000
        m.points.append(pt)
    return m


@settings(max_examples=300, deadline=None)
@given(frame_id=_text, names=st.lists(_text, max_size=8),
       points=st.lists(st.tuples(_floats, _floats, _floats), max_size=3),
       sec=st.integers(-2**31, 2**31 - 1), nanosec=st.integers(0, 2**32 - 1))
def test_trajectory_reader_agrees_with_rclpy_on_any_trajectory(frame_id, names, points, sec, nanosec):
    raw = serialize_message(_trajectory(frame_id, names, points, sec, nanosec))
    ref = deserialize_message(raw, JointTrajectory)
    reader = JointTrajectoryReader()
    for _ in range(2):                      # the first read walks the bytes, the second uses the layout memo
        view = reader.read(raw)
        assert view is not None
        section, p, v, n = view
        assert n == len(ref.points)
        first = ref.points[0] if ref.points else JointTrajectoryPoint()
        assert _same(p, first.positions) and _same(v, first.velocities)
        # the name section depends on the names only, and is the JointState reader's for them
        assert _name_section(frame_id + "x", ref.joint_names) == section


def test_trajectory_reader_memo_follows_the_counts_and_refuses_what_it_cannot_be_sure_of():
    reader = JointTrajectoryReader()
    names = ["left_s0", "left_s1"]
    a = serialize_message(_trajectory("", names, [([1.0, 2.0], [3.0, 4.0], [])]))
    b = serialize_message(_trajectory("", names, [([1.0, 2.0], [], [5.0, 6.0])]))   # same length, other arrays
    c = serialize_message(_trajectory("", names, [([9.0, 8.0], [7.0, 6.0], [])], sec=99))
    for raw, pos, vel in ((a, [1.0, 2.0], [3.0, 4.0]), (b, [1.0, 2.0], []), (a, [1.0, 2.0], [3.0, 4.0]),
                          (c, [9.0, 8.0], [7.0, 6.0])):
        _, p, v, n = reader.read(raw)
        assert (p.tolist(), v.tolist(), n) == (pos, vel, 1)
    with pytest.raises(ValueError):
        reader.read(a)[1][0] = 0.0                               # read-only views
    assert JointTrajectoryReader().read(b"\x00\x00" + a[2:]) is None      # big-endian
    exact = a[:a.index(np.array([3.0, 4.0]).tobytes()) + 16 + 16]    # + accelerations, effort [], Duration
    assert deserialize_message(exact, JointTrajectory).points[0].velocities.tolist() == [3.0, 4.0]
    assert reader.read(exact)[2].tolist() == [3.0, 4.0]
    for cut in range(len(exact)):           # every truncation, with and without the header/names memo
        assert JointTrajectoryReader().read(exact[:cut]) is None
        assert reader.read(exact[:cut]) is None
    broken = bytearray(a)
    broken[a.index(b"left_s0") + 7] = ord("x")                  # a name without its NUL
    assert JointTrajectoryReader().read(bytes(broken)) is None


def _check_template(t: MessageTemplate, make, rng: np.random.Generator) -> None:
    """Byte-identical to the canonical serialization of the same message; rclpy and (strict)
    rosbags read it back."""
    for _ in range(50):
        values = [rng.normal(0.0, 10.0, len(b)) for b in t.blocks]
        sec, nanosec = int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))
        t.set_stamp(sec, nanosec)
        for b, v in zip(t.blocks, values):
            b[:] = v
        msg = make(sec, nanosec, values)
        payload = t.payload()
        assert payload == encode(msg, canonical=True)
        t.set_stamp(0, 0)                                       # the same write in one call
        for b in t.blocks:
            b.fill(0.0)
        assert t.filled(sec, nanosec, *values) == payload
        assert deserialize_message(payload, type(msg)) == msg
        name = type(msg).__module__.split(".")[0] + "/msg/" + type(msg).__name__
        TS.deserialize_cdr(payload, name)            # raises on any size mismatch


def test_templates_write_exactly_what_rclpy_serializes():
    rng = np.random.default_rng(3)
    names = ("head_nod", "left_e0", "right_w2")
    t = joint_state_template(names, "")

    def js(sec, nanosec, v):
        return _msg("", list(names), v[0].tolist(), v[1].tolist(), v[2].tolist(), sec, nanosec)
    _check_template(t, js, rng)
    t1 = joint_state_template(("depth", "progress"), "base", ("position",))
    _check_template(t1, lambda s, n, v: _msg("base", ["depth", "progress"], v[0].tolist(), [], [], s, n), rng)
    t2 = joint_state_template(names, "", ("effort",))
    _check_template(t2, lambda s, n, v: _msg("", list(names), [], [], v[0].tolist(), s, n), rng)

    pose = stamped_template(PoseStamped(), ("pose.position", "xyz"), ("pose.orientation", "xyzw"))

    def ps(sec, nanosec, v):
        m = PoseStamped()
        m.header.frame_id = "base"
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(x) for x in v[0])
        o = m.pose.orientation
        o.x, o.y, o.z, o.w = (float(x) for x in v[1])
        return m
    _check_template(pose, ps, rng)

    wrench = stamped_template(WrenchStamped(), ("wrench.force", "xyz"), ("wrench.torque", "xyz"))

    def ws(sec, nanosec, v):
        m = WrenchStamped()
        m.header.frame_id = "base"
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
        f, tq = m.wrench.force, m.wrench.torque
        f.x, f.y, f.z = (float(x) for x in v[0])
        tq.x, tq.y, tq.z = (float(x) for x in v[1])
        return m
    _check_template(wrench, ws, rng)

    clock = stamped_template(Clock())
    _check_template(clock, lambda s, n, _v: Clock(clock=Time(sec=s, nanosec=n)), rng)


def test_trajectory_template_writes_exactly_what_the_message_object_encodes():
    """dmp_planner's lockstep setpoints: the template's bytes are the message object's (canonical
    CDR, as published and recorded) for any values, stamp and time_from_start."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    rng = np.random.default_rng(5)
    names = [f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]
    t = TrajectoryPointTemplate(names)
    for _ in range(20):
        q, qd, qdd = rng.normal(size=(3, 7))
        sec, nanosec = int(rng.integers(0, 2**31)), int(rng.integers(0, 10**9))
        from_start = (int(rng.integers(0, 100)), int(rng.integers(0, 10**9)))
        t.set(sec, nanosec, q, qd, qdd, from_start)
        pt = JointTrajectoryPoint(positions=q.tolist(), velocities=qd.tolist(), accelerations=qdd.tolist())
        pt.time_from_start.sec, pt.time_from_start.nanosec = from_start
        msg = JointTrajectory(joint_names=names, points=[pt])
        msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
        assert t.payload() == encode(msg, canonical=True)
        back = deserialize_message(t.payload(), JointTrajectory)
        assert list(back.points[0].positions) == q.tolist() and back.header.stamp.nanosec == nanosec


def test_template_refuses_a_sentinel_it_cannot_place():
    raw = serialize_message(_msg("", ["a"], [1.0, 1.0], [], []))
    with pytest.raises(ValueError, match="exactly once"):
        MessageTemplate(raw, None, [np.array([1.0])])          # occurs twice
    with pytest.raises(ValueError, match="exactly once"):
        MessageTemplate(raw, (5, 6), [])                        # no such stamp
    with pytest.raises(ValueError, match="little-endian"):
        MessageTemplate(b"\x00\x00" + raw[2:], None, [])
