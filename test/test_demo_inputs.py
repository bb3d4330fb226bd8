"""`dmp-impedance demo` checks its inputs before any work, and gives every run a fresh --out."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from conftest import executable


def _demo(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([executable("dmp-impedance"), "demo", *args], env=env, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize(("goal", "why"), [
    ("stiffness_goall: [0.8]", "did you mean stiffness_goal?"),
    ("stiffness_goal: [1.5]", "outside the stiffness bounds [0.001, 1.0] (indicator, dimensionless)"),
    ("stiffness_goal: [300.0, 300.0, 300.0, 300.0, 300.0, 300.0, 300.0]", "per-joint goals in N m/rad need"),
    ("joint_goal: [9.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]", "outside the joint limits"),
    ("tau: -2.0", "tau must be finite"),
])
def test_a_bad_goal_file_stops_the_demo_before_any_work(ros_env: dict, tmp_path: Path, goal: str,
                                                        why: str) -> None:
    bad = tmp_path / "goal.yaml"
    bad.write_text(f"dmp_planner:\n  ros__parameters:\n    {goal}\n")
    out = tmp_path / "out"
    res = _demo(["--out", str(out), "--params", str(bad)], ros_env)
    assert res.returncode == 1 and why in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.stderr
    assert not out.exists()                     # nothing started, nothing written


def test_a_bad_object_stops_the_demo_before_any_work(ros_env: dict, tmp_path: Path) -> None:
    from dmp_impedance.resources import config_path

    obj = tmp_path / "obj.yaml"
    text = config_path("objects", "hard_object.yaml").read_text()
    obj.write_text(text.replace("\n  toughness:", "\n  toughnes:"))
    res = _demo(["--out", str(tmp_path / "out"), "--object", str(obj)], ros_env)
    assert res.returncode == 1 and "unknown key 'material.toughnes' (did you mean toughness?)" in res.stderr, \
        res.stderr
    assert not (tmp_path / "out").exists()


def test_out_is_fresh_or_refused(ros_env: dict, tmp_path: Path) -> None:
    out = tmp_path / "out"
    (out / "logs").mkdir(parents=True)
    (out / "logs" / "old.log").write_text("an earlier run\n")
    res = _demo(["--out", str(out), "--offline"], ros_env)
    assert res.returncode == 1 and "--overwrite" in res.stderr and (out / "logs" / "old.log").exists()
    res = _demo(["--out", str(out), "--offline", "--overwrite"], ros_env)
    assert res.returncode == 0, res.stderr
    assert not (out / "logs").exists() and (out / "summary.json").is_file()
    other = tmp_path / "mine"
    other.mkdir()
    (other / "thesis.tex").write_text("not a demo output\n")
    res = _demo(["--out", str(other), "--offline", "--overwrite"], ros_env)
    assert res.returncode == 1 and "does not look like" in res.stderr and (other / "thesis.tex").exists()


@pytest.mark.parametrize("prio", ["-1", "100"])
def test_a_lockstep_priority_outside_0_99_stops_the_demo_before_any_work(tmp_path: Path, prio: str,
                                                                          capsys: pytest.CaptureFixture) -> None:
    from dmp_impedance.cli import main   # in this process: the check comes before any child or DDS

    assert main(["demo", "--out", str(tmp_path / "out"), "--lockstep-priority", prio]) == 1
    err = capsys.readouterr().err
    assert err == ("dmp-impedance demo: error: --lockstep-priority must be in [0, 99] (0: normal scheduling), "
                   f"got {prio}\n")
    assert not (tmp_path / "out").exists()


def test_every_package_profile_announces_its_participants_every_half_second() -> None:
    """config/dds/dmp_impedance.xml, its lockstep variant and udp_only.xml: a participant
    announcement every 0.5 s (Fast DDS: 3 s; see dmp_impedance.xml why), and no other
    participant setting in the first two."""
    from test_lockstep import _profile_values

    from dmp_impedance.resources import config_path, dds_profile_path

    for path in (dds_profile_path(), dds_profile_path(lockstep=True), config_path("dds", "udp_only.xml")):
        values = _profile_values(path)
        part = [k for k in values if k.startswith("/profiles/participant[")]
        lease = [k for k in part if "/rtps/builtin/discovery_config/leaseAnnouncement/" in k]
        assert sorted(values[k] for k in lease) == ["0", "500000000"], (path.name, lease)
        if path.name != "udp_only.xml":
            assert sorted(part) == sorted(lease), path.name


def test_the_observer_gets_the_package_profile_unless_the_user_chose_one(monkeypatch: pytest.MonkeyPatch) -> None:
    """The demo process's own participant (experiment/observer.py): the package profile (also
    when the process was given the lockstep one), the user's profiles file stays, and the variables
    are restored after the participant is made."""
    import os

    from dmp_impedance.experiment.observer import observer_profile
    from dmp_impedance.resources import DDS_PROFILE_VARS, dds_profile_path

    for start in ({}, {v: str(dds_profile_path(True)) for v in DDS_PROFILE_VARS}, {DDS_PROFILE_VARS[0]: "/my.xml"}):
        for v in DDS_PROFILE_VARS:
            monkeypatch.delenv(v, raising=False)
        for v, value in start.items():
            monkeypatch.setenv(v, value)
        with observer_profile():
            inside = {v: os.environ.get(v) for v in DDS_PROFILE_VARS}
        assert {v: os.environ.get(v) for v in DDS_PROFILE_VARS} == {v: start.get(v) for v in DDS_PROFILE_VARS}
        users = start.get(DDS_PROFILE_VARS[0]) == "/my.xml"
        want = "/my.xml" if users else str(dds_profile_path())
        assert inside[DDS_PROFILE_VARS[0]] == want, (start, inside)
