"""Fault tests over real DDS: SIGKILL of every node during a torque-mode execution, its restart,
and a bag recorder whose disk fills up.

One stack runs for the whole module: ``fake_baxter`` (torque mode), ``impedance_bridge`` in
``mode: tele`` (setpoints from ``dmp_planner``, stiffness from ``stiffness_estimator``, so that
every node is on the command path), ``emg_publisher``, ``stiffness_estimator``, ``dmp_planner``
and ``bag_recorder``. The tests kill one node at a time and check the documented degradation:

* ``dmp_planner`` / ``stiffness_estimator`` killed -> the bridge holds the position measured then
  with ``k_safe`` (setpoint/stiffness stale after ``setpoint_timeout``) and keeps commanding;
* ``emg_publisher`` killed -> the estimator reports STALE and ramps K to ``k_safe``; the bridge
  keeps tracking with that K;
* ``impedance_bridge`` killed -> ``fake_baxter`` falls back to position hold after its 0.2 s
  command timeout (``/robot/state`` mode ``position``, ``command_timeouts`` + 1);
* ``fake_baxter`` killed -> the bridge stops commanding (joint states stale);
* ``bag_recorder`` killed -> ``dmp-impedance bag reindex`` recovers the bag;

and that a restart of the killed node brings the loop back. Every torque command seen during
the whole module (one monitor subscription) must be finite and within Baxter's effort limits.
The full-disk test limits the recorder's file size (RLIMIT_FSIZE: writes fail with EFBIG like
ENOSPC, no root needed; the tmpfs variant with a real ENOSPC is in benchmarks/fault_campaign.py).

The tests assert states, never log lines: the bridge's ``/impedance_bridge/status`` (state,
reason, counters), the robot's ``/robot/state``, the estimator's ``/stiffness/status``, the
planner's ``/dmp/status`` and the ROS graph. Each test starts from a stack checked healthy
(:func:`healthy`: every node alive, the plan executing, bridge TRACKING, robot in torque mode,
estimator OK); a stack that does not get there is rebuilt from scratch, so one failure cannot
cascade into the tests after it.

The helpers (:class:`Monitor`, :class:`Stack`, :func:`make_model`, ...) are in
:mod:`dmp_impedance.testing.faults`, shared with ``benchmarks/fault_campaign.py``.
"""
from __future__ import annotations

import os
import resource
import signal
import subprocess
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest

from dmp_impedance.testing.faults import (
    Monitor,
    Stack,
    make_model,
    restarted_recorder_argv,
    stack_argv,
)
from dmp_impedance.testing.processes import executable

# =========================================================================== fixtures
ORDER = ("fake_baxter", "impedance_bridge", "stiffness_estimator", "dmp_planner", "bag_recorder", "emg_publisher")
RECORDED = ("/robot/joint_states", "/emg/raw", "/stiffness/joint")


def recorder_subscribed(mon: Monitor, topics: tuple[str, ...], node: str = "bag_recorder") -> bool:
    """Whether ``node`` has a subscription on every one of ``topics`` (ROS graph)."""
    return all(any(i.node_name == node for i in mon.node.get_subscriptions_info_by_topic(t)) for t in topics)


def healthy_now(stack: Stack, mon: Monitor) -> bool:
    """Every node of the stack alive, the bridge tracking the plan (fresh joint states, setpoints
    and stiffness), the robot in torque mode, the estimator OK, the planner executing, the
    recorder subscribed to all its topics."""
    return (all(stack.alive(n) for n in ORDER) and mon.bridge.get("state") == "TRACKING"
            and mon.robot.get("mode") == "torque" and mon.estimator.get("state") == "OK"
            and mon.plan_status in ("RUNNING", "DONE") and recorder_subscribed(mon, RECORDED))


def healthy_reason(stack: Stack, mon: Monitor) -> str:
    dead = [n for n in ORDER if not stack.alive(n)]
    return (f"dead {dead}, bridge {mon.bridge.get('state')} ({mon.bridge.get('reason')}), robot mode "
            f"{mon.robot.get('mode')}, estimator {mon.estimator.get('state')}, plan {mon.plan_status!r}")


