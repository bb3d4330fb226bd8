"""The launch files (launch/*.launch.py) and `dmp-impedance up`, which runs the same node sets.

What can be tested here without ROS launch (`launch`/`launch_ros` are not on PyPI):

* the files parse, define generate_launch_description and import only the launch API names they
  are written against (Jazzy's launch / launch_ros), plus the table dmp_impedance.experiment.setups;
* the table they turn into nodes: every executable is a console script of setup.py, every
  parameter file exists in config/, every parameter an argument (or the table) sets is declared
  by the node's PARAMS and every resolved value passes the node's own validation;
* each file's generate_launch_description, run against a recording stand-in of the five launch
  classes it uses (their Jazzy signatures, keyword-only where the real ones are): the
  LaunchConfigurations it reads are exactly the arguments it declares, its Nodes are the table's.
  This checks the file's code, not launch's behaviour;
* setup.py installs them in share/dmp_impedance/launch (test_packaging.py checks the colcon build);
* the same node sets as real processes through `dmp-impedance up SETUP` on an isolated domain:
  every node in the ROS graph (rclpy), parameters reaching namespaced nodes, a clean stop on
  SIGINT (exit code 0), one-line errors with exit code 2.
"""
from __future__ import annotations

import ast
import importlib.util
import signal
import subprocess
import sys
import time
import types
from pathlib import Path
from typing import Any

import pytest

from conftest import ROOT, VENV_BIN
from test_docs import node_class
from test_packaging import console_scripts

from dmp_impedance.experiment.setups import RCLPY_PARAMETERS, SETUPS, Setup
from dmp_impedance.testing.processes import start_process, stop_process

LAUNCH_DIR = ROOT / "launch"
LAUNCH_FILES = sorted(LAUNCH_DIR.glob("*.launch.py"))
#: the launch API the files may use: module -> names (all exist in ROS 2 Jazzy)
LAUNCH_API = {
    "launch": {"LaunchDescription"},
    "launch.actions": {"DeclareLaunchArgument", "OpaqueFunction", "GroupAction"},
    "launch.substitutions": {"LaunchConfiguration"},
    "launch_ros.actions": {"Node", "PushRosNamespace"},
    "ament_index_python.packages": {"get_package_share_directory"},
    "dmp_impedance.experiment.setups": {"PACKAGE", "SETUPS"},
    "pathlib": {"Path"},
    "typing": {"Any"},
}


def setup_of(path: Path) -> Setup:
    return SETUPS[path.name.removesuffix(".launch.py")]


