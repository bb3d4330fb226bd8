"""Shared node plumbing: declared + validated parameters, QoS profiles, help text, main loop.

Every executable of the package is a subclass of :class:`ParamNode` with three class
attributes (``NODE_NAME``, ``DESCRIPTION``, ``PARAMS``) and a ``main`` that calls
:func:`run_node`. That gives all nodes the same behaviour:

* ``<exe> --help`` prints the description and every parameter (type, default, range, meaning)
  without starting ROS;
* parameters are declared with descriptors (type, range, description), validated at start-up
  (a bad parameter file is one clear error line and exit code 2, no traceback) and at run time
  through a parameter callback that rejects bad values with a reason (the old value stays);
* SIGINT and SIGTERM shut the node down cleanly and call :meth:`ParamNode.close`;
* Fast DDS runs with the package's profile ``config/dds/dmp_impedance.xml`` unless
  ``FASTRTPS_DEFAULT_PROFILES_FILE`` / ``FASTDDS_DEFAULT_PROFILES_FILE`` is set
  (:func:`dmp_impedance.resources.apply_dds_profile`).

QoS (the full table with the reasons is docs/QOS.md): publishers of data streams offer
:data:`STREAM_QOS` (reliable: a recorder gets every sample); subscribers on the control path take
:data:`SENSOR_QOS` (best-effort: only the newest sample matters, and a lost one must not hold
later ones back). A reliable publisher serves best-effort and reliable subscribers alike; the
reverse (a reliable subscriber to a best-effort publisher) never matches, so no publisher of the
package offers best-effort.
"""
from __future__ import annotations

import math
import signal
import struct
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable, ClassVar, Sequence

import rclpy
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.exceptions import ParameterUninitializedException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)
from rclpy.serialization import serialize_message
from rclpy.utilities import remove_ros_args

from sensor_msgs.msg import TimeReference

from dmp_impedance import topics
from dmp_impedance.lockstep import GrantBook
from dmp_impedance.resources import apply_dds_profile

# --------------------------------------------------------------------------- QoS profiles
#: Publishers of data streams (joint states, EMG chunks, setpoints, stiffness) and subscribers that
#: must not lose samples (recorder, estimator): reliable, volatile, keep-last 50.
STREAM_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=50,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
#: Commands where only the newest matters (joint commands, torque): reliable, depth 1.
COMMAND_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)
#: Sensor data where only the newest sample matters (the control path's inputs): best-effort,
#: volatile, keep-last 5 (rclpy's ``qos_profile_sensor_data``). A lost sample is simply replaced by
#: the next one; a reliable reader would hold every later sample back until the lost one is repaired.
SENSOR_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=5,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
)
#: Latched configuration/status (robot state, timeouts): reliable, transient local, depth 1.
LATCHED_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)

#: Every link of the lockstep protocol (ticks, the data peers act on, grants; see
#: :mod:`dmp_impedance.lockstep`): reliable, transient local, keep-last 1000. A peer that matches
#: late still gets the tick and the data it must answer (no deadlock at start-up), and no message
#: of a step can be lost. Volatile subscribers (a recorder, a monitor) match these publishers too.
#: The depth bounds what a reliable reader may lag behind: a keep-last writer drops its oldest
#: unacknowledged sample when its history is full (measured: a recorder 0.5 s behind a 1 kHz
#: stream lost 159 joint states with depth 100), so it must exceed every observer's lookahead
#: times the fastest stream: 1000 = 5 x (0.2 s x 1 kHz).
LOCKSTEP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1000,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: /lockstep/grant: the newest grant of each peer is what counts (late joiners get it)
GRANT_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


class ParameterError(ValueError):
    """A parameter value was rejected; the message names the parameter and the reason."""


# --------------------------------------------------------------------------- parameters
_TYPE_OF_DEFAULT = {
    bool: ParameterType.PARAMETER_BOOL,
    int: ParameterType.PARAMETER_INTEGER,
    float: ParameterType.PARAMETER_DOUBLE,
    str: ParameterType.PARAMETER_STRING,
}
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


