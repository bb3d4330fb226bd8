"""The rclpy-free core of ``dmp-impedance ros`` (:mod:`dmp_impedance.commands.ros`).

What the ROS CLI verbs need besides the graph, with no rclpy and no ``rosidl_runtime_py``
(not on PyPI), so it is tested without DDS:

* :func:`parse_yaml_value` / :func:`to_parameter_value`: a ``param set`` VALUE as YAML, like
  ``ros2 param set`` (``0.8``, ``true``, ``[1, 2]``, strings), checked and coerced to the
  parameter's declared type (an integer is a double where the node declared a double);
  :func:`parameter_value_to_python` reads an ``rcl_interfaces/ParameterValue`` back;
  :func:`dump_document` is the ``node: ros__parameters:`` form of ``--params-file``;
* :func:`resolve_type`: ``pkg/srv/Name`` / ``pkg/msg/Name`` (or ``pkg/Name``) to the class;
* :func:`message_to_dict` / :func:`fill_message`: messages to plain data (``topic echo``, a
  service response) and a YAML mapping into a request, through the generated classes'
  ``get_fields_and_field_types()``;
* :class:`RateStats`: ``topic hz``'s average rate and min/max/std of the periods.

Every bad input raises :class:`UsageError` (a ValueError) with one line naming the problem.
"""
from __future__ import annotations

import array
import importlib
import math
import re
from collections import deque
from typing import Any, Mapping

import yaml

from dmp_impedance.suggest import closest_hint


class UsageError(ValueError):
    """The user's input (a type name, a YAML value or request) cannot be used: the CLI prints
    the one line and exits with :attr:`exit_code` 2 (a usage error)."""

    exit_code = 2


