"""The arm view: geometry (dmp_impedance.robot.markers), fake_baxter's /robot/markers recorded by
bag_recorder and decoded by rosbags, the Foxglove layout, and ``dmp-impedance plot --animate``.

Judges: LeftArm.fk per frame, numpy's eigen-decomposition of J K^-1 J^T computed here, rosbags'
Jazzy type store, PIL. No mocks: real processes over DDS.
"""
from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_typestore
from diagnostic_msgs.msg import DiagnosticStatus
from sensor_msgs.msg import JointState

from dmp_impedance import topics
from dmp_impedance.nodes.qos import COMMAND_QOS, LATCHED_QOS, STREAM_QOS
from dmp_impedance.robot import markers as mk
from dmp_impedance.robot.baxter import LINK_FRAMES, NEUTRAL, LeftArm
from dmp_impedance.robot.task import STATE_FIELDS, CuttingObject, CuttingTask, reference_cut
from dmp_impedance.testing.probe import ProbeNode
from dmp_impedance.testing.processes import executable, start_process, stop_process
from dmp_impedance.testing.ros_env import isolated_env

from conftest import ROOT


TS = get_typestore(Stores.ROS2_JAZZY)
KP = np.array([1500.0, 1500.0, 1000.0, 1000.0, 300.0, 300.0, 200.0])    # fake_baxter's position_kp
K_TORQUE = np.array([120.0, 110.0, 60.0, 70.0, 20.0, 25.0, 15.0])       # sent on /dmp/stiffness
LEFT = list(topics.LEFT_JOINT_NAMES)


def by_ns(shapes):
    return {s.ns: s for s in shapes}


