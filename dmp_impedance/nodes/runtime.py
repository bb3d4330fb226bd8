"""The main loop of every node: :func:`run_node`, shutdown signals and the guarded spin.

* SIGINT and SIGTERM shut the node down cleanly and call :meth:`ParamNode.close`;
* every executor wake-up of a node goes through one error guard (:func:`spin_once_guarded`):
  a callback error while the context is up (e.g. a malformed message rclpy cannot convert) is
  logged, throttled and counted, and the node keeps serving. Nodes with their own spin function
  (fake_baxter, bag_recorder, bag_player) call :func:`spin_until_stopped` or
  :func:`spin_once_guarded` too;
* Fast DDS runs with the package's profile ``config/dds/dmp_impedance.xml`` unless
  ``FASTRTPS_DEFAULT_PROFILES_FILE`` / ``FASTDDS_DEFAULT_PROFILES_FILE`` is set
  (:func:`dmp_impedance.resources.apply_dds_profile`);
* SROS2: the node runs in its enclave ``/dmp_impedance/<node name>`` unless the command line
  names one (``--ros-args --enclave ...``); when ROS 2 security is requested but cannot run (the
  PyPI wheels' Fast DDS has no DDS-Security, a keystore without the enclave), the node exits
  with one line and exit code 2 (:mod:`dmp_impedance.security`).
"""
from __future__ import annotations

import faulthandler
import signal
import sys
import threading
from typing import Any, Callable, Sequence

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from dmp_impedance.nodes.params import ParameterError, ParamNode, help_text, params_file_problem, params_files
from dmp_impedance.resources import apply_dds_profile
from dmp_impedance.security import SecurityUnavailable, checked, with_enclave

#: Longest a node's executor waits in one ``spin_once``: the latency with which SIGINT/SIGTERM
#: are noticed (see :func:`install_shutdown_signals`). s.
SPIN_TIMEOUT_S = 0.1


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
             threads: int = 1, spin: Callable[[Any], None] | None = None,
             graceful: bool | None = None) -> int:
    """Run ``node_cls`` until SIGINT/SIGTERM; return the process exit code.

    ``--help`` prints :func:`help_text` without starting ROS. A :class:`ParameterError` at
    start-up, and ROS 2 security that was requested but cannot run
    (:class:`~dmp_impedance.security.SecurityUnavailable`), are reported as one line on stderr
    with exit code 2. ``spin`` replaces the default
    loop (:func:`spin_until_stopped` on :meth:`ParamNode.make_executor`) for a node that needs its
    own executor or pacing; it spins through :func:`spin_until_stopped` or
    :func:`spin_once_guarded`, so the error guard is the same. With ``spin``, SIGINT/SIGTERM shut
    the context down at once (see :func:`install_shutdown_signals`) unless ``graceful`` (default:
    graceful without ``spin``): a ``spin`` that ends on :func:`keep_spinning` may ask for it, so
    that :meth:`ParamNode.close` runs with the context up (e.g. to wait for acknowledgements).
    """
    def default_spin(node: ParamNode) -> None:
        executor = node.make_executor() if threads <= 1 else MultiThreadedExecutor(threads)
        executor.add_node(node)
        spin_until_stopped(node, executor)

    return run_nodes(lambda nodes: nodes.append(node_cls()), argv, name=node_cls.NODE_NAME,
                     help_for=lambda exe: help_text(node_cls, exe),
                     spin=lambda nodes: (spin or default_spin)(nodes[0]),
                     graceful=spin is None if graceful is None else graceful)


