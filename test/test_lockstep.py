"""Lockstep simulation (:mod:`dmp_impedance.lockstep`): the grant book's rules, and ``fake_baxter``
in lockstep over Fast DDS, judged by its own physics run offline in this process, bit for bit.

The independent judge of the integration test is :class:`ArmSimulator` stepped here with the same
command sequence: equality of every joint state (not closeness) shows that each command acted on
exactly the step it was stamped for and that no step ran before its grant, whatever the load.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dmp_impedance.lockstep import FOREVER_NS, LOCKSTEP_EPOCH_NS, GrantBook, next_tick_ns
from dmp_impedance.testing.processes import executable, start_process, stop_process


# --------------------------------------------------------------------------- the grant book
def test_a_step_waits_for_every_peer_and_for_the_commands_it_announced() -> None:
    received = {"bridge": 0}
    book = GrantBook(["bridge"], observers=["bag_recorder"])
    assert not book.ready(10, received.get)                 # nobody granted yet
    assert book.update("bridge", 10, 10)
    assert not book.ready(10, received.get)                 # the observer has not granted
    assert book.update("bag_recorder", 500, 400)            # an observer's output is not waited for
    assert not book.ready(10, received.get)                 # the command stamped 10 is not in yet
    assert book.waiting_for(10, received.get) == ["bridge (its output stamped 10 ns not received yet)"]
    received["bridge"] = 10
    assert book.ready(10, received.get)
    assert not book.ready(11, received.get)                 # granted up to 10 only
    assert book.waiting_for(11, received.get) == ["bridge (no grant for this step)"]


def test_old_and_foreign_grants_change_nothing() -> None:
    book = GrantBook(["bridge"])
    assert book.update("bridge", 20, 0)
    assert not book.update("bridge", 15, 15)                # out of date (an older sample)
    assert not book.update("intruder", FOREVER_NS, 0)       # not a peer of this book
    assert (book.grants["bridge"].until_ns, book.grants["bridge"].count) == (20, 1)
    assert book.ready(20, lambda _p: 0) and not book.ready(21, lambda _p: 0)
    assert GrantBook([]).ready(FOREVER_NS, lambda _p: 0)    # no peers: free run


def test_next_tick_is_the_first_grid_instant_after_t() -> None:
    assert next_tick_ns(1000, 5, 990) == 1000
    assert next_tick_ns(1000, 5, 1000) == 1005
    assert next_tick_ns(1000, 5, 1003) == 1005
    assert next_tick_ns(1000, 5, 1005) == 1010


# --------------------------------------------------------------------------- the lockstep DDS profile
def _profile_values(path: Path) -> dict[str, str]:
    """Every leaf of a Fast DDS profiles file, by its path of tags (with the profile names)."""
    import xml.etree.ElementTree as ET

    out: dict[str, str] = {}

    def walk(el: ET.Element, where: str) -> None:
        name = el.tag.split("}")[-1] + (f"[{el.get('profile_name')}]" if el.get("profile_name") else "")
        kids = list(el)
        for kid in kids:
            walk(kid, f"{where}/{name}")
        if not kids:
            out[f"{where}/{name}"] = (el.text or "").strip()

    walk(ET.parse(path).getroot(), "")
    return out


def test_the_lockstep_profile_is_the_package_profile_with_a_50_ms_heartbeat() -> None:
    from dmp_impedance.resources import dds_profile_path

    base, lock = _profile_values(dds_profile_path()), _profile_values(dds_profile_path(lockstep=True))
    assert dds_profile_path(lockstep=True).name == "dmp_impedance_lockstep.xml"
    differ = {k: (base.get(k), lock.get(k)) for k in base.keys() | lock.keys() if base.get(k) != lock.get(k)}
    hb = "/profiles/data_writer[dmp_impedance_writer]/times/heartbeatPeriod/nanosec"
    assert differ == {hb: ("5000000", "50000000")}


def test_lockstep_runs_get_the_lockstep_profile_unless_the_user_chose_one(monkeypatch: pytest.MonkeyPatch) -> None:
    from dmp_impedance.experiment.config import ros_environment
    from dmp_impedance.resources import DDS_PROFILE_VARS, apply_dds_profile, dds_profile_path

    base, lock = str(dds_profile_path()), str(dds_profile_path(lockstep=True))
    for start in ({}, {v: base for v in DDS_PROFILE_VARS}, {DDS_PROFILE_VARS[0]: lock}):
        assert {v: apply_dds_profile(dict(start), lockstep=True)[v] for v in DDS_PROFILE_VARS} == \
            {v: lock for v in DDS_PROFILE_VARS}, start
    assert {v: apply_dds_profile({})[v] for v in DDS_PROFILE_VARS} == {v: base for v in DDS_PROFILE_VARS}
    # a lockstep child's own call (run_node: no lockstep argument) keeps what its parent chose
    assert apply_dds_profile({v: lock for v in DDS_PROFILE_VARS}) == {v: lock for v in DDS_PROFILE_VARS}
    for users in ({DDS_PROFILE_VARS[0]: "/my/profile.xml"}, {DDS_PROFILE_VARS[1]: ""},
                  {DDS_PROFILE_VARS[0]: base, DDS_PROFILE_VARS[1]: "/my/profile.xml"}):
        assert apply_dds_profile(dict(users), lockstep=True) == users      # the user's choice stays
    for v in DDS_PROFILE_VARS:   # the demo's children (a process where the variables are unset)
        monkeypatch.delenv(v, raising=False)
    assert ros_environment(7, lockstep=True)["FASTDDS_DEFAULT_PROFILES_FILE"] == lock
    assert ros_environment(7)["FASTDDS_DEFAULT_PROFILES_FILE"] == base
    monkeypatch.setenv(DDS_PROFILE_VARS[0], "/my/profile.xml")
    assert ros_environment(7, lockstep=True)[DDS_PROFILE_VARS[0]] == "/my/profile.xml"


# --------------------------------------------------------------------------- fake_baxter in lockstep
N_STEPS = 400


def _torque(n: int) -> np.ndarray:
    """The probe's command for step n: smooth, joint-dependent, well inside the effort limits [N m]."""
    return 1.5 * np.sin(2.0 * math.pi * n / 250.0 + np.arange(7))


