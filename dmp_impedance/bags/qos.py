"""Offered QoS profiles as rosbag2 stores them per topic (Jazzy string enums; Humble's
integer enums and Foxy's infinite durations are read too)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import yaml

from dmp_impedance.bags.rosbag2_yaml import dump_yaml

#: rmw's "infinite" duration as rosbag2 writes it: 9223372036 s + 854775807 ns = 2**63-1 ns
INFINITE_SEC = 9223372036
INFINITE_NSEC = 854775807
_INFINITE_NS = 2**63 - 1


_HISTORY = ("system_default", "keep_last", "keep_all", "unknown")
_RELIABILITY = ("system_default", "reliable", "best_effort", "unknown", "best_available")
_DURABILITY = ("system_default", "transient_local", "volatile", "unknown", "best_available")
_LIVELINESS = ("system_default", "automatic", "manual_by_node", "manual_by_topic", "unknown",
               "best_available")


def _enum_name(value: Any, names: tuple[str, ...], what: str) -> str:
    if isinstance(value, bool):
        raise ValueError(f"bad QoS {what}: {value!r}")
    if isinstance(value, int):
        if 0 <= value < len(names):
            return names[value]
        return "unknown"
    text = str(value).strip().lower()
    if text.isdigit():
        return _enum_name(int(text), names, what)
    if text not in names:
        raise ValueError(f"bad QoS {what}: {value!r}")
    return text


def _duration(value: Any) -> tuple[int, int]:
    """``{sec, nsec}`` -> (sec, nsec); Foxy's 2147483647/4294967295 and >= 2**63-1 ns are infinite."""
    if isinstance(value, dict):
        sec, nsec = int(value.get("sec", 0)), int(value.get("nsec", 0))
    else:
        sec, nsec = int(value[0]), int(value[1])
    if (sec, nsec) == (2147483647, 4294967295) or sec * 1_000_000_000 + nsec >= _INFINITE_NS:
        return INFINITE_SEC, INFINITE_NSEC
    return sec, nsec


@dataclass(frozen=True)
class OfferedQos:
    """One publisher's offered QoS as rosbag2 stores it (Jazzy: lower-case string enums).

    Durations are ``(sec, nsec)``; rmw's infinite is ``(9223372036, 854775807)``. ``history``
    and ``depth`` are ``unknown``/``0`` for discovered publishers (DDS does not transmit them).
    """

    history: str = "unknown"
    depth: int = 0
    reliability: str = "reliable"
    durability: str = "volatile"
    deadline: tuple[int, int] = (INFINITE_SEC, INFINITE_NSEC)
    lifespan: tuple[int, int] = (INFINITE_SEC, INFINITE_NSEC)
    liveliness: str = "automatic"
    liveliness_lease_duration: tuple[int, int] = (INFINITE_SEC, INFINITE_NSEC)
    avoid_ros_namespace_conventions: bool = False

    def to_dict(self) -> dict[str, Any]:
        """rosbag2 v9 form (key order as rosbag2 writes it)."""
        return {
            "history": self.history,
            "depth": int(self.depth),
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": {"sec": self.deadline[0], "nsec": self.deadline[1]},
            "lifespan": {"sec": self.lifespan[0], "nsec": self.lifespan[1]},
            "liveliness": self.liveliness,
            "liveliness_lease_duration": {"sec": self.liveliness_lease_duration[0],
                                          "nsec": self.liveliness_lease_duration[1]},
            "avoid_ros_namespace_conventions": bool(self.avoid_ros_namespace_conventions),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "OfferedQos":
        """Parse one entry of either form (Jazzy strings or Humble/Iron integers)."""
        inf = {"sec": INFINITE_SEC, "nsec": INFINITE_NSEC}
        return cls(
            history=_enum_name(d.get("history", 3), _HISTORY, "history"),
            depth=int(d.get("depth", 0)),
            reliability=_enum_name(d.get("reliability", 1), _RELIABILITY, "reliability"),
            durability=_enum_name(d.get("durability", 2), _DURABILITY, "durability"),
            deadline=_duration(d.get("deadline", inf)),
            lifespan=_duration(d.get("lifespan", inf)),
            liveliness=_enum_name(d.get("liveliness", 1), _LIVELINESS, "liveliness"),
            liveliness_lease_duration=_duration(d.get("liveliness_lease_duration", inf)),
            avoid_ros_namespace_conventions=bool(d.get("avoid_ros_namespace_conventions", False)),
        )

    @classmethod
    def from_rclpy(cls, profile: Any) -> "OfferedQos":
        """From an ``rclpy.qos.QoSProfile`` (e.g. ``TopicEndpointInfo.qos_profile``), duck-typed."""

        def dur(d: Any) -> tuple[int, int]:
            ns = int(getattr(d, "nanoseconds", 0))
            if ns <= 0 or ns >= _INFINITE_NS:  # rmw reports "unspecified" as 0 -> infinite
                return INFINITE_SEC, INFINITE_NSEC
            return ns // 1_000_000_000, ns % 1_000_000_000

        return cls(
            history=_enum_name(int(profile.history), _HISTORY, "history"),
            depth=int(profile.depth),
            reliability=_enum_name(int(profile.reliability), _RELIABILITY, "reliability"),
            durability=_enum_name(int(profile.durability), _DURABILITY, "durability"),
            deadline=dur(profile.deadline),
            lifespan=dur(profile.lifespan),
            liveliness=_enum_name(int(profile.liveliness), _LIVELINESS, "liveliness"),
            liveliness_lease_duration=dur(profile.liveliness_lease_duration),
            avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
        )


def as_offered_qos(q: Any) -> OfferedQos:
    """An :class:`OfferedQos`, a rosbag2 QoS dict or an rclpy ``QoSProfile`` -> OfferedQos."""
    if isinstance(q, OfferedQos):
        return q
    if isinstance(q, dict):
        return OfferedQos.from_dict(q)
    if hasattr(q, "reliability") and hasattr(q, "durability"):
        return OfferedQos.from_rclpy(q)
    raise TypeError(f"not a QoS profile: {q!r}")


def parse_qos_profiles(value: Any) -> list[OfferedQos]:
    """``offered_qos_profiles`` in any rosbag2 form (YAML string, list, empty) -> list."""
    if value is None or value == "" or value == []:
        return []
    if isinstance(value, str):
        value = yaml.safe_load(value)
        if value is None:
            return []
    if isinstance(value, dict):
        value = [value]
    if not isinstance(value, list):
        raise ValueError(f"offered_qos_profiles is neither a list nor a YAML string: {value!r}")
    return [OfferedQos.from_dict(d) for d in value]


def qos_profiles_yaml(profiles: Sequence[OfferedQos]) -> str:
    """Channel-metadata form: the YAML block sequence as a string ("" when empty)."""
    if not profiles:
        return ""
    return dump_yaml([p.to_dict() for p in profiles]).rstrip("\n")
