"""Unit tests (no ROS processes): the joint impedance law and learning from a demonstration bag."""
from __future__ import annotations

import numpy as np
import pytest

from dmp_impedance.bags.writer import BagWriter

from dmp_impedance.wire.serialization import encode
from dmp_impedance.robot.baxter import EFFORT_LIMIT, JOINT_NAMES, LeftArm
from dmp_impedance.experiment.demonstration import CutDemonstration
from dmp_impedance.experiment.goals import goal_problem, load_goal_file
from dmp_impedance.robot.impedance import JointImpedanceLaw
from dmp_impedance.resources import config_path
from dmp_impedance.robot.stiffness_map import load_mapping
from dmp_impedance.experiment.training import demonstration_from_bag, motion_window, train


@pytest.fixture(scope="module")
def arm() -> LeftArm:
    return LeftArm()


def make_law(arm: LeftArm, **kw) -> JointImpedanceLaw:
    return JointImpedanceLaw(load_mapping(), EFFORT_LIMIT, inertia_diag=lambda q: np.diag(arm.mass_matrix(q)), **kw)


def test_law_is_pd_with_rate_limited_clamped_stiffness(arm: LeftArm) -> None:
    law = make_law(arm, damping_ratio=0.7)
    m = law.mapping
    q, qd, q_d, qd_d = np.zeros(7), np.full(7, 0.1), np.full(7, 0.01), np.zeros(7)
    law.reset(m.k_min)
    tau = law.torque(q, qd, q_d, qd_d, m.k_max * 10, dt=1e-3).copy()
    # one step of the rate limit from k_min toward (clamped) k_max
    K = np.minimum(m.k_min + m.max_rate * 1e-3, m.k_max)
    np.testing.assert_allclose(law.K, K)
    M = np.diag(arm.mass_matrix(q))
    D = 2 * 0.7 * np.sqrt(K * M)
    np.testing.assert_allclose(tau, K * (q_d - q) + D * (qd_d - qd), rtol=1e-12)
    for _ in range(5000):
        law.torque(q, qd, q_d, qd_d, m.k_max * 10, dt=1e-3)
    np.testing.assert_allclose(law.K, m.k_max)       # clamped to the mapping's bounds


def test_law_torque_limits_and_non_finite_inputs(arm: LeftArm) -> None:
    law = make_law(arm)
    law.reset(law.mapping.k_max)
    big = law.torque(np.zeros(7), np.zeros(7), np.full(7, 1e6), np.full(7, 1e6), law.mapping.k_max, 1e-3)
    np.testing.assert_allclose(np.abs(big), EFFORT_LIMIT)
    for bad in (np.nan, np.inf, -np.inf):
        v = np.zeros(7)
        v[3] = bad
        assert law.torque(v, np.zeros(7), np.zeros(7), np.zeros(7), law.mapping.k_max, 1e-3) is None
        assert law.torque(np.zeros(7), np.zeros(7), np.zeros(7), np.zeros(7), v, 1e-3) is None
    # extrapolation of the setpoint along qd_d is bounded
    law2 = make_law(arm, damping=np.zeros(7), max_extrapolation=0.02)
    law2.reset(law2.mapping.k_min)
    tau = law2.torque(np.zeros(7), np.zeros(7), np.zeros(7), np.ones(7), law2.mapping.k_min, 1e-3, lead=5.0)
    np.testing.assert_allclose(tau, law2.mapping.k_min * 0.02)


