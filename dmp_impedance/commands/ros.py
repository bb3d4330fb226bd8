"""``dmp-impedance ros ...``: the ROS 2 CLI verbs this package's users need, on rclpy alone
(ros2cli is not on PyPI).

* ``call SERVICE [TYPE] [REQUEST_YAML]``   like ``ros2 service call``; TYPE from the graph when
  omitted, the request from a YAML mapping (``"{data: true}"``); prints the response as YAML;
* ``param get NODE NAME`` / ``param set NODE NAME VALUE`` / ``param list NODE`` /
  ``param dump NODE``   like ``ros2 param``, through the node's rcl_interfaces parameter
  services; VALUE is YAML (``0.8``, ``true``, ``[1, 2]``, text), an integer is sent as a double
  where the node declared a double; ``dump`` prints a ``--params-file`` file;
* ``topic echo TOPIC [TYPE] [--count N]``   each message as YAML with ``---`` after it, QoS
  matched to the publishers (reliability, durability: latched topics work);
* ``topic hz TOPIC [--window N] [--duration S]``   average rate, min/max/std of the periods;
* ``topic list [-t] [-a]``, ``service list [-t] [-a]``, ``node list [-a]`` (hidden names with ``-a``).

Exit codes: 0 success; 1 a call refused (``success``/``successful`` false: the node's reason is
printed) or a node/service/topic/parameter not found within ``--timeout`` (default 5 s); 2 a
usage error (bad arguments, unparseable YAML, unknown type or field). One error line, never a
traceback. The verbs run as a hidden node (``_dmp_impedance_ros_<pid>``) on the domain and
discovery range of the environment (``ROS_DOMAIN_ID``, ``ROS_AUTOMATIC_DISCOVERY_RANGE``) with
the package's Fast DDS profile, like the nodes. The rclpy-free parts are
:mod:`dmp_impedance.ros_tools`.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Callable, Iterable

from dmp_impedance.ros_tools import UsageError

DEFAULT_TIMEOUT_S = 5.0
#: how long the list verbs discover at least [s]: a participant whose discovery reply was lost
#: (measured here under load: 1 run in 3) appears with its next announcement, Fast DDS's default
#: period is 3 s
LIST_SPIN_TIME_S = 3.0


def _error(text: str) -> Exception:
    from dmp_impedance.cli import CliError

    return CliError(text)


def _absolute(name: str, what: str) -> str:
    """``name`` as a fully qualified ROS name (a leading ``/`` added); UsageError if invalid."""
    from rclpy.exceptions import NameValidationException
    from rclpy.validate_full_topic_name import validate_full_topic_name

    full = name if name.startswith("/") else f"/{name}"
    try:
        validate_full_topic_name(full, is_service=what == "service")
    except NameValidationException as exc:
        raise UsageError(f"'{name}' is not a valid {what} name: {str(exc).splitlines()[0]}") from None
    return full


def _hint(name: str, known: Iterable[str]) -> str:
    from dmp_impedance.suggest import closest_hint

    return closest_hint(name, known)


class Session:
    """One hidden rclpy node with its executor, on the environment's domain (with the package's
    Fast DDS profile); closed by ``with``."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from dmp_impedance.resources import apply_dds_profile

        apply_dds_profile()   # before the first participant: Fast DDS reads it once
        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(args=[], context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(f"_dmp_impedance_ros_{os.getpid()}", context=self.context,
                                      start_parameter_services=False, enable_rosout=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc: object) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)

    def spin_until(self, cond: Callable[[], bool], timeout: float) -> bool:
        """Spin until ``cond()`` holds (True) or ``timeout`` s have passed (False)."""
        end = time.monotonic() + timeout
        while True:
            if cond():
                return True
            left = end - time.monotonic()
            if left <= 0:
                return False
            self.executor.spin_once(timeout_sec=min(0.05, left))

    def settled(self, snapshot: Callable[[], Any], spin_time: float, timeout: float) -> Any:
        """``snapshot()`` of the graph once discovery has settled: after at least ``spin_time`` s
        and 1 s without a change (at most ``spin_time + timeout`` s)."""
        start = time.monotonic()
        last, changed = snapshot(), start
        while True:
            now = time.monotonic()
            if (now - start >= spin_time and now - changed >= 1.0) or now - start >= spin_time + timeout:
                return last
            self.executor.spin_once(timeout_sec=0.05)
            cur = snapshot()
            if cur != last:
                last, changed = cur, time.monotonic()

    def call(self, srv_type: Any, service: str, request: Any, timeout: float) -> Any:
        """Call ``service`` and return the response; CliError when it does not appear or answer
        within ``timeout`` s."""
        client = self.node.create_client(srv_type, service)
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                known = [n for n, _ in self.node.get_service_names_and_types()]
                raise _error(f"service {service} not available within {timeout:g} s{_hint(service, known)}")
            future = client.call_async(request)
            self.spin_until(future.done, timeout)
            if not future.done():
                raise _error(f"service {service} did not answer within {timeout:g} s")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def service_types(self, service: str, timeout: float) -> list[str]:
        """The types of ``service`` once it appears in the graph; CliError after ``timeout`` s."""
        found: dict[str, list[str]] = {}

        def look() -> bool:
            found.update(self.node.get_service_names_and_types())
            return service in found

        if not self.spin_until(look, timeout):
            raise _error(f"service {service} not found within {timeout:g} s{_hint(service, found)}")
        return found[service]

    def publishers(self, topic: str, timeout: float) -> list[Any]:
        """The publishers of ``topic`` once there is one; CliError after ``timeout`` s."""
        pubs: list[Any] = []

        def look() -> bool:
            pubs[:] = self.node.get_publishers_info_by_topic(topic)
            return bool(pubs)

        if not self.spin_until(look, timeout):
            known = [n for n, _ in self.node.get_topic_names_and_types()]
            raise _error(f"topic {topic} not found (no publisher within {timeout:g} s){_hint(topic, known)}")
        return pubs


