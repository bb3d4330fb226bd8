"""``teleop_demonstrator``: the human tutor's hand on the master device, as a node.

Stands in for the teleoperation interface of the paper's demonstration: it drives the (fake)
Baxter left arm in POSITION mode (``/robot/limb/left/joint_command``, JointState with only
``position`` filled) along the demonstrated vertical cut of
:class:`dmp_impedance.experiment.demonstration.CutDemonstration` (inverse kinematics of a straight line,
minimum-jerk timing), at ``rate`` Hz. It sets the position-mode speed ratio to
``speed_ratio`` first. With ``start_topic`` set (default ``/emg/raw``) it starts on the first
message there, so the motion and the synthetic sEMG activation profile share one time origin.
When the motion is over it keeps commanding the final pose for ``hold`` s and exits (code 0).

Lockstep (``lockstep: true``, :mod:`dmp_impedance.lockstep`): it commands on the ``rate`` grid of
the ticks (joint-state stamps) (commands stamped with their instant), waits at each tick for the grant of the
start topic's publisher ``lockstep_upstream`` (so it knows whether the stream has started), and
grants the simulation up to just before its next command; when it exits, the simulation waits.
"""
from __future__ import annotations

import struct
import sys

import numpy as np
from sensor_msgs.msg import Image, JointState
from std_msgs.msg import Float64

from dmp_impedance import topics
from dmp_impedance.robot.baxter import JOINT_NAMES, LeftArm
from dmp_impedance.experiment.demonstration import CutDemonstration
from dmp_impedance.nodes.lockstep_link import LockstepLink, LockstepNode
from dmp_impedance.nodes.params import Param, ParameterError
from dmp_impedance.nodes.qos import COMMAND_QOS, LATCHED_QOS, LOCKSTEP_QOS, STREAM_QOS
from dmp_impedance.nodes.runtime import run_node

_D = CutDemonstration()
_TIME = struct.Struct("<iI")   # builtin_interfaces/Time right after the 4-byte CDR encapsulation