class FaultStack:
    """The module's stack and monitor; :meth:`ensure_healthy` repairs or rebuilds it."""

    def __init__(self, tmp: Path) -> None:
        from conftest import _next_domain

        self.tmp = tmp
        self.env = dict(os.environ)
        self.env.update(ROS_DOMAIN_ID=str(_next_domain()), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                        PYTHONUNBUFFERED="1")
        self.env.pop("ROS_LOCALHOST_ONLY", None)
        self.model = make_model(tmp / "model.yaml")
        self.builds = 0
        self.stack: Stack | None = None
        self.mon: Monitor | None = None

    def build(self) -> None:
        """A fresh stack (new log directory) executing the plan in torque mode."""
        self.close()
        self.builds += 1
        logs = self.tmp / f"stack_{self.builds}"
        logs.mkdir()
        self.stack = Stack(self.env, logs, stack_argv(self.model, logs))
        for name in ORDER:
            self.stack.start(name)
        self.mon = Monitor(int(self.env["ROS_DOMAIN_ID"]))

    def ensure_healthy(self, timeout: float = 60.0) -> None:
        """Restart what died, start the plan if the planner is idle; if the stack is still not
        healthy after ``timeout`` s, rebuild it once from scratch."""
        for attempt in range(2):
            if self.stack is not None and attempt:
                print(f"fault stack {self.builds} not healthy ({healthy_reason(self.stack, self.mon)}): rebuilt")
            if self.stack is None or attempt:
                self.build()
            stack, mon = self.stack, self.mon
            for name in ORDER:
                if not stack.alive(name):
                    stack.start(name)
            if mon.spin(timeout, lambda mon=mon: mon.n_states > 20 and mon.plan_status in ("IDLE", "RUNNING", "DONE")
                        and mon.estimator.get("state") in ("OK", "WARMUP")):
                if mon.plan_status == "IDLE":
                    try:
                        mon.start_plan()
                    except AssertionError:
                        continue
                if mon.spin(timeout, lambda stack=stack, mon=mon: healthy_now(stack, mon)):
                    return
        raise AssertionError(f"the fault stack is not healthy after a rebuild: {healthy_reason(self.stack, self.mon)}")

    def close(self) -> None:
        if self.stack is not None:
            print("exit codes:", self.stack.stop_all())
        if self.mon is not None:
            self.mon.close()
        self.stack = self.mon = None


@pytest.fixture(scope="module")
def fault_stack(tmp_path_factory):
    fs = FaultStack(tmp_path_factory.mktemp("faults"))
    old = os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    try:
        yield fs
    finally:
        fs.close()
        if old is None:
            os.environ.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
        else:
            os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = old


@pytest.fixture
def faults(fault_stack):
    """A healthy stack executing the plan in torque mode (repaired or rebuilt if a previous test
    left it broken), its monitor and log directory; after the test: every torque command seen so
    far was finite and within the effort limits."""
    fault_stack.ensure_healthy()
    mon = fault_stack.mon
    yield fault_stack.stack, mon, fault_stack.stack.log_dir
    assert mon.n_cmd_bad == 0, f"{mon.n_cmd_bad} non-finite or out-of-limit torque commands"


def wait_bridge(mon: Monitor, timeout: float, **want: Any) -> bool:
    """Spin until the bridge status has every ``key=value`` of ``want`` (values compared as text,
    callables as predicates of the text)."""
    def ok() -> bool:
        return all(v(mon.bridge.get(k, "")) if callable(v) else mon.bridge.get(k) == str(v) for k, v in want.items())
    return mon.spin(timeout, ok)