def write_demo_bag(path, t, q, p, t0: float = 100.0, idle: float = 1.5, joint_clock_lag: float = 0.0) -> None:
    """A demonstration bag as the recorder writes it: 100 Hz joint states (all of Baxter's
    joints, sorted names) and the estimator's 100 Hz indicator, with idle time around the motion."""
    import builtin_interfaces.msg
    from sensor_msgs.msg import JointState

    names = sorted(list(JOINT_NAMES) + ["head_pan", "right_s0", "right_s1"])
    idx = [names.index(n) for n in JOINT_NAMES]
    tt = np.arange(-idle, t[-1] + idle, 0.01)
    qq = np.column_stack([np.interp(tt, t, q[:, j]) for j in range(7)])
    pp = np.interp(tt, t, p[:, 0])
    with BagWriter(path) as w:
        w.add_topic("/robot/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/stiffness/indicator", "sensor_msgs/msg/JointState")
        for i, ti in enumerate(tt):
            stamp = builtin_interfaces.msg.Time(sec=int(t0 + ti), nanosec=int(((t0 + ti) % 1) * 1e9))
            tj = t0 + ti - joint_clock_lag          # a simulator whose clock fell behind
            pos = np.zeros(len(names))
            pos[idx] = qq[i]
            js = JointState(name=names, position=pos.tolist(), velocity=[0.0] * len(names),
                            effort=[0.0] * len(names))
            js.header.stamp = builtin_interfaces.msg.Time(sec=int(tj), nanosec=int((tj % 1) * 1e9))
            ns = int((t0 + ti) * 1e9)
            w.write("/robot/joint_states", ns + 1000, encode(js), publish_time_ns=ns)
            ind = JointState(name=["stiffness_indicator"], position=[float(pp[i])])
            ind.header.stamp = stamp
            w.write("/stiffness/indicator", ns + 2000, encode(ind), publish_time_ns=ns)


def test_training_from_bag_aligns_trims_and_reproduces(tmp_path, arm: LeftArm) -> None:
    demo = CutDemonstration()
    t, q, p = demo.sample(100.0, arm)
    write_demo_bag(tmp_path / "demo", t, q, p)
    d = demonstration_from_bag(tmp_path / "demo")
    assert d.joint_names == list(JOINT_NAMES) and d.stiffness_names == ["stiffness_indicator"]
    # idle (1.5 s + t_rest each side) trimmed to the motion above 0.02 rad/s, +- 0.3 s of rest:
    # the min-jerk tails below the threshold go too, so the demo starts and ends nearly at rest
    motion = demo.duration - 2 * demo.t_rest
    assert 0.6 * motion < d.t[-1] < motion + 2 * 0.3
    speed = np.linalg.norm(np.gradient(d.q, d.t, axis=0), axis=1)
    assert speed[0] < 0.02 and speed[-1] < 0.02 and speed.max() > 0.1
    skill = train(d)
    plan = skill.rollout(dt=0.01)
    n = min(len(plan.t), len(d.t))
    assert np.sqrt(np.mean((plan.q[:n] - d.q[:n]) ** 2)) < 2e-3
    assert np.sqrt(np.mean((plan.k[:n] - d.k[:n]) ** 2)) < 2e-3
    assert abs(plan.k[-1, 0] - 0.65) < 0.01
    # trimmed window is consistent with the bag's time axis
    assert 100.0 - 1.5 <= d.trimmed[0] < d.trimmed[1] <= 100.0 + t[-1] + 1.5


def test_training_realigns_streams_whose_clocks_disagree(tmp_path, arm: LeftArm) -> None:
    """Joint-state stamps 3 s behind (sim time lagging): pairing falls back to receive times."""
    demo = CutDemonstration()
    t, q, p = demo.sample(100.0, arm)
    write_demo_bag(tmp_path / "ok", t, q, p)
    write_demo_bag(tmp_path / "lag", t, q, p, joint_clock_lag=3.0)
    a = demonstration_from_bag(tmp_path / "ok")
    b = demonstration_from_bag(tmp_path / "lag")
    assert abs(a.t[-1] - b.t[-1]) < 0.05
    n = min(len(a.t), len(b.t))
    assert np.max(np.abs(a.k[:n] - b.k[:n])) < 0.02      # the indicator stays with its motion
    assert abs(b.k[-1, 0] - 0.65) < 0.01 and abs(b.k[0, 0] - a.k[0, 0]) < 0.01