# --------------------------------------------------------------------------- call
def run_call(args: argparse.Namespace) -> int:
    """``call SERVICE [TYPE] [REQUEST_YAML]``: one request, the response printed as YAML; exit 1
    if the response says ``success: false`` (or ``successful``)."""
    from dmp_impedance import ros_tools

    extra = list(args.rest)
    if len(extra) > 2:
        raise UsageError(f"too many arguments: {extra[2:]} (call SERVICE [TYPE] [REQUEST_YAML])")
    type_name = extra.pop(0) if extra and ros_tools.looks_like_type(extra[0]) else None
    if len(extra) > 1:
        raise UsageError(f"'{extra[0]}' is not a service type (call SERVICE [TYPE] [REQUEST_YAML])")
    request_data = ros_tools.parse_yaml(extra[0], "the request") if extra else None
    if request_data is not None and not isinstance(request_data, dict):
        raise UsageError(f"the request must be a YAML mapping such as \"{{data: true}}\", got {extra[0]!r}")
    service = _absolute(args.service, "service")
    srv_type = ros_tools.resolve_type(type_name, "srv") if type_name else None
    if srv_type is not None:
        request = ros_tools.fill_message(srv_type.Request(), request_data)
    with Session() as s:
        if srv_type is None:
            types = s.service_types(service, args.timeout)
            if len(types) != 1:
                raise UsageError(f"service {service} has several types {types}: give TYPE")
            srv_type = ros_tools.resolve_type(types[0], "srv")
            request = ros_tools.fill_message(srv_type.Request(), request_data)
        response = s.call(srv_type, service, request, args.timeout)
    print(ros_tools.to_yaml(ros_tools.message_to_dict(response)))
    reason = ros_tools.refusal(response)
    if reason is not None:
        raise _error(f"{service} refused the request: {reason}")
    return 0


