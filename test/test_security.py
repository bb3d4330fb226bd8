"""SROS2 and the threat model (issue [6/7], deliverables 1 and 4; docs/SECURITY.md).

* Enclaves: every node runs in ``/dmp_impedance/<node>`` (run_node adds it; the setups table, so
  the launch files and ``dmp-impedance up``, pass it); every node's ``main`` goes through
  ``run_node``.
* Security requested where it cannot run: with an SROS2-layout keystore made by ``openssl``
  (dmp_impedance.testing.keystore) holding every enclave, ``ROS_SECURITY_ENABLE=true`` and
  ``ROS_SECURITY_STRATEGY=Enforce``, node executables (one per way ``run_node`` runs a node;
  every node's ``main`` calls it), ``dmp-impedance demo`` and
  ``dmp-impedance up`` exit with code 2 and one line saying this Fast DDS has no DDS-Security and
  what to do, no traceback; a keystore without the enclave, or none, is one line too.
* The threat model lists every node, every subscribed topic and service (found in the nodes'
  code), every parameter that can change at run time, every safety parameter and every enclave.
"""
from __future__ import annotations

import ast
import importlib
import re
import subprocess
from pathlib import Path

import pytest

from conftest import ROOT, VENV_BIN
from test_docs import node_class

from dmp_impedance.security import COMMAND_ENCLAVES, enclave, has_enclave, security_problem, with_enclave
from dmp_impedance.testing.keystore import create_keystore, openssl
from dmp_impedance.testing.ros_env import isolated_env

NODES = ("fake_baxter", "emg_publisher", "stiffness_estimator", "dmp_planner", "impedance_bridge",
         "bag_recorder", "bag_player", "teleop_demonstrator")
#: rcl's own INFO line when it finds the enclave's directory (ROS logging, not ours)
RCL_FOUND = re.compile(r"^\[INFO\] \[[\d.]+\] \[rcl\]: Found security directory: ")
SECURITY_DOC = ROOT / "docs" / "SECURITY.md"


def node_module(name: str):
    return importlib.import_module(f"dmp_impedance.nodes.{name}")


# --------------------------------------------------------------------------- enclaves
def test_every_node_main_goes_through_run_node() -> None:
    from test_packaging import console_scripts

    scripts = console_scripts()
    assert sorted(n for n in scripts if n != "dmp-impedance") == sorted(NODES)
    for name in NODES:
        path = Path(node_module(name).__file__ or "")
        main = next(n for n in ast.parse(path.read_text()).body if isinstance(n, ast.FunctionDef) and n.name == "main")
        calls = [c.func.id for c in ast.walk(main) if isinstance(c, ast.Call) and isinstance(c.func, ast.Name)]
        assert "run_node" in calls, f"{name}.main does not call run_node"


def test_enclave_names_and_arguments() -> None:
    from dmp_impedance.experiment.setups import SETUPS

    assert enclave("impedance_bridge") == "/dmp_impedance/impedance_bridge"
    assert with_enclave(["x"], "fake_baxter") == ["x", "--ros-args", "--enclave", "/dmp_impedance/fake_baxter"]
    given = ["x", "--ros-args", "-p", "a:=1", "-e", "/other"]
    assert has_enclave(given) and with_enclave(given, "fake_baxter") == given
    assert not has_enclave(["x", "--ros-args", "-p", "a:=1", "--", "-e"])
    for setup in ("robot", "semg"):   # (the others need a model file)
        for n in SETUPS[setup].resolve({}, ROOT / "config"):
            assert n.enclave == enclave(n.name) == f"/dmp_impedance/{n.executable}"


def test_security_errors_are_recognised_from_rcl_and_rmw_text() -> None:
    env = {"ROS_SECURITY_ENABLE": "true"}
    rmw = RuntimeError("error creating node: This Fast DDS version doesn't have the security libraries\n"
                       "Please compile Fast DDS using the -DSECURITY=ON CMake option, at /project/src/x.cpp:364")
    line = security_problem(rmw, env)
    assert line and "no DDS-Security" in line and "unset ROS_SECURITY_ENABLE" in line and "\n" not in line
    rcl = RuntimeError("failed to initialize rcl: SECURITY ERROR: directory '/k/enclaves/dmp_impedance/x' does "
                       "not exist., at /project/src/rcl/security.c:202")
    line = security_problem(rcl, env)
    assert line and "'/k/enclaves/dmp_impedance/x' does not exist" in line and "/project" not in line
    assert security_problem(RuntimeError("failed to initialize rcl: error not set"), env)
    assert security_problem(RuntimeError("failed to initialize rcl: error not set"), {}) is None
    assert security_problem(RuntimeError("context is invalid"), env) is None