def test_motion_window_rejects_a_still_demonstration() -> None:
    t = np.linspace(0, 5, 501)
    with pytest.raises(ValueError, match="no motion"):
        motion_window(t, np.zeros((501, 7)))


def test_goal_files_in_config_are_valid_for_the_default_skill(arm: LeftArm) -> None:
    from dmp_impedance.robot.baxter import POSITION_LOWER, POSITION_UPPER

    t, q, p = CutDemonstration().sample(100.0, arm)
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP

    skill = ImpedanceDMP(7, 1, 50).fit(t, q, p)
    labels = []
    for name in ("cut_demo.yaml", "cut_firm.yaml", "cut_hard.yaml"):
        g = load_goal_file(config_path("goals", name))
        assert goal_problem(skill, g.joint_goal, g.stiffness_goal, g.tau, (POSITION_LOWER, POSITION_UPPER)) is None
        labels.append(g.stiffness_goal[0])
    assert labels == [0.65, 0.8, 0.9]
    assert "7 values" in goal_problem(skill, [0.1] * 3, [], 0.0)
    assert "outside the joint limits" in goal_problem(skill, [5.0] * 7, [], 0.0, (POSITION_LOWER, POSITION_UPPER))
    assert "stiffness bounds" in goal_problem(skill, [], [1.5], 0.0)
    assert goal_problem(skill, [], [1.5], 0.0).endswith("(indicator, dimensionless)")
    assert "per-joint goals in N m/rad need a skill trained on per-joint stiffness" in \
        goal_problem(skill, [], [300.0] * 7, 0.0)
    assert "finite" in goal_problem(skill, [], [float("nan")], 0.0)
    assert "tau" in goal_problem(skill, [], [], -1.0)


def test_per_joint_stiffness_goals_generalise_a_per_joint_skill(arm: LeftArm) -> None:
    """A skill learnt on 7 joint stiffness values takes a per-joint goal in N m/rad: the plan ends
    there, and the goal check names the count and the unit."""
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP

    t, q, p = CutDemonstration().sample(100.0, arm)
    k = 100.0 + 400.0 * np.asarray(p).reshape(-1, 1) * np.linspace(0.5, 1.5, 7)   # N m/rad
    skill = ImpedanceDMP(7, 7, 50, k_min=[10.0] * 7, k_max=[1000.0] * 7).fit(t, q, k)
    goal = [250.0, 300.0, 350.0, 400.0, 150.0, 120.0, 100.0]
    assert goal_problem(skill, [], goal, 0.0) is None
    plan = skill.rollout(k_goal=np.asarray(goal))
    np.testing.assert_allclose(plan.k[-1], goal, rtol=0.02)
    assert goal_problem(skill, [], [0.8], 0.0) == ("stiffness_goal needs 7 values in N m/rad, one per joint "
                                                    "(or none), got 1")


def test_goal_file_rejects_an_unknown_key_with_the_closest_known_one(tmp_path) -> None:
    from dmp_impedance.experiment.goals import PLANNER_PARAMETERS
    from dmp_impedance.nodes.dmp_planner import DmpPlanner

    assert set(PLANNER_PARAMETERS) == {p.name for p in DmpPlanner.PARAMS} | {"use_sim_time"}
    bad = tmp_path / "typo.yaml"
    bad.write_text("dmp_planner:\n  ros__parameters:\n    stiffness_goall: [0.9]\n")
    with pytest.raises(ValueError, match=r"unknown parameter 'stiffness_goall' .*did you mean stiffness_goal\?"):
        load_goal_file(bad)
    bad.write_text("dmp_planner:\n  ros__parameters:\n    zzz: 1\n")
    with pytest.raises(ValueError, match=r"unknown parameter 'zzz' for dmp_planner$"):
        load_goal_file(bad)
