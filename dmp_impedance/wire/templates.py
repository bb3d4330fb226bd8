"""Serialized-message templates for the nodes' 1 kHz / 100 Hz outgoing streams.

A :class:`dmp_impedance.wire.cdr.MessageTemplate` is built from a message serialized with sentinel
values (random float64 blocks and a sentinel stamp) by rclpy and re-encoded canonically by
rosbags, so the byte layout comes from those serializers, not from here; a node then only writes
new values in place and publishes the bytes (``Publisher.publish`` accepts serialized ``bytes``).
Why: publishing a message object costs ~6 us of field-by-field conversion in rclpy (3-5x that on a
thread woken every millisecond), bytes ~1.4 us.
"""
from __future__ import annotations

import struct
from typing import Any, Sequence

import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dmp_impedance import topics
from dmp_impedance.wire.serialization import encode
from dmp_impedance.wire.cdr import MessageTemplate

__all__ = ["TrajectoryPointTemplate", "float64_array_template", "joint_state_template", "stamped_template"]

_SENTINEL_STAMP = (1_234_567_890, 987_654_321)
_SENTINEL_DURATION = (1_357_924_680, 864_209_753)
_DURATION = struct.Struct("<iI")   # builtin_interfaces/Duration (sec int32, nanosec uint32)


def _sentinels(*sizes: int) -> list[np.ndarray]:
    """Random float64 blocks whose bytes occur nowhere else in a sample message."""
    rng = np.random.default_rng(0x5EED + sum(sizes))
    return [rng.uniform(-1e6, 1e6, n) for n in sizes]


def _with_stamp(msg: Any) -> bytes:
    """``msg`` with the sentinel stamp as exact, deterministic CDR bytes (rclpy's serialization
    re-encoded canonically by :func:`dmp_impedance.wire.serialization.encode`: rmw_serialize leaves unused bytes
    after empty sequences, which strict readers such as rosbags refuse, and arbitrary padding)."""
    stamp = msg.clock if isinstance(msg, Clock) else msg.header.stamp
    stamp.sec, stamp.nanosec = _SENTINEL_STAMP
    return encode(msg, canonical=True)


def joint_state_template(names: Sequence[str], frame_id: str,
                         fields: Sequence[str] = ("position", "velocity", "effort")) -> MessageTemplate:
    """JointState with fixed ``names`` and ``frame_id`` whose ``fields`` (of position / velocity /
    effort, in that order) hold one value per name (``blocks[i]`` for ``fields[i]``); the other
    arrays are empty."""
    blocks = _sentinels(*[len(names)] * len(fields))
    msg = JointState(name=list(names))
    msg.header.frame_id = frame_id
    for field, values in zip(fields, blocks):
        setattr(msg, field, values.tolist())
    return MessageTemplate(_with_stamp(msg), _SENTINEL_STAMP, blocks)


def stamped_template(msg: Any, *vectors: tuple[str, str], frame_id: str = topics.BASE_FRAME) -> MessageTemplate:
    """A message with a stamp (``header.stamp``, or ``clock`` of a Clock) whose float64 fields are
    ``blocks``: ``vectors`` are (attribute path, component letters), e.g. ("pose.position", "xyz")."""
    blocks = _sentinels(*[len(c) for _, c in vectors])
    if hasattr(msg, "header"):
        msg.header.frame_id = frame_id
    for (path, comps), values in zip(vectors, blocks):
        obj = msg
        for attr in path.split("."):
            obj = getattr(obj, attr)
        for c, v in zip(comps, values):
            setattr(obj, c, float(v))
    return MessageTemplate(_with_stamp(msg), _SENTINEL_STAMP, blocks)


def float64_array_template(n: int) -> MessageTemplate:
    """std_msgs/Float64MultiArray with an empty ``layout`` and ``n`` values in ``data``
    (``blocks[0]``); the message has no stamp (``set_stamp`` must not be called). The command of
    ros2_control's forward controllers (``/<controller>/commands``)."""
    if n < 1:
        raise ValueError("a Float64MultiArray template needs at least one value")
    (block,) = _sentinels(n)
    return MessageTemplate(encode(Float64MultiArray(data=block.tolist()), canonical=True), None, [block])


class TrajectoryPointTemplate:
    """trajectory_msgs/JointTrajectory with fixed ``joint_names`` (frame_id '') and one point whose
    positions, velocities and accelerations hold one value per joint (effort empty): the bytes
    of that message object as published (the setpoint stream of ``dmp_planner``)."""

    __slots__ = ("_t", "_from_start_at")

    def __init__(self, joint_names: Sequence[str]) -> None:
        n = len(joint_names)
        blocks = _sentinels(n, n, n)
        pt = JointTrajectoryPoint(positions=blocks[0].tolist(), velocities=blocks[1].tolist(),
                                  accelerations=blocks[2].tolist())
        pt.time_from_start.sec, pt.time_from_start.nanosec = _SENTINEL_DURATION
        sample = _with_stamp(JointTrajectory(joint_names=list(joint_names), points=[pt]))
        self._t = MessageTemplate(sample, _SENTINEL_STAMP, blocks)
        self._from_start_at = MessageTemplate._find(sample, _DURATION.pack(*_SENTINEL_DURATION), 4)  # noqa: SLF001
        self.set(0, 0, np.zeros(n), np.zeros(n), np.zeros(n), (0, 0))

    def set(self, sec: int, nanosec: int, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray,
            from_start: tuple[int, int]) -> None:
        """Write the stamp, the point's positions [rad], velocities [rad/s], accelerations
        [rad/s^2] and its time_from_start (sec, nanosec)."""
        t = self._t
        t.set_stamp(sec, nanosec)
        t.blocks[0][:] = q
        t.blocks[1][:] = qd
        t.blocks[2][:] = qdd
        _DURATION.pack_into(t._buf, self._from_start_at, *from_start)  # noqa: SLF001 - the same buffer

    def payload(self) -> bytes:
        """The current message as bytes (a copy)."""
        return self._t.payload()