def run_nodes(build: Callable[[list[ParamNode]], None], argv: Sequence[str] | None, *, name: str,
              help_for: Callable[[str], str], spin: Callable[[list[ParamNode]], None],
              graceful: bool) -> int:
    """Run the nodes of one process (one rclpy context: one DDS participant) until SIGINT/SIGTERM
    or until ``spin`` returns; return the process exit code. :func:`run_node` is this with one node;
    :mod:`dmp_impedance.nodes.lockstep_loop` composes several.

    ``build`` creates the nodes and appends each to the list it is given as soon as it exists (a
    failure of a later one still closes the earlier ones); ``spin`` runs them; afterwards every
    node is closed (:meth:`ParamNode.close`) and destroyed, the latest built first. ``name``: the
    process's SROS2 enclave name and the executable name of its messages; ``help_for(exe)``: the
    ``--help`` text; ``graceful``: see :func:`install_shutdown_signals`. Errors as in
    :func:`run_node`.
    """
    argv = list(sys.argv if argv is None else argv)
    exe = argv[0].rsplit("/", 1)[-1] if argv else name
    for path in params_files(argv):
        problem = params_file_problem(path)
        if problem:
            print(f"{exe}: error: {problem}", file=sys.stderr)
            return 2
    try:
        user_args = remove_ros_args(args=argv)[1:]
    except RuntimeError as exc:   # rclpy's RCLInvalidROSArgsError: malformed --ros-args
        print(f"{exe}: error: {str(exc).splitlines()[0].split(', at /')[0]}", file=sys.stderr)
        return 2
    if "-h" in user_args or "--help" in user_args:
        print(help_for(exe))
        return 0
    if user_args:
        print(f"{exe}: error: unexpected arguments {user_args} (use --ros-args -p name:=value)",
              file=sys.stderr)
        return 2
    apply_dds_profile()   # the package's Fast DDS profile unless the user chose one
    # a crash (SIGSEGV, SIGBUS, ...) or a SIGABRT writes every thread's Python stack to stderr
    # (the node's log): the demo and the tests send SIGABRT to a node that did not end within its
    # SIGINT/SIGTERM grace, before they kill it, so a hung shutdown shows where it hangs
    faulthandler.enable()
    try:
        with checked():
            rclpy.init(args=with_enclave(argv, name), signal_handler_options=SignalHandlerOptions.NO)
    except SecurityUnavailable as exc:
        print(f"{exe}: error: {exc}", file=sys.stderr)
        return 2
    install_shutdown_signals(graceful=graceful)
    nodes: list[ParamNode] = []
    code = 0
    try:
        with checked():   # the DDS participant (and with it DDS-Security) comes with the first node
            build(nodes)
        spin(nodes)
    except (ParameterError, SecurityUnavailable) as exc:
        print(f"{exe}: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception:
        # SIGINT/SIGTERM shut the rclpy context down while the executor or a callback was using
        # it ("context is invalid", "context is not valid"): a normal shutdown, not a crash.
        # Anything raised while the context is still up propagates.
        if not nodes or nodes[0].context.ok():
            raise
    finally:
        try:
            for node in reversed(nodes):
                try:
                    node.close()
                finally:
                    node.destroy_node()
        finally:
            rclpy.try_shutdown()
    return code


def keep_spinning(node: ParamNode) -> bool:
    """Whether ``node``'s spin loop goes on: its context is up, its work is not
    :attr:`~ParamNode.finished` and no stop was requested (:data:`STOP_REQUESTED`)."""
    return node.context.ok() and not (node.finished or STOP_REQUESTED.is_set())


def spin_once_guarded(node: ParamNode, executor: Any, timeout_sec: float = SPIN_TIMEOUT_S, *,
                      passthrough: tuple[type[BaseException], ...] = ()) -> bool:
    """One executor wake-up behind the error guard of every node; returns :func:`keep_spinning`.

    An exception of a callback while the context is up (e.g. rclpy cannot convert a malformed
    message off the wire) is logged (throttled) and counted under ``node.rejections["executor"]``,
    and the node keeps serving instead of dying. Once the context is down (SIGINT/SIGTERM) the
    answer is False. ``KeyboardInterrupt``, rclpy's ``ExternalShutdownException`` and the
    exception types in ``passthrough`` (errors the node ends on, e.g. the recorder's failed
    write) propagate.
    """
    try:
        executor.spin_once(timeout_sec=timeout_sec)
    except (KeyboardInterrupt, ExternalShutdownException):
        raise
    except passthrough:
        raise
    except Exception as exc:  # noqa: BLE001 - a malformed message or callback error
        if not node.context.ok():
            return False
        node.reject("executor", f"{type(exc).__name__}: {exc}")
    return keep_spinning(node)


def spin_until_stopped(node: ParamNode, executor: Any, *, timeout_sec: float = SPIN_TIMEOUT_S,
                       after_wake: Callable[[], None] | None = None,
                       passthrough: tuple[type[BaseException], ...] = ()) -> None:
    """The spin loop of every node: :func:`spin_once_guarded` until :func:`keep_spinning` is
    false; ``after_wake`` (if given) runs after each wake-up (e.g. the recorder's batch pause)."""
    while keep_spinning(node):
        if not spin_once_guarded(node, executor, timeout_sec, passthrough=passthrough):
            break
        if after_wake is not None:
            after_wake()