# --------------------------------------------------------------------------- param
class ParamClient:
    """The rcl_interfaces parameter services of one node."""

    def __init__(self, session: Session, node: str, timeout: float) -> None:
        self.s = session
        self.node = node
        self.timeout = timeout
        self._wait()

    def _wait(self) -> None:
        service = f"{self.node}/get_parameters"

        def look() -> bool:
            return any(n == service for n, _ in self.s.node.get_service_names_and_types())

        if not self.s.spin_until(look, self.timeout):
            known = self.s.node.get_fully_qualified_node_names()
            raise _error(f"node {self.node} not found (no {service} service within {self.timeout:g} s)"
                         f"{_hint(self.node, known)}")

    def _call(self, srv: Any, suffix: str, request: Any) -> Any:
        return self.s.call(srv, f"{self.node}/{suffix}", request, self.timeout)

    def names(self) -> list[str]:
        from rcl_interfaces.srv import ListParameters

        return sorted(self._call(ListParameters, "list_parameters", ListParameters.Request()).result.names)

    def describe(self, names: list[str]) -> list[Any]:
        """Descriptors of ``names`` (an empty list if one of them is not declared)."""
        from rcl_interfaces.srv import DescribeParameters

        return list(self._call(DescribeParameters, "describe_parameters",
                               DescribeParameters.Request(names=names)).descriptors)

    def get(self, names: list[str]) -> list[Any]:
        """ParameterValues of ``names`` (an empty list if one of them is unset or not declared)."""
        from rcl_interfaces.srv import GetParameters

        return list(self._call(GetParameters, "get_parameters", GetParameters.Request(names=names)).values)

    def set(self, name: str, ptype: int, value: Any) -> Any:
        from rcl_interfaces.msg import Parameter, ParameterValue
        from rcl_interfaces.srv import SetParameters

        from dmp_impedance.ros_tools import VALUE_FIELDS

        pv = ParameterValue(type=ptype, **{VALUE_FIELDS[ptype]: value})
        req = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
        results = self._call(SetParameters, "set_parameters", req).results
        if len(results) != 1:
            raise _error(f"{self.node}/set_parameters answered {len(results)} results for 1 parameter")
        return results[0]

    def descriptor(self, name: str) -> Any:
        """The descriptor of ``name``; CliError (exit 1) if the node has no such parameter."""
        found = self.describe([name])
        if not found:
            raise _error(f"node {self.node} has no parameter '{name}'{_hint(name, self.names())}")
        return found[0]


def run_param_get(args: argparse.Namespace) -> int:
    """``param get NODE NAME``: the value as one line of YAML (``[]`` for an unset array)."""
    from dmp_impedance import ros_tools

    node = _absolute(args.node, "node")
    with Session() as s:
        pc = ParamClient(s, node, args.timeout)
        values = pc.get([args.name])
        if values:
            value = ros_tools.parameter_value_to_python(values[0])
        else:
            desc = pc.descriptor(args.name)     # exit 1 when undeclared
            value = [] if int(desc.type) in ros_tools.ARRAY_TYPES else None
    print(ros_tools.to_flow_yaml(value))
    return 0


def run_param_set(args: argparse.Namespace) -> int:
    """``param set NODE NAME VALUE``: exit 1 with the node's reason when it refuses the value."""
    from dmp_impedance import ros_tools

    raw = ros_tools.parse_yaml_value(args.value)
    ros_tools.to_parameter_value(raw)          # usage errors before any ROS traffic
    node = _absolute(args.node, "node")
    with Session() as s:
        pc = ParamClient(s, node, args.timeout)
        desc = pc.descriptor(args.name)
        ptype, value = ros_tools.to_parameter_value(raw, int(desc.type))
        result = pc.set(args.name, ptype, value)
    if not result.successful:
        raise _error(f"setting {args.name} on {node} was refused: {result.reason or 'no reason given'}")
    print("Set parameter successful")
    return 0


def run_param_list(args: argparse.Namespace) -> int:
    """``param list NODE``: the declared parameter names, sorted, one per line."""
    node = _absolute(args.node, "node")
    with Session() as s:
        names = ParamClient(s, node, args.timeout).names()
    for n in names:
        print(n)
    return 0


def run_param_dump(args: argparse.Namespace) -> int:
    """``param dump NODE``: every parameter as a ``--params-file`` file on stdout (an unset
    array parameter as ``[]``, the form of the package's goal files)."""
    from dmp_impedance import ros_tools

    node = _absolute(args.node, "node")
    with Session() as s:
        pc = ParamClient(s, node, args.timeout)
        names = pc.names()
        values = pc.get(names)
        if len(values) != len(names):        # one of them unset: the service answers [] for all
            values = [(pc.get([n]) or [None])[0] for n in names]
        descs = pc.describe(names) if None in values else []
    out: dict[str, Any] = {}
    for i, (name, v) in enumerate(zip(names, values)):
        if v is not None:
            out[name] = ros_tools.parameter_value_to_python(v)
        elif descs and int(descs[i].type) in ros_tools.ARRAY_TYPES:
            out[name] = []
    print(ros_tools.dump_document(node, out))
    return 0


