"""Declared and validated node parameters: :class:`Param` tables, :class:`ParamNode`, help text.

Every executable of the package is a subclass of :class:`ParamNode` with three class
attributes (``NODE_NAME``, ``DESCRIPTION``, ``PARAMS``) and a ``main`` that calls
:func:`dmp_impedance.nodes.runtime.run_node`. That gives all nodes the same behaviour:

* ``<exe> --help`` prints the description and every parameter (type, default, range, meaning)
  without starting ROS (:func:`help_text`);
* parameters are declared with descriptors (type, range, description), validated at start-up
  (a bad parameter file is one clear error line and exit code 2, no traceback) and at run time
  through a parameter callback that rejects bad values with a reason (the old value stays).
  A node changes its own parameters only through ``set_parameters`` (validated like any other
  change), so ``ros2 param get`` always reports the value in use.
"""
from __future__ import annotations

import math
import sys
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Sequence

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.duration import Duration
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message

from dmp_impedance.suggest import closest_hint
from dmp_impedance.yaml_files import read_yaml_mapping


class ParameterError(ValueError):
    """A parameter value was rejected; the message names the parameter and the reason."""


# --------------------------------------------------------------------------- parameters
_TYPE_OF_DEFAULT = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}
_ARRAY_TYPES = (ParameterType.PARAMETER_BOOL_ARRAY, ParameterType.PARAMETER_INTEGER_ARRAY,
                ParameterType.PARAMETER_DOUBLE_ARRAY, ParameterType.PARAMETER_STRING_ARRAY,
                ParameterType.PARAMETER_BYTE_ARRAY)
_TYPE_NAMES = {
    ParameterType.PARAMETER_BOOL: "bool",
    ParameterType.PARAMETER_INTEGER: "int",
    ParameterType.PARAMETER_DOUBLE: "double",
    ParameterType.PARAMETER_STRING: "string",
    ParameterType.PARAMETER_BOOL_ARRAY: "bool[]",
    ParameterType.PARAMETER_INTEGER_ARRAY: "int[]",
    ParameterType.PARAMETER_DOUBLE_ARRAY: "double[]",
    ParameterType.PARAMETER_STRING_ARRAY: "string[]",
}


@dataclass(frozen=True)
class Param:
    """Declaration of one node parameter.

    ``type`` is inferred from ``default`` unless given (needed for empty lists). ``min``/``max``
    bound numbers and every element of numeric arrays; ``length`` fixes an array length;
    ``choices`` restricts strings; ``check`` returns a reason string for an invalid value
    (or ``None``). Doubles must be finite unless ``allow_nonfinite``.

    ``safety=True`` marks a parameter that bounds what the arm may do (torque and stiffness
    bounds, input watchdogs, rate limits, who sets the stiffness): it implies ``read_only``, so it
    is fixed once the node has started (set it with ``--ros-args -p`` or a parameter file), and a
    run-time change is refused with that reason (docs/SECURITY.md#safety-bounds-fixed-at-start).
    """

    name: str
    default: Any
    description: str
    type: int | None = None
    min: float | None = None
    max: float | None = None
    length: int | None = None
    min_length: int | None = None
    choices: tuple[str, ...] | None = None
    read_only: bool = False
    check: Callable[[Any], str | None] | None = None
    allow_nonfinite: bool = False
    unit: str = ""
    safety: bool = False

    def __post_init__(self) -> None:
        if self.safety and not self.read_only:   # a safety bound is fixed at start: one flag, one place
            object.__setattr__(self, "read_only", True)

    @property
    def ptype(self) -> int:
        if self.type is not None:
            return self.type
        d = self.default
        if isinstance(d, (list, tuple)):
            if not d:
                raise TypeError(f"parameter {self.name}: give type= for an empty default list")
            elem = _TYPE_OF_DEFAULT[type(d[0])]
            return {
                ParameterType.PARAMETER_BOOL: ParameterType.PARAMETER_BOOL_ARRAY,
                ParameterType.PARAMETER_INTEGER: ParameterType.PARAMETER_INTEGER_ARRAY,
                ParameterType.PARAMETER_DOUBLE: ParameterType.PARAMETER_DOUBLE_ARRAY,
                ParameterType.PARAMETER_STRING: ParameterType.PARAMETER_STRING_ARRAY,
            }[elem]
        return _TYPE_OF_DEFAULT[type(d)]

    def descriptor(self) -> ParameterDescriptor:
        desc = ParameterDescriptor(
            name=self.name, type=self.ptype, description=self.describe(), read_only=self.read_only
        )
        # rclpy enforces ranges only on scalars; arrays are checked in validate().
        if self.ptype == ParameterType.PARAMETER_DOUBLE and (self.min is not None or self.max is not None):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(-sys.float_info.max if self.min is None else self.min),
                to_value=float(sys.float_info.max if self.max is None else self.max), step=0.0)]
        if self.ptype == ParameterType.PARAMETER_INTEGER and (self.min is not None or self.max is not None):
            desc.integer_range = [IntegerRange(
                from_value=int(-(2**63) if self.min is None else self.min),
                to_value=int(2**63 - 1 if self.max is None else self.max), step=1)]
        return desc

    def describe(self) -> str:
        parts = [self.description]
        if self.safety:
            parts.append("(safety bound, fixed at start)")
        if self.unit:
            parts.append(f"[{self.unit}]")
        if self.min is not None or self.max is not None:
            parts.append(f"range [{'-inf' if self.min is None else self.min}, "
                         f"{'inf' if self.max is None else self.max}]")
        if self.length is not None:
            parts.append(f"length {self.length}")
        if self.choices:
            parts.append("one of " + ", ".join(self.choices))
        return " ".join(parts)

    def validate(self, value: Any) -> str | None:
        """Reason why ``value`` is not acceptable, or ``None`` when it is."""
        pt = self.ptype
        is_array = pt in (ParameterType.PARAMETER_DOUBLE_ARRAY, ParameterType.PARAMETER_INTEGER_ARRAY,
                          ParameterType.PARAMETER_BOOL_ARRAY, ParameterType.PARAMETER_STRING_ARRAY)
        values = list(value) if is_array else [value]
        if is_array:
            if self.length is not None and len(values) != self.length:
                return f"needs {self.length} elements, got {len(values)}"
            if self.min_length is not None and len(values) < self.min_length:
                return f"needs at least {self.min_length} elements, got {len(values)}"
        numeric = pt in (ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE_ARRAY,
                         ParameterType.PARAMETER_INTEGER, ParameterType.PARAMETER_INTEGER_ARRAY)
        if numeric:
            for i, v in enumerate(values):
                where = f"element {i} " if is_array else ""
                if not self.allow_nonfinite and not math.isfinite(float(v)):
                    return f"{where}must be finite, got {v}"
                if self.min is not None and v < self.min:
                    return f"{where}must be >= {self.min}, got {v}"
                if self.max is not None and v > self.max:
                    return f"{where}must be <= {self.max}, got {v}"
        if self.choices is not None and pt == ParameterType.PARAMETER_STRING and value not in self.choices:
            return f"must be one of {', '.join(self.choices)}, got '{value}'"
        if self.check is not None:
            return self.check(value)
        return None


