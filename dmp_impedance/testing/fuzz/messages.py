"""The fuzz messages: one builder per subscribed message type, and the topics they go to."""
from __future__ import annotations

import importlib

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from dmp_impedance.testing.fuzz.values import BAD_FLOATS, FUZZ, Gen, INF, NAN

# =========================================================================== messages
def set_stamp(header: Any, stamp: tuple[int, int]) -> None:
    header.stamp.sec, header.stamp.nanosec = int(stamp[0]), int(stamp[1])


class Messages:
    """One generator per subscribed message type."""

    def __init__(self, gen: Gen) -> None:
        self.g = gen
        self.emg_next_ns = time.time_ns()

    def joint_state(self, topic: str) -> Any:
        from sensor_msgs.msg import JointState
        g, r = self.g, self.g.r
        m = JointState()
        set_stamp(m.header, g.stamp())
        m.header.frame_id = FUZZ
        m.name = g.names()
        n = len(m.name)
        lo, hi = (0.0, 2000.0) if "stiffness" in topic else (-3.5, 3.5)
        if topic.endswith("joint_command"):
            fields = r.choice([("position",), ("velocity",), ("effort",), ("effort",), (),
                               ("position", "effort"), ("position", "velocity", "effort")])
            lo, hi = -100.0, 100.0
        else:
            fields = ("position", "velocity", "effort")
        for f in fields:
            setattr(m, f, g.floats(g.length(n), lo, hi))
        return m

    def trajectory(self, _topic: str) -> Any:
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from dmp_impedance.robot.baxter import POSITION_LOWER, POSITION_UPPER
        g, r = self.g, self.g.r
        m = JointTrajectory()
        set_stamp(m.header, g.stamp())
        m.header.frame_id = FUZZ
        m.joint_names = g.names()
        n = len(m.joint_names)
        for _ in range(r.choice([1, 1, 1, 1, 0, 2, 5, 200])):
            p = JointTrajectoryPoint()
            if r.random() < 0.35 and n == 7:   # valid setpoint anywhere in the joint limits
                p.positions = [r.uniform(a, b) for a, b in zip(POSITION_LOWER, POSITION_UPPER)]
                p.velocities = [r.uniform(-5, 5) for _ in range(7)]
            else:
                p.positions = g.floats(g.length(n), -4.0, 4.0)
                p.velocities = g.floats(r.choice([n, 0, g.length(n)]), -10.0, 10.0)
                p.accelerations = g.floats(r.choice([n, 0, g.length(n)]), -100.0, 100.0)
                p.effort = g.floats(r.choice([0, 0, g.length(n)]))
            p.time_from_start = Duration(sec=r.choice([0, 1, -5, 2 ** 31 - 1, -(2 ** 31)]),
                                         nanosec=r.choice([0, 999_999_999, 2 ** 32 - 1]))
            m.points.append(p)
        return m

    def image(self, _topic: str) -> Any:
        from sensor_msgs.msg import Image
        g, r = self.g, self.g.r
        m = Image()
        h, w = 20, 4
        self.emg_next_ns += 10_000_000
        ns = self.emg_next_ns
        k = r.randrange(8)
        if k == 1:
            ns -= 50_000_000                     # backwards
        elif k == 2:
            ns += 10 * 1_000_000_000             # gap
        elif k == 3:
            ns = 0
        if k >= 6:
            set_stamp(m.header, g.stamp())
        else:
            m.header.stamp.sec, m.header.stamp.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        m.header.frame_id = r.choice(["emg", FUZZ, ""])
        m.encoding = r.choice(["64FC1"] * 4 + ["32FC1", "mono8", "rgb8", "64FC4", "", "x" * 300])
        if r.random() < 0.3:
            h = r.choice([0, 1, 7, 2000, 2 ** 32 - 1])
        if r.random() < 0.3:
            w = r.choice([0, 1, 3, 5, 64, 2 ** 32 - 1])
        m.height, m.width = h, w
        m.step = 8 * w if r.random() < 0.8 else r.choice([0, 1, 7, 8 * w + 1, 2 ** 32 - 1])
        m.is_bigendian = r.choice([0, 0, 0, 1, 2, 255])
        n = min(h * w, 50_000)   # the publisher keeps 50 of them: stay well below 1 GB
        kind = r.randrange(7)
        if kind == 0:
            arr = np.full(n, NAN)
        elif kind == 1:
            arr = np.full(n, r.choice([INF, -INF, 1e308, -1e308]))
        elif kind == 2:
            arr = np.where(np.arange(n) % 2, 1e308, -1e308)
        elif kind == 3:
            arr = np.zeros(n)                    # flat line
        else:
            arr = np.array([r.gauss(0.0, 0.1) for _ in range(n)]) if n < 5000 else np.random.default_rng(
                r.randrange(2 ** 32)).normal(0, 0.1, n)
            if kind == 4 and n:
                arr[r.randrange(n)] = r.choice(BAD_FLOATS)
        data = arr.astype("<f8").tobytes()
        lk = r.randrange(8)
        if lk == 0:
            data = b""
        elif lk == 1:
            data = data[:-1]
        elif lk == 2:
            data = data + b"\x00" * r.choice([1, 8, 1000])
        elif lk == 3:
            data = bytes(r.getrandbits(8) for _ in range(r.choice([3, 64, 800])))
        m.data = data
        return m

    def info(self, _topic: str) -> Any:
        from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
        g, r = self.g, self.g.r
        vals = {
            "sample_rate_hz": r.choice(["2000.0", "2000.0", "0", "-1", "nan", "inf", "1e308", "abc", "",
                                        "1e-300", "50", "1e9", "100000"]),
            "channel_names": r.choice(["biceps,triceps,forearm_flexor,forearm_extensor"] * 3 +
                                      ["", ",,,", "a", "a,a,a,a", ",".join(f"c{i}" for i in range(64)),
                                       ",".join(f"c{i}" for i in range(5000)), "x" * 5000]),
            "pairs": r.choice(["0-1,2-3", "", "0-99", "a-b", "-", "0-0", "0-1-2-3", ",", "1-0,3-2", "0-1,0-1"]),
            "units": g.string()[:100],
            "chunk_size": r.choice(["20", "0", "-5", "x", "1e9"]),
            "full_scale": r.choice(["0", "0.0", "nan", "-5", "inf", "1e308", "abc", "0.5"]),
        }
        keys = [k for k in vals if r.random() < 0.9]
        st = DiagnosticStatus(name=g.string()[:50], message=g.string()[:50], hardware_id=FUZZ)
        st.level = bytes([r.randrange(256)])
        st.values = [KeyValue(key=k, value=vals[k]) for k in keys]
        if r.random() < 0.2:
            st.values.append(KeyValue(key=g.string()[:20], value=g.string()[:20]))
        return st

    def float64(self, _topic: str) -> Any:
        from std_msgs.msg import Float64
        return Float64(data=self.g.r.choice(BAD_FLOATS + [0.0, -1.0, 1e-9, 0.2, 0.3, 1.0, 5.0, 1e6]))

    def bool_(self, _topic: str) -> Any:
        from std_msgs.msg import Bool
        return Bool(data=self.g.r.random() < 0.7)

    def uint16(self, _topic: str) -> Any:
        from std_msgs.msg import UInt16
        return UInt16(data=self.g.r.choice([0, 1, 2, 10, 100, 1000, 65535, self.g.r.randrange(65536)]))

    def empty(self, _topic: str) -> Any:
        from std_msgs.msg import Empty
        return Empty()