def _value(p: Parameter) -> Any:
    v = p.value
    if v is None:  # NOT_SET (e.g. an empty list sent through the parameter service)
        return []
    if isinstance(v, (list, tuple)) or hasattr(v, "tolist"):
        return list(v)
    return v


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
        self.params: dict[str, Any] = {n: self._current(n) for n in self._specs}
        for name, value in self.params.items():
            reason = self._specs[name].validate(value)
            if reason:
                raise ParameterError(f"parameter '{name}' {reason}")
        reason = self.check_parameters(self.params)
        if reason:
            raise ParameterError(reason)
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

    def _reject_parameters(self, reason: str) -> SetParametersResult:
        """A refused parameter change: the caller gets the reason, the log shows it (at most
        once per second; not counted with the rejected messages in :attr:`rejections`)."""
        self.parameter_rejections += 1
        self._warn_throttled("parameters", f"parameter change rejected ({self.parameter_rejections} "
                                           f"so far): {reason}", 1.0)
        return SetParametersResult(successful=False, reason=reason)

    # -- parameter callbacks ---------------------------------------------------------------
    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        candidate = dict(self.params)
        for p in parameters:
            spec = self._specs.get(p.name)
            if spec is None:
                continue  # use_sim_time and other rclpy-owned parameters
            value = _value(p)
            reason = spec.validate(value)
            if reason:
                return self._reject_parameters(f"parameter '{p.name}' {reason}")
            candidate[p.name] = value
        reason = self.check_parameters(candidate)
        if reason:
            return self._reject_parameters(reason)
        return SetParametersResult(successful=True)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        changed = {p.name: _value(p) for p in parameters if p.name in self._specs}
        if changed:
            self.params.update(changed)
            self.on_parameters_changed(changed)


# --------------------------------------------------------------------------- entry point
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


#: Longest a node's executor waits in one ``spin_once``: the latency with which SIGINT/SIGTERM
#: are noticed (see :func:`install_shutdown_signals`). s.
SPIN_TIMEOUT_S = 0.1


def name_native_thread() -> None:
    """Give the calling OS thread its Python thread name (``top -H``, /proc/<pid>/task/*/comm).

    Python 3.11 does not do this itself (3.14 does); Linux only, at most 15 bytes, a no-op elsewhere.
    """
    try:
        with open(f"/proc/self/task/{threading.get_native_id()}/comm", "w") as f:
            f.write(threading.current_thread().name[:15])
    except OSError:
        pass


#: set by SIGINT/SIGTERM when the spin loop of :func:`run_node` ends the node itself (see below)
STOP_REQUESTED = threading.Event()


def install_shutdown_signals(graceful: bool = False) -> None:
    """SIGINT and SIGTERM shut the default rclpy context down, from the main thread.

    With ``graceful``, a signal only sets :data:`STOP_REQUESTED`: :func:`run_node`'s loop ends
    at its next wake-up, closes the node and then shuts the context down, so no callback ever
    runs on a context that is gone (rclpy's EventsExecutor, used in lockstep, logs such a
    callback's failure as FATAL instead of raising it to the loop).

    rclpy's own handlers (``SignalHandlerOptions.ALL``) run in a separate C++ thread that
    triggers every executor's SIGINT guard condition. When a spin loop ends because the context
    went down and its executor is destroyed while that thread is still triggering, the thread
    writes to a freed guard condition: a SIGSEGV on about 1 in 60 SIGINT stops under load
    (core dump: ``rcl_trigger_guard_condition`` in rclpy's signal thread, with the main thread
    finalizing a bag). Python-level handlers run in the main thread between bytecodes, so no
    executor is ever torn down under them; a wait in progress notices the shutdown at its
    next timeout (:data:`SPIN_TIMEOUT_S`). A second signal during shutdown is ignored.
    """
    def shutdown(_signum: int, _frame: Any) -> None:
        STOP_REQUESTED.set()
        if not graceful:
            rclpy.try_shutdown()

    signal.signal(signal.SIGINT, shutdown)
    signal.signal(signal.SIGTERM, shutdown)


