"""SROS2 for the package: each node's enclave, and one clear line when DDS-Security cannot run.

Enclaves (docs/SECURITY.md#sros2): every executable runs in ``/dmp_impedance/<node name>``
(:func:`enclave`), the ``dmp-impedance`` commands' own nodes in ``/dmp_impedance/demo`` and
``/dmp_impedance/up``, the lockstep demo's composed trial loop in
``/dmp_impedance/lockstep_loop``. Launch files and ``dmp-impedance up`` pass ``--enclave`` explicitly;
:func:`dmp_impedance.nodes.runtime.run_node` adds it when a command line has none, so
``ros2 run`` gets the same enclave.

Security is ROS 2's: ``ROS_SECURITY_ENABLE=true``, ``ROS_SECURITY_KEYSTORE``,
``ROS_SECURITY_STRATEGY=Enforce``, the keystore made with ``ros2 security create_keystore`` /
``create_enclave``. The PyPI wheels' Fast DDS is built without DDS-Security: with a keystore
that holds the enclave, creating a node fails with rmw's "This Fast DDS version doesn't have
the security libraries". :func:`security_problem` recognises that (and rcl's own ``SECURITY
ERROR`` from a keystore without the enclave) in the exception text, not from environment
variables, so a full install whose Fast DDS has ``SECURITY=ON`` runs secured. :func:`checked`
turns such an exception into :class:`SecurityUnavailable`, whose message is the one line the
nodes and commands print (exit code 2). No rclpy import here.
"""
from __future__ import annotations

import os
import warnings
from contextlib import contextmanager
from typing import Iterator, Mapping, Sequence

#: the keystore directory under ``enclaves/`` that holds this package's enclaves
ENCLAVE_ROOT = "/dmp_impedance"
#: the enclaves of the processes that are not one node of the package: the ``dmp-impedance``
#: commands' own rclpy nodes, and the lockstep demo's composed trial loop
#: (:mod:`dmp_impedance.nodes.lockstep_loop`: fake_baxter, impedance_bridge and dmp_planner in
#: one process, so one enclave publishes the simulated robot's commands)
COMMAND_ENCLAVES = ("demo", "up", "lockstep_loop")


class SecurityUnavailable(Exception):
    """ROS 2 security was requested but cannot run here; the message is one line saying what to do.

    Deliberately not a ``RuntimeError``: the commands turn RuntimeErrors into other messages."""


def enclave(name: str) -> str:
    """The SROS2 enclave of the node (or command) ``name``: ``/dmp_impedance/<name>``."""
    return f"{ENCLAVE_ROOT}/{name}"


def enclave_arguments(name: str) -> list[str]:
    """``--enclave /dmp_impedance/<name>``, for inside a ``--ros-args`` section."""
    return ["--enclave", enclave(name)]


def has_enclave(argv: Sequence[str]) -> bool:
    """Whether a ``--ros-args`` section of ``argv`` already names an enclave (``--enclave``/``-e``)."""
    in_ros = False
    for arg in argv:
        if arg == "--ros-args":
            in_ros = True
        elif arg == "--":
            in_ros = False
        elif in_ros and (arg in ("--enclave", "-e") or arg.startswith("--enclave=")):
            return True
    return False


def with_enclave(argv: Sequence[str], name: str) -> list[str]:
    """``argv`` with ``--ros-args --enclave /dmp_impedance/<name>`` appended unless it names one."""
    argv = list(argv)
    if has_enclave(argv):
        return argv
    return [*argv, "--ros-args", *enclave_arguments(name)]   # rcl takes several --ros-args sections


def security_requested(environ: Mapping[str, str] | None = None) -> bool:
    env = os.environ if environ is None else environ
    return env.get("ROS_SECURITY_ENABLE", "").strip().lower() == "true"


def _rcl_reason(text: str, marker: str) -> str:
    reason = text.split(marker, 1)[1] if marker in text else text
    return reason.split(", at /")[0].strip().rstrip(".")


def security_problem(exc: BaseException, environ: Mapping[str, str] | None = None) -> str | None:
    """The one line for an exception of ``rclpy.init`` or node creation that comes from ROS 2
    security, or ``None`` when ``exc`` is something else."""
    text = " ".join(str(exc).split())
    env = os.environ if environ is None else environ
    asked = ("security requested (ROS_SECURITY_ENABLE=true)" if security_requested(env)
             else "security requested")
    if "security libraries" in text or "SECURITY=ON" in text:
        return (f"{asked} but this Fast DDS has no DDS-Security (the PyPI wheels are built without it): "
                f"run on a full ROS 2 install whose Fast DDS is built with SECURITY=ON, or unset "
                f"ROS_SECURITY_ENABLE (docs/SECURITY.md)")
    if "SECURITY ERROR" in text:
        return (f"{asked} but the keystore cannot be used: {_rcl_reason(text, 'SECURITY ERROR:')}: create "
                f"the enclave (ros2 security create_enclave $ROS_SECURITY_KEYSTORE {ENCLAVE_ROOT}/<node>) on a "
                f"ROS 2 install whose Fast DDS has SECURITY=ON, or unset ROS_SECURITY_ENABLE (docs/SECURITY.md)")
    if security_requested(env) and "failed to initialize rcl" in text:
        keystore = env.get("ROS_SECURITY_KEYSTORE", "")
        where = f"ROS_SECURITY_KEYSTORE={keystore}" if keystore else "ROS_SECURITY_KEYSTORE is not set"
        return (f"{asked} but rcl could not set it up ({where}; {_rcl_reason(text, 'failed to initialize rcl:')}): "
                f"point ROS_SECURITY_KEYSTORE at a keystore with the enclave {ENCLAVE_ROOT}/<node> on a ROS 2 "
                f"install whose Fast DDS has SECURITY=ON, or unset ROS_SECURITY_ENABLE (docs/SECURITY.md)")
    return None


@contextmanager
def checked(environ: Mapping[str, str] | None = None) -> Iterator[None]:
    """Around ``rclpy.init`` / node creation: a security failure becomes :class:`SecurityUnavailable`.

    The warnings raised inside are held back and re-issued (after the recording stopped) unless
    the block failed for security (rclpy then adds a two-line ``RuntimeWarning: Failed to fini
    rosout publisher`` about the node it could not make: noise beside the one line that says
    what to do)."""
    held: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as held:
            warnings.simplefilter("always")
            yield
    except Exception as exc:
        problem = security_problem(exc, environ)
        if problem is not None:
            raise SecurityUnavailable(problem) from None
        _reissue(held)
        raise
    _reissue(held)


def _reissue(held: list[warnings.WarningMessage]) -> None:
    for w in held:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