@pytest.fixture(scope="module")
def model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A skill learned offline from the built-in demonstration (as `dmp-impedance demo --offline`)."""
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
    from dmp_impedance.experiment.demonstration import CutDemonstration
    from dmp_impedance.robot.baxter import LeftArm

    arm = LeftArm()
    t, q, p = CutDemonstration().sample(1000.0, arm)
    path = tmp_path_factory.mktemp("model") / "model.yaml"
    ImpedanceDMP(7, 1, 30, joint_names=list(arm.joint_names), stiffness_names=["stiffness_indicator"]).fit(
        t, q, p).save(path)
    return path


def required_values(s: Setup, model: Path) -> dict[str, str]:
    return {a.name: str(model) for a in s.arguments if a.default is None}


# --------------------------------------------------------------------------- (a) the files parse
def test_one_launch_file_per_setup() -> None:
    assert [p.name for p in LAUNCH_FILES] == sorted(s.launch_file for s in SETUPS.values())


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_parses_and_names_its_setup(path: Path) -> None:
    """A launch file is one call of the package's builder, with its own setup's name as a literal."""
    tree = ast.parse(path.read_text(), str(path))
    functions = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in functions
    imports = [(n.module, a.name) for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) for a in n.names]
    assert imports == [("dmp_impedance.experiment.launch_description", "launch_description")]
    assert not any(isinstance(n, ast.Import) for n in ast.walk(tree))
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", "") == "launch_description"]
    assert [ast.literal_eval(c.args[0]) for c in calls] == [setup_of(path).name]


def test_the_builder_uses_only_the_launch_api() -> None:
    path = ROOT / "dmp_impedance" / "experiment" / "launch_description.py"
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            raise AssertionError(f"{path.name}: plain import {[a.name for a in node.names]}; use from-imports")
        if isinstance(node, ast.ImportFrom) and node.module != "__future__":
            allowed = LAUNCH_API.get(node.module or "", set())
            for alias in node.names:
                assert alias.name in allowed, f"{path.name}: from {node.module} import {alias.name}"


# --------------------------------------------------------------------------- (b) the table
@pytest.mark.parametrize("name", list(SETUPS))
def test_setup_names_console_scripts_config_files_and_declared_parameters(name: str) -> None:
    s = SETUPS[name]
    scripts = set(console_scripts())
    used = set()
    for spec in s.nodes:
        assert spec.executable in scripts, f"{name}: {spec.executable} is not a console script of setup.py"
        cls = node_class(spec.executable)
        assert spec.name == cls.NODE_NAME
        declared = {p.name for p in cls.PARAMS} | set(RCLPY_PARAMETERS)
        for f in spec.param_files:
            assert (ROOT / "config" / f).is_file(), f"{name}: config/{f} missing"
        for group in (spec.parameters, spec.arguments, spec.lockstep):
            unknown = set(group) - declared
            assert not unknown, f"{name}: {spec.executable} declares no parameter {sorted(unknown)}"
        for arg in (*spec.arguments.values(), spec.goal_argument, spec.start_at_model):
            if arg is not None:
                s.argument(arg)   # KeyError: a parameter fed by an undeclared argument
                used.add(arg)
    for a in s.arguments:
        assert a.kind in ("namespace", "lockstep") or a.name in used, f"{name}: argument {a.name} feeds nothing"
    assert any(a.kind == "namespace" for a in s.arguments), f"{name}: no namespace argument"


@pytest.mark.parametrize("name", list(SETUPS))
def test_resolved_parameters_pass_the_nodes_validation(name: str, model: Path) -> None:
    s = SETUPS[name]
    variants = [{}, {a.name: "true" for a in s.arguments if a.kind in ("bool", "lockstep")}]
    for extra in variants:
        for n in s.resolve({**required_values(s, model), **extra, "namespace": "robot1"}, ROOT / "config"):
            assert n.fqn == f"/robot1/{n.name}"
            specs = {p.name: p for p in node_class(n.executable).PARAMS}
            for key, value in n.parameters.items():
                if key in RCLPY_PARAMETERS:
                    assert isinstance(value, bool)
                    continue
                assert specs[key].validate(value) is None, f"{name}: {n.name}.{key} = {value!r}"
            assert all(f.is_file() for f in n.param_files)


def test_resolve_maps_arguments_goal_files_and_lockstep(model: Path) -> None:
    config = ROOT / "config"
    robot = {n.name: n for n in SETUPS["robot"].resolve({"object": "demo_object", "bridge_mode": "tele"}, config)}
    assert robot["fake_baxter"].parameters["task_object"] == "demo_object"
    assert robot["impedance_bridge"].parameters["mode"] == "tele"
    assert robot["fake_baxter"].fqn == "/fake_baxter"
    skill = SETUPS["skill"].resolve({"model": str(model), "goal": "cut_firm"}, config)[0]
    assert skill.parameters["stiffness_goal"] == [0.8] and skill.parameters["model_path"] == str(model)
    assert skill.param_files == (config / "dmp_planner.yaml", config / "goals" / "cut_firm.yaml")
    trial = {n.name: n for n in SETUPS["trial"].resolve({"model": str(model), "lockstep": "true"}, config)}
    assert trial["fake_baxter"].parameters["lockstep_peers"] == ["impedance_bridge"]
    assert len(trial["fake_baxter"].parameters["initial_positions"]) == 7
    assert all(trial[n].parameters["use_sim_time"] for n in ("fake_baxter", "impedance_bridge", "dmp_planner"))
    realtime = {n.name: n for n in SETUPS["trial"].resolve({"model": str(model)}, config)}
    assert realtime["fake_baxter"].parameters["lockstep"] is False
    assert "use_sim_time" not in realtime["dmp_planner"].parameters
    for bad, match in (({"object": "no_such"}, "unknown object"), ({"bridge_mode": "x"}, "must be one of"),
                       ({"goal": "x"}, "has no argument goal")):
        with pytest.raises(ValueError, match=match):
            SETUPS["robot"].resolve(bad, config)
    with pytest.raises(ValueError, match="model is required"):
        SETUPS["skill"].resolve({}, config)


# --------------------------------------------------------------------------- (b) the files' code
class _Entity:
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.args, self.kwargs = args, kwargs


def _launch_stand_in(read: list[str]) -> dict[str, types.ModuleType]:
    """Recording stand-ins of the launch classes the files use, with their Jazzy signatures."""
    class LaunchDescription(_Entity):
        def __init__(self, initial_entities: Any = None, *, deprecated_reason: Any = None) -> None:
            super().__init__(list(initial_entities or []), deprecated_reason=deprecated_reason)

    class DeclareLaunchArgument(_Entity):
        def __init__(self, name: str, *, default_value: Any = None, description: Any = None,
                     choices: Any = None, **kwargs: Any) -> None:
            assert choices is None or len(choices) > 0, "launch raises on empty choices"
            assert choices is None or default_value is None or default_value in choices
            super().__init__(name, default_value=default_value, description=description, choices=choices, **kwargs)
            self.name, self.default_value = name, default_value

    class OpaqueFunction(_Entity):
        def __init__(self, *, function: Any, args: Any = None, kwargs: Any = None, **left: Any) -> None:
            super().__init__(function=function, args=args, kwargs=kwargs, **left)
            self.function = function

    class LaunchConfiguration:
        def __init__(self, variable_name: str, *, default: Any = None) -> None:
            self.name, self.default = variable_name, default

        def perform(self, context: Any) -> str:
            read.append(self.name)
            return context.launch_configurations[self.name]

    class Node(_Entity):
        def __init__(self, *, executable: str, package: Any = None, name: Any = None, namespace: Any = None,
                     exec_name: Any = None, parameters: Any = None, remappings: Any = None,
                     ros_arguments: Any = None, arguments: Any = None, **kwargs: Any) -> None:
            super().__init__(executable=executable, package=package, name=name, namespace=namespace,
                             exec_name=exec_name, parameters=parameters, remappings=remappings,
                             ros_arguments=ros_arguments, arguments=arguments, **kwargs)

    mods = {m: types.ModuleType(m) for m in ("launch", "launch.actions", "launch.substitutions", "launch_ros",
                                             "launch_ros.actions")}
    mods["launch"].LaunchDescription = LaunchDescription  # type: ignore[attr-defined]
    mods["launch.actions"].DeclareLaunchArgument = DeclareLaunchArgument  # type: ignore[attr-defined]
    mods["launch.actions"].OpaqueFunction = OpaqueFunction  # type: ignore[attr-defined]
    mods["launch.substitutions"].LaunchConfiguration = LaunchConfiguration  # type: ignore[attr-defined]
    mods["launch_ros.actions"].Node = Node  # type: ignore[attr-defined]
    return mods


@pytest.fixture
def ament_prefix(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An ament prefix holding this package's share directory (config/ of the source tree), so
    the files' get_package_share_directory is the real one."""
    prefix = tmp_path / "install"
    marker = prefix / "share" / "ament_index" / "resource_index" / "packages" / "dmp_impedance"
    marker.parent.mkdir(parents=True)
    marker.write_text("")
    (prefix / "share" / "dmp_impedance").mkdir()
    (prefix / "share" / "dmp_impedance" / "config").symlink_to(ROOT / "config")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(prefix))
    return prefix


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_declares_what_it_reads_and_builds_the_tables_nodes(
        path: Path, model: Path, ament_prefix: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    read: list[str] = []
    for name, mod in _launch_stand_in(read).items():
        monkeypatch.setitem(sys.modules, name, mod)
    spec = importlib.util.spec_from_file_location(f"launch_file_{path.stem.replace('.', '_')}", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    ld = module.generate_launch_description()
    entities = ld.args[0]
    declared = {e.name: e.default_value for e in entities if type(e).__name__ == "DeclareLaunchArgument"}
    opaque = [e for e in entities if type(e).__name__ == "OpaqueFunction"]
    s = setup_of(path)
    assert declared == {a.name: a.default for a in s.arguments}
    # ros2 launch: the defaults, overridden by the command line (required ones given)
    configs = {k: v for k, v in declared.items() if v is not None}
    configs.update(required_values(s, model), namespace="robot1")
    context = types.SimpleNamespace(launch_configurations=configs)
    nodes = [n for f in opaque for n in f.function(context)]
    assert set(read) <= set(declared), f"reads undeclared launch configurations {set(read) - set(declared)}"
    expected = s.resolve({k: v for k, v in configs.items() if k in declared}, ROOT / "config")
    assert [n.kwargs["executable"] for n in nodes] == [n.executable for n in expected]
    for got, want in zip(nodes, expected):
        assert got.kwargs["package"] == "dmp_impedance" and got.kwargs["name"] == want.name
        assert got.kwargs["namespace"] == "robot1"
        assert got.kwargs["parameters"] == [want.parameters]
        assert got.kwargs["ros_arguments"] == ["--enclave", f"/dmp_impedance/{want.name}"]   # its SROS2 enclave


# --------------------------------------------------------------------------- (c) installed
def test_setup_py_installs_the_launch_files(monkeypatch: pytest.MonkeyPatch) -> None:
    import setuptools

    captured: dict[str, Any] = {}
    monkeypatch.setattr(setuptools, "setup", lambda **kw: captured.update(kw))
    monkeypatch.chdir(ROOT)
    import runpy

    runpy.run_path(str(ROOT / "setup.py"))
    data = dict(captured["data_files"])
    assert sorted(data["share/dmp_impedance/launch"]) == [f"launch/{p.name}" for p in LAUNCH_FILES]


# --------------------------------------------------------------------------- (d) as processes
def _up(setup: str, args: list[str], env: dict[str, str], tmp: Path) -> tuple[subprocess.Popen, Path]:
    log = tmp / f"up_{setup}.log"
    proc = start_process([str(VENV_BIN / "dmp-impedance"), "up", setup, *args, "--log-dir", str(tmp / setup),
                          "--timeout", "40"], env, log)
    return proc, log


def _graph_fqns(node: Any) -> set[str]:
    return {f"{ns.rstrip('/')}/{name}" for name, ns in node.get_node_names_and_namespaces()}


def _get_parameter(node: Any, executor: Any, fqn: str, name: str) -> Any:
    from rcl_interfaces.msg import ParameterType
    from rcl_interfaces.srv import GetParameters

    client = node.create_client(GetParameters, f"{fqn}/get_parameters")
    try:
        assert client.wait_for_service(timeout_sec=10.0), f"{fqn}/get_parameters"
        future = client.call_async(GetParameters.Request(names=[name]))
        executor.spin_until_future_complete(future, timeout_sec=10.0)
        v = future.result().values[0]
        return {ParameterType.PARAMETER_STRING: lambda: v.string_value,
                ParameterType.PARAMETER_DOUBLE_ARRAY: lambda: list(v.double_array_value),
                ParameterType.PARAMETER_BOOL: lambda: v.bool_value}[v.type]()
    finally:
        node.destroy_client(client)


#: setup -> (its arguments, parameters to read back from a node: fqn, parameter, value)
RUNS = {
    "robot": (["--namespace", "robot1", "--object", "demo_object"],
              [("/robot1/fake_baxter", "task_object", "demo_object")]),
    "semg": (["seed:=3"], []),
    "skill": (["--namespace", "/lab/left", "--goal", "cut_firm"],
              [("/lab/left/dmp_planner", "stiffness_goal", [0.8])]),
    "trial": (["--lockstep", "true"], [("/dmp_planner", "use_sim_time", True)]),
}


@pytest.mark.parametrize("setup", list(RUNS))
def test_up_runs_the_setup_until_sigint(setup: str, model: Path, ros_env: dict, tmp_path: Path) -> None:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    args, checks = RUNS[setup]
    if any(a.name == "model" for a in SETUPS[setup].arguments):
        args = [*args, "--model", str(model)]
    if setup == "trial":
        args = [*args, "--bag", str(tmp_path / "bag")]
    proc, log = _up(setup, args, ros_env, tmp_path)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("launch_probe", context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        ns_arg = args[args.index("--namespace") + 1].strip("/") if "--namespace" in args else ""
        expected = {f"/{ns_arg}/{s.name}" if ns_arg else f"/{s.name}" for s in SETUPS[setup].nodes}
        deadline = time.monotonic() + 45.0
        while time.monotonic() < deadline and proc.poll() is None and not (
                expected <= _graph_fqns(node) and "[up]" in log.read_text()):
            executor.spin_once(timeout_sec=0.2)
        assert proc.poll() is None, log.read_text()
        assert expected <= _graph_fqns(node), f"missing {expected - _graph_fqns(node)}: {log.read_text()}"
        assert f"[up] {setup}:" in log.read_text()
        for fqn, name, value in checks:
            assert _get_parameter(node, executor, fqn, name) == value, (fqn, name)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)
        code = stop_process(proc, signal.SIGINT, timeout=30.0)
    out = log.read_text()
    assert code == 0, out
    assert f"stopped, {len(SETUPS[setup].nodes)} node(s) exited cleanly" in out, out


@pytest.mark.parametrize("args, message", [
    (["skill"], "argument model is required"),
    (["robot", "--goal", "cut_hard"], "setup robot has no argument --goal"),
    (["robot", "object:=no_such_object"], "unknown object 'no_such_object'"),
    (["skill", "--model", "missing.yaml"], "file not found: missing.yaml"),
    (["robot", "bridge_mode=tele"], "is not NAME:=VALUE"),
])
def test_up_errors_are_one_line_with_exit_code_2(args: list[str], message: str, tmp_path: Path) -> None:
    res = subprocess.run([str(VENV_BIN / "dmp-impedance"), "up", *args], capture_output=True, text=True,
                         timeout=60, cwd=tmp_path)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0] and lines[0].startswith("dmp-impedance up: error:"), res.stderr