def numpy_ellipsoid(arm: LeftArm, q: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Independent judge: eigenvalues (ascending) and eigenvectors of C = J_v K^-1 J_v^T."""
    J = arm.jacobian(q)[:3]
    C = J @ np.linalg.inv(np.diag(k)) @ J.T
    return np.linalg.eigh(C)


def check_ellipsoid(position, quat, scale, arm: LeftArm, q: np.ndarray, k: np.ndarray) -> None:
    c, V = numpy_ellipsoid(arm, q, k)
    R = mk.rotation_from_quaternion(quat)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    for i in range(3):   # local axis i is eigenvector i (up to its sign), diameter 2 x 10 N x c_i
        assert abs(abs(R[:, i] @ V[:, i]) - 1.0) < 1e-6
        assert scale[i] == pytest.approx(2 * np.clip(mk.ELLIPSOID_LOAD * c[i], mk.MIN_SEMI_AXIS,
                                                     mk.MAX_SEMI_AXIS), rel=1e-6)
    assert np.allclose(position, arm.fk(q)[:3, 3], atol=1e-9)
    # the stiffness of eq. (7) along each axis: k_i = 1 / c_i, a stiff direction is the thin one
    Kx = np.linalg.inv(arm.jacobian(q)[:3] @ np.diag(1 / k) @ arm.jacobian(q)[:3].T)
    assert np.allclose(Kx @ V, V / c, rtol=1e-6)


# --------------------------------------------------------------------------- geometry (no ROS)
def test_links_are_the_fk_of_every_frame_and_the_scene_layout_is_fixed() -> None:
    arm = LeftArm()
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = rng.uniform(arm.limits.lower, arm.limits.upper)
        shapes = mk.arm_scene(arm, q)
        assert [(s.ns, s.kind) for s in shapes] == list(mk.LAYOUT)
        pts = by_ns(shapes)["arm"].points
        assert pts.shape == (len(LINK_FRAMES), 3)
        for p, name in zip(pts, LINK_FRAMES):
            assert np.allclose(p, arm.fk(q, name)[:3, 3], atol=1e-12)
        assert np.allclose(pts[-1], arm.fk(q)[:3, 3])
        s = by_ns(shapes)
        assert not s["block"].visible and not s["cut"].visible and not s["force"].visible
        assert not s["stiffness"].visible                       # no joint stiffness given


def test_unknown_frame_is_an_error_not_a_crash() -> None:
    with pytest.raises(ValueError, match="no frame"):
        LeftArm().fk(NEUTRAL, "left_elbow")


def test_ellipsoid_is_the_eigen_decomposition_of_the_compliance() -> None:
    arm = LeftArm()
    for q, k in ((NEUTRAL, KP), (NEUTRAL + 0.2, K_TORQUE), (NEUTRAL - 0.1, np.full(7, 80.0))):
        st = by_ns(mk.arm_scene(arm, q, k_joint=k))["stiffness"]
        assert st.visible and st.kind == mk.SPHERE
        check_ellipsoid(st.position, st.orientation, st.scale, arm, q, k)
    # with K_q = k I the compliance is the inverse of eq. (7)'s translational K_x (LeftArm's CCT)
    q = NEUTRAL
    Kx6 = arm.cartesian_stiffness(q, np.full(7, 100.0))
    C = mk.translational_compliance(arm.jacobian(q), np.full(7, 100.0))
    assert np.allclose(np.linalg.inv(C), np.linalg.inv(np.linalg.inv(Kx6)[:3, :3]), rtol=1e-6)
    assert not by_ns(mk.arm_scene(arm, q, k_joint=np.r_[KP[:6], 0.0]))["stiffness"].visible


def test_quaternion_round_trip_and_right_handed_axes() -> None:
    rng = np.random.default_rng(2)
    for _ in range(50):
        A = rng.normal(size=(3, 3))
        Q, _ = np.linalg.qr(A)
        if np.linalg.det(Q) < 0:
            Q[:, 0] = -Q[:, 0]
        q = mk.quaternion_xyzw(Q)
        assert np.linalg.norm(q) == pytest.approx(1.0) and q[3] >= 0
        assert np.allclose(mk.rotation_from_quaternion(q), Q, atol=1e-9)
    ell = mk.stiffness_ellipsoid(np.diag([3e-3, 1e-3, 2e-3]))
    assert np.linalg.det(ell.axes) == pytest.approx(1.0)
    assert np.allclose(ell.compliance, [1e-3, 2e-3, 3e-3]) and np.allclose(ell.stiffness, [1000, 500, 1000 / 3])
    assert np.allclose(ell.semi_axes, [0.01, 0.02, 0.03])          # 10 N x c_i


def test_block_cut_knife_and_force_follow_the_task() -> None:
    arm = LeftArm()
    obj = CuttingObject.load("demo_object")
    _, qs = reference_cut(arm, obj.motion)
    task = CuttingTask(obj, arm)
    q = qs[len(qs) // 2]
    task.front_z = obj.block.top_z - 0.01        # 10 mm cut
    task.engaged, task.kerf_y = True, float(arm.fk(q)[1, 3]) - 0.001
    task.tip[:] = arm.fk(q)[:3, 3]
    state = task.state()
    force = np.array([0.5, -1.0, 4.0])
    s = by_ns(mk.arm_scene(arm, q, obj=obj, state=state, force=force))
    b = obj.block
    assert np.allclose(s["block"].position, [*b.center_xy, b.bottom_z + b.thickness / 2])
    assert np.allclose(s["block"].scale, [*b.size_xy, b.thickness])
    cut = s["cut"]
    assert cut.visible and cut.scale[2] == pytest.approx(0.01)
    assert cut.position[2] == pytest.approx(b.top_z - 0.005) and cut.position[1] == pytest.approx(task.kerf_y)
    tip = arm.fk(q)[:3, 3]
    arrow = s["force"]
    assert arrow.visible and np.allclose(arrow.points, [tip, tip + 0.01 * force])
    knife = s["knife"]
    R = mk.rotation_from_quaternion(knife.orientation)
    tool_z = arm.fk(q)[:3, 2]
    assert np.allclose(R[:, 2], -tool_z, atol=1e-9)              # blade up the tool's -z
    assert R[0, 0] > 0.99                                         # edge along base x (knife vertical)
    assert np.allclose(knife.position, tip - 0.5 * mk.BLADE_HEIGHT * tool_z)
    assert knife.scale[1] == obj.knife.blade_thickness
    state["front_z"] = b.top_z
    assert not by_ns(mk.arm_scene(arm, q, obj=obj, state=state))["cut"].visible


# --------------------------------------------------------------------------- fake_baxter -> bag
@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory):
    """fake_baxter (3x real time) cuts the demo object in position mode, then holds in torque
    mode with a joint stiffness on /dmp/stiffness; bag_recorder records markers, joint states,
    task state."""
    tmp = tmp_path_factory.mktemp("markers")
    env = isolated_env()
    arm = LeftArm()
    obj = CuttingObject.load("demo_object")
    _, q = reference_cut(arm, obj.motion)
    bag = tmp / "bag"
    with pytest.MonkeyPatch.context() as mp:
        for key in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE"):
            mp.setenv(key, env[key])
        rec = start_process([executable("bag_recorder"), "--ros-args", "-p", f"output:={bag}", "-p",
                             f"topics:=[{topics.ROBOT_MARKERS}, {topics.JOINT_STATES}, {topics.TASK_STATE}]"],
                            env, tmp / "rec.log")
        fb = start_process([executable("fake_baxter"), "--ros-args", "-p", "real_time_factor:=3.0",
                            "-p", "task_object:=demo_object", "-p", f"initial_positions:={q[0].tolist()}",
                            "-p", "speed_ratio:=0.2"], env, tmp / "fb.log")
        try:
            with ProbeNode("marker_probe") as probe:
                task = probe.record(JointState, topics.TASK_STATE, STREAM_QOS)
                cmd = probe.node.create_publisher(JointState, topics.LEFT_JOINT_COMMAND, COMMAND_QOS)
                stiff = probe.node.create_publisher(JointState, topics.PLAN_STIFFNESS, STREAM_QOS)
                modes = probe.record(DiagnosticStatus, topics.ROBOT_STATE, LATCHED_QOS,
                                     lambda m: {kv.key: kv.value for kv in m.values}.get("mode"))
                # the recorder has found the topics (its log names each as it subscribes; on a busy
                # machine its start takes seconds) and fake_baxter's command reader has matched
                # ours (a command sent before would be lost), bounded
                want = [f"recording {t} " for t in (topics.ROBOT_MARKERS, topics.JOINT_STATES, topics.TASK_STATE)]
                assert probe.spin_until(lambda: len(task) >= 10 and cmd.get_subscription_count() > 0
                                        and all(w in (tmp / "rec.log").read_text() for w in want), 60), \
                    ((tmp / "fb.log").read_text(), (tmp / "rec.log").read_text())
                time.sleep(1.0)                      # the recorder's readers matched
                cmd.publish(JointState(name=LEFT, position=q[len(q) // 2].tolist()))
                assert probe.spin_until(lambda: bool(task) and task[-1].position[0] > 0.005, 120)
                # torque mode (zero torque on top of gravity compensation) with a plan stiffness:
                # 1 s, and until fake_baxter has reported torque mode 5 times (its /robot/state comes
                # every 0.1 s of sim time; a stall of this process beyond the 0.2 s command timeout
                # on a busy machine drops it back to position hold until the next command), bounded
                k_msg = JointState(name=LEFT, position=K_TORQUE.tolist())
                n_torque = modes.count("torque")
                t_min, t_end = time.monotonic() + 1.0, time.monotonic() + 30.0
                while time.monotonic() < t_end and (time.monotonic() < t_min
                                                    or modes.count("torque") < n_torque + 5):
                    k_msg.header.stamp = probe.node.get_clock().now().to_msg()
                    stiff.publish(k_msg)
                    cmd.publish(JointState(name=LEFT, effort=[0.0] * 7))
                    probe.spin(0.02)
        finally:
            stop_process(fb, timeout=5.0)
            rc = stop_process(rec, signal.SIGINT, 20.0)
    assert rc == 0, (tmp / "rec.log").read_text()
    return {"bag": bag, "obj": obj, "tmp": tmp}


def read_bag(bag: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with RosbagsReader(bag) as r:
        for conn, _t, data in r.messages():
            out.setdefault(conn.topic, []).append(TS.deserialize_cdr(data, conn.msgtype))  # strict
    return out


def stamp_ns(h) -> int:
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def test_recorded_markers_decode_and_match_fk_and_the_ellipsoid(recorded) -> None:
    msgs = read_bag(recorded["bag"])
    arrays = msgs[topics.ROBOT_MARKERS]
    assert len(arrays) > 30
    arm = LeftArm()
    js = {stamp_ns(m.header): m for m in msgs[topics.JOINT_STATES]}
    tasks = {stamp_ns(m.header): m for m in msgs[topics.TASK_STATE]}
    stamps = [stamp_ns(a.markers[0].header) for a in arrays]
    gaps = np.diff(stamps)
    # ~30 Hz: every 3rd joint_states period (100 Hz) = 33 Hz, on its stamps, in order (real time: an
    # executor more than 8 arrays behind drops the oldest, so a loaded machine may show a gap)
    assert np.all(gaps > 0) and np.all(gaps % 30_000_000 == 0)
    assert len(stamps) >= 0.8 * ((stamps[-1] - stamps[0]) // 30_000_000 + 1)
    seen = {"cut": 0, "force": 0, "torque": 0, "position": 0}
    # the recorder subscribes topic by topic: arrays before its first (or after its last) joint
    # and task state have no partner in the bag; inside that span every one must have both
    t_first, t_last = max(min(js), min(tasks)), min(max(js), max(tasks))
    inside = [(arr, t) for arr, t in zip(arrays, stamps) if t_first <= t <= t_last]
    assert len(inside) >= len(arrays) - 5, (len(inside), len(arrays))
    for arr, t in inside:
        m = {x.ns: x for x in arr.markers}
        assert [(x.ns, x.type) for x in arr.markers] == list(mk.LAYOUT)
        assert all(x.header.frame_id == "base" and stamp_ns(x.header) == t for x in arr.markers)
        j = js[t]                                   # a joint state with the very same stamp
        names = list(j.name)
        q = np.array([j.position[names.index(n)] for n in LEFT])
        pts = np.array([[p.x, p.y, p.z] for p in m["arm"].points])
        for p, name in zip(pts, LINK_FRAMES):
            assert np.abs(p - arm.fk(q, name)[:3, 3]).max() < 1e-6
        tstate = dict(zip(STATE_FIELDS, tasks[t].position))
        if m["cut"].action == 0:
            seen["cut"] += 1
            assert m["cut"].scale.z == pytest.approx(tstate["depth"], abs=1e-9)
        if m["force"].action == 0:
            seen["force"] += 1
            f = np.array([tstate["force_x"], tstate["force_y"], tstate["force_z"]])
            a, b = ([p.x, p.y, p.z] for p in m["force"].points)
            assert np.allclose(np.subtract(b, a), 0.01 * f, atol=1e-9)
        e = m["stiffness"]
        if e.action != 0:
            continue
        k = np.array([float(v) for v in e.text.split("=")[1].split(",")])
        if np.allclose(k, KP):
            seen["position"] += 1
        else:
            assert np.allclose(k, K_TORQUE)
            seen["torque"] += 1
        o = e.pose.orientation
        check_ellipsoid([e.pose.position.x, e.pose.position.y, e.pose.position.z], [o.x, o.y, o.z, o.w],
                        [e.scale.x, e.scale.y, e.scale.z], arm, q, k)
    assert all(v > 0 for v in seen.values()), seen
# --------------------------------------------------------------------------- Foxglove layout
def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def _topics_of(value) -> set[str]:
    """Topic names in a Foxglove message path (``/topic.field...``) or a topics map."""
    return {value.split(".")[0].split("{")[0]} if isinstance(value, str) and value.startswith("/") else set()


def test_foxglove_layout_parses_and_names_only_published_topics() -> None:
    from dmp_impedance.experiment.run import DEMO_TOPICS
    from dmp_impedance.experiment.setups import TRIAL_TOPICS

    path = ROOT / "config" / "foxglove" / "dmp_impedance.json"
    doc = json.loads(path.read_text())
    assert {"configById", "layout", "globalVariables", "userNodes"} <= set(doc)
    leaves = _leaves(doc["layout"])
    assert sorted(leaves) == sorted(doc["configById"]) and len(set(leaves)) == len(leaves)
    published = {v for k, v in vars(topics).items() if k.isupper() and isinstance(v, str) and v.startswith("/")}
    recorded_topics = set(DEMO_TOPICS) | set(TRIAL_TOPICS)
    named: set[str] = set()
    for pid, cfg in doc["configById"].items():
        kind = pid.split("!")[0]
        if kind == "3D":
            assert cfg["followTf"] == topics.BASE_FRAME
            assert cfg["topics"][topics.ROBOT_MARKERS]["visible"] is True
            named |= set(cfg["topics"])
        elif kind == "Plot":
            assert cfg["paths"]
            for p in cfg["paths"]:
                named |= _topics_of(p["value"])
    assert named and named <= published, named - published
    assert named <= recorded_topics, f"not in the bags: {named - recorded_topics}"
    plotted = " ".join(p["value"] for c in doc["configById"].values() for p in c.get("paths", []))
    for want in (topics.STIFFNESS_INDICATOR, topics.PLAN_STIFFNESS_INDICATOR, topics.STIFFNESS_JOINT,
                 topics.PLAN_STIFFNESS, topics.TASK_STATE):
        assert want in plotted, want
    # /task/state fields are addressed by name, as fake_baxter publishes them
    for field in ("depth", "force_z"):
        assert f'{topics.TASK_STATE}.position[{STATE_FIELDS.index(field)}]' in plotted
# --------------------------------------------------------------------------- plot --animate
def test_plot_animate_writes_a_gif_with_the_expected_frames(recorded, tmp_path) -> None:
    from PIL import Image

    from dmp_impedance.cli import main

    out = tmp_path / "trial.gif"
    assert main(["plot", str(recorded["bag"]), "--animate", str(out), "--fps", "5", "--max-frames", "12"]) == 0
    with Image.open(out) as im:
        assert im.format == "GIF" and im.n_frames == 12
    # every recorded marker array after --start as one frame when there are fewer than --max-frames
    arrays = read_bag(recorded["bag"])[topics.ROBOT_MARKERS]
    t = np.array([stamp_ns(a.markers[0].header) for a in arrays]) * 1e-9
    start = round(float(t[-1] - t[0]) - 0.5, 3)
    n = int(np.sum(t - t[0] >= start))
    assert 5 < n < 40
    out2 = tmp_path / "tail.gif"
    assert main(["plot", str(recorded["bag"]), "--animate", str(out2), "--start", str(start),
                 "--max-frames", "100", "--size", "320x240"]) == 0
    with Image.open(out2) as im:
        assert im.n_frames == n and im.size == (320, 240)


def test_plot_refuses_a_bag_without_markers_or_joint_states(tmp_path, capsys) -> None:
    from dmp_impedance.cli import main

    assert main(["plot", str(tmp_path / "none"), "--animate", str(tmp_path / "x.gif")]) == 1
    assert "error" in capsys.readouterr().err
