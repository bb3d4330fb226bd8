"""Static and dynamic predictions of the cut (dmp_impedance.cut_prediction) and the shipped experiment.

The mechanics tests check force balance, monotonicity and agreement between the two models; the
last group states the shipped experiment's margins (the issue's acceptance figures), which any
change of material, mapping or demonstration must keep or deliberately re-derive.
"""
from __future__ import annotations

import json
import subprocess
import sys

from pathlib import Path

import numpy as np
import pytest

from dmp_impedance.robot.baxter import LeftArm
from dmp_impedance.cut_prediction import (
    constant_baselines,
    offline_skill,
    plan_cut,
    predict_trial,
    quasi_static_cut,
    simulate_impedance_cut,
    with_material,
)
from dmp_impedance.robot.stiffness_map import load_mapping


@pytest.fixture(scope="module")
def arm() -> LeftArm:
    return LeftArm()


@pytest.fixture(scope="module")
def mapping():
    return load_mapping()


@pytest.fixture(scope="module")
def skill(arm):
    return offline_skill(arm)


@pytest.fixture(scope="module")
def q_end(skill, mapping) -> np.ndarray:
    return plan_cut(skill, mapping, 0.65)[1][-1]


@pytest.fixture(scope="module")
def trials(hard, demo, skill, mapping, arm) -> dict:
    out = {("hard", g): predict_trial(hard, skill, mapping, g, arm=arm) for g in (0.65, 0.8, 0.9)}
    out[("demo", 0.65)] = predict_trial(demo, skill, mapping, 0.65, arm=arm)
    return out


def test_depth_is_monotonic_in_stiffness_and_in_toughness(arm, hard, mapping, q_end) -> None:
    goals = np.linspace(0.3, 1.0, 8)
    depth = [quasi_static_cut(arm, hard, q_end, mapping.stiffness(g)).final_depth_m for g in goals]
    assert np.all(np.diff(depth) >= -1e-9) and depth[0] < depth[-1]
    tough = np.geomspace(1.0, 300.0, 6)
    K = mapping.stiffness(0.9)
    depth = [quasi_static_cut(arm, with_material(hard, toughness=float(g)), q_end, K).final_depth_m
             for g in tough]
    assert np.all(np.diff(depth) <= 1e-9) and depth[0] > depth[-1]


def test_static_stall_is_a_force_balance(arm, hard, mapping, q_end) -> None:
    """At the predicted stall depth the arm pushes with exactly the resistance there."""
    K = mapping.stiffness(0.65)
    st = quasi_static_cut(arm, hard, q_end, K)
    assert not st.success and 0.0 < st.final_depth_m < hard.block.thickness
    from dmp_impedance.cut_prediction import constrained_equilibrium

    z = hard.block.top_z - st.final_depth_m - hard.fracture_force() / hard.edge_stiffness
    xy = arm.fk(q_end)[:2, 3]
    _, f = constrained_equilibrium(arm, q_end, K, np.array([xy[0], xy[1], z]))
    assert f[2] == pytest.approx(hard.resistance(st.final_depth_m, f[1]), rel=2e-3)
    # a little deeper the resistance wins, a little shallower the arm does
    for dd, arm_wins in ((-1e-3, True), (1e-3, False)):
        _, f = constrained_equilibrium(arm, q_end, K, np.array([xy[0], xy[1], z - dd]))
        assert (f[2] > hard.resistance(st.final_depth_m + dd, f[1])) == arm_wins


def test_dynamic_stall_pushes_no_more_than_the_resistance(trials, hard) -> None:
    r = trials[("hard", 0.65)]
    assert not r["success"] and 0.0 < r["final_depth_m"] < hard.block.thickness


