"""``dmp-impedance ros ...`` against real nodes of the package (fake_baxter and dmp_planner as
processes on an isolated domain, shared by the module), run as subprocesses so the exit codes are
real; plus the rclpy-free core (:mod:`dmp_impedance.ros_tools`) without DDS."""
from __future__ import annotations

import math
import signal
import subprocess
from pathlib import Path

import pytest
import yaml

from dmp_impedance import ros_tools
from dmp_impedance.testing.processes import executable, start_process, stop_processes
from dmp_impedance.testing.ros_env import isolated_env

#: a guard against a hung CLI only (it then fails with every thread's Python stack): a command that
#: works ends on its own, however slowly a loaded machine starts its Python and its participant
CLI_HANG_S = 240.0
#: the ``--timeout`` of the commands that should succeed: node discovery and every answer within
#: it. The CLI's default (5 s) is for a person at a terminal; a CLI started on a 2-core machine
#: busy with other tests' nodes has taken more than 25 s before its first DDS packet (its imports)
CLI_WAIT = ["--timeout", "60"]


def _cli(args: list[str]) -> list[str]:
    """The command line of ``dmp-impedance ros ARGS``, with :data:`CLI_WAIT` unless ARGS set ``--timeout``."""
    return [executable("dmp-impedance"), "ros", *args, *([] if "--timeout" in args else CLI_WAIT)]


def _finish(args: list[str], p: subprocess.Popen) -> subprocess.CompletedProcess:
    """Wait for ``p``; after :data:`CLI_HANG_S` abort it (SIGABRT: its environment enables
    faulthandler, so stderr gets the stack of every thread) and fail with that stack."""
    try:
        stdout, stderr = p.communicate(timeout=CLI_HANG_S)
    except subprocess.TimeoutExpired:
        p.send_signal(signal.SIGABRT)
        stdout, stderr = p.communicate(timeout=30)
        pytest.fail(f"dmp-impedance ros {' '.join(args)} hung for {CLI_HANG_S:g} s; its stacks:\n{stderr[-8000:]}")
    return subprocess.CompletedProcess(args, p.returncode, stdout, stderr)