# =========================================================================== tests
def test_qos_of_every_publisher_subscriber_pair_matches(faults) -> None:
    """No subscription of the stack is left unmatched by a publisher on its topic (e.g. a reliable
    subscriber to a best-effort publisher), and the recorder records reliably."""
    from dmp_impedance.qos_check import Endpoint, unmatched_pairs

    stack, mon, _ = faults
    node = mon.node
    bad = []
    for topic, _types in node.get_topic_names_and_types():
        pubs = [Endpoint.from_info(i) for i in node.get_publishers_info_by_topic(topic)]
        subs = [Endpoint.from_info(i) for i in node.get_subscriptions_info_by_topic(topic)]
        bad += [f"{topic}: {p} -> {n}" for p, n in unmatched_pairs(pubs, subs)]
    assert not bad, bad
    for topic in RECORDED:
        rec = [i for i in node.get_subscriptions_info_by_topic(topic) if i.node_name == "bag_recorder"]
        assert [i.qos_profile.reliability.name for i in rec] == ["RELIABLE"], (topic, rec)
    # (the bridge's control thread takes its inputs from a hidden node of its own: nodes/polled_inputs.py)
    bridge_in = [i for i in node.get_subscriptions_info_by_topic("/robot/joint_states")
                 if i.node_name in ("impedance_bridge", "_impedance_bridge_input")]
    assert [i.qos_profile.reliability.name for i in bridge_in] == ["BEST_EFFORT"]


def test_kill_planner_bridge_holds_then_restart_resumes(faults) -> None:
    stack, mon, _ = faults
    holds = mon.bridge_count("holds")
    stack.kill("dmp_planner")
    assert wait_bridge(mon, 10.0, state="HOLDING", reason=lambda r: "setpoint" in r), mon.bridge
    h1 = mon.bridge_count("holds")
    assert h1 >= holds + 1
    sent = mon.bridge_count("commands_sent")
    assert wait_bridge(mon, 10.0, commands_sent=lambda v: int(v) > sent + 200), \
        "the bridge stopped commanding while holding"
    # the robot applies the bridge's hold torques: it accepts more of its effort commands (each
    # puts it in torque mode), the bridge owning the command input. Not its mode in the newest
    # /robot/state: a stall of the bridge beyond fake_baxter's 0.2 s command timeout shows position
    # mode until the next command, and at a load of 8 on two cores it read position for 10 s
    accepted = int(mon.robot.get("commands_accepted", 0))
    assert mon.spin(10.0, lambda: int(mon.robot.get("commands_accepted", 0)) > accepted + 100
                    and mon.robot.get("command_owner") == "/impedance_bridge"), mon.robot
    # the setpoint cannot come back while the planner is dead: no tracking, no second hold
    st = mon.fresh_bridge_status()
    assert st.get("state") != "TRACKING" and int(st["holds"]) == h1, f"hold re-entered while stale: {st}"
    stack.start("dmp_planner")
    assert mon.spin(60.0, lambda: mon.plan_status == "IDLE" and stack.alive("dmp_planner"))
    n_sp = mon.n_setpoints
    mon.start_plan()
    assert mon.spin(20.0, lambda: mon.n_setpoints > n_sp + 50 and mon.plan_status == "RUNNING")
    assert wait_bridge(mon, 10.0, state="TRACKING"), mon.bridge


def test_kill_estimator_bridge_holds_with_safe_stiffness_then_restart(faults) -> None:
    stack, mon, _ = faults
    holds = mon.bridge_count("holds")
    stack.kill("stiffness_estimator")
    assert wait_bridge(mon, 10.0, state="HOLDING", reason="stiffness"), mon.bridge
    h1 = mon.bridge_count("holds")
    assert h1 >= holds + 1
    sent = mon.bridge_count("commands_sent")
    assert wait_bridge(mon, 10.0, commands_sent=lambda v: int(v) > sent + 200)
    # setpoints keep coming while the stiffness is stale: the hold must not flap
    st = mon.fresh_bridge_status()
    assert st.get("state") != "TRACKING" and int(st["holds"]) == h1, f"hold flapped while stiffness stale: {st}"
    n_k = mon.n_k
    stack.start("stiffness_estimator")
    assert mon.spin(90.0, lambda: mon.n_k > n_k + 50 and mon.estimator.get("state") == "OK"), mon.estimator
    assert wait_bridge(mon, 10.0, state="TRACKING"), mon.bridge


