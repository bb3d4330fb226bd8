#!/usr/bin/env python3
"""Fuzz campaign over the real nodes: every subscribed topic and every parameter.

Starts ``fake_baxter``, ``stiffness_estimator``, ``emg_publisher``, ``impedance_bridge``,
``dmp_planner`` (with a model built from :class:`~dmp_impedance.demonstration.CutDemonstration`)
and ``bag_recorder`` as processes on an isolated DDS domain (own ``ROS_DOMAIN_ID``, discovery
limited to localhost), starts the plan, and then, from an in-process rclpy node:

* publishes random, extreme and malformed messages on every topic a node subscribes (wrong
  sizes, NaN, +-inf, huge numbers, empty arrays, unknown / duplicate joint names, wrong image
  encodings / dimensions / data lengths, out-of-order and absurd stamps, type confusion);
* sets random, extreme and malformed values for every parameter of every node (discovered via
  ``list_parameters`` / ``describe_parameters``: wrong types, NaN, huge, negative, empty lists,
  wrong lengths, bad paths, a YAML file with a ``!!python/object`` tag) through the
  ``set_parameters`` services, and restores the value afterwards;
* starts nodes with bad start-up parameters (paths, types, values): each must exit with code 2
  and one ``error:`` line, without a traceback;

while a monitor checks every command of the ``impedance_bridge`` on
``/robot/limb/left/joint_command`` (TORQUE mode: 7 finite efforts within
``dmp_impedance.robot.baxter.EFFORT_LIMIT``) and the other nodes' outputs (finite joint states,
setpoints and stiffness within the mapping's bounds). Messages the fuzzer itself sends on shared
topics carry ``header.frame_id`` starting with ``fuzz``; the monitor judges every message that
does not (conservative: an untagged fuzz message would be judged too, never the reverse).

Afterwards: every node still alive, no traceback in any log, nodes with topic inputs logged
``rejected`` lines, the system recovers (correct stream info, robot re-enabled, plan restarted:
the bridge commands again), SIGINT shuts everything down with exit code 0, the bag is readable
and the ``!!python/object`` payload never ran.

Run: ``.venv/bin/python benchmarks/fuzz_campaign.py --seed 1 --duration 600 --out /tmp/fuzz``
(JSON summary in ``--out``). ``test/test_fuzz.py`` runs a short version of the same campaign.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import random
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
LEFT = ["left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2"]
FUZZ = "fuzz"           # header.frame_id prefix of every fuzz message on a shared topic
NODES = ("fake_baxter", "stiffness_estimator", "emg_publisher", "impedance_bridge", "dmp_planner",
         "bag_recorder")
#: nodes with topic inputs whose logs must show rejections
REJECTING_NODES = ("fake_baxter", "stiffness_estimator", "impedance_bridge", "dmp_planner")

NAN, INF = float("nan"), float("inf")
BAD_FLOATS = [NAN, INF, -INF, 1e308, -1e308, 1.7976931348623157e308, 5e-324, -0.0, 1e12, -1e12, 1e30]
INT64_MAX, INT64_MIN = 2 ** 63 - 1, -(2 ** 63)


# =========================================================================== value pools
class Gen:
    """Random, extreme and malformed values (one seeded ``random.Random``)."""

    def __init__(self, rng: random.Random, files: dict[str, str]) -> None:
        self.r = rng
        self.files = files  # label -> path of prepared bad files
        self.stamp_prev = (0, 0)

    def chance(self, p: float) -> bool:
        return self.r.random() < p

    def float_(self, lo: float = -3.0, hi: float = 3.0, p_bad: float = 0.3) -> float:
        return self.r.choice(BAD_FLOATS) if self.chance(p_bad) else self.r.uniform(lo, hi)

    def floats(self, n: int, lo: float = -3.0, hi: float = 3.0) -> list[float]:
        mode = self.r.randrange(6)
        if mode == 0:      # all valid
            return [self.r.uniform(lo, hi) for _ in range(n)]
        if mode == 1:      # one bad element
            v = [self.r.uniform(lo, hi) for _ in range(n)]
            if n:
                v[self.r.randrange(n)] = self.r.choice(BAD_FLOATS)
            return v
        if mode == 2:      # all bad
            return [self.r.choice(BAD_FLOATS) for _ in range(n)]
        if mode == 3:      # huge finite, alternating signs (inf - inf = NaN traps)
            return [(1e308 if i % 2 else -1e308) * self.r.choice((1.0, -1.0)) for i in range(n)]
        if mode == 4:      # large but plausible-looking
            return [self.r.uniform(-1e6, 1e6) for _ in range(n)]
        return [self.float_(lo, hi) for _ in range(n)]

    def length(self, n: int) -> int:
        return self.r.choice([n, n, n, n, 0, max(0, n - 1), n + 1, self.r.randrange(0, 20), 1000])

    def names(self) -> list[str]:
        r = self.r
        k = r.randrange(12)
        if k <= 2:
            return list(LEFT)
        if k == 3:
            return r.sample(LEFT, 7)
        if k == 4:
            from dmp_impedance.nodes.fake_baxter import ALL_JOINTS
            return list(ALL_JOINTS)
        if k == 5:
            return r.sample(LEFT, r.randrange(1, 7))
        if k == 6:
            return LEFT + ["left_w3"]
        if k == 7:
            return ["bogus", "left_s9", "", " left_s0"] + LEFT[:3]
        if k == 8:
            return LEFT + [r.choice(LEFT)]          # duplicate
        if k == 9:
            return []
        if k == 10:
            return [f"j{i}" for i in range(500)]
        return [r.choice(["x" * 1000, "left_s0\u0142", "\t", "left_s0 ", "LEFT_S0"]) for _ in range(7)]

    def stamp(self) -> tuple[int, int]:
        r = self.r
        now = time.time_ns()
        k = r.randrange(10)
        if k <= 3:
            s = (now // 1_000_000_000, now % 1_000_000_000)
        elif k == 4:
            s = (0, 0)
        elif k == 5:
            s = (2 ** 31 - 1, 999_999_999)
        elif k == 6:
            s = (-(2 ** 31), 0)
        elif k == 7:
            s = (now // 1_000_000_000 + r.choice((-1000, 1000, -1, 10)), 0)
        elif k == 8:
            s = (now // 1_000_000_000, 2 ** 32 - 1)            # nanosec out of range
        else:
            s = self.stamp_prev                                  # duplicate / out of order
        self.stamp_prev = s
        return s

    def string(self) -> str:
        r = self.r
        return r.choice(["", "x" * 10000, "\u00fcn\u00efc\u00f6de", "*", "[", "../../etc/passwd",
                         "/nonexistent/dir/file.yaml", "/", "/dev/null", "/proc/self/mem",
                         self.files["bad_yaml"], self.files["evil_yaml"], self.files["dir"],
                         self.files["binary"], "a,b,,c", "0-1,2-3", "0-99", "1e400", "nan", "-1",
                         f"word{r.randrange(1000)}"])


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
    return getattr(__import__(mod, fromlist=[cls]), cls)


# =========================================================================== parameters
def param_cases(gen: Gen, name: str, descriptor: Any, n_random: int) -> list[tuple[str, Any]]:
    """(label, rcl_interfaces ParameterValue) cases for one declared parameter."""
    from rcl_interfaces.msg import ParameterType as T
    from rcl_interfaces.msg import ParameterValue
    r = gen.r
    t = descriptor.type

    def pv(kind: int, value: Any) -> ParameterValue:
        v = ParameterValue(type=kind)
        attr = {T.PARAMETER_BOOL: "bool_value", T.PARAMETER_INTEGER: "integer_value",
                T.PARAMETER_DOUBLE: "double_value", T.PARAMETER_STRING: "string_value",
                T.PARAMETER_BYTE_ARRAY: "byte_array_value", T.PARAMETER_BOOL_ARRAY: "bool_array_value",
                T.PARAMETER_INTEGER_ARRAY: "integer_array_value",
                T.PARAMETER_DOUBLE_ARRAY: "double_array_value",
                T.PARAMETER_STRING_ARRAY: "string_array_value"}.get(kind)
        if attr:
            setattr(v, attr, value)
        return v

    wrong = [(T.PARAMETER_BOOL, True), (T.PARAMETER_INTEGER, 7), (T.PARAMETER_DOUBLE, 0.5),
             (T.PARAMETER_STRING, "0.5"), (T.PARAMETER_BYTE_ARRAY, [b"\x01"]),
             (T.PARAMETER_BOOL_ARRAY, [True]), (T.PARAMETER_INTEGER_ARRAY, [1, 2]),
             (T.PARAMETER_DOUBLE_ARRAY, [0.5] * 7), (T.PARAMETER_STRING_ARRAY, ["a"]), (T.PARAMETER_NOT_SET, None)]
    cases: list[tuple[str, Any]] = [(f"type {k}", pv(k, v)) for k, v in wrong if k != t]
    fr = descriptor.floating_point_range[0] if descriptor.floating_point_range else None
    ir = descriptor.integer_range[0] if descriptor.integer_range else None
    if t == T.PARAMETER_DOUBLE:
        vals = [NAN, INF, -INF, 1e308, -1e308, -1.0, 0.0, 5e-324, 1e-9, 1e9]
        if fr is not None:
            vals += [fr.from_value, fr.to_value, math.nextafter(fr.from_value, -INF),
                     math.nextafter(fr.to_value, INF)]
            lo, hi = max(fr.from_value, -1e6), min(fr.to_value, 1e6)
        else:
            lo, hi = -1e3, 1e3
        vals += [r.uniform(lo, hi) for _ in range(n_random)]
        cases += [(f"{v!r}", pv(t, float(v))) for v in vals]
    elif t == T.PARAMETER_INTEGER:
        vals = [-1, 0, 1, INT64_MAX, INT64_MIN, 10 ** 9]
        if ir is not None:
            vals += [ir.from_value, ir.to_value, max(INT64_MIN, ir.from_value - 1), min(INT64_MAX, ir.to_value + 1)]
            lo, hi = max(ir.from_value, -10 ** 6), min(ir.to_value, 10 ** 6)
        else:
            lo, hi = -1000, 1000
        vals += [r.randint(lo, hi) for _ in range(n_random)]
        cases += [(f"{v}", pv(t, int(v))) for v in vals]
    elif t == T.PARAMETER_STRING:
        vals = ["", "x" * 10000, "\u00fcn\u00efc\u00f6de", "*", "[", "(", "../../../../etc/passwd",
                "/nonexistent/dir/file.yaml", "/", "/dev/null", "/proc/self/mem", "/proc/fuzz/out",
                gen.files["bad_yaml"], gen.files["evil_yaml"], gen.files["dir"], gen.files["binary"],
                gen.files["noperm"], "0-1,2-3", "0-99", "a-b", "a,,b", "1,2,nan", "-1,-2", "1e400"]
        vals += [gen.string() for _ in range(n_random)]
        cases += [(repr(v[:40]), pv(t, v)) for v in vals]
    elif t == T.PARAMETER_BOOL:
        cases += [("True", pv(t, True)), ("False", pv(t, False))]
    elif t == T.PARAMETER_DOUBLE_ARRAY:
        vals = [[], [NAN] * 7, [INF] * 7, [-INF], [1e308] * 7, [-1.0] * 7, [0.0] * 6, [0.0] * 8,
                [0.0] * 1000, [0.5], [0.5] * 7, [0.0] * 7, [1e-9] * 7, [5.0] * 7, [2.0] * 7]
        vals += [[r.uniform(-3.0, 3.0) for _ in range(r.choice([1, 6, 7, 8]))] for _ in range(n_random)]
        vals += [[r.uniform(0.0, 1.0)] for _ in range(n_random)]
        cases += [(f"{v[:3]}..len{len(v)}", pv(t, [float(x) for x in v])) for v in vals]
    elif t == T.PARAMETER_STRING_ARRAY:
        vals = [[], [""], ["*"], ["/robot/*"], ["["], ["x" * 1000] * 100, ["/a", "/a"], ["\u00fc"]]
        cases += [(f"{v[:2]}..len{len(v)}", pv(t, v)) for v in vals]
    elif t in (T.PARAMETER_INTEGER_ARRAY, T.PARAMETER_BOOL_ARRAY):
        cases += [("[]", pv(t, [])), ("big", pv(t, [INT64_MAX] * 3 if t == T.PARAMETER_INTEGER_ARRAY
                                              else [True] * 3))]
    r.shuffle(cases)
    return cases


def _empty_value(ptype: int) -> Any:
    """An empty array of an array type (the value of a parameter declared without one)."""
    from rcl_interfaces.msg import ParameterValue
    return ParameterValue(type=ptype)


# =========================================================================== statistics
@dataclass
class Stats:
    topic_cases: Counter = field(default_factory=Counter)          # topic -> messages sent
    confused_cases: Counter = field(default_factory=Counter)
    param_tried: Counter = field(default_factory=Counter)          # "node/param" -> cases
    param_accepted: Counter = field(default_factory=Counter)
    param_rejected: Counter = field(default_factory=Counter)
    param_no_reason: list = field(default_factory=list)            # rejections without a reason
    param_reasons: dict = field(default_factory=dict)              # "node/param" -> sample reasons
    param_accepted_samples: dict = field(default_factory=dict)     # "node/param" -> accepted labels
    service_failures: list = field(default_factory=list)
    startup_cases: list = field(default_factory=list)              # (node, args, rc, first error line)
    monitored: Counter = field(default_factory=Counter)            # what the monitor judged
    violations: list = field(default_factory=list)
    rejection_lines: dict = field(default_factory=dict)            # node -> 'rejected' lines in its log
    recovery: dict = field(default_factory=dict)
    exit_codes: dict = field(default_factory=dict)

    def violation(self, text: str) -> None:
        if len(self.violations) < 200:
            self.violations.append(text)

    def summary(self) -> dict[str, Any]:
        per_node: dict[str, dict[str, int]] = defaultdict(lambda: {"tried": 0, "accepted": 0, "rejected": 0})
        for key, n in self.param_tried.items():
            node = key.split("/")[0]
            per_node[node]["tried"] += n
            per_node[node]["accepted"] += self.param_accepted[key]
            per_node[node]["rejected"] += self.param_rejected[key]
        return {
            "topic_cases": dict(self.topic_cases), "topic_cases_total": sum(self.topic_cases.values()),
            "type_confusion_cases": dict(self.confused_cases),
            "param_cases_total": sum(self.param_tried.values()), "param_cases_per_node": dict(per_node),
            "params_fuzzed": len(self.param_tried),
            "param_cases": {k: [self.param_tried[k], self.param_accepted[k], self.param_rejected[k]]
                            for k in sorted(self.param_tried)},
            "param_rejections_without_reason": self.param_no_reason,
            "param_reason_samples": self.param_reasons,
            "param_accepted_samples": self.param_accepted_samples,
            "service_failures": self.service_failures,
            "startup_cases": self.startup_cases, "startup_cases_total": len(self.startup_cases),
            "monitored": dict(self.monitored), "violations": self.violations,
            "rejection_lines": self.rejection_lines, "recovery": self.recovery, "exit_codes": self.exit_codes,
        }


# =========================================================================== the harness
def build_model(path: Path, duration: float = 4.0) -> Path:
    """A small trajectory + indicator skill from the synthetic cut demonstration."""
    from dmp_impedance.demonstration import CutDemonstration
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP

    t, q, p = CutDemonstration(duration=duration, t_rest=0.3).sample(100.0)
    ImpedanceDMP(7, 1, 30, joint_names=LEFT).fit(t, q, p).save(path)
    return path


def prepare_files(work: Path) -> dict[str, str]:
    """Bad files used as parameter values: invalid YAML, a YAML with a python tag, a directory,
    binary garbage, an unreadable file. ``marker`` must never appear (the tag must not run)."""
    work.mkdir(parents=True, exist_ok=True)
    marker = work / "PWNED_MARKER"
    files = {"marker": str(marker)}
    (work / "bad.yaml").write_text("a: [1, 2\n  b: : :\n\t- {")
    files["bad_yaml"] = str(work / "bad.yaml")
    (work / "evil.yaml").write_text(f'!!python/object/apply:os.system ["touch {marker}"]\n')
    files["evil_yaml"] = str(work / "evil.yaml")
    (work / "adir.yaml").mkdir(exist_ok=True)
    files["dir"] = str(work / "adir.yaml")
    (work / "binary.yaml").write_bytes(bytes(range(256)) * 8)
    files["binary"] = str(work / "binary.yaml")
    noperm = work / "noperm.yaml"
    noperm.write_text("version: 1\n")
    noperm.chmod(0)
    files["noperm"] = str(noperm)
    return files


def default_node_args(model: Path, work: Path) -> dict[str, list[str]]:
    """Command-line arguments (after the executable) of the fuzzed nodes."""
    import yaml
    q0 = yaml.safe_load(model.read_text())["demo_start"]["q"]
    return {
        "fake_baxter": ["--ros-args", "-p", f"initial_positions:={list(q0)}"],
        "stiffness_estimator": [],
        "emg_publisher": [],
        "impedance_bridge": [],
        "dmp_planner": ["--ros-args", "-p", f"model_path:={model}", "-p", "tau:=3.0"],
        "bag_recorder": ["--ros-args", "-p", f"output:={work / 'bag'}", "-p", "qos_depth:=2000"],
    }


def startup_cases(model: Path, files: dict[str, str], work: Path) -> list[tuple[str, list[str]]]:
    """Start-up parameter sets that must be refused with one error line and exit code 2."""
    p = "-p"
    c = [
        ("dmp_planner", [p, "model_path:=/nonexistent/model.yaml"]),
        ("dmp_planner", [p, f"model_path:={files['dir']}"]),
        ("dmp_planner", [p, f"model_path:={files['evil_yaml']}"]),
        ("dmp_planner", [p, f"model_path:={files['bad_yaml']}"]),
        ("dmp_planner", [p, f"model_path:={files['binary']}"]),
        ("dmp_planner", [p, f"model_path:={files['noperm']}"]),
        ("dmp_planner", [p, "model_path:=/dev/null"]),
        ("dmp_planner", []),
        ("dmp_planner", [p, f"model_path:={model}", p, "demo_bag:=/nonexistent_bag"]),
        ("dmp_planner", [p, "demo_bag:=/nonexistent_bag"]),
        ("dmp_planner", [p, f"demo_bag:={files['dir']}"]),
        ("dmp_planner", [p, f"model_path:={model}", p, f"mapping_file:={files['evil_yaml']}"]),
        ("dmp_planner", [p, f"model_path:={model}", p, "mapping_file:=/nonexistent.yaml"]),
        ("dmp_planner", [p, f"model_path:={model}", p, "stiffness_goal:=[nan]"]),
        ("dmp_planner", [p, f"model_path:={model}", p, "joint_goal:=[0.0, 1.0]"]),
        ("dmp_planner", [p, f"model_path:={model}", p, "tau:=-1.0"]),
        ("dmp_planner", [p, f"model_path:={model}", p, "setpoint_rate:=abc"]),
        ("impedance_bridge", [p, "mapping_file:=/nonexistent.yaml"]),
        ("impedance_bridge", [p, f"mapping_file:={files['evil_yaml']}"]),
        ("impedance_bridge", [p, f"mapping_file:={files['bad_yaml']}"]),
        ("impedance_bridge", [p, f"mapping_file:={files['dir']}"]),
        ("impedance_bridge", [p, f"mapping_file:={files['binary']}"]),
        ("impedance_bridge", [p, f"mapping_file:={files['noperm']}"]),
        ("impedance_bridge", [p, "control_rate:=nan"]),
        ("impedance_bridge", [p, "control_rate:=1e9"]),
        ("impedance_bridge", [p, "damping:=[1.0, 2.0]"]),
        ("impedance_bridge", [p, "mode:=torque"]),
        ("stiffness_estimator", [p, "calibration_file:=/nonexistent.yaml"]),
        ("stiffness_estimator", [p, f"calibration_file:={files['evil_yaml']}"]),
        ("stiffness_estimator", [p, f"calibration_file:={files['bad_yaml']}"]),
        ("stiffness_estimator", [p, f"calibration_file:={files['dir']}"]),
        ("stiffness_estimator", [p, f"calibration_file:={files['binary']}"]),
        ("stiffness_estimator", [p, f"mapping_file:={files['evil_yaml']}"]),
        ("stiffness_estimator", [p, f"mapping_file:={files['noperm']}"]),
        ("stiffness_estimator", [p, "weights:=a,b"]),
        ("stiffness_estimator", [p, "pairs:=0-x"]),
        ("emg_publisher", [p, "source:=file", p, "file_path:=/nonexistent.csv"]),
        ("emg_publisher", [p, "source:=file", p, f"file_path:={files['dir']}"]),
        ("emg_publisher", [p, "source:=file", p, f"file_path:={files['binary']}"]),
        ("emg_publisher", [p, "source:=file", p, f"file_path:={files['bad_yaml']}"]),
        ("emg_publisher", [p, "source:=file"]),
        ("emg_publisher", [p, "profile_file:=/nonexistent.csv"]),
        ("emg_publisher", [p, f"profile_file:={files['binary']}"]),
        ("emg_publisher", [p, "sample_rate_hz:=inf"]),
        ("emg_publisher", [p, "profile_times:=[0.0, 0.0]"]),
        ("bag_recorder", [p, "output:=/proc/fuzz_bag"]),
        ("bag_recorder", [p, f"output:={files['binary']}"]),
        ("bag_recorder", [p, f"output:={files['dir']}/noperm_parent/x" if os.geteuid() else "output:=/proc/x/y"]),
        ("bag_recorder", [p, "exclude:=(("]),
        ("bag_recorder", [p, "topics:=['']"]),
        ("fake_baxter", [p, "task_object:=/nonexistent.yaml"]),
        ("fake_baxter", [p, f"task_object:={files['evil_yaml']}"]),
        ("fake_baxter", [p, f"task_object:={files['bad_yaml']}"]),
        ("fake_baxter", [p, f"task_object:={files['binary']}"]),
        ("fake_baxter", [p, f"task_object:={files['noperm']}"]),
        ("fake_baxter", [p, "task_object:=no_such_object"]),
        ("fake_baxter", [p, "initial_positions:=[0.0]"]),
        ("fake_baxter", [p, "real_time_factor:=nan"]),
        ("fake_baxter", [p, "gripper:=hook"]),
    ]
    return [(node, ["--ros-args", *args] if args else []) for node, args in c]


class Harness:
    """Nodes as processes + the in-process fuzzer/monitor node."""

    def __init__(self, env: dict[str, str], work: Path, start: Callable[[list[str], dict[str, str], Path], Any],
                 executable: Callable[[str], str], seed: int = 0) -> None:
        self.env = env
        self.work = work
        self.start_process = start
        self.executable = executable
        self.rng = random.Random(seed)
        self.stats = Stats()
        self.files = prepare_files(work / "files")
        self.gen = Gen(self.rng, self.files)
        self.msgs = Messages(self.gen)
        self.model = build_model(work / "model.yaml")
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.node: Any = None
        self._last_bridge_cmd = 0.0
        self.bridge_cmds_after: float = math.inf

    # ------------------------------------------------------------------ processes
    def start_nodes(self) -> None:
        args = default_node_args(self.model, self.work)
        for name in NODES:
            self.logs[name] = self.work / f"{name}.log"
            self.procs[name] = self.start_process([self.executable(name), *args[name]], self.env, self.logs[name])

    def stop_nodes(self, timeout: float = 20.0) -> dict[str, int]:
        for p in self.procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        codes = {}
        for name, p in self.procs.items():
            try:
                codes[name] = p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                p.kill()
                codes[name] = p.wait()
                self.stats.violation(f"{name} did not exit within {timeout} s of SIGINT (killed)")
        self.stats.exit_codes = codes
        return codes

    def dead_nodes(self) -> list[str]:
        return [n for n, p in self.procs.items() if p.poll() is not None]

    # ------------------------------------------------------------------ rclpy side
    def open(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from dmp_impedance.robot.baxter import EFFORT_LIMIT
        from dmp_impedance.robot.stiffness_map import load_mapping

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=int(self.env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("fuzzer", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self._clients: dict[str, Any] = {}
        vol = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.pubs = {s.topic: self.node.create_publisher(_import(s.type_name), s.topic, latched if s.latched else vol)
                     for s in TOPICS}
        # a second type on a topic needs another DDS participant (Fast DDS refuses it in one)
        self.ctx2 = rclpy.Context()
        rclpy.init(context=self.ctx2, domain_id=int(self.env["ROS_DOMAIN_ID"]))
        self.node2 = rclpy.create_node("fuzzer_types", context=self.ctx2)
        self.confused = {(t, ty): self.node2.create_publisher(_import(ty), t, vol) for t, ty in CONFUSED}
        self.effort_limit = np.asarray(EFFORT_LIMIT, float)
        m = load_mapping()
        self.k_lo, self.k_hi = m.k_min.min(), m.k_max.max()
        # the monitor: own context, node and executor in its own thread, so that the fuzzing never
        # starves it (it must take ~1.6 k messages/s: every bridge command plus the other outputs)
        mon = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.mctx = rclpy.Context()
        rclpy.init(context=self.mctx, domain_id=int(self.env["ROS_DOMAIN_ID"]))
        # The node is never spun: the thread takes the messages straight from the subscriptions'
        # queues (~20 us each instead of an executor round per message), so it keeps up on a
        # loaded machine; the DDS history (depth 10000) buffers between polls.
        self.mnode = rclpy.create_node("fuzz_monitor", context=self.mctx, start_parameter_services=False)
        subs = [
            (self.mnode.create_subscription(JointState, "/robot/limb/left/joint_command", self._on_command, mon),
             self._on_command),
            (self.mnode.create_subscription(JointState, "/robot/joint_states", self._on_joint_states, mon),
             self._on_joint_states),
            (self.mnode.create_subscription(JointTrajectory, "/dmp/setpoint", self._on_setpoint, mon),
             self._on_setpoint),
            (self.mnode.create_subscription(JointState, "/dmp/stiffness", _noop, mon),
             lambda m: self._on_k(m, "/dmp/stiffness")),
            (self.mnode.create_subscription(JointState, "/stiffness/joint", _noop, mon),
             lambda m: self._on_k(m, "/stiffness/joint")),
        ]
        self._mon_stop = threading.Event()

        def monitor_loop() -> None:
            while not self._mon_stop.is_set():
                try:
                    for sub, cb in subs:
                        for _ in range(20000):
                            with sub.handle:
                                got = sub.handle.take_message(sub.msg_type, False)
                            if got is None:
                                break
                            cb(got[0])
                except Exception as exc:  # noqa: BLE001 - a monitor failure is a finding, not a hang
                    if not self._mon_stop.is_set():
                        self.stats.violation(f"monitor error: {type(exc).__name__}: {exc}")
                time.sleep(0.002)

        self._mon_thread = threading.Thread(target=monitor_loop, name="fuzz_monitor", daemon=True)
        self._mon_thread.start()
        from diagnostic_msgs.msg import DiagnosticStatus
        self.est_status: dict[str, str] = {}
        self.plan_status: dict[str, str] = {}
        self.node.create_subscription(DiagnosticStatus, "/stiffness/status",
                                      lambda m: self.est_status.update({v.key: v.value for v in m.values}), latched)
        self.node.create_subscription(DiagnosticStatus, "/dmp/status",
                                      lambda m: self.plan_status.update({v.key: v.value for v in m.values}), latched)

    def close(self) -> None:
        if getattr(self, "_mon_thread", None) is not None:
            self._mon_stop.set()
            self._mon_thread.join(timeout=5.0)
            self.mnode.destroy_node()
            self.rclpy.try_shutdown(context=self.mctx)
            self._mon_thread = None
        if self.node is not None:
            self.ex.shutdown()
            self.node.destroy_node()
            self.rclpy.try_shutdown(context=self.ctx)
            self.node2.destroy_node()
            self.rclpy.try_shutdown(context=self.ctx2)
            self.node = None

    def spin(self, seconds: float, until: Callable[[], bool] | None = None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.01)
            if until is not None and until():
                return True
        return until() if until is not None else True

    # ------------------------------------------------------------------ monitor
    @staticmethod
    def _ours(frame_id: str) -> bool:
        return frame_id.startswith(FUZZ)

    def _on_command(self, m: Any) -> None:
        if self._ours(m.header.frame_id):
            self.stats.monitored["fuzz_joint_command_seen"] += 1
            return
        s = self.stats
        s.monitored["bridge_commands"] += 1
        self._last_bridge_cmd = time.monotonic()
        if self._last_bridge_cmd > self.bridge_cmds_after:
            s.monitored["bridge_commands_after_recovery"] += 1
        eff = np.asarray(m.effort, dtype=float)
        if list(m.name) != LEFT or len(m.position) or len(m.velocity):
            s.violation(f"bridge command with names {list(m.name)[:8]}, {len(m.position)} positions, "
                        f"{len(m.velocity)} velocities")
        if eff.shape != (7,):
            s.violation(f"bridge torque command with {eff.size} efforts")
            return
        if not np.isfinite(eff).all():
            s.monitored["bridge_bad_commands"] += 1
            s.violation(f"NON-FINITE torque command {eff.tolist()}")
            return
        if np.any(np.abs(eff) > self.effort_limit * (1 + 1e-9)):
            s.monitored["bridge_bad_commands"] += 1
            s.violation(f"OUT-OF-LIMIT torque command {eff.tolist()}")
            return
        ratio = float(np.max(np.abs(eff) / self.effort_limit))   # finite here
        s.monitored["bridge_max_effort_permille"] = max(s.monitored["bridge_max_effort_permille"], int(1000 * ratio))

    def _on_joint_states(self, m: Any) -> None:
        if self._ours(m.header.frame_id):
            return
        self.stats.monitored["robot_joint_states"] += 1
        for f in ("position", "velocity", "effort"):
            if not np.isfinite(np.asarray(getattr(m, f), dtype=float)).all():
                self.stats.violation(f"fake_baxter published a non-finite joint state {f}")

    def _on_setpoint(self, m: Any) -> None:
        if self._ours(m.header.frame_id):
            return
        self.stats.monitored["planner_setpoints"] += 1
        for pt in m.points:
            if not (np.isfinite(pt.positions).all() and np.isfinite(pt.velocities).all()):
                self.stats.violation("dmp_planner published a non-finite setpoint")

    def _on_k(self, m: Any, topic: str) -> None:
        if self._ours(m.header.frame_id):
            return
        self.stats.monitored[topic] += 1
        k = np.asarray(m.position, dtype=float)
        if not np.isfinite(k).all() or np.any(k < self.k_lo - 1e-9) or np.any(k > self.k_hi + 1e-9):
            self.stats.violation(f"{topic}: stiffness outside [{self.k_lo}, {self.k_hi}]: {k.tolist()}")

    # ------------------------------------------------------------------ services
    def call(self, srv_type: Any, name: str, request: Any, timeout: float = 10.0,
             pump: Callable[[], None] | None = None) -> Any:
        """Service call; while waiting, ``pump`` (default: spin) keeps the executor going."""
        cli = self._clients.get(name)
        if cli is None:
            cli = self._clients[name] = self.node.create_client(srv_type, name)
        if not cli.wait_for_service(timeout_sec=min(timeout, 3.0)):
            return None
        fut = cli.call_async(request)
        end = time.monotonic() + timeout
        while not fut.done() and time.monotonic() < end:
            if pump is not None:
                pump()
            else:
                self.ex.spin_once(timeout_sec=0.01)
        return fut.result() if fut.done() else None

    def start_plan(self) -> bool:
        from std_srvs.srv import Trigger
        res = self.call(Trigger, "/dmp_planner/start", Trigger.Request())
        return bool(res and res.success)

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Every node up (its parameter service answers) and the bridge commanding."""
        from rcl_interfaces.srv import ListParameters
        end = time.monotonic() + timeout
        for name in NODES:
            cli = self.node.create_client(ListParameters, f"/{name}/list_parameters")
            while not cli.wait_for_service(timeout_sec=0.2):
                self.ex.spin_once(timeout_sec=0.0)
                dead = self.dead_nodes()
                if dead or time.monotonic() > end:
                    raise RuntimeError(f"nodes not ready (dead: {dead}); logs in {self.work}")
            self.node.destroy_client(cli)
        while not self.start_plan():
            if time.monotonic() > end or self.dead_nodes():
                raise RuntimeError(f"dmp_planner did not start; logs in {self.work}")
            self.spin(0.5)
        if not self.spin(max(1.0, end - time.monotonic()), lambda: self.stats.monitored["bridge_commands"] > 50):
            raise RuntimeError(f"impedance_bridge is not commanding; logs in {self.work}")

    # ------------------------------------------------------------------ regressions
    def regressions(self) -> dict[str, bool]:
        """The crashes and the NaN torque the fuzzing found (fixed), replayed deterministically."""
        from rcl_interfaces.msg import Parameter as PMsg
        from rcl_interfaces.msg import ParameterType as T
        from rcl_interfaces.msg import ParameterValue
        from rcl_interfaces.srv import SetParameters
        from sensor_msgs.msg import JointState

        from dmp_impedance.nodes.emg_msgs import StreamInfo

        def set_(node: str, name: str, value: ParameterValue) -> Any:
            res = self.call(SetParameters, f"/{node}/set_parameters",
                            SetParameters.Request(parameters=[PMsg(name=name, value=value)]))
            return res.results[0] if res else None

        def dbl(v: float) -> ParameterValue:
            return ParameterValue(type=T.PARAMETER_DOUBLE, double_value=v)

        def txt(v: str) -> ParameterValue:
            return ParameterValue(type=T.PARAMETER_STRING, string_value=v)

        out: dict[str, bool] = {}
        # 1. fake_baxter: any accepted run-time parameter change crashed the node (its rosgraph Clock
        #    message shadowed rclpy.Node._clock, used for the parameter event stamp)
        r1, r2 = set_("fake_baxter", "speed_ratio", dbl(0.5)), set_("fake_baxter", "speed_ratio", dbl(0.3))
        self.spin(0.5)
        out["fake_baxter accepts a run-time parameter change"] = bool(
            r1 and r1.successful and r2 and r2.successful) and "fake_baxter" not in self.dead_nodes()
        # 2. fake_baxter: task_object that raises OSError (name too long) / YAML errors crashed it
        rs = [set_("fake_baxter", "task_object", txt(v)) for v in
              ("x" * 10000, self.files["bad_yaml"], self.files["evil_yaml"], self.files["noperm"],
               self.files["binary"], self.files["dir"])]
        self.spin(0.5)
        out["fake_baxter rejects unloadable task_object with a reason"] = all(
            r is not None and not r.successful and r.reason for r in rs) and "fake_baxter" not in self.dead_nodes()
        # 3. stiffness_estimator: /emg/raw/info with an infinite or huge rate crashed it (OverflowError)
        names = ["biceps", "triceps", "forearm_flexor", "forearm_extensor"]
        for rate in (INF, 1e308, 1e9):
            info = StreamInfo(rate, names, "0-1,2-3", "mV", 20, 0.0, FUZZ)
            self.pubs["/emg/raw/info"].publish(info.to_msg("fuzz"))
            self.spin(0.3)
        self.spin(0.3)
        faulted = self.est_status.get("state") == "FAULT"
        self.pubs["/emg/raw/info"].publish(StreamInfo(2000.0, names, "0-1,2-3", "mV", 20, 0.0,
                                                      "synthetic").to_msg("emg_publisher"))
        self.spin(1.5, lambda: self.est_status.get("state") in ("OK", "WARMUP", "DEGRADED"))
        out["stiffness_estimator survives an infinite/huge stream rate (FAULT, then recovers)"] = (
            faulted and self.est_status.get("state") in ("OK", "WARMUP", "DEGRADED")
            and "stiffness_estimator" not in self.dead_nodes())
        # 4. impedance_bridge: huge finite joint states (q = -1e308, qd = +1e308) gave NaN torques
        bad_before = self.stats.monitored["bridge_bad_commands"]
        for _ in range(50):
            m = JointState(name=list(LEFT), position=[-1e308] * 7, velocity=[1e308] * 7, effort=[0.0] * 7)
            m.header.frame_id = FUZZ
            self.pubs["/robot/joint_states"].publish(m)
            self.spin(0.01)
        self.spin(0.5)
        out["impedance_bridge never commands NaN for huge finite joint states"] = (
            self.stats.monitored["bridge_bad_commands"] == bad_before and "impedance_bridge" not in self.dead_nodes())
        # 5. stiffness_estimator: one valid chunk stamped in 2038 silenced /stiffness/joint for good
        #    (the output stamps had to keep increasing)
        from dmp_impedance.nodes.emg_msgs import chunk_to_image
        self.pubs["/emg/raw"].publish(chunk_to_image(np.random.default_rng(0).normal(0, 0.1, (20, 4)),
                                                     (2 ** 31 - 1) * 1_000_000_000, FUZZ))
        self.spin(2.0)
        k0 = self.stats.monitored["/stiffness/joint"]
        self.spin(2.0)
        out["stiffness_estimator keeps publishing K after a chunk stamped in the far future"] = (
            self.stats.monitored["/stiffness/joint"] - k0 > 20 and "stiffness_estimator" not in self.dead_nodes())
        self.stats.recovery["regressions"] = out
        for name, ok in out.items():
            if not ok:
                self.stats.violation(f"regression: {name}")
        return out

    # ------------------------------------------------------------------ topic fuzz
    def publish_one(self) -> None:
        specs = TOPICS
        spec = self.rng.choices(specs, weights=[s.weight for s in specs])[0]
        msg = getattr(self.msgs, spec.gen)(spec.topic)
        self.pubs[spec.topic].publish(msg)
        self.stats.topic_cases[spec.topic] += 1

    def publish_confused(self) -> None:
        from std_msgs.msg import Float64, String
        from sensor_msgs.msg import JointState
        (topic, ty), pub = self.rng.choice(list(self.confused.items()))
        msg = {"std_msgs.msg.String": String(data="x" * 100), "std_msgs.msg.Float64": Float64(data=NAN),
               "sensor_msgs.msg.JointState": JointState()}[ty]
        pub.publish(msg)
        self.stats.confused_cases[f"{topic} as {ty}"] += 1

    # ------------------------------------------------------------------ parameter fuzz
    def param_batches(self, n_random: int, pump: Callable[[], None] | None = None
                      ) -> list[tuple[str, str, list[tuple[str, Any]], Any]]:
        """[(node, param, cases, original ParameterValue)] for every parameter of every node."""
        from rcl_interfaces.srv import DescribeParameters, GetParameters, ListParameters
        out = []
        for node in NODES:
            names = self.call(ListParameters, f"/{node}/list_parameters", ListParameters.Request(), pump=pump)
            if names is None:
                self.stats.service_failures.append(f"{node}: list_parameters did not answer")
                continue
            names = sorted(names.result.names)
            desc = self.call(DescribeParameters, f"/{node}/describe_parameters",
                             DescribeParameters.Request(names=names), pump=pump)
            if desc is None:
                self.stats.service_failures.append(f"{node}: describe_parameters did not answer")
                continue
            got = self.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=names), pump=pump)
            values = list(got.values) if got is not None else []
            if len(values) != len(names):
                # rclpy answers nothing at all when one of the names is declared without a value (the
                # [] defaults): ask one by one; those are restored as an empty array of their type
                values = []
                for name, d in zip(names, desc.descriptors):
                    got = self.call(GetParameters, f"/{node}/get_parameters", GetParameters.Request(names=[name]),
                                    pump=pump)
                    values.append(got.values[0] if got is not None and got.values else _empty_value(d.type))
            for name, d, v in zip(names, desc.descriptors, values):
                # read-only ones are fuzzed too (must be refused) but need no restoring
                out.append((node, name, param_cases(self.gen, name, d, n_random), None if d.read_only else v))
        return out

    def fuzz_node(self, node: str, batches: list[tuple[str, list[tuple[str, Any]], Any]], dwell: float,
                  pump: Callable[[], None]) -> None:
        """Set every case of every parameter of ``node`` (one request; the service sets each entry
        on its own and answers per entry), let the last values act together for ``dwell`` seconds
        (while ``pump`` keeps the topic fuzz going), then restore the original values."""
        from rcl_interfaces.msg import Parameter as PMsg
        from rcl_interfaces.srv import SetParameters
        if node in self.dead_nodes():
            return  # reported as a dead node; do not wait for its services
        flat = [(name, label, v) for name, cases, _ in batches for label, v in cases]
        req = SetParameters.Request(parameters=[PMsg(name=n, value=v) for n, _, v in flat])
        res = self.call(SetParameters, f"/{node}/set_parameters", req, timeout=60.0, pump=pump)
        if res is None:
            self.stats.service_failures.append(f"{node}: set_parameters did not answer "
                                               f"(alive: {node not in self.dead_nodes()})")
            return
        for (name, label, _), r in zip(flat, res.results):
            key = f"{node}/{name}"
            self.stats.param_tried[key] += 1
            if r.successful:
                self.stats.param_accepted[key] += 1
                acc = self.stats.param_accepted_samples.setdefault(key, [])
                if len(acc) < 6:
                    acc.append(label)
            else:
                self.stats.param_rejected[key] += 1
                if not r.reason.strip():
                    self.stats.param_no_reason.append(f"{key} = {label}")
                samples = self.stats.param_reasons.setdefault(key, [])
                if len(samples) < 3 and r.reason not in samples:
                    samples.append(r.reason[:200])
        end = time.monotonic() + dwell
        while time.monotonic() < end:
            pump()
        todo = [(name, original) for name, _, original in batches if original is not None]
        for _attempt in range(3):   # cross-parameter rules may need another order
            res = self.call(SetParameters, f"/{node}/set_parameters",
                            SetParameters.Request(parameters=[PMsg(name=n, value=v) for n, v in todo]),
                            timeout=30.0, pump=pump)
            if res is None:
                break
            todo = [(n, v) for (n, v), r in zip(todo, res.results) if not r.successful]
            if not todo:
                return
        self.stats.service_failures.append(f"{node}: restoring {[n for n, _ in todo]} failed "
                                           f"({res.results[-1].reason if res else 'no answer'})")

    # ------------------------------------------------------------------ the campaign
    def run(self, duration: float, rate_hz: float = 400.0, n_random: int = 2, dwell: float = 0.1,
            param_rounds: int = 1, progress: Callable[[str], None] | None = None,
            restore_period: float = 2.0) -> None:
        """Topic fuzz for ``duration`` s at ~``rate_hz`` messages/s, with ``param_rounds`` sweeps
        over every parameter interleaved; then recovery checks."""
        t_end = time.monotonic() + duration
        period = 1.0 / rate_hz
        state = {"next": time.monotonic()}

        state["restore"] = time.monotonic() + restore_period

        def pump() -> None:
            now = time.monotonic()
            if now >= state["restore"]:   # undo robot-level fuzz (stop, disable, 1 Hz states) now and then
                state["restore"] = now + restore_period
                state["enable"] = now + 0.1    # enable after the reset was surely handled
                self._restore_inputs(enable=False)
            if now >= state.get("enable", math.inf):
                state["enable"] = math.inf
                self._restore_inputs(reset=False)
            while state["next"] <= now:
                self.publish_one()
                if self.rng.random() < 0.01:
                    self.publish_confused()
                state["next"] += period
                if now - state["next"] > 0.5:      # fell behind (machine busy): do not burst
                    state["next"] = now
            self.ex.spin_once(timeout_sec=min(period, 0.005))

        rounds = 0
        last_report = time.monotonic()
        while True:
            if rounds < param_rounds:
                by_node: dict[str, list[tuple[str, list[tuple[str, Any]], Any]]] = defaultdict(list)
                for node, name, cases, original in self.param_batches(n_random, pump):
                    by_node[node].append((name, cases, original))
                for node, batches in by_node.items():
                    self.fuzz_node(node, batches, dwell, pump)
                    if progress and time.monotonic() - last_report > 10:
                        last_report = time.monotonic()
                        progress(self.progress_line())
                rounds += 1
            if time.monotonic() >= t_end and rounds >= param_rounds:
                break
            if rounds >= param_rounds:
                while time.monotonic() < t_end:
                    pump()
                    if progress and time.monotonic() - last_report > 10:
                        last_report = time.monotonic()
                        progress(self.progress_line())
        self.recover()

    def progress_line(self) -> str:
        s = self.stats
        return (f"topic cases {sum(s.topic_cases.values())}, param cases {sum(s.param_tried.values())}, "
                f"bridge commands judged {s.monitored['bridge_commands']}, violations {len(s.violations)}, "
                f"dead {self.dead_nodes()}")

    def _restore_inputs(self, reset: bool = True, enable: bool = True) -> None:
        """Undo the fuzz of latched-style inputs: reset + enable the robot, default command timeout,
        speed ratio and joint-state rate, the true sEMG stream info."""
        from std_msgs.msg import Bool, Empty, Float64, UInt16

        from dmp_impedance.nodes.emg_msgs import StreamInfo
        if reset:
            self.pubs["/robot/set_super_reset"].publish(Empty())
            self.pubs["/robot/limb/left/joint_command_timeout"].publish(Float64(data=0.2))
            self.pubs["/robot/limb/left/set_speed_ratio"].publish(Float64(data=0.3))
            self.pubs["/robot/joint_state_publish_rate"].publish(UInt16(data=100))
            info = StreamInfo(2000.0, ["biceps", "triceps", "forearm_flexor", "forearm_extensor"], "0-1,2-3",
                              "mV", 20, 0.0, "synthetic")
            self.pubs["/emg/raw/info"].publish(info.to_msg("emg_publisher"))
        if enable:
            self.pubs["/robot/set_super_enable"].publish(Bool(data=True))

    def recover(self) -> None:
        """Back to a sane input set: the system must recover (bridge commanding, estimator not FAULT)."""
        self.spin(0.3)
        self._restore_inputs(enable=False)
        self.spin(0.3)
        self._restore_inputs(reset=False)
        self.spin(0.5)
        self.stats.recovery["planner_restarted"] = self.start_plan()
        self.bridge_cmds_after = time.monotonic() + 0.5
        self.spin(4.0)
        self.stats.recovery["bridge_commands_after_recovery"] = self.stats.monitored["bridge_commands_after_recovery"]
        self.stats.recovery["estimator_state"] = self.est_status.get("state", "?")
        self.stats.recovery["estimator_reasons"] = self.est_status.get("reasons", "")
        self.stats.recovery["planner_state"] = self.plan_status.get("state", "?")
        self.stats.recovery["dead_nodes"] = self.dead_nodes()

    # ------------------------------------------------------------------ start-up cases
    def run_startup_cases(self, cases: list[tuple[str, list[str]]], parallel: int = 3,
                          timeout: float = 40.0) -> None:
        """Each must exit with code 2 and an ``error:`` line, without a traceback."""
        pending = list(enumerate(cases))
        running: list[tuple[int, str, list[str], subprocess.Popen, Path, float]] = []
        while pending or running:
            while pending and len(running) < parallel:
                i, (node, args) = pending.pop(0)
                log = self.work / f"startup_{i}_{node}.log"
                running.append((i, node, args, self.start_process([self.executable(node), *args], self.env, log),
                                log, time.monotonic()))
            time.sleep(0.05)
            for item in list(running):
                i, node, args, proc, log, t0 = item
                rc = proc.poll()
                if rc is None and time.monotonic() - t0 < timeout:
                    continue
                if rc is None:
                    proc.send_signal(signal.SIGINT)
                    try:
                        proc.wait(timeout=10)
                    except subprocess.TimeoutExpired:
                        proc.kill()
                        proc.wait()
                    rc = "running"
                running.remove(item)
                text = log.read_text(errors="replace")
                err = [ln for ln in text.splitlines() if "error:" in ln]
                ok = rc == 2 and "Traceback" not in text and len(err) == 1
                self.stats.startup_cases.append({"node": node, "args": " ".join(args[1:]), "rc": rc,
                                                 "error": err[0][:240] if err else text[-240:], "ok": ok})
                if not ok:
                    self.stats.violation(f"start-up case {node} {' '.join(args[1:])}: rc {rc}, "
                                         f"{'traceback' if 'Traceback' in text else ''} {text[-300:]!r}")

    # ------------------------------------------------------------------ final checks
    def final_checks(self) -> None:
        s = self.stats
        for name, log in self.logs.items():
            text = log.read_text(errors="replace")
            lines = [ln for ln in text.splitlines() if "rejected" in ln]
            s.rejection_lines[name] = len(lines)
            # rclpy's Future.__del__ at interpreter exit ("Exception ignored in") is not a node failure
            ignored = text.count("Exception ignored in: <function Future.__del__")
            s.monitored[f"{name}_ignored_exit_warnings"] += ignored
            if text.count("Traceback") > ignored:
                s.violation(f"{name}: traceback in its log")
            if name == "impedance_bridge":
                import re
                m = re.search(r"sent (\d+) torque commands", text)
                if m:
                    s.monitored["bridge_commands_sent"] = int(m.group(1))
            if name in REJECTING_NODES and not lines:
                s.violation(f"{name}: no 'rejected' line in its log although it was fed bad input")
        for name in s.recovery.get("dead_nodes", []):
            s.violation(f"{name} died during the fuzzing (see {self.logs[name]})")
        for name, rc in s.exit_codes.items():
            if rc != 0:
                s.violation(f"{name} exit code {rc} after SIGINT")
        if Path(self.files["marker"]).exists():
            s.violation("the !!python/object YAML payload was executed")
        if s.monitored["bridge_commands"] == 0:
            s.violation("no bridge command was judged")
        if not s.recovery.get("bridge_commands_after_recovery"):
            s.violation("the bridge did not command after recovery")
        if s.param_no_reason:
            s.violation(f"{len(s.param_no_reason)} parameter rejections without a reason")
        for f in s.service_failures:
            s.violation(f"parameter service: {f}")
        try:
            from dmp_impedance.bags.reader import read_messages
            n = sum(1 for _ in read_messages(self.work / "bag"))
            s.recovery["bag_messages"] = n
            if n == 0:
                s.violation("the bag is empty")
        except Exception as exc:  # noqa: BLE001 - reported as a finding
            s.violation(f"the bag is not readable: {type(exc).__name__}: {exc}")