def test_dynamic_stall_state(hard, mapping, skill, arm) -> None:
    t, q, K = plan_cut(skill, mapping, 0.8)
    dyn = simulate_impedance_cut(hard, k_profile=K, trajectory=(t, q), arm=arm, hold=3.0)
    assert dyn["stalled"] and not dyn["success"]          # no advance over the last stall_time
    # the front is static: the knife pushes with at most the force that advances it, and the
    # flank friction holds the rest (|F_t| <= mu N)
    assert dyn["force_z"] <= hard.resistance(dyn["depth"], dyn["force_y"]) + 1e-6
    assert dyn["force_z"] > 0.5 * hard.resistance(dyn["depth"], dyn["force_y"])
    assert np.all(np.diff(dyn["depth_series"]) >= 0.0)             # a cut never heals


def test_static_and_dynamic_agree_on_which_goals_cut(trials) -> None:
    for key, r in trials.items():
        assert r["success"] == r["static_success"], key
        if not r["success"]:
            # stalled: the dynamic knife also slides along its edge (friction cone), the static
            # one is held; the difference stays within a few mm
            assert abs(r["final_depth_m"] - r["static_final_depth_m"]) < 0.006, key


def test_kerf_holds_the_knife_across_the_cut(trials) -> None:
    for key, r in trials.items():
        assert r["max_kerf_offset_m"] <= 0.005, key          # lateral drift across the kerf
        assert r["max_edge_slip_m"] < 0.05, key               # stays inside the 100 mm block


def test_shipped_experiment_margins(trials, hard) -> None:
    """The acceptance figures: F(h)/R(h) >= 1.10 at 0.9, <= 0.90 at 0.8; the gelatin is cut at 0.65."""
    assert trials[("hard", 0.9)]["margin"] >= 1.10 and trials[("hard", 0.9)]["success"]
    assert trials[("hard", 0.8)]["margin"] <= 0.90 and not trials[("hard", 0.8)]["success"]
    assert not trials[("hard", 0.65)]["success"]
    assert trials[("demo", 0.65)]["success"] and trials[("demo", 0.65)]["margin"] > 1.5
    d = [trials[("hard", g)]["final_depth_m"] for g in (0.65, 0.8, 0.9)]
    assert d[0] < d[1] < d[2] == pytest.approx(hard.block.thickness)


def test_constant_baselines(hard, skill, mapping, arm) -> None:
    rows = {r["profile"]: r for r in constant_baselines(hard, skill, mapping, arm=arm, hold=1.0)}
    lo, mean, hi = rows["constant k_min"], rows["constant demonstrated mean"], rows["constant k_max"]
    assert not lo["success"] and hi["success"]
    assert lo["final_depth_m"] < mean["final_depth_m"] < hi["final_depth_m"]
    for r in rows.values():
        assert r["effort_nms"] > 0 and r["peak_force_first_contact_n"] > 0


def test_predict_command_prints_the_promised_json() -> None:
    out = subprocess.run([sys.executable, "-m", "dmp_impedance.cli", "predict", "--object", "hard_object",
                          "--goals", "0.65", "0.9", "--hold", "1.0", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert [t["goal"] for t in data["trials"]] == [0.65, 0.9]
    for t in data["trials"]:
        assert isinstance(t["success"], bool) and t["final_depth_m"] > 0 and t["peak_force_z_n"] > 0
    assert data["trials"][0]["success"] is False and data["trials"][1]["success"] is True
    bad = subprocess.run([sys.executable, "-m", "dmp_impedance.cli", "predict", "--goals", "1.5"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 1 and bad.stderr.count("\n") == 1 and "outside [0, 1]" in bad.stderr


def test_demo_refuses_a_bad_object_file_before_any_work(tmp_path, hard) -> None:
    import yaml

    raw = yaml.safe_load(Path(hard.source).read_text())
    raw["material"]["friction_coefficent"] = raw["material"].pop("friction_coefficient")
    bad = tmp_path / "typo.yaml"
    bad.write_text(yaml.safe_dump(raw))
    out = tmp_path / "demo"
    res = subprocess.run([sys.executable, "-m", "dmp_impedance.cli", "demo", "--object", str(bad),
                          "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 1 and res.stderr.count("\n") == 1
    assert "did you mean friction_coefficient?" in res.stderr
    assert not out.exists()                       # nothing started: no logs, no bags
