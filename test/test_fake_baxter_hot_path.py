"""fake_baxter's hot-path bookkeeping without a process: the joint_states jitter p99 from the
ring of periods equals the p99 over the last 1000 publication times it replaced."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dmp_impedance.nodes.fake_baxter import FakeBaxter
from dmp_impedance.nodes.periodic import PeriodWindow


def _node() -> SimpleNamespace:
    return SimpleNamespace(_js_periods=PeriodWindow(999), _pub_every=10,
                           sim=SimpleNamespace(dt=0.001), params={"real_time_factor": 1.0})


@pytest.mark.parametrize("count", [1, 2, 3, 10, 999, 1000, 1001, 2345])
def test_jitter_p99_equals_the_p99_over_the_last_1000_publication_times(count: int) -> None:
    rng = np.random.default_rng(count)
    times = 100.0 + np.cumsum(rng.uniform(0.008, 0.013, count))
    node = _node()
    for t in times:
        FakeBaxter._note_js_wall(node, float(t))  # type: ignore[arg-type]  # the bookkeeping alone
    got = FakeBaxter.joint_states_jitter_p99(node)  # type: ignore[arg-type]
    if count < 3:
        assert math.isnan(got)
        return
    last = times[-1000:]                         # the former computation: the last <= 1000 times
    assert got == float(np.percentile(np.abs(np.diff(last) - 0.01), 99))


def test_steady_torque_path_applies_and_refuses_as_the_general_path(ros_env) -> None:
    """The steady torque stream's path (``_cmd_fast``, one call per command) against the general
    path (the same node with it off), command by command and step by step: torque streams with
    names in and out of joint order, NaN, a command of another layout between them, a foreign and
    an unknown publisher, an intruder in the graph (hold), the robot disabled, and torque after
    the timeout's fall-back to position mode. Same targets, state, counters and rejections."""
    import rclpy
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from dmp_impedance import topics
    from dmp_impedance.ownership import Publisher

    rclpy.init(args=["--ros-args", "-p", "command_timeout:=0.05"], domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    nodes = []
    try:
        for fast in (True, False):
            node = FakeBaxter()
            node._running = False
            node._thread.join()
            node._running = True
            node.sim.reset(node.q0)                        # the steps its thread made before it stopped
            node.sim.t, node.sim.steps = 0.0, 0
            if not fast:
                node._fast_plan = lambda *_a: None          # the general path only
            node._owned.enabled = True
            node._owned.own.publishers([Publisher("bridge", "/", b"B" * 16)])
            node._owned._graph = lambda: [("bridge", "/", b"B" * 16)]   # the graph of this test
            nodes.append(node)
        names = list(topics.LEFT_JOINT_NAMES)
        perm = [names[i] for i in (2, 0, 1, 3, 6, 4, 5)]
        rng = np.random.default_rng(7)

        def raw(joints: list[str], **fields: list[float]) -> bytes:
            return serialize_message(JointState(name=joints, **fields))

        script: list[tuple[str, object]] = []
        for k in range(400):
            r = rng.random()
            joints = perm if k // 50 % 2 else names
            if r < 0.02:
                script.append(("cmd", (raw(joints, effort=[0.0] * 6 + [math.nan]), b"B" * 16)))
            elif r < 0.04:
                script.append(("cmd", (raw(names[:3], effort=[0.1, 0.2, 0.3]), b"B" * 16)))
            elif r < 0.05:
                script.append(("cmd", (raw(joints, effort=[1.0] * 7), b"R" * 16)))   # unknown GID
            elif r < 0.93:
                script.append(("cmd", (raw(joints, effort=rng.normal(scale=3.0, size=7).tolist()), b"B" * 16)))
            if k % 100 == 60:
                script.append(("steps", 80))                                          # the timeout
            if k == 150:
                script.append(("intruder", True))
            if k == 170:
                script.append(("intruder", False))
            if k == 250:
                script.append(("enable", False))
            if k == 270:
                script.append(("enable", True))
            script.append(("steps", 1))
        for node in nodes:
            step = node.sim._step
            for what, arg in script:
                if what == "cmd":
                    data, gid = arg  # type: ignore[misc]
                    node._apply_taken((0, data, gid))
                elif what == "steps":
                    for _ in range(arg):  # type: ignore[call-overload]
                        node._advance(step)
                elif what == "intruder":
                    graph = [("bridge", "/", b"B" * 16)] + ([("rogue", "/", b"X" * 16)] if arg else [])
                    node._owned._graph = lambda g=graph: g
                    node._check_ownership()
                else:
                    node._on_enable(SimpleNamespace(data=arg))
                    node.sim.set_enabled(bool(arg))
            node.trace = (node.sim.q.tobytes(), node.sim.qd.tobytes(), node.sim.tau_cmd.tobytes(), node.sim.t_last_cmd,
                          node.sim.mode, node.sim.timeouts, node.commands_accepted, dict(node.rejections),
                          node.commands_held, node._owned.own.dropped, node._owned.own.intruders)
        fast_node, general = nodes
        assert fast_node._cmd_fast is not None and general._cmd_fast is None
        assert fast_node.trace == general.trace
        accepted, rejections = fast_node.trace[6], fast_node.trace[7]
        assert accepted > 200 and rejections.get("non_finite") and rejections.get("disabled"), fast_node.trace
        assert fast_node.commands_held > 0 and fast_node.sim.timeouts > 0
    finally:
        for node in nodes:
            node._running = False
            node.close()
            node.destroy_node()
        rclpy.shutdown()
