"""The node sets of the launch files, as plain data: one table, two ways to start it.

``launch/<setup>.launch.py`` turns a :class:`Setup` into launch_ros ``Node`` actions
(``ros2 launch dmp_impedance robot.launch.py``); ``dmp-impedance up <setup>`` starts the same
nodes as processes through :class:`~dmp_impedance.experiment.supervisor.Supervisor` (no
``launch`` needed); ``test/test_launch_files.py`` checks the table against setup.py's console
scripts, ``config/`` and each node's ``PARAMS``. No rclpy and no launch import here.

Every value of a launch argument is a string (as ``ros2 launch`` hands it over);
:meth:`Setup.resolve` turns the values into each node's final parameters, in this order (later
wins): the node's parameter files from ``config/`` (its defaults file, then the goal file), the
fixed ``parameters``, the parameters fed by launch arguments, and in lockstep the ``lockstep``
parameters. The result is one parameter dictionary per node rather than ``--params-file``
arguments: a section ``fake_baxter:`` of a parameter file does not apply to a node in a
namespace (``/robot1/fake_baxter``), a dictionary passed by launch_ros (or the file that
``dmp-impedance up`` writes) does.

SROS2: every node runs in its enclave ``/dmp_impedance/<node name>`` (:attr:`ResolvedNode.enclave`;
the launch files pass it as ``--enclave``, and so does ``dmp-impedance up``).

Lockstep vs real time: every setup runs in real time (as on Baxter). ``trial`` alone, which holds
the whole closed loop (robot, bridge, planner, recorder), has ``lockstep:=true`` for the demo's
deterministic lockstep (docs/LOCKSTEP.md); a part of the loop cannot be in lockstep alone.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from dmp_impedance import topics
from dmp_impedance.security import enclave
from dmp_impedance.yaml_files import read_yaml_mapping

PACKAGE = "dmp_impedance"

#: what the demo records in each trial (dmp_impedance.experiment.run uses this list too)
TRIAL_TOPICS = [topics.JOINT_STATES, topics.TASK_STATE, topics.LEFT_JOINT_COMMAND, topics.LEFT_ENDPOINT_POSE,
                topics.LEFT_ENDPOINT_WRENCH, topics.PLAN_SETPOINT, topics.PLAN_STIFFNESS,
                topics.PLAN_STIFFNESS_INDICATOR, topics.PLAN_PROGRESS, topics.PLAN_STATUS, topics.ROBOT_MARKERS]

#: argument kinds: how :meth:`Setup.resolve` reads a value
KINDS = ("text", "bool", "int", "object", "goal", "model", "path", "namespace", "lockstep")
#: parameters every rclpy node declares itself (not in the PARAMS tables)
RCLPY_PARAMETERS = ("use_sim_time",)


@dataclass(frozen=True)
class Argument:
    """One launch argument. ``default=None``: required."""

    name: str
    default: str | None
    description: str
    kind: str = "text"
    choices: tuple[str, ...] | None = None


@dataclass(frozen=True)
class NodeSpec:
    """One node of a setup (node name = executable name, as each node's ``NODE_NAME``)."""

    executable: str
    #: parameter files under config/, applied in order
    param_files: tuple[str, ...] = ()
    #: fixed parameter values
    parameters: Mapping[str, Any] = field(default_factory=dict)
    #: parameter name -> the launch argument that feeds it
    arguments: Mapping[str, str] = field(default_factory=dict)
    #: the launch argument naming a goal file for this node (applied after ``param_files``)
    goal_argument: str | None = None
    #: the launch argument naming a model: its first demonstrated joint positions become
    #: ``initial_positions`` (the robot starts where the skill starts, as in the demo)
    start_at_model: str | None = None
    #: parameters set when the setup's ``lockstep`` argument is true
    lockstep: Mapping[str, Any] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.executable


@dataclass(frozen=True)
class ResolvedNode:
    """A node ready to start: what a launch_ros ``Node`` or a command line needs."""

    executable: str
    name: str
    namespace: str                 # relative ("robot1") or "" (none)
    parameters: dict[str, Any]
    param_files: tuple[Path, ...]  # where the file parameters came from (provenance)

    @property
    def fqn(self) -> str:
        """Fully qualified node name, e.g. ``/robot1/fake_baxter``."""
        return f"/{self.namespace}/{self.name}" if self.namespace else f"/{self.name}"

    @property
    def ros_namespace(self) -> str:
        """The namespace as ``-r __ns:=`` takes it (absolute)."""
        return f"/{self.namespace}" if self.namespace else "/"

    @property
    def enclave(self) -> str:
        """The node's SROS2 enclave, ``/dmp_impedance/<node name>`` (docs/SECURITY.md#sros2; the
        same in every namespace: one keystore entry per node of the package)."""
        return enclave(self.name)


@dataclass(frozen=True)
class Setup:
    name: str
    description: str
    arguments: tuple[Argument, ...]
    nodes: tuple[NodeSpec, ...]

    @property
    def launch_file(self) -> str:
        return f"{self.name}.launch.py"

    def argument(self, name: str) -> Argument:
        for a in self.arguments:
            if a.name == name:
                return a
        raise KeyError(name)

    def resolve(self, values: Mapping[str, str], config_dir: Path) -> list[ResolvedNode]:
        """The nodes with their final parameters for the launch argument ``values`` (strings;
        missing ones take their defaults). Bad values raise ``ValueError`` naming the argument."""
        known = {a.name for a in self.arguments}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"setup {self.name} has no argument {unknown[0]} "
                             f"(its arguments: {', '.join(sorted(known))})")
        typed: dict[str, Any] = {}
        for a in self.arguments:
            raw = values.get(a.name, a.default)
            if raw is None:
                raise ValueError(f"setup {self.name}: argument {a.name} is required ({a.description})")
            typed[a.name] = _convert(a, str(raw), config_dir)
        lockstep = any(typed[a.name] for a in self.arguments if a.kind == "lockstep")
        namespace = next((typed[a.name] for a in self.arguments if a.kind == "namespace"), "")
        out = []
        for spec in self.nodes:
            files = [config_dir / f for f in spec.param_files]
            if spec.goal_argument is not None:
                files.append(typed[spec.goal_argument])
            params: dict[str, Any] = {}
            for f in files:
                params.update(node_section(f, spec.name))
            params.update(spec.parameters)
            for pname, arg in spec.arguments.items():
                params[pname] = typed[arg]
            if spec.start_at_model is not None:
                params["initial_positions"] = model_start(typed[spec.start_at_model])
            if lockstep:
                params.update(spec.lockstep)
            # an empty list is no override at all (rclpy cannot type it; the nodes read it as unset)
            params = {k: v for k, v in params.items() if v != []}
            out.append(ResolvedNode(spec.executable, spec.name, namespace, params, tuple(files)))
        return out