#: parameters rclpy itself reads from overrides (not declared in PARAMS)
ROS_OWNED_PARAMETERS = ("use_sim_time", "start_type_description_service")
#: the rclpy-owned parameter that every ParamNode refuses to change at run time (a safety bound)
FIXED_CLOCK_PARAMETER = "use_sim_time"


def _ros_owned(name: str) -> bool:
    return name in ROS_OWNED_PARAMETERS or name.startswith("qos_overrides.")


def _value(p: Parameter) -> Any:
    v = p.value
    if v is None:  # NOT_SET (e.g. an empty list sent through the parameter service)
        return []
    if isinstance(v, (list, tuple)) or hasattr(v, "tolist"):
        return list(v)
    return v


#: longest a node's close waits for its reliable subscribers' acknowledgements
#: (:meth:`ParamNode.wait_for_acks`), s
ACK_TIMEOUT_S = 2.0
#: publishers every rclpy node has: not waited for at close
_NOT_WAITED_FOR = frozenset({"/rosout", "/parameter_events"})


class ParamNode(Node):
    """rclpy Node whose parameters come from the class attribute ``PARAMS``.

    ``self.params`` holds the current accepted values by name. Subclasses may override
    :meth:`check_parameters` (cross-parameter rules; return a reason or ``None``),
    :meth:`on_parameters_changed` (apply accepted run-time changes) and :meth:`close`.
    """

    NODE_NAME: ClassVar[str] = "node"
    DESCRIPTION: ClassVar[str] = ""
    PARAMS: ClassVar[Sequence[Param]] = ()

    def __init__(self, node_name: str | None = None, **kwargs: Any) -> None:
        super().__init__(node_name or self.NODE_NAME, **kwargs)
        self._specs = {p.name: p for p in self.PARAMS}
        self.rejections: Counter[str] = Counter()
        #: set by the node when its work is done: run_node's loop ends and the process exits 0
        self.finished = False
        self.parameter_rejections = 0
        self._last_log: dict[str, float] = {}
        try:
            for spec in self.PARAMS:
                if isinstance(spec.default, (list, tuple)) and not spec.default:
                    # rclpy cannot infer an array type from []: declare the type without a value
                    # (a parameter file's `name: []` is likewise an unset override)
                    self.declare_parameter(spec.name, Parameter.Type(spec.ptype), spec.descriptor())
                else:
                    self.declare_parameter(spec.name, spec.default, spec.descriptor())
        except Exception as exc:  # noqa: BLE001 - rclpy raises several exception types for bad overrides
            raise ParameterError(str(exc)) from None
        unknown = sorted(n for n in self._parameter_overrides if n not in self._specs and not _ros_owned(n))
        if unknown:
            raise ParameterError(f"unknown parameter '{unknown[0]}' for {self.get_name()}"
                                 f"{closest_hint(unknown[0], self._specs)} (its parameters: "
                                 f"{self.get_name()} --help)")
        self.params: dict[str, Any] = {n: self._current(n) for n in self._specs}
        for name, value in self.params.items():
            reason = self._specs[name].validate(value)
            if reason:
                raise ParameterError(f"parameter '{name}' {reason}")
        reason = self.check_parameters(self.params)
        if reason:
            raise ParameterError(reason)
        self._logged_reason: str | None = None
        self.add_pre_set_parameters_callback(self._before_set_parameters)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)

    def _current(self, name: str) -> Any:
        try:
            return _value(self.get_parameter(name))
        except ParameterUninitializedException:
            return list(self._specs[name].default)

    # -- hooks -----------------------------------------------------------------------
    def check_parameters(self, params: dict[str, Any]) -> str | None:  # noqa: ARG002 - a hook
        """Cross-parameter validation over the full candidate set; return a reason or None."""
        return None

    def on_parameters_changed(self, changed: dict[str, Any]) -> None:
        """Called after run-time parameter changes were accepted (``self.params`` is updated)."""

    def make_executor(self) -> Any:
        """The executor :func:`run_node` spins this node with (default: SingleThreadedExecutor)."""
        return SingleThreadedExecutor()

    def close(self) -> None:
        """Release resources (flush files, stop commanding). Called once at shutdown."""

    def wait_for_acks(self, timeout_s: float = ACK_TIMEOUT_S) -> list[str]:
        """Wait until every reliable subscriber has acknowledged every sample of this node's
        publishers (rclpy ``Publisher.wait_for_all_acked``; /rosout and /parameter_events aside),
        at most ``timeout_s`` s in all; returns the topics not acknowledged in time (printed on
        stderr). For a node's :meth:`close`, after its last publication and before the node is
        destroyed: a sample a subscriber has acknowledged is in that subscriber's history (the
        bag recorder's close takes what its history holds), while one still waiting for a repair
        (a lost first delivery, answered after the next heartbeat) is lost with the publisher.
        Best-effort subscribers acknowledge nothing and are not waited for. Nothing is waited
        for once the context is down (a publisher of a shut-down context cannot wait)."""
        if not self.context.ok():
            return []
        deadline = time.monotonic() + timeout_s
        late = []
        for pub in list(self.publishers):
            topic = pub.topic_name
            if topic in _NOT_WAITED_FOR:
                continue
            left = max(deadline - time.monotonic(), 0.0)
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                late.append(topic)
        if late:
            print(f"[{self.get_name()}] not every reliable subscriber acknowledged {', '.join(late)} "
                  f"within {timeout_s:g} s: samples may be missing at its end", file=sys.stderr, flush=True)
        return late

    # -- helpers ---------------------------------------------------------------------
    def _warn_throttled(self, key: str, text: str, period_s: float) -> None:
        """Log ``text`` as a warning at most once per ``period_s`` per ``key``."""
        now = time.monotonic()
        if now - self._last_log.get(key, -math.inf) >= period_s:
            self._last_log[key] = now
            self.get_logger().warning(text)

    def reject(self, key: str, message: str, period_s: float = 1.0) -> None:
        """Count a rejected input under ``key`` and log it at most once per ``period_s``."""
        self.rejections[key] += 1
        self._warn_throttled(key, f"rejected ({key}, {self.rejections[key]} so far): {message}", period_s)

    def deserialize_or_reject(self, raw: bytes, msg_type: type, key: str, what: str) -> Any | None:
        """``raw`` CDR bytes as a ``msg_type`` message, or ``None`` after counting a rejection
        under ``key`` ("``what`` could not be deserialized: ...")."""
        try:
            return deserialize_message(raw, msg_type)
        except Exception as exc:  # noqa: BLE001 - rclpy raises plain exceptions for bad bytes
            self.reject(key, f"{what} could not be deserialized: {exc}")
            return None

    def _reject_parameters(self, reason: str) -> SetParametersResult:
        """A refused parameter change: the caller gets the reason, and the log shows every one
        (a change is a service call, not a stream; not counted with the rejected messages in
        :attr:`rejections`)."""
        self.parameter_rejections += 1
        self.get_logger().warning(f"parameter change rejected ({self.parameter_rejections} so far): {reason}")
        return SetParametersResult(successful=False, reason=reason)

    # -- parameter callbacks ---------------------------------------------------------------
    def _change_problem(self, parameters: list[Parameter]) -> str | None:
        """Why the run-time change ``parameters`` is refused (read-only, type, value, the node's
        cross-parameter rules), or ``None``."""
        candidate = dict(self.params)
        for p in parameters:
            spec = self._specs.get(p.name)
            if p.name == FIXED_CLOCK_PARAMETER and p.value != self.get_parameter(p.name).value:
                # the clock source is a safety bound too: on sim time the node's ROS clock (timers,
                # stamps) would follow whoever publishes /clock
                return (f"parameter '{p.name}' is fixed once the node has started: the clock source bounds "
                        f"safety (set it at start-up: --ros-args -p {p.name}:=...)")
            if spec is None:
                continue  # other rclpy-owned parameters
            if spec.safety:
                return (f"parameter '{p.name}' is read-only: it bounds safety and is fixed once the node has "
                        f"started (set it at start-up: --ros-args -p {p.name}:=...)")
            if spec.read_only:
                return f"parameter '{p.name}' is read-only (set it at start-up: --ros-args -p {p.name}:=...)"
            if p.type_ == Parameter.Type.NOT_SET and spec.ptype not in _ARRAY_TYPES:
                return f"parameter '{p.name}' ({_TYPE_NAMES[spec.ptype]}) cannot be unset"
            if p.type_ != Parameter.Type.NOT_SET and p.type_.value != spec.ptype:
                return (f"parameter '{p.name}' is {_TYPE_NAMES[spec.ptype]}, got a "
                        f"{_TYPE_NAMES.get(p.type_.value, 'value of another type')}")
            value = _value(p)
            try:
                reason = spec.validate(value)
            except (TypeError, ValueError, OverflowError) as exc:   # a value validate() cannot read
                reason = f"has an invalid value {value!r} ({exc})"
            if reason:
                return f"parameter '{p.name}' {reason}"
            candidate[p.name] = value
        return self.check_parameters(candidate)

    def _before_set_parameters(self, parameters: list[Parameter]) -> list[Parameter]:
        """rclpy's pre-set hook: log (and count) a refused change here, since rclpy refuses values
        outside a descriptor's range, read-only and wrongly typed ones itself, before
        :meth:`_on_set_parameters` would see them. Changes nothing."""
        try:
            self._logged_reason = self._change_problem(parameters)
        except Exception as exc:  # noqa: BLE001 - a hook that raises would leave the caller unanswered
            self._logged_reason = f"parameter change could not be checked: {type(exc).__name__}: {exc}"
        if self._logged_reason:
            self._reject_parameters(self._logged_reason)
        return parameters

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        try:
            reason = self._change_problem(parameters)
        except Exception as exc:  # noqa: BLE001 - the caller must get an answer
            reason = f"parameter change could not be checked: {type(exc).__name__}: {exc}"
        logged, self._logged_reason = self._logged_reason, None
        if reason:
            if reason == logged:
                return SetParametersResult(successful=False, reason=reason)
            return self._reject_parameters(reason)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        changed = {p.name: _value(p) for p in parameters if p.name in self._specs}
        if changed:
            self.params.update(changed)
            self.on_parameters_changed(changed)