def run_node(node_cls: type[ParamNode], argv: Sequence[str] | None = None, *,
             threads: int = 1, spin: Callable[[Any], None] | None = None) -> int:
    """Run ``node_cls`` until SIGINT/SIGTERM; return the process exit code.

    ``--help`` prints :func:`help_text` without starting ROS. A :class:`ParameterError` at
    start-up is reported as one line on stderr with exit code 2.
    """
    argv = list(sys.argv if argv is None else argv)
    exe = argv[0].rsplit("/", 1)[-1] if argv else node_cls.NODE_NAME
    user_args = remove_ros_args(args=argv)[1:]
    if "-h" in user_args or "--help" in user_args:
        print(help_text(node_cls, exe))
        return 0
    if user_args:
        print(f"{exe}: error: unexpected arguments {user_args} (use --ros-args -p name:=value)",
              file=sys.stderr)
        return 2
    apply_dds_profile()   # the package's Fast DDS profile unless the user chose one
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    install_shutdown_signals(graceful=spin is None)
    node: ParamNode | None = None
    code = 0
    try:
        node = node_cls()
        if spin is not None:
            spin(node)
        else:
            executor = node.make_executor() if threads <= 1 else MultiThreadedExecutor(threads)
            executor.add_node(node)
            while node.context.ok() and not (node.finished or STOP_REQUESTED.is_set()):
                try:
                    executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
                except (KeyboardInterrupt, ExternalShutdownException):
                    raise
                except Exception as exc:  # noqa: BLE001 - a malformed message or callback error
                    if not node.context.ok():
                        break
                    # e.g. rclpy cannot convert a malformed message off the wire: log it
                    # (throttled, counted) and keep serving instead of dying
                    node.reject("executor", f"{type(exc).__name__}: {exc}")
    except ParameterError as exc:
        print(f"{exe}: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # SIGINT/SIGTERM shut the rclpy context down while the executor or a callback was using
        # it ("context is invalid", "context is not valid"): a normal shutdown, not a crash.
        # Anything raised while the context is still up propagates.
        if node is None or node.context.ok():
            raise
    finally:
        if node is not None:
            try:
                node.close()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return code


# --------------------------------------------------------------------------- lockstep
_TIME = struct.Struct("<iI")                    # builtin_interfaces/Time in CDR (little-endian)
_U32 = struct.Struct("<I")
_SENTINEL_UNTIL = (0x5EC0_0001, 0x1A2B_3C4D)    # distinct values that occur nowhere else
_SENTINEL_OUTPUT = (0x5EC0_0002, 0x2B3C_4D5E)

def lockstep_executor(context: Any = None) -> Any:
    """The executor of lockstep nodes: rclpy's EventsExecutor (C++ event queue).

    A lockstep run is a chain of message round trips, so the cost per callback sets its speed.
    Measured here (rclpy 7.1.6, two processes, JointState ping-pong, reliable transient local):
    round trip p50 214 us with the EventsExecutor against 749 us with the SingleThreadedExecutor.
    """
    return EventsExecutor(context=context)

class LockstepLink:
    """A node's end of the lockstep protocol (:mod:`dmp_impedance.lockstep`).

    Publishes this node's grants on ``/lockstep/grant`` (unless ``publish`` is false: the time
    master only listens) and keeps the newest grant of each peer in ``upstream`` (a
    :class:`GrantBook`); ``on_grant`` is called after a grant changed the book. The grant
    subscription is created on ``sub_node`` (default: ``node``), e.g. a node spun by the thread
    that waits for the grants.
    """

    def __init__(self, node: Node, upstream: Sequence[str] = (), *, observers: Sequence[str] = (),
                 publish: bool = True, sub_node: Node | None = None,
                 on_grant: Callable[[], None] | None = None) -> None:
        self.name = node.get_name()
        self.book = GrantBook(upstream, observers)
        self.on_grant = on_grant
        self.granted_ns = -1
        # the grant as serialized bytes with its two stamps written in place (publishing bytes
        # costs a fraction of converting a message object, and a grant goes out every step)
        sample = TimeReference(source=self.name)
        sample.header.frame_id = self.name
        sample.header.stamp.sec, sample.header.stamp.nanosec = _SENTINEL_UNTIL
        sample.time_ref.sec, sample.time_ref.nanosec = _SENTINEL_OUTPUT
        self._buf = bytearray(serialize_message(sample))
        self._until_at = self._buf.find(_TIME.pack(*_SENTINEL_UNTIL))
        self._output_at = self._buf.find(_TIME.pack(*_SENTINEL_OUTPUT))
        if min(self._until_at, self._output_at) < 0:
            raise RuntimeError("lockstep grant template: stamps not found in the serialized sample")
        self.pub = node.create_publisher(TimeReference, topics.LOCKSTEP_GRANT, GRANT_QOS) if publish else None
        if self.book:
            (sub_node or node).create_subscription(TimeReference, topics.LOCKSTEP_GRANT, self._on_grant,
                                                   LOCKSTEP_QOS, raw=True)

    def _on_grant(self, raw: bytes) -> None:
        """A grant as CDR bytes: header.stamp (until), frame_id, time_ref (output), source."""
        try:
            sec, nanosec = _TIME.unpack_from(raw, 4)
            r = (12 + _U32.unpack_from(raw, 12)[0] + 3) & ~3      # after frame_id, aligned to 4
            out_sec, out_nanosec = _TIME.unpack_from(raw, 4 + r)
            length = _U32.unpack_from(raw, 12 + r)[0]
            source = raw[16 + r:15 + r + length].decode()
        except (struct.error, UnicodeDecodeError):
            return   # not a grant of this protocol
        if (self.book.update(source, sec * 1_000_000_000 + nanosec, out_sec * 1_000_000_000 + out_nanosec)
                and self.on_grant is not None):
            self.on_grant()

    def grant(self, until_ns: int, output_ns: int = 0) -> None:
        """Announce: done with every instant <= ``until_ns``; newest output stamped ``output_ns``."""
        if self.pub is None or until_ns <= self.granted_ns:
            return
        self.granted_ns = until_ns
        _TIME.pack_into(self._buf, self._until_at, *divmod(int(until_ns), 1_000_000_000))
        _TIME.pack_into(self._buf, self._output_at, *divmod(int(output_ns), 1_000_000_000))
        self.pub.publish(bytes(self._buf))