def _convert(a: Argument, raw: str, config_dir: Path) -> Any:
    where = f"argument {a.name}"
    if a.choices is not None and raw not in a.choices:
        raise ValueError(f"{where} must be one of {', '.join(a.choices)}, got '{raw}'")
    if a.kind in ("bool", "lockstep"):
        low = raw.strip().lower()
        if low not in ("true", "false", "1", "0"):
            raise ValueError(f"{where} must be true or false, got '{raw}'")
        return low in ("true", "1")
    if a.kind == "int":
        try:
            return int(raw)
        except ValueError:
            raise ValueError(f"{where} must be an integer, got '{raw}'") from None
    if a.kind == "namespace":
        ns = raw.strip("/")
        if ns and not re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*", ns):
            raise ValueError(f"{where}: '{raw}' is not a valid ROS namespace")
        return ns
    if a.kind == "object":   # '' (no task), a name in config/objects/ (fake_baxter finds it) or a YAML file
        if _looks_like_file(raw):
            return str(_existing(raw, where))
        if raw and not (config_dir / "objects" / f"{raw}.yaml").is_file():
            raise ValueError(f"{where}: unknown object '{raw}' (no {config_dir / 'objects' / raw}.yaml)")
        return raw
    if a.kind == "goal":     # a name in config/goals/ (with or without .yaml) or a YAML file
        if "/" not in raw:
            named = config_dir / "goals" / (raw if raw.endswith((".yaml", ".yml")) else f"{raw}.yaml")
            if named.is_file():
                return named
            if not Path(raw).is_file():
                raise ValueError(f"{where}: unknown goal '{raw}' (no {named})")
        return _existing(raw, where)
    if a.kind == "model":
        return str(_existing(raw, where))
    if a.kind == "path":     # '' or any path (made absolute: the nodes may run elsewhere)
        return str(Path(raw).expanduser().resolve()) if raw else ""
    return raw


def _looks_like_file(raw: str) -> bool:
    return "/" in raw or raw.endswith((".yaml", ".yml"))


def _existing(raw: str, where: str) -> Path:
    p = Path(raw).expanduser()
    if not p.is_file():
        raise ValueError(f"{where}: file not found: {raw}")
    return p.resolve()


def node_section(path: Path, node: str) -> dict[str, Any]:
    """The ``ros__parameters`` of ``node`` in the parameter file ``path`` (keys ``node``,
    ``/node`` or ``/**``; ``{}`` when the file has none for it)."""
    doc = read_yaml_mapping(path, "parameter file", empty_ok=True)
    params: dict[str, Any] = {}
    for key in ("/**", node, f"/{node}"):
        section = doc.get(key)
        if isinstance(section, dict) and isinstance(section.get("ros__parameters"), dict):
            params.update(section["ros__parameters"])
    return params


def model_start(path: str) -> list[float]:
    """The first demonstrated joint positions of a model file (``demo_start.q``)."""
    from dmp_impedance.dmp.model_file import MODEL_FORMAT, read_model  # noqa: PLC0415 - yaml only

    doc = read_model(path, MODEL_FORMAT)
    try:
        return [float(v) for v in doc["demo_start"]["q"]]
    except (KeyError, TypeError, ValueError):
        raise ValueError(f"{path}: model without demo_start.q") from None