@dataclass(frozen=True)
class TopicSpec:
    topic: str
    type_name: str            # module.Class
    gen: str                  # Messages method
    weight: float             # relative share of the cases
    latched: bool = False     # publish TRANSIENT_LOCAL (matches latched and volatile subscribers)
    subscribers: tuple[str, ...] = ()


#: every topic a node subscribes (grep create_subscription in dmp_impedance/nodes/*.py)
TOPICS = (
    TopicSpec("/robot/joint_states", "sensor_msgs.msg.JointState", "joint_state", 8, False,
              ("impedance_bridge", "dmp_planner")),
    TopicSpec("/robot/limb/left/joint_command", "sensor_msgs.msg.JointState", "joint_state", 8, False,
              ("fake_baxter",)),
    TopicSpec("/dmp/setpoint", "trajectory_msgs.msg.JointTrajectory", "trajectory", 8, False,
              ("impedance_bridge",)),
    TopicSpec("/dmp/stiffness", "sensor_msgs.msg.JointState", "joint_state", 5, False, ("impedance_bridge",)),
    TopicSpec("/stiffness/joint", "sensor_msgs.msg.JointState", "joint_state", 5, False, ("impedance_bridge",)),
    TopicSpec("/emg/raw", "sensor_msgs.msg.Image", "image", 8, False, ("stiffness_estimator",)),
    TopicSpec("/emg/raw/info", "diagnostic_msgs.msg.DiagnosticStatus", "info", 2, True,
              ("stiffness_estimator",)),
    TopicSpec("/robot/limb/left/joint_command_timeout", "std_msgs.msg.Float64", "float64", 1, True,
              ("fake_baxter",)),
    TopicSpec("/robot/limb/left/set_speed_ratio", "std_msgs.msg.Float64", "float64", 1, True, ("fake_baxter",)),
    TopicSpec("/robot/set_super_enable", "std_msgs.msg.Bool", "bool_", 0.5, True, ("fake_baxter",)),
    TopicSpec("/robot/joint_state_publish_rate", "std_msgs.msg.UInt16", "uint16", 0.3, True, ("fake_baxter",)),
    TopicSpec("/robot/limb/left/suppress_gravity_compensation", "std_msgs.msg.Empty", "empty", 0.5, False,
              ("fake_baxter",)),
    TopicSpec("/robot/limb/left/suppress_cuff_interaction", "std_msgs.msg.Empty", "empty", 0.3, False,
              ("fake_baxter",)),
    TopicSpec("/robot/set_super_reset", "std_msgs.msg.Empty", "empty", 0.2, False, ("fake_baxter",)),
    TopicSpec("/robot/set_super_stop", "std_msgs.msg.Empty", "empty", 0.1, False, ("fake_baxter",)),
)
#: type confusion: a second type on a subscribed topic (DDS must not deliver it; the recorder
#: sees two types and must not crash)
CONFUSED = (("/robot/joint_states", "std_msgs.msg.String"), ("/emg/raw", "std_msgs.msg.Float64"),
            ("/dmp/setpoint", "sensor_msgs.msg.JointState"))


def _noop(_msg: Any) -> None:
    """Callback of subscriptions whose messages are taken directly (never by an executor)."""


def _import(type_name: str) -> type:
    mod, cls = type_name.rsplit(".", 1)
    return getattr(importlib.import_module(mod), cls)


