"""The cutting task (dmp_impedance.task): contact model, and the outcome from the physics."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from dmp_impedance.baxter import LeftArm
from dmp_impedance.stiffness_map import load_mapping
from dmp_impedance.task import CuttingObject, CuttingTask, reference_cut, simulate_impedance_cut


@pytest.fixture(scope="module")
def arm() -> LeftArm:
    return LeftArm()


@pytest.fixture(scope="module")
def hard() -> CuttingObject:
    return CuttingObject.load("hard_object")


@pytest.fixture(scope="module")
def demo() -> CuttingObject:
    return CuttingObject.load("demo_object")


def test_object_files_load_and_bad_files_are_rejected(tmp_path, hard, demo) -> None:
    assert hard.name == "hard_object" and demo.name == "demo_object"
    assert hard.motion == demo.motion                      # both trials follow the demonstrated cut
    assert hard.material.fracture_force > demo.material.fracture_force
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({"block": {"center_xy": [0, 0]}, "material": {}}))
    with pytest.raises(ValueError, match="missing or bad field"):
        CuttingObject.load(str(bad))
    neg = yaml.safe_load(open(hard.source))
    neg["material"]["fracture_force"] = -1.0
    bad.write_text(yaml.safe_dump(neg))
    with pytest.raises(ValueError, match="fracture_force"):
        CuttingObject.load(str(bad))
    with pytest.raises(ValueError, match="not found"):
        CuttingObject.load("no_such_object")


def test_contact_forces_follow_the_material_parameters(arm, hard) -> None:
    """Kinematically prescribed knife motion down through the block (no arm dynamics)."""
    task = CuttingTask(hard, arm)
    m, b = hard.material, hard.block
    t, Q = reference_cut(arm, hard.motion, dt=0.001)
    Qd = np.gradient(Q, t, axis=0)
    phase = []
    for i in range(len(t)):
        resistance = m.fracture_force + m.friction_per_depth * task.depth   # before this step's advance
        tau = task.joint_torque(Q[i], Qd[i], t[i], 0.001)
        z = task.tip[2]
        vz = float(arm.jacobian(Q[i])[2] @ Qd[i])
        if tau is None:
            assert task.force[2] == 0.0
            phase.append("free" if not task.success else "through")
            continue
        f = task.force[2]
        np.testing.assert_allclose(tau, arm.jacobian(Q[i]).T @ np.r_[0, 0, f, 0, 0, 0], atol=1e-9)  # J^T w
        if task.cutting:
            # cutting: elastic force at the resistance, plus viscous drag of the moving tip
            assert f == pytest.approx(resistance - m.viscosity * vz, rel=1e-9, abs=1e-9)
            phase.append("cut")
        else:
            assert f == pytest.approx(max(0.0, m.contact_stiffness * (task.front_z - z) - m.viscosity * vz))
            assert m.contact_stiffness * (task.front_z - z) <= resistance + 1e-9
            phase.append("elastic")
    order = [p for i, p in enumerate(phase) if i == 0 or p != phase[i - 1]]
    assert order == ["free", "elastic", "cut", "through"]
    assert task.success and task.depth == pytest.approx(b.thickness)
    assert task.progress == 1.0


def test_stiff_impedance_cuts_through_the_hard_object_soft_ones_stall(hard) -> None:
    """Joint stiffness from the shared mapping (config/stiffness_mapping.yaml) at indicator p."""
    mapping = load_mapping()
    out = {p: simulate_impedance_cut(hard, mapping.stiffness(p), hold=0.5) for p in (0.65, 0.8, 0.9)}
    assert not out[0.65]["success"] and not out[0.8]["success"] and out[0.9]["success"]
    assert out[0.65]["stalled"] and out[0.8]["stalled"]
    assert out[0.65]["depth"] < out[0.8]["depth"] < out[0.9]["depth"] == pytest.approx(hard.block.thickness)
    # a stalled cut pushes with less than the resistance needed to advance the front
    for p in (0.65, 0.8):
        r = out[p]
        need = hard.material.fracture_force + hard.material.friction_per_depth * r["depth"]
        assert r["force_z"] <= need + 1e-6


def test_every_indicator_cuts_the_demonstration_object(demo) -> None:
    mapping = load_mapping()
    for p in (0.0, 0.65, 0.8, 0.9):
        r = simulate_impedance_cut(demo, mapping.stiffness(p), hold=0.2)
        assert r["success"], p


def test_outcome_changes_with_the_material_not_with_a_threshold(hard) -> None:
    """A softer material lets the 0.65 profile through; a tougher one stops the 0.9 profile."""
    mapping = load_mapping()
    softer = dataclasses.replace(hard, material=dataclasses.replace(hard.material, fracture_force=0.8))
    tougher = dataclasses.replace(hard, material=dataclasses.replace(hard.material, fracture_force=2.0))
    assert simulate_impedance_cut(softer, mapping.stiffness(0.65), hold=0.5)["success"]
    assert not simulate_impedance_cut(tougher, mapping.stiffness(0.9), hold=0.5)["success"]


def test_reset_gives_a_fresh_block(arm, hard) -> None:
    task = CuttingTask(hard, arm)
    task.front_z = hard.block.bottom_z
    task.success = True
    task.reset()
    assert task.depth == 0.0 and not task.success and task.state()["progress"] == 0.0