# --------------------------------------------------------------------------- YAML text
def parse_yaml(text: str, what: str) -> Any:
    """``text`` as YAML (one line such as ``"{data: true}"``); UsageError naming ``what``."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise UsageError(f"{what} is not valid YAML ({problem}): {text!r}") from None


def to_yaml(data: Any) -> str:
    """Block-style YAML of plain data, keys in field order (``ros2 topic echo``'s layout)."""
    return yaml.safe_dump(data, default_flow_style=False, sort_keys=False, allow_unicode=True,
                          width=10**9).rstrip("\n")


def to_flow_yaml(value: Any) -> str:
    """One-line YAML of a value (``0.8``, ``[0.85]``, ``true``, ``text``): what ``param get``
    prints and ``param set`` accepts back."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10**9)
    return "\n".join(line for line in text.splitlines() if line != "...").strip()


# --------------------------------------------------------------------------- parameter values
#: rcl_interfaces/msg/ParameterType constants (the message's values; checked by the tests)
NOT_SET, BOOL, INTEGER, DOUBLE, STRING, BYTE_ARRAY, BOOL_ARRAY, INTEGER_ARRAY, DOUBLE_ARRAY, STRING_ARRAY = range(10)
#: ParameterValue field holding each type's value
VALUE_FIELDS = {
    BOOL: "bool_value", INTEGER: "integer_value", DOUBLE: "double_value", STRING: "string_value",
    BYTE_ARRAY: "byte_array_value", BOOL_ARRAY: "bool_array_value",
    INTEGER_ARRAY: "integer_array_value", DOUBLE_ARRAY: "double_array_value",
    STRING_ARRAY: "string_array_value",
}
TYPE_NAMES = {
    NOT_SET: "not set", BOOL: "bool", INTEGER: "integer", DOUBLE: "double", STRING: "string",
    BYTE_ARRAY: "byte array", BOOL_ARRAY: "bool array", INTEGER_ARRAY: "integer array",
    DOUBLE_ARRAY: "double array", STRING_ARRAY: "string array",
}
ARRAY_TYPES = (BYTE_ARRAY, BOOL_ARRAY, INTEGER_ARRAY, DOUBLE_ARRAY, STRING_ARRAY)
_ELEMENT_OF = {BOOL_ARRAY: BOOL, INTEGER_ARRAY: INTEGER, DOUBLE_ARRAY: DOUBLE, STRING_ARRAY: STRING}
_ARRAY_OF = {v: k for k, v in _ELEMENT_OF.items()}


def _scalar_type(v: Any) -> int | None:
    if isinstance(v, bool):
        return BOOL
    if isinstance(v, int):
        return INTEGER
    if isinstance(v, float):
        return DOUBLE
    if isinstance(v, str):
        return STRING
    return None


def parse_yaml_value(text: str) -> Any:
    """A ``param set`` VALUE: YAML like ``ros2 param set`` (``0.8`` -> 0.8, ``true`` -> True,
    ``[1, 2]`` -> [1, 2], ``hello`` -> "hello"); an empty text is the empty string."""
    return parse_yaml(text, "the value") if text.strip() else ""


def to_parameter_value(value: Any, declared: int = NOT_SET) -> tuple[int, Any]:
    """``(ParameterType, value)`` for a parsed YAML ``value``, coerced to the parameter's
    ``declared`` type where that loses nothing (an integer for a double, integers in a double
    array, ``[]`` as any array type). UsageError for what no parameter can hold (a mapping,
    ``null``, a list mixing strings and numbers)."""
    if value is None:
        raise UsageError("a parameter value cannot be null (write '' for an empty string)")
    if isinstance(value, dict):
        raise UsageError(f"a parameter value cannot be a mapping: {value!r}")
    if isinstance(value, (list, tuple)):
        items = list(value)
        if not items:
            return (declared if declared in ARRAY_TYPES else STRING_ARRAY), []
        kinds = {_scalar_type(v) for v in items}
        if None in kinds:
            raise UsageError(f"a parameter array holds only booleans, numbers or strings: {value!r}")
        if kinds <= {INTEGER, DOUBLE} and (DOUBLE in kinds or declared == DOUBLE_ARRAY):
            return DOUBLE_ARRAY, [float(v) for v in items]
        if len(kinds) != 1:
            raise UsageError(f"a parameter array must hold one type (got {value!r})")
        return _ARRAY_OF[kinds.pop()], items     # type: ignore[index]
    kind = _scalar_type(value)
    if kind is None:   # e.g. a YAML date: the text is what the user meant
        return STRING, str(value)
    if kind == INTEGER and declared == DOUBLE:
        return DOUBLE, float(value)
    if kind != STRING and declared == STRING:
        return STRING, str(value) if not isinstance(value, bool) else str(value).lower()
    return kind, value


def parameter_value_to_python(msg: Any) -> Any:
    """The value of an ``rcl_interfaces/ParameterValue`` (``None`` when NOT_SET), arrays as lists."""
    field = VALUE_FIELDS.get(int(msg.type))
    if field is None:
        return None
    return plain(getattr(msg, field))


# --------------------------------------------------------------------------- parameter files
def node_key(node: str) -> str:
    """The key of ``node`` (fully qualified) in a parameter file: ``dmp_planner`` for a node in
    the root namespace (the form of the package's ``config/*.yaml``), else ``/ns/name``."""
    return node[1:] if node.count("/") == 1 else node


def dump_document(node: str, values: Mapping[str, Any]) -> str:
    """A parameter file for ``node`` (``<node>: ros__parameters: {name: value}``, names sorted,
    nested by their dots as ``ros2 param dump`` does), loadable with ``--params-file``."""
    tree: dict[str, Any] = {}
    for name in sorted(values):
        parts = name.split(".")
        branch = tree
        for p in parts[:-1]:
            branch = branch.setdefault(p, {})
        branch[parts[-1]] = values[name]
    doc = {node_key(node): {"ros__parameters": tree}}
    return yaml.safe_dump(doc, default_flow_style=None, sort_keys=False, width=10**9).rstrip("\n")


# --------------------------------------------------------------------------- interface types
_TYPE_RE = re.compile(r"^([A-Za-z][A-Za-z0-9_]*)/(?:(msg|srv|action)/)?([A-Za-z][A-Za-z0-9_]*)$")


def looks_like_type(text: str) -> bool:
    """Whether ``text`` has the form of an interface type name (``pkg/srv/Name``, ``pkg/Name``)."""
    return _TYPE_RE.match(text.strip()) is not None


def resolve_type(name: str, kind: str) -> Any:
    """The generated class of ``name`` (``std_srvs/srv/Trigger`` or ``std_srvs/Trigger``);
    ``kind`` is ``"msg"`` or ``"srv"``. UsageError for a malformed or unknown type."""
    m = _TYPE_RE.match(name.strip())
    if m is None:
        raise UsageError(f"'{name}' is not a {kind} type name (expected package/{kind}/Name)")
    pkg, given_kind, cls = m.groups()
    if given_kind is not None and given_kind != kind:
        raise UsageError(f"'{name}' is a {given_kind} type, a {kind} type is needed here")
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
    except ImportError:
        raise UsageError(f"unknown type {name}: no Python package '{pkg}.{kind}' installed") from None
    found = getattr(module, cls, None)
    if not isinstance(found, type):
        known = sorted(n for n in dir(module) if n[:1].isupper() and not n.endswith(("_Request", "_Response",
                                                                                    "_Event")))
        raise UsageError(f"unknown type {name}: '{pkg}.{kind}' has no {cls}{closest_hint(cls, known)}")
    return found


# --------------------------------------------------------------------------- messages <-> data
def is_message(obj: Any) -> bool:
    """Whether ``obj`` is a generated ROS message (instance or class)."""
    return hasattr(obj, "get_fields_and_field_types")


def plain(value: Any, truncate: int | None = None) -> Any:
    """A field value as plain YAML-able data: nested messages as dicts, sequences (lists,
    ``array.array``, numpy arrays) as lists, an ``octet`` as its integer; sequences and strings
    longer than ``truncate`` are cut with ``'...'`` as ``ros2 topic echo`` does."""
    if is_message(value):
        return message_to_dict(value, truncate)
    if isinstance(value, bytes):
        return value[0] if len(value) == 1 else list(value)
    if isinstance(value, str):
        return value if truncate is None or len(value) <= truncate else value[:truncate] + "..."
    if isinstance(value, (list, tuple, array.array)) or hasattr(value, "tolist"):
        items = value.tolist() if hasattr(value, "tolist") else list(value)
        if not isinstance(items, list):   # a numpy scalar
            return items
        cut = truncate is not None and len(items) > truncate
        out = [plain(v, truncate) for v in (items[:truncate] if cut else items)]
        return [*out, "..."] if cut else out
    if isinstance(value, float) or (not isinstance(value, (bool, int)) and hasattr(value, "item")):
        return float(value)
    return value


def message_to_dict(msg: Any, truncate: int | None = None) -> dict[str, Any]:
    """The fields of ``msg`` in declaration order as plain data (see :func:`plain`)."""
    return {name: plain(getattr(msg, name), truncate) for name in msg.get_fields_and_field_types()}


_SEQ_RE = re.compile(r"^sequence<(.+?)(?:,\s*\d+)?>$")
_ARR_RE = re.compile(r"^(.+)\[(\d+)\]$")
_FLOATS = {"float", "double", "float32", "float64"}
_INTS = {"int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "char", "byte"}


def _split_type(field_type: str) -> tuple[str, bool]:
    """``(element type, is_sequence)`` of a rosidl field type string."""
    for rx in (_SEQ_RE, _ARR_RE):
        m = rx.match(field_type)
        if m:
            return m.group(1), True
    return field_type, False


def _message_class(type_name: str) -> Any:
    pkg, _, name = type_name.partition("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _convert(value: Any, elem: str, where: str) -> Any:
    base = re.sub(r"<=\d+$", "", elem)
    if "/" in base:
        if not isinstance(value, dict):
            raise UsageError(f"field '{where}' is a {base} message: give a mapping, got {value!r}")
        return fill_message(_message_class(base)(), value, prefix=f"{where}.")
    if base in _FLOATS:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UsageError(f"field '{where}' is a {base}: got {value!r}")
        return float(value)
    if base in _INTS or base == "octet":
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int):
            raise UsageError(f"field '{where}' is an integer ({base}): got {value!r}")
        return bytes([value]) if base == "octet" else value
    if base == "boolean":
        if not isinstance(value, bool):
            raise UsageError(f"field '{where}' is a boolean (true/false): got {value!r}")
        return value
    if base in ("string", "wstring"):
        if isinstance(value, (dict, list)):
            raise UsageError(f"field '{where}' is a string: got {value!r}")
        return "" if value is None else (str(value).lower() if isinstance(value, bool) else str(value))
    return value


def fill_message(msg: Any, data: Mapping[str, Any] | None, prefix: str = "") -> Any:
    """Set the fields of ``msg`` from the mapping ``data`` (nested mappings for nested messages,
    lists for sequences), converting numbers where the field needs it; returns ``msg``.
    UsageError for an unknown field or a value the field cannot hold."""
    if data is None:
        return msg
    if not isinstance(data, Mapping):
        raise UsageError(f"the request must be a YAML mapping such as \"{{data: true}}\", got {data!r}")
    fields = msg.get_fields_and_field_types()
    for key, value in data.items():
        where = f"{prefix}{key}"
        if key not in fields:
            known = ", ".join(fields) or "none"
            raise UsageError(f"{type(msg).__name__} has no field '{where}'{closest_hint(str(key), fields)} "
                             f"(fields: {known})")
        elem, is_seq = _split_type(fields[key])
        if is_seq:
            if not isinstance(value, (list, tuple)):
                raise UsageError(f"field '{where}' is a sequence ({fields[key]}): give a list, got {value!r}")
            converted: Any = [_convert(v, elem, f"{where}[{i}]") for i, v in enumerate(value)]
            if elem == "octet":
                converted = [bytes(c) for c in converted]
        else:
            converted = _convert(value, elem, where)
        try:
            setattr(msg, key, converted)
        except (AssertionError, TypeError, ValueError) as exc:
            raise UsageError(f"field '{where}' ({fields[key]}): {exc}") from None
    return msg


def refusal(response: Any) -> str | None:
    """Why a service ``response`` is a refusal, or None: a boolean ``success``/``successful``
    field that is false (std_srvs/Trigger, SetBool, ...), with the ``message``/``reason`` text."""
    fields = response.get_fields_and_field_types()
    for flag in ("success", "successful"):
        if fields.get(flag) == "boolean" and not getattr(response, flag):
            for text in ("message", "reason"):
                if fields.get(text) == "string" and getattr(response, text):
                    return str(getattr(response, text))
            return f"{flag} is false"
    return None


# --------------------------------------------------------------------------- topic rates
class RateStats:
    """Receive times of the last ``window`` + 1 messages: the average rate over them and the
    min / max / standard deviation of the periods, as ``ros2 topic hz`` reports them."""

    def __init__(self, window: int = 10000) -> None:
        if window < 1:
            raise UsageError(f"--window must be >= 1, got {window}")
        self.times: deque[float] = deque(maxlen=window + 1)
        self.count = 0

    def add(self, t: float) -> None:
        """One message received at ``t`` [s]."""
        self.times.append(t)
        self.count += 1

    def summary(self) -> dict[str, float] | None:
        """``rate`` [Hz], ``min``/``max``/``std`` of the periods [s] and ``window`` (the number of
        periods), or None before two messages."""
        if len(self.times) < 2:
            return None
        t = list(self.times)
        periods = [b - a for a, b in zip(t, t[1:])]
        mean = (t[-1] - t[0]) / len(periods)
        std = math.sqrt(sum((p - mean) ** 2 for p in periods) / len(periods))
        return {"rate": 1.0 / mean if mean > 0 else math.inf, "min": min(periods), "max": max(periods),
                "std": std, "window": float(len(periods))}

    def line(self) -> str:
        """The report line (``average rate: ...`` and the period statistics)."""
        s = self.summary()
        if s is None:
            return "no period yet (fewer than 2 messages)"
        return (f"average rate: {s['rate']:.3f}\n\tmin: {s['min']:.3f}s max: {s['max']:.3f}s "
                f"std dev: {s['std']:.5f}s window: {int(s['window'])}")
