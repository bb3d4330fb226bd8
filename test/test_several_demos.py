"""Several demonstrations: the spread statistics, the multi-demonstration fit (start/goal/tau are
the means), ``dmp-impedance train BAG1 BAG2``, the tutor's seeded variations and the summary
entries ``dmp-impedance demo --demos N`` computes from the recorded bags (no ROS processes)."""
from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import executable

from dmp_impedance.bags.writer import BagWriter
from dmp_impedance.experiment.demonstration import TUTOR_VARIATION, CutDemonstration, tutor_variations
from dmp_impedance.experiment.spread import resample_on_phase, skill_spread, spread
from dmp_impedance.experiment.training import Demonstration, check_compatible, train, train_several
from dmp_impedance.robot.baxter import JOINT_NAMES, LeftArm
from dmp_impedance.wire.serialization import encode


@pytest.fixture(scope="module")
def cut() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nominal cut at 100 Hz: t (N,), q (N, 7), p (N, 1)."""
    return CutDemonstration().sample(100.0, LeftArm())


def demo_of(t: np.ndarray, q: np.ndarray, k: np.ndarray, source: str = "",
            stiffness_names: list[str] | None = None) -> Demonstration:
    return Demonstration(t, q, k, list(JOINT_NAMES), stiffness_names or ["stiffness_indicator"], source)


def stretched(t: np.ndarray, x: np.ndarray, duration: float, rate: float = 100.0) -> tuple[np.ndarray, np.ndarray]:
    """The same signal over ``duration`` s (time scaled), resampled at ``rate``."""
    tn = np.arange(0.0, duration + 1e-9, 1.0 / rate)
    u = tn / tn[-1] * t[-1]
    return tn, np.column_stack([np.interp(u, t, x[:, j]) for j in range(x.shape[1])])


# ---------------------------------------------------------------------------------- spread core
def test_resample_on_phase_maps_any_duration_onto_normalised_time() -> None:
    for T in (2.0, 7.5):
        t = np.linspace(3.0, 3.0 + T, 377)
        x = np.column_stack([(t - 3.0) / T, 5.0 - 2.0 * ((t - 3.0) / T) ** 2])
        r = resample_on_phase(t, x, 11)
        u = np.linspace(0, 1, 11)
        np.testing.assert_allclose(r[:, 0], u, atol=1e-12)
        np.testing.assert_allclose(r[:, 1], 5.0 - 2.0 * u**2, atol=1e-4)
    with pytest.raises(ValueError, match="zero duration"):
        resample_on_phase([1.0, 1.0], [0.0, 1.0])


def test_spread_statistics_of_known_demonstrations() -> None:
    t = np.linspace(0, 1, 201)
    offsets = (-0.1, 0.0, 0.1)
    demos = [(t * T, (0.5 + c) * np.ones((201, 1))) for c, T in zip(offsets, (4.0, 5.0, 6.0))]
    s = spread(demos, (t * 5.0, 0.52 * np.ones((201, 1))), n=51)
    np.testing.assert_allclose(s.mean, 0.5)
    np.testing.assert_allclose(s.std, 0.1)                     # sample std of -0.1, 0, 0.1
    assert s.learned_rms_to_mean == pytest.approx(0.02)
    assert s.demo_rms_to_mean == pytest.approx([0.1, 0.0, 0.1])
    assert s.within_band == 1.0
    outside = spread(demos, (t, 0.65 * np.ones((201, 1))))
    assert outside.within_band == 0.0
    st = s.stats()
    assert st["n_demonstrations"] == 3 and st["std_max"] == pytest.approx(0.1)
    assert st["demo_rms_to_mean_mean"] == pytest.approx(0.2 / 3, rel=1e-4)
    assert "within mean +- std" in s.describe("stiffness")
    json.dumps(st)                                             # summary.json material


# ---------------------------------------------------------------------------------- the fit
def test_identical_demonstrations_of_different_durations_learn_the_demonstration(cut) -> None:
    t, q, p = cut
    demos = [demo_of(*stretched(t, q, T), stretched(t, p, T)[1]) for T in (6.0, 8.0, 10.0)]
    skill = train_several(demos)
    assert skill.tau == pytest.approx(8.0)                     # the mean duration
    k, j = skill_spread(demos, skill)
    assert k.std.max() < 1e-3 and j.std.max() < 1e-3           # identical on the phase
    single = train(demo_of(t, q, p))
    ks, js = skill_spread([demo_of(t, q, p)], single)
    # the three-demonstration model reproduces the demonstration as well as the one-demonstration model
    assert k.learned_rms_to_mean < 2e-3 and j.learned_rms_to_mean < 2e-3
    assert k.learned_rms_to_mean < ks.learned_rms_to_mean + 5e-4
    assert j.learned_rms_to_mean < js.learned_rms_to_mean + 5e-4


def test_demonstrations_with_a_known_offset_learn_near_their_mean(cut) -> None:
    t, q, p = cut
    offsets, durations = (-0.05, 0.0, 0.05), (7.0, 8.0, 9.5)
    dq = np.linspace(0.01, 0.03, 7) * np.array([1, -1, 1, -1, 1, -1, 1])   # rad, no joint without offset
    demos = [demo_of(*stretched(t, q + c * dq / 0.05, T), stretched(t, p + c, T)[1])
             for c, T in zip(offsets, durations)]
    skill = train_several(demos)
    assert skill.tau == pytest.approx(np.mean(durations))
    # start and goal: the means over the demonstrations (the indicator's in its log encoding)
    np.testing.assert_allclose(skill.q_start, np.mean([d.q[0] for d in demos], axis=0), atol=1e-12)
    np.testing.assert_allclose(skill.q_goal, np.mean([d.q[-1] for d in demos], axis=0), atol=1e-12)
    geo = np.exp(np.mean([np.log(d.k[-1]) for d in demos], axis=0))
    np.testing.assert_allclose(skill.k_goal, geo, rtol=1e-9)
    assert abs(skill.k_goal[0] - 0.65) < 0.003                 # geometric ~ arithmetic mean here
    k, j = skill_spread(demos, skill)
    np.testing.assert_allclose(k.std[:, 0], 0.05, atol=2e-3)   # the offsets' sample std
    assert k.learned_rms_to_mean < 0.01 and k.within_band == 1.0
    assert k.learned_rms_to_mean < 0.3 * np.mean(k.demo_rms_to_mean)
    assert j.learned_rms_to_mean < 2e-3 and j.within_band > 0.95


def test_incompatible_demonstrations_are_one_line_errors(cut) -> None:
    t, q, p = cut
    a = demo_of(t, q, p, "a")
    b = Demonstration(t, q[:, :6], p, list(JOINT_NAMES[:6]), ["stiffness_indicator"], "b")
    with pytest.raises(ValueError, match=r"^incompatible demonstrations: b has joints .*, a has") as e:
        check_compatible([a, b])
    assert "\n" not in str(e.value)
    c = demo_of(t, q, np.tile(p, 7), "c", [f"k_{n}" for n in JOINT_NAMES])
    with pytest.raises(ValueError, match=r"c has 7 stiffness dimension\(s\) .*, a has 1"):
        train_several([a, c])


# ---------------------------------------------------------------------------------- bags and CLI
def write_bag(path: Path, t: np.ndarray, q: np.ndarray, k: np.ndarray, *, idle: float = 1.0,
              stiffness_topic: str = "/stiffness/indicator", stiffness_names: list[str] | None = None) -> None:
    """A demonstration bag as the recorder writes it (100 Hz joint states of the left arm and a
    named stiffness stream on the same stamps), with ``idle`` s of rest around the motion."""
    import builtin_interfaces.msg
    from sensor_msgs.msg import JointState

    names = stiffness_names or ["stiffness_indicator"]
    tt = np.arange(-idle, t[-1] + idle, 0.01)
    qq = np.column_stack([np.interp(tt, t, q[:, j]) for j in range(q.shape[1])])
    kk = np.column_stack([np.interp(tt, t, k[:, j]) for j in range(k.shape[1])])
    with BagWriter(path) as w:
        w.add_topic("/robot/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic(stiffness_topic, "sensor_msgs/msg/JointState")
        for i, ti in enumerate(tt):
            s = 100.0 + ti
            stamp = builtin_interfaces.msg.Time(sec=int(s), nanosec=int((s % 1) * 1e9))
            ns = int(s * 1e9)
            js = JointState(name=list(JOINT_NAMES), position=qq[i].tolist())
            js.header.stamp = stamp
            w.write("/robot/joint_states", ns + 1000, encode(js), publish_time_ns=ns)
            st = JointState(name=names, position=kk[i].tolist())
            st.header.stamp = stamp
            w.write(stiffness_topic, ns + 2000, encode(st), publish_time_ns=ns)


def test_train_cli_learns_one_model_from_two_bags_of_different_durations(tmp_path: Path, cut) -> None:
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
    from dmp_impedance.experiment.training import demonstration_from_bag

    t, q, p = cut
    for name, T, c in (("short", 7.0, -0.03), ("long", 9.0, 0.03)):
        tt, qq = stretched(t, q, T)
        write_bag(tmp_path / name, tt, qq, stretched(t, p + c, T)[1])
    out = tmp_path / "model.yaml"
    res = subprocess.run([executable("dmp-impedance"), "train", str(tmp_path / "short"), str(tmp_path / "long"),
                          "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "from 2 demonstrations" in res.stdout and "within mean +- std" in res.stdout
    demos = [demonstration_from_bag(tmp_path / n) for n in ("short", "long")]
    assert demos[1].t[-1] - demos[0].t[-1] > 1.0              # really different durations
    skill = ImpedanceDMP.load(out)
    assert skill.tau == pytest.approx(np.mean([d.t[-1] for d in demos]))
    k, j = skill_spread(demos, skill)
    assert k.learned_rms_to_mean < 0.01 and k.within_band > 0.9
    assert j.learned_rms_to_mean < 3e-3
    assert abs(skill.k_goal[0] - 0.65) < 0.005                 # between 0.62 and 0.68


def test_train_cli_rejects_mismatched_bags_in_one_line(tmp_path: Path, cut) -> None:
    t, q, p = cut
    seven = [f"k_{n}" for n in JOINT_NAMES]
    write_bag(tmp_path / "per_joint", t, q, np.tile(300.0 * p, 7), stiffness_topic="/stiffness/joint",
              stiffness_names=seven)
    write_bag(tmp_path / "three", t, q, np.tile(300.0 * p, 3), stiffness_topic="/stiffness/joint",
              stiffness_names=seven[:3])
    res = subprocess.run([executable("dmp-impedance"), "train", str(tmp_path / "per_joint"), str(tmp_path / "three"),
                          "--stiffness-topic", "/stiffness/joint", "--out", str(tmp_path / "m.yaml")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 1 and res.stdout == ""
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("dmp-impedance train: error: incompatible demonstrations:")
    assert "3 stiffness dimension(s)" in lines[0] and "has 7" in lines[0]
    assert not (tmp_path / "m.yaml").exists()


# ---------------------------------------------------------------------------------- demo --demos N
def test_tutor_variations_are_seeded_and_within_range() -> None:
    v = tutor_variations(6, seed=1)
    assert v == tutor_variations(6, seed=1)                    # deterministic
    assert v[:3] == tutor_variations(3, seed=1)                # the i-th repetition whatever N
    assert (v[0].duration_scale, v[0].start_scale, v[0].emg_seed) == (1.0, 1.0, 1)   # nominal first
    assert [x.index for x in v] == [1, 2, 3, 4, 5, 6] and [x.emg_seed for x in v] == [1, 2, 3, 4, 5, 6]
    for x in v[1:]:
        for f in (x.duration_scale, x.start_scale):
            assert 1 - TUTOR_VARIATION <= f <= 1 + TUTOR_VARIATION and f != 1.0
    assert len({x.duration_scale for x in v}) == 6
    assert tutor_variations(3, seed=7)[1] != v[1]
    base = CutDemonstration(duration=9.0, t_rest=1.0)
    assert v[0].apply(base) is base                            # --demos 1: today's tutor
    d = v[1].apply(base)
    assert d.duration - 2 * d.t_rest == pytest.approx(7.0 * v[1].duration_scale, abs=1e-5)
    assert d.t_rest == pytest.approx(v[1].start_scale, abs=1e-6)
    with pytest.raises(ValueError):
        tutor_variations(0)


def test_summary_entries_of_several_demonstrations_come_from_the_recorded_bags(tmp_path: Path, cut) -> None:
    from dmp_impedance.experiment.config import ExperimentConfig
    from dmp_impedance.experiment.run import Experiment

    t, q, p = cut
    variations = tutor_variations(2, seed=1)
    bags: list[Path] = []
    (tmp_path / "bags").mkdir()
    for v in variations:
        d = v.apply(CutDemonstration())
        tv, qv, pv = d.sample(100.0, LeftArm())
        bags.append(tmp_path / "bags" / f"demonstration_{v.index}")
        write_bag(bags[-1], tv, qv, pv)
    lines: list[str] = []
    exp = Experiment(ExperimentConfig(out=tmp_path, goal_files=[], n_demos=2), report=lines.append)
    model, entries = exp.train_several(bags, variations)
    assert model == tmp_path / "model.yaml" and model.is_file()
    assert entries["demonstration_bags"] == ["bags/demonstration_1", "bags/demonstration_2"]
    rows = entries["demonstrations"]
    assert [r["emg_seed"] for r in rows] == [1, 2] and rows[0]["duration_scale"] == 1.0
    assert rows[1]["duration_scale"] == variations[1].duration_scale
    assert rows[0]["trimmed_duration_s"] != rows[1]["trimmed_duration_s"]
    assert all(abs(r["terminal_indicator"] - 0.65) < 0.01 for r in rows)
    sp = entries["spread"]
    assert sp["model_tau_s"] == pytest.approx(np.mean([r["trimmed_duration_s"] for r in rows]), abs=1e-3)
    assert abs(sp["model_goal_indicator"] - 0.65) < 0.01
    for key in ("stiffness_indicator", "joints_rad"):
        st = sp[key]
        assert st["n_demonstrations"] == 2 and st["phase_samples"] == 101
        assert st["learned_rms_to_mean"] < 0.01 and st["within_band"] > 0.5
    png = (tmp_path / sp["figure"]).read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    json.dumps(entries)
    assert any("stiffness indicator: demonstrations' std" in ln for ln in lines)
