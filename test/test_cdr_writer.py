"""The hand-written CDR encoders (dmp_impedance.wire.cdr_writer) give the canonical bytes of the
same rclpy message, byte for byte, and rclpy reads them back to the same values."""
from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from geometry_msgs.msg import Point
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import Marker, MarkerArray

from dmp_impedance.robot import markers
from dmp_impedance.robot.baxter import NEUTRAL, LeftArm
from dmp_impedance.robot.task import CuttingObject
from dmp_impedance.wire.cdr_writer import diagnostic_status_cdr, marker_array_cdr
from dmp_impedance.wire.serialization import encode

_OBJ = CuttingObject.load("demo_object")
SCENES = {
    "stiffness": dict(k_joint=np.array([1500.0, 1500.0, 1000.0, 1000.0, 300.0, 300.0, 200.0])),
    "task in contact": dict(obj=_OBJ, force=np.array([1.0, -2.0, 3.5]),
                            state={"front_z": _OBJ.block.top_z - 0.01, "kerf_offset": 0.001}),
    "bare": {},
}


def _marker_array(shapes: list[markers.Shape], sec: int, nanosec: int) -> MarkerArray:
    msg = MarkerArray(markers=[Marker() for _ in markers.LAYOUT])
    for m, (ns, kind), s in zip(msg.markers, markers.LAYOUT, shapes):
        m.header.frame_id = "base"
        m.header.stamp.sec, m.header.stamp.nanosec = sec, nanosec
        m.ns, m.type, m.id = ns, kind, 0
        m.action = Marker.ADD if s.visible else Marker.DELETE
        p, o, sc, c = m.pose.position, m.pose.orientation, m.scale, m.color
        p.x, p.y, p.z = s.position.tolist()
        o.x, o.y, o.z, o.w = s.orientation.tolist()
        sc.x, sc.y, sc.z = s.scale.tolist()
        c.r, c.g, c.b, c.a = s.color
        m.points = [Point(x=x, y=y, z=z) for x, y, z in s.points.tolist()]
        m.text = s.text
    return msg


@pytest.mark.parametrize("scene", sorted(SCENES))
def test_marker_array_bytes_equal_the_canonical_serialization(scene: str) -> None:
    arm = LeftArm()
    q = np.array(NEUTRAL, dtype=float) + 0.1
    shapes = markers.arm_scene(arm, q, **SCENES[scene])
    raw = marker_array_cdr(1_700_000_123, 456_789, "base", markers.LAYOUT, shapes, Marker.ADD, Marker.DELETE)
    assert raw == encode(_marker_array(shapes, 1_700_000_123, 456_789), canonical=True)
    back = deserialize_message(raw, MarkerArray)
    assert [m.ns for m in back.markers] == [ns for ns, _ in markers.LAYOUT]
    assert back.markers[0].points[3].z == shapes[0].points[3, 2]


def test_diagnostic_status_bytes_equal_the_canonical_serialization() -> None:
    values = [("ready", "true"), ("a" * 5, "é 1.5"), ("", ""), ("k", "x" * 13)] * 9
    raw = diagnostic_status_cdr(DiagnosticStatus.WARN[0], "robot", "stopped", "fake_baxter", values)
    msg = DiagnosticStatus(level=DiagnosticStatus.WARN, name="robot", message="stopped", hardware_id="fake_baxter",
                           values=[KeyValue(key=k, value=v) for k, v in values])
    assert raw == encode(msg, canonical=True)
    back = deserialize_message(raw, DiagnosticStatus)
    assert back.level == DiagnosticStatus.WARN
    assert [(kv.key, kv.value) for kv in back.values] == values


def test_diagnostic_status_bytes_stay_canonical_as_the_pair_cache_fills_and_clears() -> None:
    """Statuses whose values change between calls (the remembered pairs of the one before, new
    ones, and more new ones than the cache holds, so it is cleared on the way), each equal to
    the canonical serialization; the last pair with and without padding after it."""
    from dmp_impedance.wire import cdr_writer

    for i in range(2 * cdr_writer._PAIRS_MAX // 3):
        values = [("ready", "true"), ("count", str(i)), ("stamp_s", f"{i}.{i:09d}"), ("x", "y" * (i % 4))]
        raw = diagnostic_status_cdr(DiagnosticStatus.OK[0], "robot", "enabled", "fake_baxter", values)
        msg = DiagnosticStatus(level=DiagnosticStatus.OK, name="robot", message="enabled", hardware_id="fake_baxter",
                               values=[KeyValue(key=k, value=v) for k, v in values])
        assert raw == encode(msg, canonical=True), i
    assert len(cdr_writer._PAIRS) <= cdr_writer._PAIRS_MAX
    empty = DiagnosticStatus(level=DiagnosticStatus.OK, name="r", message="", hardware_id="h")
    assert diagnostic_status_cdr(DiagnosticStatus.OK[0], "r", "", "h", []) == encode(empty, canonical=True)