# --------------------------------------------------------------------------- entry point
def params_files(argv: Sequence[str]) -> list[str]:
    """The ``--params-file FILE`` arguments inside the ``--ros-args`` sections of ``argv``."""
    files, in_ros = [], False
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and arg == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


def params_file_problem(path: str) -> str | None:
    """Why ``path`` is not a ROS 2 parameter file (``node_name: ros__parameters: {...}`` sections),
    or ``None``: checked before rcl parses it, so a bad file is one line instead of a traceback."""
    try:
        doc = read_yaml_mapping(path, "parameter file")
    except ValueError as exc:
        return str(exc)
    for node, section in doc.items():
        if not isinstance(section, dict) or not isinstance(section.get("ros__parameters"), dict):
            return (f"parameter file {path}: section '{node}' must hold 'ros__parameters:' with a mapping "
                    f"of parameter values (the form is 'node_name: ros__parameters: {{name: value}}')")
    return None


def help_text(node_cls: type[ParamNode], executable: str) -> str:
    lines = [f"usage: {executable} [--ros-args -p NAME:=VALUE ... --params-file FILE.yaml]", ""]
    lines.append(node_cls.DESCRIPTION.strip())
    lines.append("")
    lines.append(f"node name: {node_cls.NODE_NAME}   (parameter files: '{node_cls.NODE_NAME}: ros__parameters: ...')")
    if node_cls.PARAMS:
        lines.append("parameters:")
        for p in node_cls.PARAMS:
            lines.append(f"  {p.name} ({_TYPE_NAMES[p.ptype]}, default {p.default!r}): {p.describe()}")
    return "\n".join(lines)
