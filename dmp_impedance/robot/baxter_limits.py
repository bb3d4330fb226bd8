"""Baxter left-arm names and published limits, without the arm model (no Pinocchio import).

The figures of :mod:`dmp_impedance.robot.baxter` that need no kinematics: the processes that use
only these (the planner's joint-limit checks) import this module and skip Pinocchio's start-up
cost. :mod:`dmp_impedance.robot.baxter` re-exports every name, so either module may be imported.
Units: rad, rad/s, N m, N m s/rad.
"""
from __future__ import annotations

import numpy as np

JOINT_NAMES: tuple[str, ...] = (
    "left_s0", "left_s1", "left_e0", "left_e1", "left_w0", "left_w1", "left_w2",
)
N_JOINTS = 7
ENDPOINT = "left_gripper"
ARM_MOUNT = "left_arm_mount"
#: the frames a drawing of the arm joins, proximal to distal (LeftArm.fk takes each name)
LINK_FRAMES: tuple[str, ...] = (ARM_MOUNT, *JOINT_NAMES, "left_hand", ENDPOINT)
HALF_PI = 1.57079632679  # as written in the URDF

# --------------------------------------------------------------------------- published figures
#: URDF joint limits (baxter.md 3.1); effort: xacro values (s1 50 N m, not the deprecated 100)
POSITION_LOWER = np.array([-1.70167993878, -2.147, -3.05417993878, -0.05, -3.059, -1.57079632679, -3.059])
POSITION_UPPER = np.array([1.70167993878, 1.047, 3.05417993878, 2.618, 3.059, 2.094, 3.059])
VELOCITY_LIMIT = np.array([1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0])
EFFORT_LIMIT = np.array([50.0, 50.0, 50.0, 50.0, 15.0, 15.0, 15.0])
URDF_DAMPING = np.full(N_JOINTS, 0.7)
#: ``baxter_interface`` neutral pose
NEUTRAL = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
