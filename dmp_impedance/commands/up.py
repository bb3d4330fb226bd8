"""``dmp-impedance up SETUP``: start the node set of a launch file without ROS launch.

The same table as launch/<SETUP>.launch.py (dmp_impedance/experiment/setups.py): robot
(fake_baxter + impedance_bridge), semg (emg_publisher + stiffness_estimator), skill (dmp_planner
with a model and a goal file) or trial (one trial of the demo: robot, bridge, planner, recorder).
Launch arguments are options (--goal cut_firm) or ros2-launch style (goal:=cut_firm).

Every node is its own process on ROS_DOMAIN_ID (--domain-id, default: the environment's, else
0), with the package's Fast DDS profile and its SROS2 enclave /dmp_impedance/<node> (used when
ROS_SECURITY_ENABLE=true; docs/SECURITY.md); one log per node in --log-dir. The command waits until
every node is in the ROS graph, then runs until Ctrl-C (or SIGTERM), which stops the nodes in
reverse order. Exit code 0 after a clean stop, 2 on any error (bad argument, a node that
dies or does not come up, a node that fails to stop cleanly), printed as one line.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from types import FrameType
from typing import Any

from dmp_impedance.experiment.setups import SETUPS
from dmp_impedance.security import SecurityUnavailable

#: launch argument name -> option, e.g. use_sim_time -> --use-sim-time
OPTIONS = {a.name: "--" + a.name.replace("_", "-") for s in SETUPS.values() for a in s.arguments}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start a launch file's node set (robot, semg, skill, trial) until Ctrl-C",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("setup", choices=list(SETUPS), metavar="SETUP", help="one of " + ", ".join(SETUPS))
    p.add_argument("assignments", nargs="*", metavar="NAME:=VALUE", help="launch arguments, as ros2 launch takes them")
    for name, option in OPTIONS.items():
        users = [s for s in SETUPS.values() if any(a.name == name for a in s.arguments)]
        arg = users[0].argument(name)
        default = "required" if arg.default is None else f"default '{arg.default}'"
        p.add_argument(option, dest=f"arg_{name}", metavar="VALUE", default=None,
                       help=f"{arg.description} ({default}; setups: {', '.join(s.name for s in users)})")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else 0)")
    p.add_argument("--timeout", type=float, default=30.0, help="seconds for every node to appear in the graph (30)")
    p.add_argument("--log-dir", type=Path, default=None, help="one log per node (default: a new temporary directory)")
    p.set_defaults(func=run)


class _Stop(Exception):
    """SIGINT or SIGTERM: stop the nodes."""


def _fail(message: str) -> int:
    print(f"dmp-impedance up: error: {' '.join(message.split())}", file=sys.stderr)
    return 2


def launch_values(args: argparse.Namespace) -> dict[str, str]:
    """The launch argument values given on the command line (options and NAME:=VALUE)."""
    setup = SETUPS[args.setup]
    values: dict[str, str] = {}
    for item in args.assignments:
        name, sep, value = item.partition(":=")
        if not sep or not name:
            raise ValueError(f"'{item}' is not NAME:=VALUE")
        values[name] = value
    for name, option in OPTIONS.items():
        value = getattr(args, f"arg_{name}")
        if value is None:
            continue
        if not any(a.name == name for a in setup.arguments):
            raise ValueError(f"setup {setup.name} has no argument {option} "
                             f"(its arguments: {', '.join(OPTIONS[a.name] for a in setup.arguments)})")
        values[name] = value
    return values


def run(args: argparse.Namespace) -> int:
    from dmp_impedance.experiment.config import ExperimentConfig, node_command, ros_environment
    from dmp_impedance.experiment.setups import setup as get_setup
    from dmp_impedance.experiment.supervisor import ChildDied, Supervisor
    from dmp_impedance.resources import config_path

    setup = get_setup(args.setup)
    try:
        nodes = setup.resolve(launch_values(args), config_path())
        for n in nodes:
            if n.name == "dmp_planner":   # fail on a bad goal file here, not in a node's log
                from dmp_impedance.experiment.goals import load_goal_file

                for f in n.param_files:
                    if f.parent.name != "config":
                        load_goal_file(f)
    except (ValueError, OSError) as exc:
        return _fail(str(exc))
    domain = args.domain_id if args.domain_id is not None else int(os.environ.get("ROS_DOMAIN_ID") or 0)
    env = ros_environment(domain)
    log_dir = args.log_dir or Path(tempfile.mkdtemp(prefix=f"dmp_impedance_up_{setup.name}_"))
    log_dir.mkdir(parents=True, exist_ok=True)
    cfg = ExperimentConfig(out=log_dir, goal_files=[])

    try:
        watch = GraphWatch(env)
    except SecurityUnavailable as exc:
        return _fail(str(exc))
    stopping: list[int] = []

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stopping.append(signum)
        raise _Stop

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    sup = Supervisor(log_dir, env)
    code = 0
    try:
        try:
            for n in nodes:
                params = log_dir / f"{n.name}.params.yaml"
                _write_params(params, n.parameters)
                sup.start(n.name, [*node_command(cfg, n.executable), "--ros-args", "-r", f"__node:={n.name}",
                                   "-r", f"__ns:={n.ros_namespace}", "--enclave", n.enclave,
                                   "--params-file", str(params)],
                          stop_last=n.executable == "bag_recorder")   # every publisher gone first
            missing = watch.wait(sup, [n.fqn for n in nodes], args.timeout)
            if missing:
                code = _fail(f"not in the ROS graph after {args.timeout:.0f} s: {', '.join(missing)} "
                             f"(logs in {log_dir})")
            else:
                print(f"[up] {setup.name}: {', '.join(n.fqn for n in nodes)} on ROS domain {domain} "
                      f"(logs in {log_dir}); Ctrl-C stops", flush=True)
                while True:
                    sup.check()
                    time.sleep(0.2)
        except ChildDied:
            code = _fail(_died(sup, log_dir))
        except _Stop:
            pass
        except (ValueError, OSError, RuntimeError) as exc:
            if not stopping:   # (a signal inside rclpy's C++ may come out as a RuntimeError)
                code = _fail(str(exc))
        signal.signal(signal.SIGINT, signal.SIG_IGN)   # a second Ctrl-C must not cut the stop short
        logs = {c.name: c.log for c in sup.children}
        codes = sup.stop_all()
        bad = {name: c for name, c in codes.items() if c != 0}
        if bad and code == 0:
            code = _fail("; ".join(f"{name} exited with code {c} on stop (log {logs[name]})"
                                   for name, c in bad.items()))
        elif code == 0:
            print(f"[up] {setup.name}: stopped, {len(codes)} node(s) exited cleanly", flush=True)
    finally:
        watch.close()
        for s, h in old.items():
            signal.signal(s, h)
    return code


def _write_params(path: Path, parameters: dict[str, Any]) -> None:
    """One node's parameters as a parameter file for any node name and namespace (``/**``)."""
    import yaml

    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": parameters}}, sort_keys=False))


