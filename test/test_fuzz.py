"""Fuzzing of every subscribed topic and every parameter of the running nodes (issue [7/7], item 4).

A short run of ``benchmarks/fuzz_campaign.py`` over real DDS: fake_baxter, stiffness_estimator,
emg_publisher, impedance_bridge, dmp_planner (with a model) and bag_recorder as processes on the
test's own domain; an in-process fuzzer publishes random, extreme and malformed messages on every
topic those nodes subscribe and sets random / extreme / malformed values for every parameter
through the parameter services, while a monitor judges every torque command of the bridge.
Then bad start-up parameters (paths, YAML with a python tag, types) must give one error line and
exit code 2. Asserted: no node dies, no NaN / out-of-limit torque, rejections are logged with a
reason, the system recovers, SIGINT exits cleanly and the bag is readable. Counts, no timings.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest

from dmp_impedance.testing.fuzz.harness import Harness
from dmp_impedance.testing.fuzz.messages import TOPICS
from dmp_impedance.testing.fuzz.values import NODES, REJECTING_NODES
from dmp_impedance.testing.processes import executable, start_process
from dmp_impedance.testing.ros_env import isolated_env

# ~55 s on an idle 2-core machine; the module fixture runs inside the first test's time budget
pytestmark = pytest.mark.timeout(600)

#: a subset of the campaign's start-up cases: every node, every kind of bad path
STARTUP_SUBSET = (
    ("dmp_planner", "model_path:=/nonexistent/model.yaml"), ("dmp_planner", "model_path:={evil_yaml}"),
    ("dmp_planner", "model_path:={dir}"), ("impedance_bridge", "mapping_file:={bad_yaml}"),
    ("impedance_bridge", "mapping_file:={noperm}"), ("stiffness_estimator", "calibration_file:={binary}"),
    ("emg_publisher", "file_path:=/nonexistent.csv"), ("bag_recorder", "output:=/proc/fuzz_bag"),
    ("fake_baxter", "task_object:={evil_yaml}"), ("fake_baxter", "task_object:={noperm}"),
)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory) -> Harness:
    env = isolated_env()
    work = tmp_path_factory.mktemp("fuzz")
    h = Harness(env, work, start_process, executable, seed=12345)
    h.start_nodes()
    try:
        h.open()
        h.wait_ready()
        h.regressions()
        # every parameter once (all bad values + 1 random valid) during >= 30 s of topic fuzz
        h.run(duration=30.0, rate_hz=300.0, n_random=1, dwell=0.3, param_rounds=1)
    finally:
        try:
            h.close()
        finally:
            h.stop_nodes()
    cases = []
    for node, arg in STARTUP_SUBSET:
        if node == "emg_publisher":
            cases.append((node, ["--ros-args", "-p", "source:=file", "-p", arg.format(**h.files)]))
        else:
            cases.append((node, ["--ros-args", "-p", arg.format(**h.files)]))
    h.run_startup_cases(cases, parallel=4)
    h.final_checks()
    print(h.progress_line(), h.stats.summary()["monitored"], file=sys.stderr)
    return h


def test_every_topic_and_parameter_was_fuzzed(campaign) -> None:
    s = campaign.stats
    for spec in TOPICS:
        assert s.topic_cases[spec.topic] > 0, spec.topic
    assert sum(s.topic_cases.values()) > 2000
    nodes = {k.split("/")[0] for k in s.param_tried}
    assert nodes == set(NODES)
    # every declared parameter of every node (+ use_sim_time) got cases, most of them rejected
    assert len(s.param_tried) >= 120
    assert all(n >= 5 for n in s.param_tried.values())
    assert sum(s.param_rejected.values()) > sum(s.param_accepted.values())


def test_no_node_died_and_every_torque_command_was_finite_and_in_limits(campaign) -> None:
    s = campaign.stats
    assert s.recovery["dead_nodes"] == []
    assert s.monitored["bridge_commands"] > 1000
    assert s.monitored["bridge_bad_commands"] == 0
    assert s.monitored["bridge_max_effort_permille"] <= 1000
    assert not [v for v in s.violations if "torque" in v or "stiffness" in v or "non-finite" in v], s.violations


def test_fixed_crashes_stay_fixed(campaign) -> None:
    reg = campaign.stats.recovery["regressions"]
    assert len(reg) == 5 and all(reg.values()), (reg, campaign.stats.recovery["estimator_states_after_bad_info"])


def test_bad_input_is_rejected_with_a_reason_and_logged(campaign) -> None:
    s = campaign.stats
    assert s.param_no_reason == []
    assert s.service_failures == []
    for node in REJECTING_NODES:
        assert s.rejection_lines[node] > 0, node


def test_bad_startup_parameters_give_one_error_line(campaign) -> None:
    cases = campaign.stats.startup_cases
    assert len(cases) == len(STARTUP_SUBSET)
    assert all(c["ok"] for c in cases), [c for c in cases if not c["ok"]]
    assert not Path(campaign.files["marker"]).exists()   # the !!python/object tag never ran


def test_recovery_clean_shutdown_and_readable_bag(campaign) -> None:
    s = campaign.stats
    assert s.recovery["planner_restarted"]
    assert s.recovery["bridge_commands_after_recovery"] > 100
    assert s.exit_codes == {n: 0 for n in NODES}
    assert s.recovery["bag_messages"] > 1000
    assert s.violations == []


# --------------------------------------------------------------------------- safety review (no ROS)
def test_package_never_evaluates_file_or_parameter_content_as_code() -> None:
    """Static check: YAML only through ``yaml.safe_load``, no eval/exec/pickle/shell in the package."""
    import re

    root = Path(__file__).resolve().parent.parent / "dmp_impedance"
    banned = re.compile(r"\byaml\.(load|unsafe_load|full_load|load_all)\(|\beval\(|\bexec\(|\bpickle\b|\bmarshal\b"
                        r"|shell=True|os\.system\(|allow_pickle=True|\b__import__\(")
    hits = [f"{p.relative_to(root)}:{i}: {line.strip()}" for p in sorted(root.rglob("*.py"))
            for i, line in enumerate(p.read_text().splitlines(), 1) if banned.search(line)]
    assert hits == []


def test_type_names_from_bags_never_import_arbitrary_modules() -> None:
    from dmp_impedance.bags.errors import BagError
    from dmp_impedance.wire.message_types import message_class

    for name in ("this/msg/X", "antigravity/msg/X", "os/path/X", "json/msg/X"):
        already = name.split("/")[0] in sys.modules
        with pytest.raises(BagError):
            message_class(name)
        assert already or name.split("/")[0] not in sys.modules, f"{name} was imported"
    assert message_class("sensor_msgs/msg/JointState").__name__ == "JointState"