def _start(env: dict[str, str], args: list[str]) -> subprocess.Popen:
    return subprocess.Popen(_cli(args), env={**env, "PYTHONFAULTHANDLER": "1"}, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def ros(env: dict[str, str], *args: str) -> subprocess.CompletedProcess:
    """``dmp-impedance ros ARGS`` from this venv on the stack's domain."""
    return _finish(list(args), _start(env, list(args)))


def ros_many(env: dict[str, str], *commands: list[str]) -> list[subprocess.CompletedProcess]:
    """Several ``dmp-impedance ros`` commands at once (their start-up is most of their time)."""
    procs = [_start(env, c) for c in commands]
    return [_finish(c, p) for c, p in zip(commands, procs)]


def one_error_line(res: subprocess.CompletedProcess) -> str:
    """The single stderr line of a failed command (no traceback)."""
    lines = res.stderr.strip().splitlines()
    assert "Traceback" not in res.stderr and len(lines) == 1, res.stderr
    return lines[0]


class Stack:
    def __init__(self, env: dict[str, str], procs: dict[str, subprocess.Popen], logs: dict[str, Path]) -> None:
        self.env, self.procs, self.logs = env, procs, logs

    def check_alive(self) -> None:
        for name, p in self.procs.items():
            assert p.poll() is None, f"{name} exited ({p.returncode}):\n{self.logs[name].read_text()[-2000:]}"


@pytest.fixture(scope="module")
def stack(tmp_path_factory) -> Stack:
    """fake_baxter (100 Hz joint states) and dmp_planner (a small model) on their own domain,
    up and answering their parameter services."""
    from dmp_impedance.testing.faults import make_model
    from dmp_impedance.testing.probe import ProbeNode

    tmp = tmp_path_factory.mktemp("ros_cli")
    model = make_model(tmp / "model.yaml")
    q0 = yaml.safe_load(model.read_text())["demo_start"]["q"]
    env = isolated_env()
    logs = {"fake_baxter": tmp / "fake_baxter.log", "dmp_planner": tmp / "dmp_planner.log"}
    procs = {
        "fake_baxter": start_process([executable("fake_baxter"), "--ros-args", "-p", f"initial_positions:={q0}",
                                      "-p", "publish_clock:=false"], env, logs["fake_baxter"]),
        "dmp_planner": start_process([executable("dmp_planner"), "--ros-args", "-p", f"model_path:={model}"],
                                     env, logs["dmp_planner"]),
    }
    s = Stack(env, procs, logs)
    try:
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", env["ROS_AUTOMATIC_DISCOVERY_RANGE"])
            with ProbeNode("ros_cli_probe", int(env["ROS_DOMAIN_ID"])) as probe:
                def ready() -> bool:
                    services = {n for n, _ in probe.node.get_service_names_and_types()}
                    return {"/fake_baxter/reset", "/dmp_planner/get_parameters",
                            "/fake_baxter/get_parameters"} <= services
                assert probe.spin_until(ready, 30.0), "nodes did not come up"
        s.check_alive()
        yield s
    finally:
        stop_processes(procs)


#: the commands whose time is mostly a fixed wait (a --spin-time, a --timeout that must run out, a
#: --duration): started together as soon as the stack is up, while the other tests run, and
#: judged by their tests; none depends on, or changes, what another test sets
EARLY = {
    "node list": ["node", "list", "--spin-time", "6"],
    "topic list": ["topic", "list", "-t", "--spin-time", "6"],
    "unknown service": ["call", "/no_such/service", "--timeout", "1"],
    "unknown node": ["param", "get", "/no_such_node", "x", "--timeout", "1"],
    "unknown topic": ["topic", "echo", "/robot/joint_statez", "--timeout", "6"],
    "topic hz": ["topic", "hz", "/robot/joint_states", "--duration", "1.5"],
}


class Early:
    """The :data:`EARLY` commands, running; :meth:`result` waits for one."""

    def __init__(self, env: dict[str, str]) -> None:
        self.procs = {key: _start(env, args) for key, args in EARLY.items()}

    def result(self, key: str) -> subprocess.CompletedProcess:
        return _finish(EARLY[key], self.procs[key])

    def stop(self) -> None:
        """Kill what no test waited for (a deselected test's command)."""
        for p in self.procs.values():
            if p.poll() is None:
                p.kill()
                p.communicate()


@pytest.fixture(scope="module")
def early(stack: Stack) -> Early:
    e = Early(stack.env)
    try:
        yield e
    finally:
        e.stop()


@pytest.fixture
def env(stack: Stack, early: Early) -> dict[str, str]:
    stack.check_alive()
    yield stack.env
    stack.check_alive()


# --------------------------------------------------------------------------- parameters
def test_param_get_and_list(env) -> None:
    rate, goal, names, unknown = ros_many(env, ["param", "get", "/fake_baxter", "joint_state_rate_hz"],
                                          ["param", "get", "dmp_planner", "stiffness_goal"],
                                          ["param", "list", "dmp_planner"],
                                          ["param", "get", "dmp_planner", "taux"])
    assert (rate.returncode, rate.stdout.strip()) == (0, "100.0"), rate.stderr
    assert (goal.returncode, goal.stdout.strip()) == (0, "[]"), goal.stderr    # unset array
    assert names.returncode == 0 and {"tau", "stiffness_goal", "model_path"} <= set(names.stdout.split())
    assert unknown.returncode == 1
    assert "no parameter 'taux' (did you mean tau?)" in one_error_line(unknown)


def test_param_set_valid_values_then_get_shows_them(env) -> None:
    tau, goal = ros_many(env, ["param", "set", "dmp_planner", "tau", "7"],            # int -> declared double
                         ["param", "set", "dmp_planner", "stiffness_goal", "[0.85]"])
    assert tau.returncode == 0 and "successful" in tau.stdout, tau.stderr
    assert goal.returncode == 0, goal.stderr
    tau, goal = ros_many(env, ["param", "get", "dmp_planner", "tau"], ["param", "get", "dmp_planner", "stiffness_goal"])
    assert tau.stdout.strip() == "7.0" and goal.stdout.strip() == "[0.85]", (tau.stdout, goal.stdout)


def test_param_set_refused_exits_1_with_the_nodes_reason(env) -> None:
    rng, bound, ro, missing = ros_many(env, ["param", "set", "dmp_planner", "tau", "-1"],
                                       ["param", "set", "dmp_planner", "stiffness_goal", "[1.5]"],
                                       ["param", "set", "dmp_planner", "model_path", "other.yaml"],
                                       ["param", "set", "dmp_planner", "no_such", "1"])
    assert rng.returncode == 1 and "out of range" in one_error_line(rng)
    assert bound.returncode == 1 and "stiffness bounds" in one_error_line(bound)
    assert ro.returncode == 1 and "read-only" in one_error_line(ro)
    assert missing.returncode == 1 and "no parameter 'no_such'" in one_error_line(missing)
    tau = ros(env, "param", "get", "dmp_planner", "stiffness_goal")
    assert tau.stdout.strip() in ("[]", "[0.85]"), "a refused value was applied"


def test_param_dump_is_a_params_file_rcl_reads_back(env, tmp_path) -> None:
    import rclpy

    from dmp_impedance.nodes.dmp_planner import DmpPlanner

    res = ros(env, "param", "dump", "/dmp_planner")
    assert res.returncode == 0, res.stderr
    doc = yaml.safe_load(res.stdout)
    assert list(doc) == ["dmp_planner"] and list(doc["dmp_planner"]) == ["ros__parameters"]
    params = doc["dmp_planner"]["ros__parameters"]
    specs = {p.name: p for p in DmpPlanner.PARAMS}
    for name, spec in specs.items():
        assert name in params, name
        if params[name] != []:
            assert spec.validate(params[name]) is None, (name, params[name])
    assert params["setpoint_rate"] == 200.0 and isinstance(params["n_basis"], int)
    # fed back with --params-file: rcl parses it into the overrides a node of that name starts with
    path = tmp_path / "dump.yaml"
    path.write_text(res.stdout)
    ctx = rclpy.Context()
    rclpy.init(args=["--ros-args", "--params-file", str(path)], context=ctx, domain_id=int(env["ROS_DOMAIN_ID"]))
    try:
        node = rclpy.create_node("dmp_planner", context=ctx, start_parameter_services=False)
        back = {n: p.value for n, p in node._parameter_overrides.items()}
        node.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    for name, value in params.items():
        if value != []:       # an empty list is an unset override (the node declares its type)
            got = back[name]
            assert (list(got) if isinstance(got, (list, tuple)) else got) == value, name


# --------------------------------------------------------------------------- services
def test_call_trigger_services(env) -> None:
    reset, stop = ros_many(env, ["call", "/fake_baxter/reset"],                  # type from the graph
                           ["call", "/dmp_planner/stop", "std_srvs/srv/Trigger", "{}"])
    assert reset.returncode == 0, reset.stderr
    assert yaml.safe_load(reset.stdout)["success"] is True, reset.stdout
    assert stop.returncode == 0, stop.stderr
    answer = yaml.safe_load(stop.stdout)
    assert answer["success"] is True and answer["message"].startswith("stopped"), stop.stdout


# --------------------------------------------------------------------------- topics
def test_topic_echo_prints_count_messages_as_yaml(env) -> None:
    js, latched = ros_many(env, ["topic", "echo", "/robot/joint_states", "--count", "2"],
                           ["topic", "echo", "/robot/state/enabled", "--count", "1"])
    assert js.returncode == 0, js.stderr
    docs = [d for d in js.stdout.split("---\n") if d.strip()]
    assert len(docs) == 2 and js.stdout.endswith("---\n")
    for d in map(yaml.safe_load, docs):
        assert set(d) == {"header", "name", "position", "velocity", "effort"}
        assert len(d["name"]) == len(d["position"]) == 17 and "left_s0" in d["name"]
        assert set(d["header"]["stamp"]) == {"sec", "nanosec"}
    # published once at start-up (transient local): only a latched subscription gets it
    assert latched.returncode == 0, latched.stderr
    assert yaml.safe_load(latched.stdout.split("---")[0]) == {"data": True}


# --------------------------------------------------------------------------- usage errors
def test_usage_errors_exit_2_with_one_line(env) -> None:
    cases = [
        ["call", "/fake_baxter/reset", "std_srvs/srv/Trigger", "{a: [1"],        # unparseable YAML
        ["call", "/fake_baxter/reset", "std_srvs/srv/Nope"],                     # unknown type
        ["call", "/fake_baxter/reset", "{x: 1}"],                                # no such field (type from graph)
        ["param", "set", "dmp_planner", "tau", "{a: 1}"],                        # no parameter holds a mapping
        ["topic", "echo", "/robot/joint_states", "--count", "0"],
        ["topic", "echo", "bad name!"],
    ]
    results = ros_many(env, *cases)
    for case, res in zip(cases, results):
        assert res.returncode == 2, (case, res.returncode, res.stdout, res.stderr)
        one_error_line(res)
    argparse_error = ros(env, "param", "set", "dmp_planner")
    assert argparse_error.returncode == 2 and "Traceback" not in argparse_error.stderr


# --------------------------------------------------------------------------- the EARLY commands
# (last of the DDS tests: their commands have run beside all the tests above)
def test_node_and_topic_list_show_the_running_nodes(env, early) -> None:
    # a participant whose first discovery answer is lost appears with its next announcement (3 s
    # period): the default --spin-time (3 s) covers one, this busy test machine needs more (EARLY)
    nodes, topics = early.result("node list"), early.result("topic list")
    assert nodes.returncode == 0, nodes.stderr
    names = nodes.stdout.split()
    assert "/fake_baxter" in names and "/dmp_planner" in names, nodes.stdout
    assert not any(n.startswith("/_") for n in names), "hidden nodes (the CLI's own) are listed"
    assert topics.returncode == 0, topics.stderr
    assert "/robot/joint_states [sensor_msgs/msg/JointState]" in topics.stdout.splitlines()
    assert "/dmp/status [diagnostic_msgs/msg/DiagnosticStatus]" in topics.stdout.splitlines()


def test_unknown_service_node_and_topic_exit_1_within_the_timeout(env, early) -> None:
    # the topic case waits 6 s (EARLY): its hint needs the graph discovered (a participant can show
    # up 1-4 s late on a loaded machine; the list verbs' --spin-time default is 3 s for the same reason)
    svc, node, topic = (early.result(k) for k in ("unknown service", "unknown node", "unknown topic"))
    assert svc.returncode == 1 and "service /no_such/service not found within 1 s" in one_error_line(svc)
    assert node.returncode == 1 and "node /no_such_node not found" in one_error_line(node)
    assert topic.returncode == 1 and "did you mean /robot/joint_states?" in one_error_line(topic)


def test_topic_hz_reports_the_publish_rate(env, early) -> None:
    res = early.result("topic hz")
    assert res.returncode == 0, res.stderr
    last = [ln for ln in res.stdout.splitlines() if ln.startswith("average rate:")][-1]
    rate = float(last.split(":")[1])
    assert 50.0 < rate < 150.0, res.stdout      # joint_state_rate_hz 100, wide bound
    assert "min:" in res.stdout and "std dev:" in res.stdout


# --------------------------------------------------------------------------- the core, without DDS
def test_parameter_type_constants_match_rcl_interfaces() -> None:
    from rcl_interfaces.msg import ParameterType, ParameterValue

    for name in ("NOT_SET", "BOOL", "INTEGER", "DOUBLE", "STRING", "BYTE_ARRAY", "BOOL_ARRAY", "INTEGER_ARRAY",
                 "DOUBLE_ARRAY", "STRING_ARRAY"):
        assert getattr(ros_tools, name) == getattr(ParameterType, f"PARAMETER_{name}")
    fields = ParameterValue.get_fields_and_field_types()
    assert all(f in fields for f in ros_tools.VALUE_FIELDS.values())


@pytest.mark.parametrize(("text", "declared", "expected"), [
    ("0.8", ros_tools.NOT_SET, (ros_tools.DOUBLE, 0.8)),
    ("3", ros_tools.DOUBLE, (ros_tools.DOUBLE, 3.0)),
    ("3", ros_tools.INTEGER, (ros_tools.INTEGER, 3)),
    ("true", ros_tools.BOOL, (ros_tools.BOOL, True)),
    ("[1, 2]", ros_tools.INTEGER_ARRAY, (ros_tools.INTEGER_ARRAY, [1, 2])),
    ("[1, 2]", ros_tools.DOUBLE_ARRAY, (ros_tools.DOUBLE_ARRAY, [1.0, 2.0])),
    ("[1, 2.5]", ros_tools.NOT_SET, (ros_tools.DOUBLE_ARRAY, [1.0, 2.5])),
    ("[]", ros_tools.DOUBLE_ARRAY, (ros_tools.DOUBLE_ARRAY, [])),
    ("[a, b]", ros_tools.NOT_SET, (ros_tools.STRING_ARRAY, ["a", "b"])),
    ("hard_object", ros_tools.STRING, (ros_tools.STRING, "hard_object")),
    ("123", ros_tools.STRING, (ros_tools.STRING, "123")),
    ("", ros_tools.STRING, (ros_tools.STRING, "")),
])
def test_yaml_values_become_parameter_values(text, declared, expected) -> None:
    assert ros_tools.to_parameter_value(ros_tools.parse_yaml_value(text), declared) == expected
    ptype, value = expected
    if ptype not in (ros_tools.STRING,):
        assert ros_tools.to_parameter_value(ros_tools.parse_yaml_value(ros_tools.to_flow_yaml(value)),
                                            declared) == expected


@pytest.mark.parametrize("text", ["{a: 1}", "null", "[1, a]", "[[1]]", "[1"])
def test_values_no_parameter_holds_are_usage_errors(text) -> None:
    with pytest.raises(ros_tools.UsageError):
        ros_tools.to_parameter_value(ros_tools.parse_yaml_value(text))


def test_messages_to_plain_data_and_back() -> None:
    from diagnostic_msgs.msg import DiagnosticStatus
    from geometry_msgs.msg import PoseWithCovariance
    from sensor_msgs.msg import Image, JointState

    js = ros_tools.fill_message(JointState(), {"header": {"frame_id": "base", "stamp": {"sec": 3}},
                                               "name": ["a", "b"], "position": [1, 2.5]})
    assert ros_tools.message_to_dict(js) == {
        "header": {"stamp": {"sec": 3, "nanosec": 0}, "frame_id": "base"}, "name": ["a", "b"],
        "position": [1.0, 2.5], "velocity": [], "effort": []}
    st = ros_tools.fill_message(DiagnosticStatus(), {"level": 2, "values": [{"key": "k", "value": "v"}]})
    assert ros_tools.message_to_dict(st)["level"] == 2 and st.values[0].key == "k"
    cov = ros_tools.message_to_dict(PoseWithCovariance())["covariance"]
    assert cov == [0.0] * 36 and all(type(v) is float for v in cov)
    img = Image(data=bytes(range(200)))
    data = ros_tools.message_to_dict(img, truncate=128)["data"]
    assert len(data) == 129 and data[-1] == "..." and data[:3] == [0, 1, 2]
    yaml.safe_load(ros_tools.to_yaml(ros_tools.message_to_dict(img)))   # plain YAML, no python tags
    for bad in ({"nmae": ["a"]}, {"position": "x"}, {"position": ["x"]}, {"header": 3}):
        with pytest.raises(ros_tools.UsageError):
            ros_tools.fill_message(JointState(), bad)


def test_type_names_resolve_to_classes() -> None:
    from std_srvs.srv import Trigger

    assert ros_tools.resolve_type("std_srvs/srv/Trigger", "srv") is Trigger
    assert ros_tools.resolve_type("std_srvs/Trigger", "srv") is Trigger
    for bad in ("std_srvs/msg/Trigger", "std_srvs/srv/Triger", "nope/srv/X", "Trigger"):
        with pytest.raises(ros_tools.UsageError):
            ros_tools.resolve_type(bad, "srv")
    with pytest.raises(ros_tools.UsageError, match="did you mean Trigger"):
        ros_tools.resolve_type("std_srvs/srv/Triger", "srv")


def test_rate_statistics() -> None:
    stats = ros_tools.RateStats(window=4)
    assert stats.summary() is None
    for t in (0.0, 0.1, 0.2, 0.35, 0.45, 0.55):
        stats.add(t)
    s = stats.summary()
    assert s is not None and s["window"] == 4           # the last 5 times, 4 periods
    assert math.isclose(s["rate"], 4 / 0.45) and math.isclose(s["max"], 0.15) and math.isclose(s["min"], 0.1)
    assert "average rate: 8.889" in stats.line()


def test_dump_document_form() -> None:
    text = ros_tools.dump_document("/dmp_planner", {"tau": 1.0, "goal": [0.85], "a.b": "x"})
    assert yaml.safe_load(text) == {"dmp_planner": {"ros__parameters": {"a": {"b": "x"}, "goal": [0.85], "tau": 1.0}}}
    assert list(yaml.safe_load(ros_tools.dump_document("/ns/n", {}))) == ["/ns/n"]