def test_kill_emg_publisher_estimator_stale_k_to_safe_then_recovers(faults) -> None:
    from dmp_impedance.robot.stiffness_map import load_mapping

    stack, mon, _ = faults
    k_safe = load_mapping(None).k_safe
    stack.kill("emg_publisher")
    assert mon.spin(10.0, lambda: mon.estimator.get("state") == "STALE")
    # K ramps to k_safe (time constant safe_tau_s = 0.5 s) and keeps being published
    assert mon.spin(15.0, lambda: np.allclose(mon.k, k_safe, rtol=0.02, atol=0.05)), mon.k
    sent = mon.bridge_count("commands_sent")
    assert wait_bridge(mon, 10.0, commands_sent=lambda v: int(v) > sent + 200), \
        "the bridge must keep commanding with k_safe"
    assert wait_bridge(mon, 10.0, state="TRACKING"), mon.bridge   # k_safe is still a fresh stiffness
    resets = int(mon.estimator.get("gap_resets", 0)) + int(mon.estimator.get("restarts", 0))
    stack.start("emg_publisher")
    assert mon.spin(60.0, lambda: mon.estimator.get("state") in ("OK", "WARMUP", "DEGRADED")
                    and int(mon.estimator.get("gap_resets", 0)) + int(mon.estimator.get("restarts", 0)) > resets)
    assert mon.spin(60.0, lambda: mon.estimator.get("state") == "OK"), mon.estimator


def test_kill_bridge_robot_falls_back_to_position_hold_then_restart(faults) -> None:
    stack, mon, _ = faults
    timeouts = int(mon.robot.get("command_timeouts", 0))
    stack.kill("impedance_bridge")
    assert mon.spin(10.0, lambda: mon.robot.get("mode") == "position"
                    and int(mon.robot.get("command_timeouts", 0)) > timeouts), mon.robot
    n_states = mon.n_states
    assert mon.spin(10.0, lambda: mon.n_states > n_states + 50)
    assert float(np.max(np.abs(mon.qd))) < 0.2, f"the arm is not held in position: qd {mon.qd}"
    stack.start("impedance_bridge")
    assert mon.spin(60.0, lambda: mon.robot.get("mode") == "torque" and mon.bridge.get("state") == "TRACKING"), \
        ("bridge restart did not resume torque mode", mon.bridge)


def test_kill_fake_baxter_bridge_stops_commanding_then_restart(faults) -> None:
    stack, mon, _ = faults
    # the baseline from a status of the bridge running now: the previous test restarted it, and
    # the newest status held may still be the killed process's (its counters were its own)
    episodes = int(mon.fresh_bridge_status()["no_state_episodes"])
    stack.kill("fake_baxter")
    assert wait_bridge(mon, 10.0, state="NO_STATE", reason="joint_states"), mon.bridge
    assert mon.bridge_count("no_state_episodes") >= episodes + 1
    sent = mon.fresh_bridge_status()["commands_sent"]
    mon.spin(1.0)
    st = mon.fresh_bridge_status()
    assert st["state"] == "NO_STATE" and st["commands_sent"] == sent, f"commands sent without joint states: {st}"
    n_states, n = mon.n_states, mon.n_cmd
    stack.start("fake_baxter")
    assert mon.spin(60.0, lambda: mon.n_states > n_states + 20 and mon.robot.get("mode") == "torque"
                    and mon.bridge.get("state") == "TRACKING" and mon.n_cmd > n + 200), \
        ("no torque commands after the robot came back", mon.bridge, mon.robot)


