"""The cutting task (dmp_impedance.robot.task): contact mechanics, checked against closed forms."""
from __future__ import annotations

import dataclasses

from pathlib import Path

import numpy as np
import pytest
import yaml

from dmp_impedance.robot.baxter import LeftArm
from dmp_impedance.cut_prediction import constrained_equilibrium, held_endpoint_stiffness, with_material
from dmp_impedance.robot.task import CuttingObject, CuttingTask, reference_cut


@pytest.fixture(scope="module")
def arm() -> LeftArm:
    return LeftArm()


@pytest.fixture(scope="module")
def descent(arm, hard) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A kinematically prescribed vertical knife path (1 ms grid) down through the hard block."""
    t, Q = reference_cut(arm, hard.motion, dt=0.001)
    return t, Q, np.gradient(Q, t, axis=0)


def test_object_files_load_and_bad_files_are_rejected(tmp_path, hard, demo) -> None:
    assert hard.name == "hard_object" and demo.name == "demo_object"
    assert hard.motion == demo.motion                      # both trials follow the demonstrated cut
    assert hard.material.material_class == "medium cheddar"
    assert demo.material.material_class.startswith("gelatin")
    # the firmer object resists more at every depth of the thinner block
    for d in np.linspace(0.0, demo.block.thickness, 5):
        assert hard.resistance(d) > demo.resistance(d)
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"version": 2, "block": {"center_xy": [0, 0]}, "material": {}}))
    with pytest.raises(ValueError, match="missing or bad field"):
        CuttingObject.load(str(bad))
    raw = yaml.safe_load(Path(hard.source).read_text())
    neg = {**raw, "material": {**raw["material"], "toughness": -1.0}}
    bad.write_text(yaml.safe_dump(neg))
    with pytest.raises(ValueError, match="toughness"):
        CuttingObject.load(str(bad))
    typo = {**raw, "material": {**raw["material"], "tougness": 3.0}}
    bad.write_text(yaml.safe_dump(typo))
    with pytest.raises(ValueError, match="did you mean toughness"):
        CuttingObject.load(str(bad))
    old = {**raw, "version": 1}
    bad.write_text(yaml.safe_dump(old))
    with pytest.raises(ValueError, match="version 1 not supported"):
        CuttingObject.load(str(bad))
    with pytest.raises(ValueError, match="not found"):
        CuttingObject.load("no_such_object")


def test_derived_mechanics_follow_the_cited_formulas(hard) -> None:
    m, b, k = hard.material, hard.block, hard.knife
    w, a = b.size_xy[0], b.size_xy[1] / 2
    assert hard.flank_pressure == pytest.approx(m.young_modulus * k.blade_thickness / (2 * a))
    assert hard.edge_stiffness == pytest.approx(m.young_modulus * w)
    assert hard.resistance(0.03) == pytest.approx(m.toughness * w + m.friction_coefficient *
                                                  2 * hard.flank_pressure * w * 0.03)
    # rate term: constant up to v_0, then G_c (v / v_0)^n
    v0 = m.toughness_rate_reference
    assert m.toughness_at(0.5 * v0) == m.toughness
    assert m.toughness_at(16 * v0) == pytest.approx(m.toughness * 16 ** m.toughness_rate_exponent)


def test_prescribed_descent_phases_and_force_balance(arm, hard, descent) -> None:
    """Free air, then the edge indents, the crack grows with the knife, and it falls through."""
    t, Q, Qd = descent
    task = CuttingTask(hard, arm)
    phases = []
    for i in range(len(t)):
        tau = task.joint_torque(Q[i], Qd[i], t[i], 0.001)
        if tau is None:
            phases.append("through" if task.success else "free")
            assert not task.force.any()
            continue
        J = arm.jacobian(Q[i])
        np.testing.assert_allclose(tau, J[:3].T @ task.force, atol=1e-9)      # J_v^T F
        vz = float(J[2] @ Qd[i])
        if task.cutting:
            phases.append("cut")
            d = task.depth
            f_frac = hard.fracture_force(-vz)
            if task.slipping:
                # edge at the fracture force + kinetic flank friction, all vertical on a vertical path
                expect = f_frac + hard.friction_force(min(hard.block.top_z - task.tip[2], d), task.force[1])
                assert task.force[2] == pytest.approx(expect, rel=1e-6)
        else:
            phases.append("edge")
            assert task.force[2] <= hard.fracture_force(-vz) + 1e-9
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order[0] == "free" and order[-1] == "through" and "cut" in order
    assert task.success and task.depth == pytest.approx(hard.block.thickness)
    assert abs(task.kerf_offset) < 1e-6 and abs(task.edge_slip) < 1e-6     # the path was vertical


def test_work_of_the_knife_equals_fracture_plus_friction_energy(arm, hard, descent) -> None:
    """Energy balance of a slow push cut (Atkins): W = G_c w d + mu p_c w d^2 (+ stored elastic)."""
    obj = with_material(hard, toughness_rate_exponent=0.0)      # rate-free: G = G_c at any speed
    t, Q, Qd = descent
    task = CuttingTask(obj, arm)
    stop = obj.block.top_z - 0.03                   # push the front 3 cm deep, then stop
    work, prev = 0.0, None
    for i in range(len(t)):
        if arm.fk(Q[i])[2, 3] < stop:
            break
        task.joint_torque(Q[i], Qd[i], t[i], 0.001)
        if prev is not None:
            work -= 0.5 * (task.force + prev[1]) @ (task.tip - prev[0])   # work done on the block
        prev = (task.tip.copy(), task.force.copy())
    d = task.depth
    w, pc, mu = obj.edge_length, obj.flank_pressure, obj.material.friction_coefficient
    stored = 0.5 * obj.edge_stiffness * task.penetration ** 2 + 0.5 * task.force[2] ** 2 / 1e12
    expect = obj.material.toughness * w * d + mu * pc * w * d ** 2 + stored
    assert d > 0.025
    assert work == pytest.approx(expect, rel=0.02)


def test_kerf_holds_the_blade_across_and_friction_along(arm, hard, descent) -> None:
    """Once engaged: a sideways step meets the wall spring k_w = 2 E w d_b / a; along the edge the
    blade sticks below mu N (elastic pre-sliding only) and slides above it."""
    t, Q, Qd = descent
    task = CuttingTask(hard, arm)
    i = 0
    while task.depth < 0.02:
        task.joint_torque(Q[i], Qd[i], t[i], 0.001)
        i += 1
    q = Q[i]
    y_k, x0 = task.kerf_y, task.kerf_x0
    J = arm.jacobian(q)[:3]
    zero = np.zeros(7)

    def moved(dx: float, dy: float, dz: float = 0.0) -> np.ndarray:
        dq = np.linalg.lstsq(J, np.array([dx, dy, dz]), rcond=None)[0]
        return q + dq

    # across the kerf: linear wall
    task.joint_torque(moved(0.0, 1e-4), zero, t[i], 0.001)
    d_b = min(hard.block.top_z - task.tip[2], task.depth)
    k_w = hard.wall_stiffness_per_depth * d_b
    assert task.force[1] == pytest.approx(-k_w * (task.tip[1] - y_k), rel=1e-3)
    assert task.kerf_offset == pytest.approx(task.tip[1] - y_k)
    # along the edge: after backing off a little (the sliding cut left the stick spring at its
    # limit mu N / k_w = mu t_b / 2 below the anchor), a small step sticks: pre-sliding only ...
    presliding = hard.material.friction_coefficient * hard.knife.blade_thickness / 2
    task.joint_torque(moved(0.0, 0.0, 0.5 * presliding), zero, t[i], 0.001)
    assert not task.slipping
    anchor = task.anchor.copy()
    task.joint_torque(moved(5e-5, 0.0, 0.5 * presliding), zero, t[i], 0.001)
    assert not task.slipping and np.allclose(task.anchor, anchor)
    # ... a large one slides with the friction limit mu N
    task.joint_torque(moved(0.01, 0.0, 0.5 * presliding), zero, t[i], 0.001)
    limit = hard.friction_force(d_b, task.force[1])
    assert task.slipping
    assert np.hypot(task.force[0], task.force[2] - min(task.force[2], hard.fracture_force())) <= limit * 1.0001
    assert task.force[0] < 0.0 and abs(task.edge_slip - (task.tip[0] - x0)) < 1e-12


def test_constrained_equilibrium_is_the_static_balance(arm, hard) -> None:
    """J_v^T f = K (q - q_r) at the solution, the tip at the target, and no other posture with the
    tip there stores less spring energy."""
    _, Q = reference_cut(arm, hard.motion)
    q_r = Q[-1]
    k = np.array([60.0, 70.0, 30.0, 30.0, 12.0, 9.0, 6.0])
    target = arm.fk(q_r)[:3, 3] + np.array([0.0, 0.0, 0.05])
    q, f = constrained_equilibrium(arm, q_r, k, target)
    np.testing.assert_allclose(arm.fk(q)[:3, 3], target, atol=1e-9)
    np.testing.assert_allclose(arm.jacobian(q)[:3].T @ f, k * (q - q_r), atol=1e-8)
    assert f[2] > 0.0                             # the block pushes the knife up
    energy = 0.5 * (q - q_r) @ (k * (q - q_r))
    rng = np.random.default_rng(3)
    J = arm.jacobian(q)[:3]
    null = np.linalg.svd(J)[2][3:]                # tip-fixed directions (to first order)
    for _ in range(20):
        dq = 1e-3 * rng.standard_normal(4) @ null
        q2, ok = arm.inverse_kinematics(np.r_[np.c_[arm.fk(q + dq)[:3, :3], target], [[0, 0, 0, 1]]],
                                        q + dq, position_only=True, tol=1e-12)
        assert ok
        assert 0.5 * (q2 - q_r) @ (k * (q2 - q_r)) >= energy - 1e-9
    # small displacement: f = K_x dx with the held stiffness (x, y, rotation free)
    small = arm.fk(q_r)[:3, 3] + np.array([0.0, 0.0, 1e-4])
    _, f_small = constrained_equilibrium(arm, q_r, k, small)
    np.testing.assert_allclose(f_small, held_endpoint_stiffness(arm, q_r, k) @ np.array([0, 0, 1e-4]),
                               rtol=2e-3, atol=1e-6)


def test_reset_gives_a_fresh_block(arm, hard) -> None:
    task = CuttingTask(hard, arm)
    task.front_z = hard.block.bottom_z
    task.success = True
    task.engaged = True
    task.reset()
    assert task.depth == 0.0 and not task.success and not task.engaged
    assert task.state()["progress"] == 0.0 and task.state()["kerf_offset"] == 0.0


def test_state_fields_are_finite_and_named(arm, hard, descent) -> None:
    from dmp_impedance.robot.task import STATE_FIELDS

    t, Q, Qd = descent
    task = CuttingTask(hard, arm)
    for i in range(0, len(t), 50):
        task.joint_torque(Q[i], Qd[i], t[i], 0.001)
        st = task.state()
        assert tuple(st) == STATE_FIELDS and all(np.isfinite(v) for v in st.values())
    assert dataclasses.is_dataclass(hard.material)