class TeleopDemonstrator(LockstepNode):
    NODE_NAME = "teleop_demonstrator"
    DESCRIPTION = __doc__ or ""
    PARAMS = (
        Param("x", _D.x, "knife line x in the base frame", min=-2.0, max=2.0, unit="m", read_only=True),
        Param("y", _D.y, "knife line y in the base frame", min=-2.0, max=2.0, unit="m", read_only=True),
        Param("z_start", _D.z_start, "knife tip height at the start", min=-1.0, max=2.0, unit="m", read_only=True),
        Param("z_end", _D.z_end, "knife tip height at the end", min=-1.0, max=2.0, unit="m", read_only=True),
        Param("duration", _D.duration, "length of the demonstration", min=0.5, max=600.0, unit="s", read_only=True),
        Param("t_rest", _D.t_rest, "rest before and after the motion", min=0.0, max=60.0, unit="s", read_only=True),
        Param("rate", 100.0, "position command rate", min=1.0, max=1000.0, unit="Hz", read_only=True),
        Param("speed_ratio", 1.0, "position-mode speed ratio sent before the motion", min=0.0, max=1.0,
              safety=True),
        Param("start_topic", topics.EMG_RAW, "start on the first message of this sensor_msgs/Image topic "
              "('' = start at once)", read_only=True),
        Param("hold", 0.5, "keep commanding the final pose this long, then exit", min=0.0, max=60.0, unit="s",
              read_only=True),
        Param("lockstep", False, "deterministic lockstep with fake_baxter (lockstep: true): command on joint-state "
              "ticks, grant the simulation up to the next command", read_only=True),
        Param("lockstep_upstream", "emg_publisher", "lockstep: the peer that publishes start_topic ('' = none)",
              read_only=True),
    )

    def __init__(self) -> None:
        super().__init__()
        p = self.params
        self.demo = CutDemonstration(x=p["x"], y=p["y"], z_start=p["z_start"], z_end=p["z_end"],
                                     duration=p["duration"], t_rest=p["t_rest"])
        if 2 * self.demo.t_rest >= self.demo.duration:
            raise ParameterError("t_rest must be less than half of duration")
        try:
            self.t = np.arange(0.0, self.demo.duration + 1e-9, 1.0 / p["rate"])
            self.q = self.demo.joint_trajectory(self.t, LeftArm())
        except ValueError as exc:
            raise ParameterError(str(exc)) from None
        self._next_ns = -1          # lockstep: instant of the next command
        self._start_rx_ns = 0       # lockstep: stamp of the newest start_topic message received
        self._out_ns = 0            # lockstep: stamp of the newest command
        self.pub = self.create_publisher(JointState, topics.LEFT_JOINT_COMMAND,
                                         LOCKSTEP_QOS if self.lockstep else COMMAND_QOS)
        self.pub_ratio = self.create_publisher(Float64, topics.LEFT_SPEED_RATIO, LATCHED_QOS)
        self.pub_ratio.publish(Float64(data=float(p["speed_ratio"])))
        self.t0: float | None = None
        self.done = False
        self._cmd = JointState(name=list(JOINT_NAMES))
        if p["start_topic"]:
            self.sub = self.create_subscription(Image, p["start_topic"], self._on_start_msg,
                                                LOCKSTEP_QOS if self.lockstep else STREAM_QOS)
        else:
            self.t0 = self._now()
        if self.lockstep:
            upstream = [p["lockstep_upstream"]] if p["lockstep_upstream"] and p["start_topic"] else []
            self.link = LockstepLink(self, upstream, on_grant=self._lockstep_tick)
            self.period_ns = int(round(1e9 / p["rate"]))
            self.create_subscription(JointState, topics.JOINT_STATES, self._on_tick_raw, LOCKSTEP_QOS,
                                     raw=True)   # the ticks: joint states (every step; /clock may be sparser)
        else:
            self.create_timer(1.0 / p["rate"], self._on_timer)
        self.get_logger().info(f"demonstration: {self.demo.duration:.1f} s cut at x={self.demo.x}, "
                               f"y={self.demo.y}, z {self.demo.z_start} -> {self.demo.z_end} m")



    def _on_tick_raw(self, raw: bytes) -> None:
        sec, nanosec = _TIME.unpack_from(raw, 4)
        t_ns = sec * 1_000_000_000 + nanosec
        if t_ns > self._tick_ns:
            self._tick_ns = t_ns
            if self._next_ns < 0:
                self._next_ns = t_ns      # the first command at the first tick
            self._lockstep_tick()

    def _start_received(self, _peer: str) -> int:
        return self._start_rx_ns

    def _lockstep_tick(self) -> None:
        """Lockstep: command if the tick reached the command grid (once the start topic's publisher
        granted it: whether the stream started is then known), then grant up to the next command."""
        t = self._tick_ns
        if t < 0 or self.done or not self.link.book.ready(t, self._start_received):
            return
        if t >= self._next_ns:
            self._next_ns += self.period_ns * ((t - self._next_ns) // self.period_ns + 1)
            self._on_timer()
            if self.done:
                return
        self.link.grant(self._next_ns - 1, self._out_ns)

    def _on_start_msg(self, msg: Image) -> None:
        if self.lockstep:
            self._start_rx_ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if self.t0 is None:
            # the stream's own time origin (stamp of its first sample), not the arrival time:
            # a late delivery must not shift the motion against the sEMG activation profile
            stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
            self.t0 = stamp if abs(stamp - self._now()) < 5.0 else self._now()
            self.get_logger().info(f"first message on {self.params['start_topic']}: demonstration starts")
            if not self.lockstep:   # (lockstep: the subscription stays, it tells the stream's progress)
                self.destroy_subscription(self.sub)  # only the start signal was needed

    def _on_timer(self) -> None:
        if self.t0 is None:
            self._send(self.q[0])   # hold the start pose until the start signal
            return
        elapsed = self._now() - self.t0
        i = min(int(elapsed * self.params["rate"]), len(self.t) - 1)
        self._send(self.q[i])
        if elapsed > self.demo.duration + self.params["hold"] and not self.done:
            self.done = True
            self.get_logger().info("demonstration finished")
            self.finished = True    # run_node's loop ends: exit code 0

    def _send(self, q: np.ndarray) -> None:
        cmd = self._cmd
        cmd.position = [float(v) for v in q]
        if self.lockstep:
            cmd.header.stamp.sec, cmd.header.stamp.nanosec = divmod(self._tick_ns, 1_000_000_000)
            self._out_ns = self._tick_ns
        self.pub.publish(cmd)

    def close(self) -> None:
        self.wait_for_acks()   # every command delivered (e.g. recorded) before the node exits


def main(argv: list[str] | None = None) -> None:
    sys.exit(run_node(TeleopDemonstrator, argv))


if __name__ == "__main__":
    main()