def machine() -> str:
    cpu = ""
    try:
        cpu = next(ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return f"{platform.node()}: {cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, {platform.platform()}"


def render_report(summary: dict[str, Any], fixes: str = "") -> str:
    """Markdown tables of a campaign summary (the measured part of ``FUZZ_RESULTS.md``)."""
    s = summary
    lines = [f"Run: `benchmarks/fuzz_campaign.py --seed {s['seed']} --duration {s['duration_s']:g} "
             f"--rate {s['rate_hz']:g}` ({s.get('args', '')}), {s['wall_s']:.0f} s wall, {s['date']}.",
             f"Machine: {s['machine']}.", ""]
    m = s["monitored"]
    lines += ["| total | cases |", "|---|---|",
              f"| topic messages (random / extreme / malformed) | {s['topic_cases_total']} |",
              f"| type-confusion messages (second type on a topic) | {sum(s['type_confusion_cases'].values())} |",
              f"| parameter sets ({s['params_fuzzed']} parameters of {len(s['param_cases_per_node'])} nodes) | "
              f"{s['param_cases_total']} |",
              f"| start-up parameter sets (processes) | {s['startup_cases_total']} |",
              f"| **all cases** | **{s['topic_cases_total'] + sum(s['type_confusion_cases'].values()) + s['param_cases_total'] + s['startup_cases_total']}** |",
              "", "| monitor | count |", "|---|---|",
              f"| bridge torque commands judged / sent by the bridge | {m.get('bridge_commands', 0)} / "
              f"{m.get('bridge_commands_sent', '?')} |",
              f"| NaN or out-of-limit torque commands | {m.get('bridge_bad_commands', 0)} |",
              f"| largest abs(tau) / effort limit | {m.get('bridge_max_effort_permille', 0) / 1000:.3f} |",
              f"| fake_baxter joint states judged (finite) | {m.get('robot_joint_states', 0)} |",
              f"| planner setpoints / stiffness judged | {m.get('planner_setpoints', 0)} / {m.get('/dmp/stiffness', 0)} |",
              f"| estimator joint stiffness judged (within mapping bounds) | {m.get('/stiffness/joint', 0)} |",
              f"| violations | {len(s['violations'])} |", ""]
    lines += ["| topic | subscriber(s) | messages |", "|---|---|---|"]
    subs = {t.topic: ", ".join(t.subscribers) for t in TOPICS}
    for topic, n in sorted(s["topic_cases"].items(), key=lambda kv: -kv[1]):
        lines.append(f"| `{topic}` | {subs.get(topic, '')} | {n} |")
    for k, n in sorted(s["type_confusion_cases"].items()):
        lines.append(f"| `{k}` | (DDS does not deliver it; bag_recorder skips the topic) | {n} |")
    lines += ["", "| node | parameters | sets tried | accepted | rejected (all with a reason) |", "|---|---|---|---|---|"]
    nparams = Counter(k.split("/")[0] for k in s["param_cases"])
    for node, c in s["param_cases_per_node"].items():
        lines.append(f"| {node} | {nparams[node]} | {c['tried']} | {c['accepted']} | {c['rejected']} |")
    lines += ["", "<details><summary>every parameter: tried / accepted / rejected</summary>", "",
              "| parameter | tried | accepted | rejected | sample reason |", "|---|---|---|---|---|"]
    for key, (t, a, r) in s["param_cases"].items():
        reason = (s["param_reason_samples"].get(key) or [""])[-1].replace("|", "\\|").replace("\n", " ")[:110]
        lines.append(f"| `{key}` | {t} | {a} | {r} | {reason} |")
    lines += ["", "</details>", ""]
    if s["startup_cases"]:
        ok = sum(1 for c in s["startup_cases"] if c["ok"])
        lines += [f"Start-up cases: {ok} of {len(s['startup_cases'])} exited with code 2 and one `error:` line, "
                  "no traceback.", "", "<details><summary>start-up cases</summary>", "",
                  "| node | arguments | exit | error line |", "|---|---|---|---|"]
        for c in s["startup_cases"]:
            err = c["error"].replace("|", "\\|").replace("\n", " ")[:150]
            lines.append(f"| {c['node']} | `{c['args'][:80]}` | {c['rc']} | {err} |")
        lines += ["", "</details>", ""]
    rec = s["recovery"]
    lines += [f"Recovery after the fuzzing: planner restarted {rec.get('planner_restarted')}, bridge commands "
              f"after recovery {rec.get('bridge_commands_after_recovery')}, estimator {rec.get('estimator_state')}, "
              f"dead nodes {rec.get('dead_nodes')}; exit codes after SIGINT {s['exit_codes']}; bag messages "
              f"{rec.get('bag_messages')}.", ""]
    if s["violations"]:
        lines += ["Violations:", ""] + [f"* {v}" for v in s["violations"]] + [""]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--duration", type=float, default=600.0, help="topic fuzz duration [s]")
    ap.add_argument("--rate", type=float, default=400.0, help="fuzz messages per second")
    ap.add_argument("--param-rounds", type=int, default=3, help="sweeps over every parameter")
    ap.add_argument("--random-values", type=int, default=4, help="random values per parameter and sweep")
    ap.add_argument("--dwell", type=float, default=0.2, help="s the last fuzzed value of a parameter stays")
    ap.add_argument("--no-startup", action="store_true", help="skip the bad start-up parameter cases")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: 200 + seed % 30)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/fuzz_campaign"))
    ap.add_argument("--report", type=Path, default=None,
                    help="only render the markdown tables of an existing summary.json and exit")
    a = ap.parse_args(argv)
    if a.report is not None:
        print(render_report(json.loads(a.report.read_text())))
        return 0
    sys.path.insert(0, str(ROOT / "test"))
    from conftest import executable, start_process

    a.out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.update({"ROS_DOMAIN_ID": str(a.domain if a.domain is not None else 200 + a.seed % 30),
                "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "PYTHONUNBUFFERED": "1"})
    env.pop("ROS_LOCALHOST_ONLY", None)
    os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")})
    t0 = time.time()
    h = Harness(env, a.out, start_process, executable, seed=a.seed)
    h.start_nodes()
    try:
        h.open()
        h.wait_ready()
        print("nodes up, plan started; regression cases:", h.regressions(), flush=True)
        h.run(a.duration, a.rate, a.random_values, a.dwell, a.param_rounds,
              progress=lambda s: print(f"[{time.time() - t0:6.0f} s] {s}", flush=True))
    finally:
        try:
            h.close()
        finally:
            h.stop_nodes()
    if not a.no_startup:
        print("start-up parameter cases", flush=True)
        h.run_startup_cases(startup_cases(h.model, h.files, a.out))
    h.final_checks()
    summary = {"seed": a.seed, "duration_s": a.duration, "rate_hz": a.rate, "wall_s": round(time.time() - t0, 1),
               "args": f"--param-rounds {a.param_rounds} --random-values {a.random_values} --dwell {a.dwell:g}",
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "machine": machine(),
               **h.stats.summary()}
    (a.out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    print(json.dumps({k: summary[k] for k in ("topic_cases_total", "param_cases_total", "params_fuzzed",
                                              "startup_cases_total", "monitored", "recovery", "exit_codes")},
                     indent=1, default=str))
    print(f"violations: {len(h.stats.violations)}")
    for v in h.stats.violations:
        print("  " + v)
    print(f"summary: {a.out / 'summary.json'}")
    return 1 if h.stats.violations else 0


if __name__ == "__main__":
    sys.exit(main())