# --------------------------------------------------------------------------- topic
def _matching_qos(publishers: list[Any], depth: int) -> Any:
    """A subscription QoS every publisher serves: reliable / transient local only when all of
    them offer it (as ``ros2 topic echo`` chooses)."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    profiles = [p.qos_profile for p in publishers]
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in profiles)
    latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in profiles)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def _topic_type(publishers: list[Any], topic: str, given: str | None) -> Any:
    from dmp_impedance.ros_tools import resolve_type

    if given:
        return resolve_type(given, "msg")
    types = sorted({p.topic_type for p in publishers})
    if len(types) != 1:
        raise UsageError(f"topic {topic} has several types {types}: give TYPE")
    return resolve_type(types[0], "msg")


def _select(data: Any, field: str | None) -> Any:
    if not field:
        return data
    for part in field.split("."):
        if not isinstance(data, dict) or part not in data:
            known = list(data) if isinstance(data, dict) else []
            raise UsageError(f"the message has no field '{field}'{_hint(part, known)}")
        data = data[part]
    return data


def run_topic_echo(args: argparse.Namespace) -> int:
    """``topic echo TOPIC [TYPE]``: each message as YAML followed by ``---``; ``--count N``
    stops after N messages, Ctrl-C ends it (exit 0)."""
    from dmp_impedance import ros_tools

    if args.count is not None and args.count < 1:
        raise UsageError(f"--count must be >= 1, got {args.count}")
    if args.type:
        ros_tools.resolve_type(args.type, "msg")
    topic = _absolute(args.topic, "topic")
    truncate = None if args.full_length or args.truncate_length <= 0 else args.truncate_length
    with Session() as s:
        pubs = s.publishers(topic, args.timeout)
        msg_type = _topic_type(pubs, topic, args.type)
        seen = [0]
        if args.field:   # check the field before the first message
            _select(ros_tools.message_to_dict(msg_type()), args.field)

        def on_msg(msg: Any) -> None:
            if args.count is not None and seen[0] >= args.count:
                return
            seen[0] += 1
            data = _select(ros_tools.message_to_dict(msg, truncate), args.field)
            text = ros_tools.to_yaml(data) if isinstance(data, (dict, list)) else ros_tools.to_flow_yaml(data)
            sys.stdout.write(f"{text}\n---\n")
            sys.stdout.flush()

        s.node.create_subscription(msg_type, topic, on_msg, _matching_qos(pubs, 10))
        try:
            while args.count is None or seen[0] < args.count:
                s.executor.spin_once(timeout_sec=0.1)
        except KeyboardInterrupt:
            pass
    return 0


def run_topic_hz(args: argparse.Namespace) -> int:
    """``topic hz TOPIC``: the receive rate (from the middleware's reception time of each sample),
    reported every second over the last ``--window`` messages; ``--duration S`` stops after S s
    with a final report (exit 1 if fewer than two messages came), else Ctrl-C ends it."""
    from dmp_impedance.ros_tools import RateStats

    if args.duration is not None and args.duration <= 0:
        raise UsageError(f"--duration must be > 0, got {args.duration}")
    stats = RateStats(args.window)
    topic = _absolute(args.topic, "topic")
    with Session() as s:
        pubs = s.publishers(topic, args.timeout)
        msg_type = _topic_type(pubs, topic, args.type)
        # the middleware's reception time of each sample (rmw_message_info_t.received_timestamp,
        # system clock [ns]), not when this process's executor got to it: a CLI that a loaded
        # machine starves takes a burst late but still reports the rate at which the samples came
        def on_sample(_raw: bytes, info: Any) -> None:
            stats.add(info["received_timestamp"] * 1e-9)

        # rclpy passes the MessageInfo to a callback of two parameters (its stubs know only one)
        s.node.create_subscription(msg_type, topic, on_sample, _matching_qos(pubs, 100),  # type: ignore[arg-type]
                                   raw=True)
        start = time.monotonic()
        next_report = start + 1.0
        try:
            while args.duration is None or time.monotonic() - start < args.duration:
                s.executor.spin_once(timeout_sec=0.02)
                if time.monotonic() >= next_report:
                    next_report += 1.0
                    if stats.summary() is not None:
                        print(stats.line(), flush=True)
        except KeyboardInterrupt:
            pass
    if stats.summary() is None:
        raise _error(f"fewer than 2 messages on {topic} in {time.monotonic() - start:.1f} s")
    if args.duration is not None:
        print(stats.line())
    return 0


def run_topic_list(args: argparse.Namespace) -> int:
    """``topic list [-t] [-a]``: every topic in the graph (with its types; hidden ones, a name
    part starting with ``_``, only with ``--all``)."""
    return _list_graph(args, lambda node: node.get_topic_names_and_types())


def run_service_list(args: argparse.Namespace) -> int:
    """``service list [-t] [-a]``: every service in the graph (with its types; hidden ones, a name
    part starting with ``_``, only with ``--all``)."""
    return _list_graph(args, lambda node: node.get_service_names_and_types())


def _list_graph(args: argparse.Namespace, query: Callable[[Any], list[tuple[str, list[str]]]]) -> int:
    """Print ``name`` (or ``name [types]`` with ``-t``) of each entry of ``query(node)`` once the
    graph has settled; hidden names only with ``-a``."""
    from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

    with Session() as s:
        entries = s.settled(lambda: sorted(query(s.node)), args.spin_time, args.timeout)
    for name, types in entries:
        if args.all or not topic_or_service_is_hidden(name):
            print(f"{name} [{', '.join(types)}]" if args.show_types else name)
    return 0


def run_node_list(args: argparse.Namespace) -> int:
    """``node list [-a]``: the fully qualified names of the nodes in the graph (hidden ones,
    ``_name``, only with ``--all``)."""
    with Session() as s:
        own = s.node.get_fully_qualified_name()
        nodes = s.settled(lambda: sorted(s.node.get_fully_qualified_node_names()), args.spin_time, args.timeout)
    for n in nodes:
        if n != own and (args.all or not n.rsplit("/", 1)[-1].startswith("_")):
            print(n)
    return 0


# --------------------------------------------------------------------------- argparse
def run(args: argparse.Namespace) -> int:
    """Run the chosen verb: usage errors exit 2, a refusal or a timeout 1, never a traceback."""
    from dmp_impedance.cli import CliError

    if getattr(args, "timeout", DEFAULT_TIMEOUT_S) <= 0:
        raise UsageError(f"--timeout must be > 0, got {args.timeout}")
    try:
        return int(args.ros_func(args))
    except (CliError, UsageError, KeyboardInterrupt):
        raise
    except Exception as exc:  # noqa: BLE001 - rclpy raises plain exceptions (RCLError, ...)
        raise CliError(f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}") from None


def register(subparsers: argparse._SubParsersAction) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--timeout", type=float, default=DEFAULT_TIMEOUT_S, metavar="S",
                        help=f"how long to wait for the node/service/topic and for an answer "
                             f"(default {DEFAULT_TIMEOUT_S:g} s)")
    listing = argparse.ArgumentParser(add_help=False, parents=[common])
    listing.add_argument("--spin-time", type=float, default=LIST_SPIN_TIME_S, metavar="S",
                         help=f"discover for at least this long (default {LIST_SPIN_TIME_S:g} s: Fast DDS "
                              "re-announces participants every 3 s, so one whose first answer was lost "
                              "shows up within that), then until 1 s passes without a change")

    p = subparsers.add_parser(
        "ros", help="ROS 2 CLI verbs on rclpy: call, param, topic, node (where ros2cli is absent)",
        description="The ros2 CLI verbs this package's users need, built on rclpy: service calls, "
        "parameters, topic echo/hz/list, node list. They honour ROS_DOMAIN_ID and "
        "ROS_AUTOMATIC_DISCOVERY_RANGE and use the package's Fast DDS profile. Exit codes: 0 success, "
        "1 refused or not found within --timeout, 2 usage error.")
    sub = p.add_subparsers(dest="ros_command", metavar="VERB", required=True)

    call = sub.add_parser("call", parents=[common], help="call a service (like 'ros2 service call')",
                          description="Call SERVICE once and print the response as YAML. TYPE (e.g. "
                          "std_srvs/srv/Trigger) is looked up in the graph when omitted; REQUEST_YAML is a "
                          "mapping of the request fields, e.g. \"{data: true}\". Exit 1 when the response "
                          "has success (or successful) false.")
    call.add_argument("service", metavar="SERVICE")
    call.add_argument("rest", nargs="*", metavar="[TYPE] [REQUEST_YAML]")
    call.set_defaults(ros_func=run_call)

    param = sub.add_parser("param", help="get/set/list/dump node parameters (like 'ros2 param')",
                           description="Node parameters through the node's rcl_interfaces services.")
    psub = param.add_subparsers(dest="param_command", metavar="ACTION", required=True)
    get = psub.add_parser("get", parents=[common], help="print a parameter's value",
                          description="Print the value of NAME on NODE as one line of YAML.")
    get.add_argument("node", metavar="NODE")
    get.add_argument("name", metavar="NAME")
    get.set_defaults(ros_func=run_param_get)
    set_ = psub.add_parser("set", parents=[common], help="set a parameter (VALUE as YAML)",
                           description="Set NAME on NODE to VALUE, parsed as YAML like 'ros2 param set' "
                           "(0.8, true, \"[0.85]\", text). Exit 1 with the node's reason when it refuses.")
    set_.add_argument("node", metavar="NODE")
    set_.add_argument("name", metavar="NAME")
    set_.add_argument("value", metavar="VALUE")
    set_.set_defaults(ros_func=run_param_set)
    lst = psub.add_parser("list", parents=[common], help="list a node's parameter names")
    lst.add_argument("node", metavar="NODE")
    lst.set_defaults(ros_func=run_param_list)
    dump = psub.add_parser("dump", parents=[common], help="print every parameter as a --params-file file",
                           description="Print every parameter of NODE in the 'node: ros__parameters:' form "
                           "that --params-file reads back.")
    dump.add_argument("node", metavar="NODE")
    dump.set_defaults(ros_func=run_param_dump)

    topic = sub.add_parser("topic", help="echo, hz, list (like 'ros2 topic')",
                           description="Topics: echo messages, measure rates, list.")
    tsub = topic.add_subparsers(dest="topic_command", metavar="ACTION", required=True)
    echo = tsub.add_parser("echo", parents=[common], help="print messages as YAML",
                           description="Print each message of TOPIC as YAML, '---' after each. TYPE comes "
                           "from the graph unless given; the QoS matches the publishers' reliability and "
                           "durability, so latched topics deliver their last message.")
    echo.add_argument("topic", metavar="TOPIC")
    echo.add_argument("type", nargs="?", metavar="TYPE")
    echo.add_argument("--count", "-n", type=int, metavar="N", help="stop after N messages")
    echo.add_argument("--field", metavar="F", help="print only this field (dots for nested fields)")
    echo.add_argument("--truncate-length", type=int, default=128, metavar="L",
                      help="cut arrays and strings longer than L (default 128)")
    echo.add_argument("--full-length", action="store_true", help="never cut arrays and strings")
    echo.set_defaults(ros_func=run_topic_echo)
    hz = tsub.add_parser("hz", parents=[common], help="measure a topic's rate",
                         description="Report the average receive rate of TOPIC (by the middleware's reception "
                         "time of each sample) and the min/max/std of the periods every second over the last "
                         "--window messages.")
    hz.add_argument("topic", metavar="TOPIC")
    hz.add_argument("type", nargs="?", metavar="TYPE")
    hz.add_argument("--window", "-w", type=int, default=10000, metavar="N",
                    help="periods the statistics cover (default 10000)")
    hz.add_argument("--duration", type=float, metavar="S", help="stop after S seconds with a final report")
    hz.set_defaults(ros_func=run_topic_hz)
    tl = tsub.add_parser("list", parents=[listing], help="list topics")
    tl.add_argument("-t", "--show-types", action="store_true", help="with their types")
    tl.add_argument("-a", "--all", action="store_true", help="include hidden topics (a part starting with _)")
    tl.set_defaults(ros_func=run_topic_list)

    service = sub.add_parser("service", help="list services (like 'ros2 service list')")
    ssub = service.add_subparsers(dest="service_command", metavar="ACTION", required=True)
    sl = ssub.add_parser("list", parents=[listing], help="list services")
    sl.add_argument("-t", "--show-types", action="store_true", help="with their types")
    sl.add_argument("-a", "--all", action="store_true", help="include hidden services (a part starting with _)")
    sl.set_defaults(ros_func=run_service_list)

    node = sub.add_parser("node", help="list nodes (like 'ros2 node list')")
    nsub = node.add_subparsers(dest="node_command", metavar="ACTION", required=True)
    nl = nsub.add_parser("list", parents=[listing], help="list nodes")
    nl.add_argument("-a", "--all", action="store_true", help="include hidden nodes (names starting with _)")
    nl.set_defaults(ros_func=run_node_list)

    p.set_defaults(func=run)
