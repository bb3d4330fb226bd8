"""What the campaign starts: a model, data files, each node's arguments, bad start-ups."""
from __future__ import annotations

import os
from pathlib import Path


from dmp_impedance.testing.fuzz.values import LEFT

# =========================================================================== the harness
def build_model(path: Path, duration: float = 4.0) -> Path:
    """A small trajectory + indicator skill from the synthetic cut demonstration."""
    from dmp_impedance.experiment.demonstration import CutDemonstration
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
        # ownership off: the fuzzer is a second publisher on every command input, and its garbage
        # must reach each node's validation (ownership itself: test_command_ownership.py)
        "fake_baxter": ["--ros-args", "-p", f"initial_positions:={list(q0)}", "-p", "ownership:=false"],
        "stiffness_estimator": [],
        "emg_publisher": [],
        "impedance_bridge": ["--ros-args", "-p", "ownership:=false"],
        "dmp_planner": ["--ros-args", "-p", f"model_path:={model}", "-p", "tau:=3.0"],
        "bag_recorder": ["--ros-args", "-p", f"output:={work / 'bag'}", "-p", "qos_depth:=2000"],
    }


def startup_cases(model: Path, files: dict[str, str], work: Path) -> list[tuple[str, list[str]]]:  # noqa: ARG001 - the campaign's signature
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