def _died(sup: Any, log_dir: Path) -> str:
    for c in sup.children:
        rc = c.proc.poll()
        if rc is not None:
            lines = [line for line in c.tail().splitlines() if line.strip()]
            last = lines[-1].strip() if lines else "(empty log)"
            return f"{c.name} exited with code {rc}: {last} (log {c.log})"
    return f"a node exited (logs in {log_dir})"


class GraphWatch:
    """This command's own rclpy node on ``env``'s domain (SROS2 enclave ``/dmp_impedance/up``),
    made before any node starts: ROS 2 security that cannot run here is one line
    (:class:`~dmp_impedance.security.SecurityUnavailable`) before any child was started."""

    def __init__(self, env: dict[str, str]) -> None:
        import rclpy

        from dmp_impedance.security import checked, enclave_arguments

        os.environ.update({k: env[k] for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE",
                                               "FASTDDS_DEFAULT_PROFILES_FILE") if k in env})
        self.rclpy = rclpy
        self.context = rclpy.Context()
        with checked():
            rclpy.init(args=["--ros-args", *enclave_arguments("up")], context=self.context,
                       domain_id=int(env["ROS_DOMAIN_ID"]))
            try:
                self.node = rclpy.create_node("_dmp_impedance_up", context=self.context,
                                              start_parameter_services=False)
            except Exception:
                rclpy.try_shutdown(context=self.context)
                raise

    def wait(self, sup: Any, fqns: list[str], timeout: float) -> list[str]:
        """Wait until every node of ``fqns`` is in the ROS graph (watching the children); returns
        the ones still missing after ``timeout`` s."""
        end = time.monotonic() + timeout
        while True:
            sup.check()
            seen = {f"{ns.rstrip('/')}/{name}" for name, ns in self.node.get_node_names_and_namespaces()}
            missing = [f for f in fqns if f not in seen]
            if not missing or time.monotonic() > end:
                return missing
            time.sleep(0.2)

    def close(self) -> None:
        try:
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.context)