def test_checked_passes_other_errors_and_warnings_through_once() -> None:
    import warnings

    from dmp_impedance.security import SecurityUnavailable, checked

    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with pytest.raises(ValueError, match="not security"), checked({}):
            warnings.warn("kept", UserWarning, stacklevel=1)
            raise ValueError("not security")
        with checked({}):
            warnings.warn("kept too", UserWarning, stacklevel=1)
        with pytest.raises(SecurityUnavailable, match="no DDS-Security"), checked({}):
            warnings.warn("Failed to fini rosout publisher", RuntimeWarning, stacklevel=1)
            raise RuntimeError("This Fast DDS version doesn't have the security libraries")
    assert [str(w.message) for w in seen] == ["kept", "kept too"]


# --------------------------------------------------------------------------- security requested
@pytest.fixture(scope="module")
def keystore(tmp_path_factory: pytest.TempPathFactory) -> Path:
    if openssl() is None:
        pytest.skip("openssl not found: the test keystore is made with it")
    names = [enclave(n) for n in (*NODES, *COMMAND_ENCLAVES)]
    return create_keystore(tmp_path_factory.mktemp("keystore") / "keystore", names)


def secured_env(keystore: Path | None) -> dict[str, str]:
    env = isolated_env()
    env.update(ROS_SECURITY_ENABLE="true", ROS_SECURITY_STRATEGY="Enforce")
    env.pop("ROS_SECURITY_KEYSTORE", None)
    if keystore is not None:
        env["ROS_SECURITY_KEYSTORE"] = str(keystore)
    return env


def one_error_line(res: subprocess.CompletedProcess, prefix: str) -> str:
    """The one line ``res`` printed on stderr besides rcl's own 'Found security directory'."""
    out = res.stdout + res.stderr
    assert "Traceback" not in out and "Warning" not in out, out
    lines = [line for line in res.stderr.splitlines() if line.strip() and not RCL_FOUND.match(line)]
    assert len(lines) == 1 and lines[0].startswith(f"{prefix}: error: "), res.stderr
    assert res.returncode == 2, (res.returncode, out)
    return lines[0]


def test_keystore_has_the_sros2_layout(keystore: Path) -> None:
    assert (keystore / "public" / "ca.cert.pem").is_file() and (keystore / "private" / "ca.key.pem").is_file()
    for name in (*NODES, *COMMAND_ENCLAVES):
        d = keystore / "enclaves" / "dmp_impedance" / name
        for f in ("cert.pem", "key.pem", "governance.p7s", "permissions.p7s", "identity_ca.cert.pem",
                  "permissions_ca.cert.pem"):
            assert (d / f).is_file(), d / f
    res = subprocess.run([openssl() or "openssl", "x509", "-in", str(d / "cert.pem"), "-noout", "-subject"],
                         capture_output=True, text=True, check=True)
    assert "/dmp_impedance/" in res.stdout


#: one node per way run_node runs it (own spin and a hidden second node, own spin, the default loop
#: twice); every node's main goes through run_node (checked above)
REPRESENTATIVES = ("fake_baxter", "bag_recorder", "impedance_bridge", "dmp_planner")


def test_every_node_exits_with_one_line_when_security_cannot_run(keystore: Path, tmp_path: Path) -> None:
    env = secured_env(keystore)
    procs = {n: subprocess.Popen([str(VENV_BIN / n)], env=env, cwd=tmp_path, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True) for n in REPRESENTATIVES}
    for name, proc in procs.items():
        try:
            out, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise AssertionError(f"{name} kept running with security requested") from None
        line = one_error_line(subprocess.CompletedProcess(proc.args, proc.returncode, out, err), name)
        assert "this Fast DDS has no DDS-Security" in line and "SECURITY=ON" in line, line
        assert "unset ROS_SECURITY_ENABLE" in line and "docs/SECURITY.md" in line, line