def test_kill_recorder_bag_reindex_recovers(faults) -> None:
    from dmp_impedance.bags.reader import bag_info, read_messages

    stack, mon, logs = faults
    bag = logs / "bag_1"
    stack.kill("bag_recorder")
    r = subprocess.run([executable("dmp-impedance"), "bag", "reindex", str(bag)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stderr
    info = bag_info(bag)
    counts = {t.name: t.message_count for t in info.topics}
    assert counts.get("/robot/joint_states", 0) > 100 and counts.get("/emg/raw", 0) > 100, counts
    n = sum(1 for _ in read_messages(bag))
    assert n == info.message_count
    # a restarted recorder records into a new bag, subscribed to every topic again (new
    # subscriptions: the killed one's stay in the graph until its participant's lease expires)
    old = {bytes(i.endpoint_gid) for t in RECORDED for i in mon.node.get_subscriptions_info_by_topic(t)}
    stack.argv["bag_recorder"] = restarted_recorder_argv(stack.argv["bag_recorder"], logs / "bag_2")
    stack.start("bag_recorder")

    def resubscribed() -> bool:
        return all(any(i.node_name == "bag_recorder" and bytes(i.endpoint_gid) not in old
                       for i in mon.node.get_subscriptions_info_by_topic(t)) for t in RECORDED)
    assert mon.spin(60.0, resubscribed), stack.log_text("bag_recorder", False)


def _limit_file_size(limit: int) -> Callable[[], None]:
    def pre() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG (like ENOSPC)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
    return pre


#: RLIMIT_FSIZE of the full-disk recorder [bytes]. It limits every file the process writes, also
#: Fast DDS's shared-memory segment in /dev/shm (512 KiB payload + bookkeeping = ~549 kB): at
#: 500 kB the recorder lost its shared-memory transport ("Failed to create segment", "Unable to
#: Register SHM Transport") and talked UDP only. 1 MB leaves the segment room; the bag reaches
#: the limit within ~10-20 s of the stack's 100 Hz streams; with the 1 kHz torque commands recorded
#: too (FULL_DISK_TOPICS) within a few seconds.
FULL_DISK_LIMIT = 1_000_000
#: what the full-disk recorder records (uncompressed): the stack recorder's topics and the bridge's
#: 1 kHz torque commands (the plan is executing), so that the limit is reached within seconds
FULL_DISK_TOPICS = "topics:=['/robot/joint_states', '/emg/raw', '/stiffness/joint', '/robot/limb/left/joint_command']"


def test_full_disk_while_recording_clear_error_and_earlier_data_intact(faults) -> None:
    from dmp_impedance.bags.reader import bag_info, read_messages

    stack, mon, logs = faults
    bag = logs / "bag_full"
    stack.argv["recorder_full"] = [*(a if not a.startswith("topics:=") else FULL_DISK_TOPICS
                                     for a in restarted_recorder_argv(stack.argv["bag_recorder"], bag)),
                                   "-p", "compression:=none"]   # the bytes as they come: the limit sooner
    p = stack.start("recorder_full", preexec=_limit_file_size(FULL_DISK_LIMIT))
    mon.spin(120.0, lambda: p.poll() is not None)
    log = stack.log_text("recorder_full")
    assert p.poll() is not None, "the recorder kept running with a full disk"
    assert "Unable to Register SHM" not in log and "Failed to create segment" not in log, log[-2000:]
    assert p.returncode != 0, log[-2000:]
    assert "File too large" in log or "No space left" in log, log[-2000:]
    assert "Traceback" not in log, log[-3000:]
    r = subprocess.run([executable("dmp-impedance"), "bag", "reindex", str(bag)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    info = bag_info(bag)
    assert info.message_count > 100, (info.message_count, log[-2000:])
    last = {}
    for topic, _type, log_ns, _data in read_messages(bag):
        assert log_ns >= last.get(topic, 0)
        last[topic] = log_ns
    assert set(last) >= {"/robot/joint_states", "/emg/raw", "/robot/limb/left/joint_command"}, (sorted(last),
                                                                                               log[-2000:])
