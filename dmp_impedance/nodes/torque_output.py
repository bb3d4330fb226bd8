"""The impedance bridge's torque output: Baxter's joint command or a ros2_control effort controller.

The bridge computes one torque vector per control period in its own joint order
(:data:`dmp_impedance.robot.baxter.JOINT_NAMES`); an output turns it into the bytes of one
message, written in place into a serialized template (:mod:`dmp_impedance.wire.templates`: no
message object on the 1 kHz path), and says what to send when the bridge stops commanding
(:meth:`TorqueOutput.release`: joint states stale, or the bridge stops).

* ``baxter``: ``sensor_msgs/JointState`` on ``/robot/limb/left/joint_command`` with only
  ``effort`` filled (Baxter's TORQUE mode), stamped. Release: nothing; Baxter (and
  ``fake_baxter``) fall back to holding position after their own command timeout (0.2 s).
* ``ros2_control``: ``std_msgs/Float64MultiArray`` on ``/<controller_name>/commands``, the
  command of ``forward_command_controller`` / ``effort_controllers/JointGroupEffortController``:
  ``data[i]`` is the torque of ``controller_joints[i]`` (mapped by name; ``layout`` empty, no
  stamp). Release: one all-zero command. A forward controller has no command timeout and applies
  its last command until a new one arrives; a constant torque nobody updates any more is an
  open-loop push (on a gravity-compensated arm it accelerates the arm into its limits), zero is
  what the controller itself writes when it is deactivated. See docs/ROS_INTERFACE.md.
"""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np
from rclpy.exceptions import InvalidTopicNameException
from rclpy.validate_full_topic_name import validate_full_topic_name
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from dmp_impedance import topics
from dmp_impedance.suggest import closest_hint
from dmp_impedance.wire.templates import float64_array_template, joint_state_template

__all__ = ["OUTPUTS", "BaxterOutput", "Ros2ControlOutput", "TorqueOutput", "controller_joints_problem",
           "controller_topic", "topic_problem"]

#: the values of the bridge's ``output`` parameter
OUTPUTS = ("baxter", "ros2_control")


def controller_topic(controller_name: str) -> str:
    """The command topic of the ros2_control controller ``controller_name``: ``/<name>/commands``
    (a controller manager in a namespace: ``controller_name: ns/effort_controller``)."""
    return "/" + controller_name.strip("/") + "/commands"


def topic_problem(name: str) -> str | None:
    """Why ``name`` is not a valid absolute topic name, or None."""
    try:
        validate_full_topic_name(name)
    except InvalidTopicNameException as exc:
        return str(exc).splitlines()[0].rstrip(":")
    return None


def controller_joints_problem(joints: Sequence[str], names: Sequence[str]) -> str | None:
    """Why ``joints`` (a controller's ``joints`` list) cannot be commanded by a bridge that controls
    ``names``, or None: every controller joint must be one of ``names``, each once."""
    if not joints:
        return "is empty: list the controller's joints (its 'joints' parameter, in its order)"
    for j in joints:
        if j not in names:
            return (f"names '{j}', which the bridge does not control{closest_hint(j, names)} "
                    f"(its joints: {', '.join(names)})")
    dup = sorted({j for j in joints if list(joints).count(j) > 1})
    if dup:
        return f"names {', '.join(dup)} more than once"
    return None


class TorqueOutput:
    """One output of the bridge: the message type and topic, and the serialized commands."""

    msg_type: Any
    topic: str
    #: whether the message has a header stamp (:meth:`set_stamp` writes it)
    stamped: bool = False

    def set_stamp(self, sec: int, nanosec: int) -> None:
        """Stamp of the next :meth:`command` (only when :attr:`stamped`)."""

    def command(self, tau: np.ndarray) -> bytes:
        """The serialized command for the torques ``tau`` [N m] (bridge joint order)."""
        raise NotImplementedError

    def release(self) -> bytes | None:
        """What to send once when the bridge stops commanding (None: nothing)."""
        return None


class BaxterOutput(TorqueOutput):
    """Baxter's TORQUE-mode joint command (JointState, ``effort`` only)."""

    msg_type = JointState
    topic = topics.LEFT_JOINT_COMMAND
    stamped = True

    def __init__(self, names: Sequence[str]) -> None:
        self._cmd = joint_state_template(names, "", ("effort",))

    def set_stamp(self, sec: int, nanosec: int) -> None:
        self._cmd.set_stamp(sec, nanosec)

    def command(self, tau: np.ndarray) -> bytes:
        self._cmd.blocks[0][:] = tau
        return self._cmd.payload()


class Ros2ControlOutput(TorqueOutput):
    """Float64MultiArray for a ros2_control forward effort controller, in its joint order."""

    msg_type = Float64MultiArray

    def __init__(self, names: Sequence[str], controller_name: str, controller_joints: Sequence[str]) -> None:
        problem = controller_joints_problem(controller_joints, names)
        if problem:
            raise ValueError(f"controller_joints {problem}")
        self.topic = controller_topic(controller_name)
        self.joints = list(controller_joints)
        self._index = np.array([list(names).index(j) for j in controller_joints], dtype=np.intp)
        self._cmd = float64_array_template(len(controller_joints))
        self._zero = self._cmd.payload()          # the template starts at all zeros

    def command(self, tau: np.ndarray) -> bytes:
        # mode="clip": numpy writes straight into out (mode="raise" buffers); the indices are valid
        np.take(tau, self._index, out=self._cmd.blocks[0], mode="clip")
        return self._cmd.payload()

    def release(self) -> bytes:
        return self._zero
