"""The package is a correct ament_python package: colcon identifies and builds it, every
executable lands where ``ros2 run`` looks, the ament index resolves it after sourcing
``install/setup.bash``, and the parameter files are installed. Plus a real DDS exchange
between a node of the package and a subscriber in another process."""
from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT
from dmp_impedance.testing.processes import VENV_BIN, executable, start_process, stop_process

IGNORE = shutil.ignore_patterns(".venv", ".venv-*", "build", "install", "log", ".git", "__pycache__",
                                "*.egg-info", ".pytest_cache", "dmp_impedance_demo", "out")


def console_scripts() -> list[str]:
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "CONSOLE_SCRIPTS" for t in node.targets):
            return [ast.literal_eval(e).split("=")[0].strip() for e in node.value.elts]
    raise AssertionError("CONSOLE_SCRIPTS not found in setup.py")


def colcon_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    for key in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH", "PYTHONPATH"):
        env.pop(key, None)
    return env


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    shutil.copytree(ROOT, ws / "src" / "dmp_impedance", ignore=IGNORE)
    res = subprocess.run([str(VENV_BIN / "colcon"), "build", "--event-handlers", "console_direct-"],
                         cwd=ws, env=colcon_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    return ws


def in_sourced_shell(ws: Path, command: str) -> subprocess.CompletedProcess:
    script = f"source {ws}/install/setup.bash && {command}"
    return subprocess.run(["bash", "-c", script], cwd=ws, env=colcon_env(), capture_output=True,
                          text=True, timeout=120)


def test_colcon_identifies_ament_python_package() -> None:
    res = subprocess.run([str(VENV_BIN / "colcon"), "list", "--base-paths", str(ROOT)],
                         env=colcon_env(), capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    rows = [line.split() for line in res.stdout.splitlines() if line.strip()]
    assert ["dmp_impedance", str(ROOT), "(ros.ament_python)"] in rows


def test_every_executable_is_installed_where_ros2_run_looks(workspace: Path) -> None:
    libexec = workspace / "install" / "dmp_impedance" / "lib" / "dmp_impedance"
    names = console_scripts()
    for name in ("fake_baxter", "emg_publisher", "stiffness_estimator", "dmp_planner",
                 "impedance_bridge", "bag_recorder", "bag_player", "dmp-impedance"):
        assert name in names, f"console script {name} missing from setup.py"
    for name in names:
        exe = libexec / name
        assert exe.is_file() and os.access(exe, os.X_OK), f"{exe} missing"
        res = in_sourced_shell(workspace, f"{exe} --help")
        assert res.returncode == 0, f"{name} --help failed: {res.stdout}{res.stderr}"
        assert "usage" in res.stdout.lower(), res.stdout


def test_ament_index_resolves_package_and_config(workspace: Path) -> None:
    prefix = workspace / "install" / "dmp_impedance"
    res = in_sourced_shell(workspace, f"{sys.executable} -c \"from ament_index_python.packages import "
                           "get_package_prefix as p, get_package_share_directory as s; "
                           "print(p('dmp_impedance')); print(s('dmp_impedance'))\"")
    assert res.returncode == 0, res.stderr
    lines = res.stdout.split()
    assert Path(lines[0]) == prefix
    share = Path(lines[1])
    assert share == prefix / "share" / "dmp_impedance"
    assert (share / "package.xml").is_file()
    for src in sorted((ROOT / "config").rglob("*.yaml")):
        rel = src.relative_to(ROOT / "config")
        installed = share / "config" / rel
        assert installed.is_file(), f"{rel} not installed"
        assert installed.read_bytes() == src.read_bytes()
    # `ros2 launch dmp_impedance <setup>.launch.py` finds the launch files in share/<pkg>/launch
    for src in sorted((ROOT / "launch").glob("*.launch.py")):
        installed = share / "launch" / src.name
        assert installed.is_file() and installed.read_bytes() == src.read_bytes(), f"launch/{src.name} not installed"
    # the installed package finds its config through the ament index, not the source tree
    res = in_sourced_shell(workspace, f"{sys.executable} -c \"import dmp_impedance.resources as r; "
                           "print(r.__file__); print(r.share_dir())\"")
    assert res.returncode == 0, res.stderr
    module_file, share_dir = res.stdout.split()
    assert module_file.startswith(str(prefix)) and Path(share_dir) == share


def test_node_and_subscriber_exchange_messages_over_dds(ros_env: dict, tmp_path: Path) -> None:
    """``emg_publisher`` in its own process; this test process subscribes on an isolated domain."""
    import numpy as np
    from sensor_msgs.msg import Image

    from dmp_impedance.nodes.qos import STREAM_QOS
    from dmp_impedance.testing.probe import ProbeNode

    proc = start_process([executable("emg_publisher"), "--ros-args", "-p", "seed:=7"], ros_env,
                         tmp_path / "emg_publisher.log")
    try:
        with ProbeNode("packaging_probe", int(ros_env["ROS_DOMAIN_ID"])) as probe:
            got = probe.record(Image, "/emg/raw", STREAM_QOS)
            probe.spin_until(lambda: len(got) >= 20 or proc.poll() is not None, 30.0)
        assert proc.poll() is None, (tmp_path / "emg_publisher.log").read_text()
        assert len(got) >= 20, f"received {len(got)} chunks"
        msg = got[-1]
        assert msg.encoding == "64FC1" and msg.width == 4 and msg.height == 20
        chunk = np.frombuffer(bytes(msg.data), dtype=np.float64).reshape(msg.height, msg.width)
        assert np.all(np.isfinite(chunk)) and np.std(chunk) > 0
        stamps = [m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec for m in got]
        assert np.all(np.diff(stamps) > 0)
    finally:
        stop_process(proc)
    assert proc.returncode == 0, (tmp_path / "emg_publisher.log").read_text()


# --------------------------------------------------------------------------- declared dependencies
#: import name -> (distribution in requirements.txt, rosdep key in package.xml <exec_depend>)
THIRD_PARTY = {
    "numpy": ("numpy", "python3-numpy"),
    "scipy": ("scipy", "python3-scipy"),
    "yaml": ("PyYAML", "python3-yaml"),
    "matplotlib": ("matplotlib", "python3-matplotlib"),
    "zstandard": ("zstandard", "python3-zstandard"),
    "lz4": ("lz4", "python3-lz4"),
    "mcap": ("mcap", "python3-mcap-pip"),
    "rosbags": ("rosbags", "python3-rosbags-pip"),
    "rich": ("rich", "python3-rich"),
    "pylsl": ("pylsl", "python3-pylsl-pip"),
    "pinocchio": ("pin", "pinocchio"),        # the PyPI wheel is 'pin' (cmeel layout)
}
#: ROS packages: on a ROS install each is its own <exec_depend>; in the virtual environment they
#: come from the two ROS 2 Jazzy meta wheels of requirements.txt (their pinned closure, one
#: 'ros-<name>' wheel per package, is in constraints.txt)
ROS_WHEELS = {
    "rclpy": "ros-jazzy-rclpy", "ament_index_python": "ros-jazzy-rclpy",
    "builtin_interfaces": "ros-jazzy-rclpy", "rcl_interfaces": "ros-jazzy-rclpy",
    "rosgraph_msgs": "ros-jazzy-rclpy",
    **{name: "ros-jazzy-common-interfaces" for name in (
        "std_msgs", "std_srvs", "sensor_msgs", "geometry_msgs", "diagnostic_msgs", "trajectory_msgs",
        "visualization_msgs")},
}

#: ROS packages of a full ROS 2 install that are not on PyPI: <exec_depend> only; the package
#: imports them only where they exist (experiment/launch_description.py, when a launch file runs)
ROS_INSTALL_ONLY = ("launch", "launch_ros")


def package_imports() -> set[str]:
    """Top-level names of every absolute import in the package's .py files (lazy ones too)."""
    names: set[str] = set()
    for path in (ROOT / "dmp_impedance").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(a.name.split(".")[0] for a in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
    return names - set(sys.stdlib_module_names) - {"dmp_impedance"}


def requirement_names(path: Path) -> set[str]:
    out = set()
    for line in path.read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            out.add(line.split("[")[0].split("==")[0].strip().lower().replace("_", "-"))
    return out


def test_every_third_party_import_is_declared() -> None:
    import xml.etree.ElementTree as ET

    exec_depends = {e.text.strip() for e in ET.parse(ROOT / "package.xml").getroot().iter("exec_depend")}
    required = requirement_names(ROOT / "requirements.txt")
    pinned = requirement_names(ROOT / "constraints.txt")
    imports = package_imports()
    unknown = imports - set(THIRD_PARTY) - set(ROS_WHEELS) - set(ROS_INSTALL_ONLY)
    assert not unknown, f"third-party imports missing from THIRD_PARTY/ROS_WHEELS: {sorted(unknown)}"
    for name in sorted(imports):
        if name in ROS_INSTALL_ONLY:
            assert name in exec_depends, f"import {name}: <exec_depend>{name}</exec_depend> missing"
            assert name not in required, f"{name} is not on PyPI: it cannot be in requirements.txt"
        elif name in THIRD_PARTY:
            dist, key = THIRD_PARTY[name]
            assert dist.lower() in required, f"import {name}: {dist} missing from requirements.txt"
            assert key in exec_depends, f"import {name}: <exec_depend>{key}</exec_depend> missing"
        else:
            assert ROS_WHEELS[name] in required, f"import {name}: {ROS_WHEELS[name]} not in requirements.txt"
            assert f"ros-{name.replace('_', '-')}" in pinned, f"import {name}: no pinned ros-* wheel"
            assert name in exec_depends, f"import {name}: <exec_depend>{name}</exec_depend> missing"


def test_dependency_table_names_the_installed_distributions() -> None:
    """The table is checked against what provides each module here (not just trusted)."""
    from importlib.metadata import packages_distributions

    provided = packages_distributions()
    for name, (dist, _) in THIRD_PARTY.items():
        if name == "pinocchio":   # cmeel wheels install outside site-packages' top level
            continue
        assert dist in provided.get(name, []), (name, provided.get(name))
