"""Baxter left-arm model: limits, forward kinematics, Jacobian, gravity, dynamics, CCT.

The model is built by this module from the published URDF figures of ``baxter_common`` 1.2.0
(joint origins and axes, link masses, centres of mass, inertias, limits; see
``shared/reference/baxter.md`` sections 3.1-3.3) with Pinocchio's programmatic API, so no
URDF file or mesh is needed at run time.

Conventions
-----------
* Joint order: ``left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2`` (proximal to
  distal, as ``baxter_interface.Limb.joint_names()``). Units: rad, rad/s, N m, kg, m.
* World frame = Baxter's ``base`` frame (z up); gravity ``-9.81 m/s^2`` along base z.
* Endpoint = ``left_gripper`` (the knife tip in the cutting task). ``gripper="electric"``
  (default, the ``baxter.urdf.xacro`` default: electric gripper with extended-narrow fingers,
  0.1577 m past ``left_hand``, 0.36 kg) or ``gripper="none"`` (deprecated ``baxter.urdf``:
  0.025 m past ``left_hand``, massless).
* :meth:`LeftArm.jacobian` is 6x7 with rows ``[v; omega]``: the linear velocity of the
  ``left_gripper`` origin and the angular velocity of its frame, **both expressed in base axes**
  (Pinocchio ``LOCAL_WORLD_ALIGNED``). Wrenches are ``[f; m]`` in the same axes, taken about the
  ``left_gripper`` origin, so ``tau = J(q)^T w``.
* The rotor (reflected motor) inertia ``armature`` [kg m^2] is part of the model: it is on the
  diagonal of :meth:`LeftArm.mass_matrix` and used by :meth:`LeftArm.forward_dynamics`. It is not
  a published figure: 0.01 kg m^2 per joint by default (keeps the 0.35 kg wrist stable at 1 kHz).
  Joint viscous damping (URDF 0.7 N m s/rad) is a plant property applied by
  :mod:`dmp_impedance.robot.physics`, not part of ``forward_dynamics``.

Conservative congruence transformation (paper eq. 7, Chen & Kao)
----------------------------------------------------------------
With ``w`` the external wrench acting on the endpoint (base axes) and joint stiffness ``K_j``::

    K_x = J^{+T} (K_j - K_g) J^{+},      K_g = d(J(q)^T w)/dq      (forward, eq. 7)
    K_j = J^T K_x J + K_g (+ N^T K_null N)                          (inverse)

``J^+ = J^T (J J^T)^{-1}`` and ``N = I - J^+ J``. For the 7-DoF arm ``J^T K_x J`` has rank 6;
the optional null-space stiffness makes ``K_j`` regular without changing ``K_x``.
:func:`LeftArm.endpoint_compliance` gives the exact static compliance of the redundant arm,
``C = J (K_j - K_g)^{-1} J^T``, which equals ``K_x^{-1}`` of eq. 7 when ``K_j`` is a multiple
of the identity and differs otherwise (eq. 7 ignores null-space motion).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

# the names and published limits live in baxter_limits (no Pinocchio there); re-exported here
from dmp_impedance.robot.baxter_limits import (
    JOINT_NAMES as JOINT_NAMES,
    N_JOINTS as N_JOINTS,
    ENDPOINT as ENDPOINT,
    ARM_MOUNT as ARM_MOUNT,
    LINK_FRAMES as LINK_FRAMES,
    HALF_PI as HALF_PI,
    POSITION_LOWER as POSITION_LOWER,
    POSITION_UPPER as POSITION_UPPER,
    VELOCITY_LIMIT as VELOCITY_LIMIT,
    EFFORT_LIMIT as EFFORT_LIMIT,
    URDF_DAMPING as URDF_DAMPING,
    NEUTRAL as NEUTRAL,
)

#: fixed base -> left_arm_mount (torso_t0 is identity), URDF xyz / rpy
_ARM_MOUNT = ((0.024645, 0.219645, 0.118588), (0.0, 0.0, 0.7854))
#: joint origins (parent link -> joint frame), URDF xyz / rpy; every axis is local +z
_JOINT_ORIGINS = (
    ((0.055695, 0.0, 0.011038), (0.0, 0.0, 0.0)),                 # s0
    ((0.069, 0.0, 0.27035), (-HALF_PI, 0.0, 0.0)),                # s1
    ((0.102, 0.0, 0.0), (HALF_PI, 0.0, HALF_PI)),                 # e0
    ((0.069, 0.0, 0.26242), (-HALF_PI, -HALF_PI, 0.0)),           # e1
    ((0.10359, 0.0, 0.0), (HALF_PI, 0.0, HALF_PI)),               # w0
    ((0.01, 0.0, 0.2707), (-HALF_PI, -HALF_PI, 0.0)),             # w1
    ((0.115975, 0.0, 0.0), (HALF_PI, 0.0, HALF_PI)),              # w2
)
#: link inertials (moved by each joint): mass, com xyz, (ixx, ixy, ixz, iyy, iyz, izz) about the COM
_LINK_INERTIALS = (
    (5.70044, (0.01783, 0.00086, 0.19127),
     (0.04709102262, 0.00012787556, 0.00614870039, 0.03766976455, 0.00078086899, 0.03595988478)),
    (3.22698, (0.06845, 0.00269, -0.00529),
     (0.01175209419, -0.00030096398, 0.00207675762, 0.0278859752, -0.00018821993, 0.02078749298)),
    (4.31272, (-0.00276, 0.00132, 0.18086),
     (0.02661733557, 0.00029270634, 0.00392189887, 0.02844355207, 0.0010838933, 0.01248008322)),
    (2.07206, (0.02611, 0.00159, -0.01117),
     (0.00711582686, 0.00036036173, 0.0007459496, 0.01318227876, -0.00019663418, 0.00926852064)),
    (2.24665, (-0.00168, 0.0046, 0.13952),
     (0.01667742825, 0.00018403705, 0.00018657629, 0.01675457264, -0.00064732352, 0.0037463115)),
    (1.60979, (0.06041, 0.00697, 0.006),
     (0.00387607152, -0.00044384784, -0.00021115038, 0.00700537914, 0.00015348067, 0.0055275524)),
    (0.35093, (0.00198, 0.00125, 0.01855),
     (0.00025289155, 0.00000575311, -0.00000159345, 0.0002688601, -0.00000519818, 0.0003074118)),
)
#: left_hand (fixed to the wrist at z = 0.11355)
_HAND_OFFSET = 0.11355
_HAND_INERTIAL = (0.19125, (0.01093, 0.00042, -0.01532),
                  (0.00017588, 0.00000147073, 0.0000243633, 0.00021166377, 0.00000172689, 0.00023745397))
#: endpoint offset past left_hand along its z, by gripper variant
GRIPPER_OFFSETS = {"electric": 0.025 + 0.1327, "none": 0.025}


def _se3(xyz: tuple[float, float, float], rpy: tuple[float, float, float]) -> pin.SE3:
    """URDF origin -> SE3 (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    return pin.SE3(pin.rpy.rpyToMatrix(*rpy), np.asarray(xyz, dtype=float))


def _inertia(mass: float, com: tuple[float, float, float], i6: tuple[float, ...]) -> pin.Inertia:
    ixx, ixy, ixz, iyy, iyz, izz = i6
    inertia = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    return pin.Inertia(mass, np.asarray(com, dtype=float), inertia)


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, arrays of shape (7,) in joint order: rad, rad/s, N m."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    @property
    def position(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) position limits [rad]."""
        return self.lower, self.upper


def build_model(gripper: str = "electric", armature: float | np.ndarray = 0.01) -> tuple[pin.Model, int]:
    """Build the left-arm Pinocchio model; returns ``(model, endpoint_frame_id)``."""
    if gripper not in GRIPPER_OFFSETS:
        raise ValueError(f"gripper must be one of {sorted(GRIPPER_OFFSETS)}, got {gripper!r}")
    model = pin.Model()
    model.name = "baxter_left_arm"
    parent = 0
    mount = _se3(*_ARM_MOUNT)
    for i, (name, origin, inertial) in enumerate(zip(JOINT_NAMES, _JOINT_ORIGINS, _LINK_INERTIALS)):
        placement = _se3(*origin)
        if i == 0:
            placement = mount * placement
        jid = model.addJoint(parent, pin.JointModelRZ(), placement, name,
                             max_effort=np.array([EFFORT_LIMIT[i]]),
                             max_velocity=np.array([VELOCITY_LIMIT[i]]),
                             min_config=np.array([POSITION_LOWER[i]]),
                             max_config=np.array([POSITION_UPPER[i]]))
        model.appendBodyToJoint(jid, _inertia(*inertial), pin.SE3.Identity())
        model.addJointFrame(jid, -1)        # a frame per joint (named as the joint): link drawing, fk
        parent = jid
    hand = pin.SE3(np.eye(3), np.array([0.0, 0.0, _HAND_OFFSET]))
    model.appendBodyToJoint(parent, _inertia(*_HAND_INERTIAL), hand)
    if gripper == "electric":
        # gripper base 0.3 kg at its origin (0.025 past left_hand); the URDF inertia is a
        # placeholder, replaced by a 0.04 m x 0.05 m cylinder. Two fingers + paddle tips
        # (2 x 0.03 kg) lumped 0.09 m further (mid-finger), as point masses 0.01 m apart.
        gb = pin.SE3(np.eye(3), np.array([0.0, 0.0, _HAND_OFFSET + 0.025]))
        r, h, m = 0.04, 0.05, 0.3
        ixx = m * (3 * r * r + h * h) / 12.0
        model.appendBodyToJoint(parent, pin.Inertia(m, np.zeros(3), np.diag([ixx, ixx, m * r * r / 2])), gb)
        fingers = pin.SE3(np.eye(3), np.array([0.0, 0.0, _HAND_OFFSET + 0.025 + 0.09]))
        mf = 0.06
        model.appendBodyToJoint(parent, pin.Inertia(mf, np.zeros(3), np.diag([mf * 1e-4, mf * 1e-4, mf * 1e-4])),
                                fingers)
    model.addFrame(pin.Frame("left_hand", parent, 0, hand, pin.FrameType.OP_FRAME))
    model.addFrame(pin.Frame(ARM_MOUNT, 0, 0, mount, pin.FrameType.FIXED_JOINT))
    tip = pin.SE3(np.eye(3), np.array([0.0, 0.0, _HAND_OFFSET + GRIPPER_OFFSETS[gripper]]))
    fid = model.addFrame(pin.Frame(ENDPOINT, parent, 0, tip, pin.FrameType.OP_FRAME))
    model.armature = np.broadcast_to(np.asarray(armature, dtype=float), (N_JOINTS,)).copy()
    model.damping = URDF_DAMPING.copy()
    return model, fid


class LeftArm:
    """Baxter left arm (7 revolute joints, base -> ``left_gripper``), Pinocchio backend.

    Not thread-safe: each thread should own its instance (:meth:`copy`).

    Parameters
    ----------
    gripper: ``"electric"`` (default) or ``"none"``, see the module docstring.
    armature: reflected rotor inertia per joint [kg m^2], scalar or (7,).
    """

    joint_names: tuple[str, ...] = JOINT_NAMES

    def __init__(self, gripper: str = "electric", armature: float | np.ndarray = 0.01) -> None:
        self.gripper = gripper
        self.model, self.endpoint_frame = build_model(gripper, armature)
        self.data = self.model.createData()
        self.limits = JointLimits(POSITION_LOWER.copy(), POSITION_UPPER.copy(),
                                  VELOCITY_LIMIT.copy(), EFFORT_LIMIT.copy())
        self.damping = URDF_DAMPING.copy()
        self.neutral = NEUTRAL.copy()
        self.n = N_JOINTS

    def copy(self) -> "LeftArm":
        """An independent instance (own Pinocchio data) with the same parameters."""
        return LeftArm(self.gripper, np.array(self.model.armature))

    @property
    def armature(self) -> np.ndarray:
        """Reflected rotor inertia per joint [kg m^2] (a copy)."""
        return np.array(self.model.armature)

    @property
    def total_mass(self) -> float:
        """Mass of all moving bodies [kg]."""
        return float(sum(self.model.inertias[i].mass for i in range(1, self.model.njoints)))

    # ------------------------------------------------------------------ kinematics
    @staticmethod
    def _q(q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (N_JOINTS,):
            raise ValueError(f"expected 7 joint values, got shape {q.shape}")
        return q

    def fk(self, q: np.ndarray, frame: str = ENDPOINT) -> np.ndarray:
        """Homogeneous transform base -> ``frame`` (default ``left_gripper``), 4x4."""
        q = self._q(q)
        if frame != ENDPOINT and not self.model.existFrame(frame):
            raise ValueError(f"no frame {frame!r} (frames: {', '.join(f.name for f in self.model.frames)})")
        fid = self.endpoint_frame if frame == ENDPOINT else self.model.getFrameId(frame)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, fid).homogeneous

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Endpoint Jacobian, 6x7, rows [v; omega] of ``left_gripper`` in base axes."""
        q = self._q(q)
        return pin.computeFrameJacobian(self.model, self.data, q, self.endpoint_frame,
                                        pin.LOCAL_WORLD_ALIGNED).copy()

    def joint_axes(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """World axes z_i (7,3), axis points p_i (7,3) and the endpoint position p (3,)."""
        q = self._q(q)
        pin.forwardKinematics(self.model, self.data, q)
        z = np.array([self.data.oMi[i].rotation[:, 2] for i in range(1, 8)])
        p_i = np.array([self.data.oMi[i].translation for i in range(1, 8)])
        p = pin.updateFramePlacement(self.model, self.data, self.endpoint_frame).translation.copy()
        return z, p_i, p

    def jacobian_derivative(self, q: np.ndarray) -> np.ndarray:
        """dJ/dq as an array (6, 7, 7): ``dJ[:, i, k] = d J[:, i] / d q_k`` (analytic).

        For revolute joints ``J_v,i = z_i x (p - p_i)``, ``J_w,i = z_i``; rotating joint k moves
        everything distal of it, so for k <= i: ``dz_i = z_k x z_i``, ``d(p - p_i) = z_k x (p - p_i)``
        and for k > i: ``dz_i = 0``, ``d(p - p_i) = z_k x (p - p_k)``.
        """
        z, p_i, p = self.joint_axes(q)
        r = p - p_i                                            # (7,3) r_i
        zz = np.cross(z[:, None, :], z[None, :, :])            # [k, i] = z_k x z_i
        zr = np.cross(z[:, None, :], r[None, :, :])            # [k, i] = z_k x r_i
        zrk = np.cross(z, r)                                   # [k] = z_k x r_k = dp/dq_k
        k_le_i = np.triu(np.ones((7, 7), dtype=bool))          # [k, i] True where k <= i
        dr = np.where(k_le_i[..., None], zr, zrk[:, None, :])  # d r_i / d q_k
        dz = np.where(k_le_i[..., None], zz, 0.0)              # d z_i / d q_k
        dJv = np.cross(dz, r[None, :, :]) + np.cross(z[None, :, :], dr)   # [k, i, 3]
        out = np.empty((6, 7, 7))
        out[:3] = dJv.transpose(2, 1, 0)
        out[3:] = dz.transpose(2, 1, 0)
        return out

    # ------------------------------------------------------------------ dynamics
    def gravity(self, q: np.ndarray) -> np.ndarray:
        """Gravity torques g(q) [N m] (the torque that holds the arm static)."""
        return pin.computeGeneralizedGravity(self.model, self.data, self._q(q)).copy()

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia M(q) [kg m^2], 7x7 symmetric, rotor armature on the diagonal."""
        M = pin.crba(self.model, self.data, self._q(q))
        return np.triu(M) + np.triu(M, 1).T

    def nonlinear_effects(self, q: np.ndarray, qd: np.ndarray) -> np.ndarray:
        """h(q, qd) = C(q, qd) qd + g(q) [N m]."""
        return pin.nonLinearEffects(self.model, self.data, self._q(q), np.asarray(qd, dtype=float)).copy()

    def forward_dynamics(self, q: np.ndarray, qd: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations qdd = M(q)^-1 (tau - h(q, qd)) [rad/s^2] (ABA, no damping)."""
        return pin.aba(self.model, self.data, self._q(q), np.asarray(qd, dtype=float),
                       np.asarray(tau, dtype=float)).copy()

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """tau = M(q) qdd + h(q, qd) [N m] (RNEA, armature included)."""
        return pin.rnea(self.model, self.data, self._q(q), np.asarray(qd, dtype=float),
                        np.asarray(qdd, dtype=float)).copy()

    def potential_energy(self, q: np.ndarray) -> float:
        """Gravitational potential energy [J] (zero at base height)."""
        return float(pin.computePotentialEnergy(self.model, self.data, self._q(q)))

    def kinetic_energy(self, q: np.ndarray, qd: np.ndarray) -> float:
        """0.5 qd^T M(q) qd [J] (armature included)."""
        qd = np.asarray(qd, dtype=float)
        return float(0.5 * qd @ self.mass_matrix(q) @ qd)

    # ------------------------------------------------------------------ CCT (eq. 7)
    @staticmethod
    def _wrench6(wrench: np.ndarray | None) -> np.ndarray:
        if wrench is None:
            return np.zeros(6)
        w = np.asarray(wrench, dtype=float).ravel()
        if w.shape == (3,):
            w = np.concatenate([w, np.zeros(3)])
        if w.shape != (6,):
            raise ValueError("wrench must be a force (3,) or a wrench [f; m] (6,)")
        return w

    def geometric_stiffness(self, q: np.ndarray, wrench: np.ndarray | None) -> np.ndarray:
        """K_g = d(J(q)^T w)/dq (7x7) for a constant external endpoint wrench w (base axes)."""
        w = self._wrench6(wrench)
        if not w.any():
            return np.zeros((7, 7))
        dJ = self.jacobian_derivative(q)           # (6, i, k)
        return np.einsum("a,aik->ik", w, dJ)

    def cartesian_stiffness(self, q: np.ndarray, k_joint: np.ndarray,
                            wrench: np.ndarray | None = None) -> np.ndarray:
        """Endpoint stiffness from joint stiffness, paper eq. (7): K_x = J^{+T}(K_j - K_g)J^{+}.

        ``k_joint``: (7,) diagonal or (7,7) [N m/rad]; ``wrench``: external force (3,) [N] or
        wrench (6,) acting on the endpoint. Returns 6x6 ([N/m, N/rad; N m/m, N m/rad]); symmetric
        when ``K_j`` is and the wrench is a pure force (K_g is then the Hessian of p(q).f).
        """
        Kj = np.diag(k_joint) if np.ndim(k_joint) == 1 else np.asarray(k_joint, dtype=float)
        J = self.jacobian(q)
        Jp = np.linalg.pinv(J)
        return Jp.T @ (Kj - self.geometric_stiffness(q, wrench)) @ Jp

    def joint_stiffness(self, q: np.ndarray, k_cart: np.ndarray, wrench: np.ndarray | None = None,
                        null_stiffness: float | np.ndarray = 0.0) -> np.ndarray:
        """Inverse CCT: joint stiffness realising endpoint stiffness ``k_cart`` (6x6, or 3x3 translational).

        K_j = J^T K_x J + K_g + N^T K_null N (7x7). A 3x3 ``k_cart`` sets the translational block
        and zero rotational stiffness.
        """
        Kx = np.asarray(k_cart, dtype=float)
        if Kx.shape == (3, 3):
            Kx = np.block([[Kx, np.zeros((3, 3))], [np.zeros((3, 3)), np.zeros((3, 3))]])
        if Kx.shape != (6, 6):
            raise ValueError("k_cart must be 6x6 or 3x3")
        J = self.jacobian(q)
        Kj = J.T @ Kx @ J + self.geometric_stiffness(q, wrench)
        if np.any(np.asarray(null_stiffness) != 0):
            N = np.eye(7) - np.linalg.pinv(J) @ J
            Kn = np.diag(np.broadcast_to(np.asarray(null_stiffness, dtype=float), (7,)))
            Kj = Kj + N.T @ Kn @ N
        return Kj

    def endpoint_compliance(self, q: np.ndarray, k_joint: np.ndarray,
                            wrench: np.ndarray | None = None) -> np.ndarray:
        """Exact static endpoint compliance of the redundant arm, C = J (K_j - K_g)^-1 J^T (6x6).

        A small endpoint wrench change dw moves the endpoint by C dw (joint springs only).
        """
        Kj = np.diag(k_joint) if np.ndim(k_joint) == 1 else np.asarray(k_joint, dtype=float)
        J = self.jacobian(q)
        return J @ np.linalg.solve(Kj - self.geometric_stiffness(q, wrench), J.T)

    # ------------------------------------------------------------------ inverse kinematics
    def inverse_kinematics(self, target: np.ndarray, q0: np.ndarray, *, iterations: int = 200,
                           tol: float = 1e-7, damping: float = 1e-4,
                           position_only: bool = False, free_yaw: bool = False,
                           max_step: float = 0.2) -> tuple[np.ndarray, bool]:
        """Damped least-squares IK for a 4x4 target of ``left_gripper``; returns (q, converged).

        The error is ``log6(T(q)^-1 T_target)`` in the local frame (position only if asked;
        with ``free_yaw`` only the direction of the target's z axis counts, the rotation about
        it is free). Steps are limited to ``max_step`` rad; the null space pulls toward ``q0``;
        joint limits are enforced by clipping.
        """
        goal = pin.SE3(np.asarray(target, dtype=float))   # the 4x4 argument as an SE3
        z_goal = goal.rotation[:, 2].copy()
        q = np.clip(self._q(q0).copy(), POSITION_LOWER, POSITION_UPPER)
        q_rest = q.copy()
        rows = slice(0, 3) if position_only else slice(0, 6)
        for _ in range(iterations):
            pin.forwardKinematics(self.model, self.data, q)
            T = pin.updateFramePlacement(self.model, self.data, self.endpoint_frame)
            if free_yaw:
                z = T.rotation[:, 2]
                axis = np.cross(z, z_goal)
                sn, cs = np.linalg.norm(axis), float(z @ z_goal)
                rot = pin.exp3(axis / sn * np.arctan2(sn, cs)) if sn > 1e-15 else np.eye(3)
                goal = pin.SE3(rot @ T.rotation, goal.translation)
            err = pin.log6(T.actInv(goal)).vector[rows]
            if np.linalg.norm(err) < tol:
                return q, True
            J = pin.computeFrameJacobian(self.model, self.data, q, self.endpoint_frame, pin.LOCAL)[rows]
            JJt = J @ J.T + damping * np.eye(J.shape[0])
            dq = J.T @ np.linalg.solve(JJt, err)
            N = np.eye(7) - np.linalg.pinv(J) @ J
            dq += 0.1 * N @ (q_rest - q)
            norm = np.linalg.norm(dq)
            if norm > max_step:
                dq *= max_step / norm
            q = np.clip(q + dq, POSITION_LOWER, POSITION_UPPER)
        return q, False


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH link transform Rz(theta) Tz(d) Tx(a) Rx(alpha), 4x4."""
    ct, st, ca, sa = np.cos(theta), np.sin(theta), np.cos(alpha), np.sin(alpha)
    return np.array([[ct, -st * ca, st * sa, a * ct],
                     [st, ct * ca, -ct * sa, a * st],
                     [0.0, sa, ca, d],
                     [0.0, 0.0, 0.0, 1.0]])