# --------------------------------------------------------------------------- the table
NAMESPACE = Argument("namespace", "", "ROS namespace of every node of the setup ('' = none; node names and the "
                     "planner's ~/start, ~/stop move, Baxter's absolute topic names do not)", kind="namespace")
OBJECT = Argument("object", "hard_object", "cutting object of fake_baxter: a name in config/objects/ "
                  "(demo_object, hard_object), a YAML file, or '' for no cutting task", kind="object")
GOAL = Argument("goal", "cut_hard", "goal parameter file of dmp_planner: a name in config/goals/ (cut_demo, "
                "cut_firm, cut_hard) or a YAML file", kind="goal")
MODEL = Argument("model", None, "learned model YAML (dmp-impedance train, or the demo's model.yaml)",
                 kind="model")
AUTOSTART = Argument("autostart", "false", "dmp_planner starts executing at its first joint state (false: call "
                     "the ~/start service, std_srvs/srv/Trigger)", kind="bool")

SETUPS: dict[str, Setup] = {s.name: s for s in (
    Setup("robot", "the robot side: fake_baxter (simulated Baxter, cutting task) and impedance_bridge "
          "(joint impedance law -> torque mode)",
          (OBJECT,
           Argument("bridge_mode", "plan", "stiffness source of impedance_bridge: plan (/dmp/stiffness) or tele "
                    "(live /stiffness/joint from the sEMG side)", choices=("plan", "tele")),
           NAMESPACE),
          (NodeSpec("fake_baxter", ("fake_baxter.yaml",), arguments={"task_object": "object"}),
           NodeSpec("impedance_bridge", ("impedance_bridge.yaml",), arguments={"mode": "bridge_mode"}))),
    Setup("semg", "the sEMG side: emg_publisher (synthetic or recorded sEMG stream) and stiffness_estimator "
          "(envelope -> stiffness indicator p -> joint stiffness)",
          (Argument("seed", "0", "random seed of the synthetic sEMG source", kind="int"),
           Argument("profile", "", "CSV activation profile of emg_publisher (t, level); '' = the "
                    "profile_times/profile_levels defaults", kind="path"),
           Argument("calibration", "", "calibration YAML of stiffness_estimator (dmp-impedance calibrate); "
                    "'' = defaults", kind="path"),
           NAMESPACE),
          (NodeSpec("emg_publisher", ("emg_publisher.yaml",), arguments={"seed": "seed", "profile_file": "profile"}),
           NodeSpec("stiffness_estimator", ("stiffness_estimator.yaml",),
                    arguments={"calibration_file": "calibration"}))),
    Setup("skill", "executing a skill: dmp_planner with a model and a goal file (streams /dmp/setpoint and "
          "/dmp/stiffness to a running robot side)",
          (MODEL, GOAL, AUTOSTART,
           Argument("use_sim_time", "false", "follow fake_baxter's /clock instead of the wall clock", kind="bool"),
           NAMESPACE),
          (NodeSpec("dmp_planner", ("dmp_planner.yaml",), goal_argument="goal",
                    arguments={"model_path": "model", "autostart": "autostart", "use_sim_time": "use_sim_time"}),)),
    Setup("trial", "one trial of the demo pipeline (what `dmp-impedance demo` runs per goal file): fake_baxter "
          "with the object, starting at the model's first pose, impedance_bridge, dmp_planner with the model "
          "and the goal, bag_recorder recording the trial topics",
          (MODEL, GOAL, OBJECT,
           Argument("bag", "", "bag directory the trial is recorded to ('' = ./rosbag2_<date>)", kind="path"),
           AUTOSTART,
           Argument("lockstep", "false", "deterministic lockstep of the demo (docs/LOCKSTEP.md; every node on "
                    "sim time); false = real time", kind="lockstep"),
           NAMESPACE),
          (NodeSpec("fake_baxter", ("fake_baxter.yaml",), arguments={"task_object": "object"}, start_at_model="model",
                    lockstep={"lockstep": True, "use_sim_time": True, "clock_period": 0.01,
                              "lockstep_peers": ["impedance_bridge"], "lockstep_observers": ["bag_recorder"]}),
           NodeSpec("impedance_bridge", ("impedance_bridge.yaml",),
                    lockstep={"lockstep": True, "use_sim_time": True, "lockstep_upstream": ["dmp_planner"]}),
           NodeSpec("dmp_planner", ("dmp_planner.yaml",), goal_argument="goal",
                    arguments={"model_path": "model", "autostart": "autostart"},
                    lockstep={"lockstep": True, "use_sim_time": True}),
           NodeSpec("bag_recorder", ("bag_recorder.yaml",), arguments={"output": "bag"},
                    parameters={"topics": TRIAL_TOPICS, "discovery_period": 0.2},
                    lockstep={"lockstep_tick_topic": topics.JOINT_STATES}))),
)}


def setup(name: str) -> Setup:
    """The setup ``name``; ``ValueError`` listing the known ones otherwise."""
    try:
        return SETUPS[name]
    except KeyError:
        raise ValueError(f"unknown setup '{name}' (known: {', '.join(SETUPS)})") from None