def _offline_states(n_steps: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(q, qd) after each step of fake_baxter's physics with its default parameters, commanded
    :func:`_torque` before every step, in this process."""
    from dmp_impedance.nodes.fake_baxter import FakeBaxter
    from dmp_impedance.robot.baxter import LeftArm
    from dmp_impedance.robot.physics import TORQUE_MODE, ArmSimulator, PhysicsParams

    p = {spec.name: spec.default for spec in FakeBaxter.PARAMS}
    phys = PhysicsParams(damping=np.array(p["damping"]), kp=np.array(p["position_kp"]),
                         kd=np.array(p["position_kd"]), wall_stiffness=p["wall_stiffness"],
                         wall_damping=p["wall_damping"], command_timeout=p["command_timeout"],
                         suppress_timeout=p["suppress_timeout"], speed_ratio=p["speed_ratio"])
    sim = ArmSimulator(LeftArm(p["gripper"], p["armature"]), phys, q0=np.array(p["initial_positions"]))
    sim.set_enabled(True)
    mask = np.ones(7, dtype=bool)
    out = [(sim.q.copy(), sim.qd.copy())]
    for n in range(n_steps):
        sim.command(TORQUE_MODE, _torque(n), mask)
        sim._step()   # the node's own step, as its physics thread calls it
        out.append((sim.q.copy(), sim.qd.copy()))
    return out


@pytest.mark.parametrize("grants", [True, False], ids=["command_and_grant", "command_only"])
def test_fake_baxter_in_lockstep_is_its_offline_physics_bit_for_bit(ros_env: dict, tmp_path: Path,
                                                                    grants: bool) -> None:
    """A commander in this process, joining after fake_baxter: the first tick reaches it (transient
    local), each step waits for its grant and command, and the run is the offline run exactly.
    Without explicit grants the same: fake_baxter's one peer's command stamped t is its grant
    until t."""
    from sensor_msgs.msg import JointState

    from dmp_impedance.nodes.lockstep_link import LockstepLink
    from dmp_impedance.nodes.qos import LOCKSTEP_QOS
    from dmp_impedance.testing.probe import ProbeNode
    from dmp_impedance.topics import JOINT_STATES, LEFT_JOINT_COMMAND, LEFT_JOINT_NAMES

    proc = start_process([executable("fake_baxter"), "--ros-args", "-p", "lockstep:=true",
                          "-p", "lockstep_peers:=[lockstep_probe]"], ros_env, tmp_path / "fake_baxter.log")
    states: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    try:
        with ProbeNode("lockstep_probe", int(ros_env["ROS_DOMAIN_ID"])) as probe:
            link = LockstepLink(probe.node)
            pub = probe.node.create_publisher(JointState, LEFT_JOINT_COMMAND, LOCKSTEP_QOS)
            cmd = JointState(name=list(LEFT_JOINT_NAMES))

            def on_state(msg: JointState) -> None:
                t = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                n = (t - LOCKSTEP_EPOCH_NS) // 1_000_000
                idx = [list(msg.name).index(j) for j in LEFT_JOINT_NAMES]
                states[n] = (np.asarray(msg.position)[idx], np.asarray(msg.velocity)[idx])
                if n < N_STEPS:                       # command this step, then grant it
                    cmd.header.stamp = msg.header.stamp
                    cmd.effort = _torque(n).tolist()
                    pub.publish(cmd)
                    if grants:
                        link.grant(t, t)
            probe.node.create_subscription(JointState, JOINT_STATES, on_state, LOCKSTEP_QOS)
            assert probe.spin_until(lambda: len(states) > N_STEPS, 120.0), \
                f"{len(states)} of {N_STEPS + 1} steps ({(tmp_path / 'fake_baxter.log').read_text()[-2000:]})"
            probe.spin(1.0)                           # no grant beyond N_STEPS: the simulation waits
    finally:
        assert stop_process(proc) == 0, (tmp_path / "fake_baxter.log").read_text()[-2000:]
    assert sorted(states) == list(range(N_STEPS + 1))
    offline = _offline_states(N_STEPS)
    moved = float(np.abs(offline[-1][0] - offline[0][0]).max())
    assert moved > 0.05, moved                        # the torques did move the arm
    for n in range(N_STEPS + 1):
        assert np.array_equal(states[n][0], offline[n][0]) and np.array_equal(states[n][1], offline[n][1]), n


@pytest.mark.parametrize("bad", ["lockstep_peers:=[1, 2]"])
def test_lockstep_parameters_are_checked_at_start(ros_env: dict, tmp_path: Path, bad: str) -> None:
    """A wrongly typed peer list is one error line and exit code 2, as any bad parameter."""
    import subprocess

    res = subprocess.run([executable("fake_baxter"), "--ros-args", "-p", "lockstep:=true", "-p", bad],
                         env=ros_env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    assert "lockstep_peers" in res.stderr and "Traceback" not in res.stderr