def test_demo_and_up_exit_with_one_line_when_security_cannot_run(keystore: Path, tmp_path: Path) -> None:
    env = secured_env(keystore)
    out = tmp_path / "demo_out"
    res = subprocess.run([str(VENV_BIN / "dmp-impedance"), "demo", "--out", str(out)], env=env, cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert "this Fast DDS has no DDS-Security" in one_error_line(res, "dmp-impedance demo")
    assert not out.exists(), "the demo wrote output before it found that security cannot run"
    res = subprocess.run([str(VENV_BIN / "dmp-impedance"), "up", "robot", "--log-dir", str(tmp_path / "up")],
                         env=env, cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert "this Fast DDS has no DDS-Security" in one_error_line(res, "dmp-impedance up")
    assert not list((tmp_path / "up").glob("*.log")), "up started nodes"


def test_a_missing_enclave_or_keystore_is_one_line_too(keystore: Path, tmp_path: Path) -> None:
    res = subprocess.run([str(VENV_BIN / "impedance_bridge"), "--ros-args", "--enclave", "/dmp_impedance/nobody"],
                         env=secured_env(keystore), cwd=tmp_path, capture_output=True, text=True, timeout=120)
    line = one_error_line(res, "impedance_bridge")
    assert "enclaves/dmp_impedance/nobody' does not exist" in line and "create_enclave" in line, line
    res = subprocess.run([str(VENV_BIN / "impedance_bridge")], env=secured_env(None), cwd=tmp_path,
                         capture_output=True, text=True, timeout=120)
    assert "ROS_SECURITY_KEYSTORE is not set" in one_error_line(res, "impedance_bridge")


# --------------------------------------------------------------------------- the threat model
def subscribed_and_served() -> dict[str, set[str]]:
    """module -> the topic and service names its code subscribes / serves (``topics.X``
    constants and literals; other expressions as ``<expr>``, which the doc must explain)."""
    from dmp_impedance import topics

    out: dict[str, set[str]] = {}
    for path in sorted((ROOT / "dmp_impedance" / "nodes").glob("*.py")):
        names: set[str] = set()
        for n in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
                    and n.func.attr in ("create_subscription", "create_service", "_sub_both",
                                                  "lockstep_subscription") and len(n.args) > 1):
                continue
            arg = n.args[1]
            if isinstance(arg, ast.Attribute) and isinstance(arg.value, ast.Name) and arg.value.id == "topics":
                names.add(getattr(topics, arg.attr))
            elif isinstance(arg, ast.Constant):   # a private name: the node's (module = node name)
                names.add(str(arg.value).replace("~/", f"/{path.stem}/", 1))
            else:
                names.add(f"<{ast.unparse(arg)}>")
        if names:
            out[path.stem] = names
    return out


#: the non-literal subscriptions of the code and the text that explains each in the doc
DYNAMIC = {("bag_recorder", "<topic>"): "`topics`", ("impedance_bridge", "<topic>"): "`/stiffness/joint`",
           ("fake_baxter", "<topic>"): "`/robot/set_super_enable`",
           ("fake_baxter", "<stiffness_topic>"): "`marker_stiffness_topic`",
           ("impedance_bridge", "<js_topic>"): "`joint_states_topic`",
           ("teleop_demonstrator", "<p['start_topic']>"): "`start_topic`",
           ("lockstep_link", "<topics.lockstep_grant(peer)>"): "`/lockstep/grant/<peer>`",
           # LockstepNode.lockstep_subscription: the topics its callers pass (scanned at the calls)
           ("lockstep_link", "<topic>"): "`lockstep_subscription`"}


def test_the_threat_model_lists_every_entry_point() -> None:
    doc = SECURITY_DOC.read_text()
    found = subscribed_and_served()
    assert {"fake_baxter", "impedance_bridge", "dmp_planner", "lockstep_link"} <= set(found)
    for module, names in found.items():
        for name in names:
            if name.startswith("<"):
                assert DYNAMIC[(module, name)] in doc, (module, name)
            else:
                assert f"`{name}`" in doc, f"{module} subscribes/serves {name}: missing from docs/SECURITY.md"
    for node in NODES:
        cls = node_class(node)
        assert f"`{cls.NODE_NAME}`" in doc, node
        assert f"`{enclave(cls.NODE_NAME)}`" in doc, f"enclave of {node} missing"
        for p in cls.PARAMS:
            if p.safety or not p.read_only:   # every parameter that is refused for safety or may change
                assert f"`{p.name}`" in doc, f"{node}.{p.name} missing from docs/SECURITY.md"
    for name in COMMAND_ENCLAVES:
        assert f"`{enclave(name)}`" in doc
    for word in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_STATIC_PEERS", "7400", "create_keystore",
                 "create_enclave", "ROS_SECURITY_KEYSTORE", "ROS_SECURITY_ENABLE", "ROS_SECURITY_STRATEGY",
                 "see command ownership", "biometric"):
        assert word in doc, word
    readme = (ROOT / "README.md").read_text()
    assert "](docs/SECURITY.md" in readme and "ROS_SECURITY_ENABLE=true" in readme
