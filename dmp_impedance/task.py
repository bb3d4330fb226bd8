"""Cutting task environment inside the physics loop (no ROS imports).

A block of material sits on a support that leaves the cut line free (the knife can pass below
the block once it is cut through). The knife is the ``left_gripper`` tip; the blade plane is
vertical and only the vertical contact force is modelled (the knife slides freely along the cut).

Model (base frame, z up; ``z_f`` = cut front, starts at the block top ``z_top``; tip height ``z``)::

    penetration        d = z_f - z                       (contact while d > 0, tip over the block)
    elastic force      F_e = k_e d                       [N], k_e = contact_stiffness
    resistance         R  = F_c + mu_d (z_top - z_f)     [N], fracture force + blade friction
                                                          growing with the cut depth
    cutting            if F_e > R: the front advances, z_f = z + R / k_e  (F_e = R)
    contact force      F  = max(0, F_e - b * v_z)        [N], b = viscosity (v_z tip velocity)
    on the arm         tau_ext = J(q)^T [0, 0, F, 0, 0, 0]^T

The cut depth is ``z_top - z_f``; the task succeeds (latched) when the front reaches the
block bottom: the knife has passed through the whole thickness, after which the two halves
separate and exert no force. The outcome is decided only by this physics and the material
parameters: the arm advances the cut only if its impedance can push with more than ``R``.

Quasi-static check (no dynamics): a joint impedance ``K_j`` around a reference that ends
``overshoot`` below the block bottom cuts through iff
``(F_c + mu_d h) (1/k_z + 1/k_e) <= overshoot`` with ``k_z = 1 / (J K_j^-1 J^T)_zz`` the endpoint
stiffness along z (:func:`quasi_static_cut`).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import yaml

from .baxter import LeftArm
from .resources import config_path

STATE_FIELDS = ("depth", "progress", "success", "force_z", "front_z", "tip_z", "penetration",
                "in_contact", "cutting", "stalled", "thickness", "peak_force_z")


@dataclass(frozen=True)
class Material:
    """Cutting material. Units: N/m, N, N/m, N s/m."""

    contact_stiffness: float      # k_e, elastic stiffness of the contact [N/m]
    fracture_force: float         # F_c, force needed to advance the cut [N]
    friction_per_depth: float     # mu_d, blade friction per metre of cut depth [N/m]
    viscosity: float              # b, viscous resistance to the tip velocity [N s/m]

    def validate(self) -> None:
        for k, v in asdict(self).items():
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"material.{k} must be finite and >= 0, got {v}")
        if self.contact_stiffness <= 0.0:
            raise ValueError("material.contact_stiffness must be > 0")


@dataclass(frozen=True)
class Block:
    """Block geometry in the base frame [m]: footprint centre/size (x, y), bottom height, thickness."""

    center_xy: tuple[float, float]
    size_xy: tuple[float, float]
    bottom_z: float
    thickness: float

    @property
    def top_z(self) -> float:
        return self.bottom_z + self.thickness

    def validate(self) -> None:
        vals = [*self.center_xy, *self.size_xy, self.bottom_z, self.thickness]
        if len(self.center_xy) != 2 or len(self.size_xy) != 2 or not all(math.isfinite(v) for v in vals):
            raise ValueError("block: center_xy and size_xy need 2 finite values, bottom_z/thickness finite")
        if self.thickness <= 0 or min(self.size_xy) <= 0:
            raise ValueError("block: thickness and size_xy must be > 0")


@dataclass(frozen=True)
class ReferenceMotion:
    """The vertical cut the demonstration performs (and the tuning of the objects assumed)."""

    xy: tuple[float, float]
    start_z: float
    end_z: float
    duration: float

    def validate(self) -> None:
        if self.duration <= 0 or not self.start_z > self.end_z:
            raise ValueError("reference_motion: duration > 0 and start_z > end_z required")


@dataclass(frozen=True)
class CuttingObject:
    """One object file of ``config/objects/``."""

    name: str
    block: Block
    material: Material
    motion: ReferenceMotion | None = None
    description: str = ""
    source: str = ""

    @staticmethod
    def from_dict(d: dict[str, Any], source: str = "") -> "CuttingObject":
        try:
            b, m = d["block"], d["material"]
            block = Block(tuple(float(x) for x in b["center_xy"]), tuple(float(x) for x in b["size_xy"]),
                          float(b["bottom_z"]), float(b["thickness"]))
            material = Material(float(m["contact_stiffness"]), float(m["fracture_force"]),
                                float(m["friction_per_depth"]), float(m["viscosity"]))
            motion = None
            if d.get("reference_motion"):
                r = d["reference_motion"]
                motion = ReferenceMotion(tuple(float(x) for x in r["xy"]), float(r["start_z"]),
                                         float(r["end_z"]), float(r["duration"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"object file {source or '<dict>'}: missing or bad field ({exc})") from None
        obj = CuttingObject(str(d.get("name", Path(source).stem if source else "object")), block, material,
                            motion, str(d.get("description", "")), source)
        block.validate()
        material.validate()
        if motion is not None:
            motion.validate()
        return obj

    @staticmethod
    def load(name_or_path: str) -> "CuttingObject":
        """Load ``config/objects/<name>.yaml`` or a YAML file path."""
        path = Path(name_or_path)
        if not path.suffix:
            path = config_path("objects", f"{name_or_path}.yaml")
        if not path.is_file():
            raise ValueError(f"object file not found: {path}")
        with open(path, encoding="utf-8") as fh:
            data = yaml.safe_load(fh)
        if not isinstance(data, dict):
            raise ValueError(f"object file {path}: expected a mapping")
        return CuttingObject.from_dict(data, str(path))


class CuttingTask:
    """The cutting block as a :class:`dmp_impedance.physics.ContactModel`.

    ``joint_torque`` is called once per physics step; it advances the cut front and returns
    ``J^T w`` (or ``None`` without contact). Read the outcome from :meth:`state` /
    the attributes ``depth``, ``success``, ``force`` (contact force on the knife, base axes [N]).
    """

    def __init__(self, obj: CuttingObject, arm: LeftArm | None = None, stall_time: float = 0.5) -> None:
        self.obj = obj
        self.arm = (arm or LeftArm()).copy()
        self.model = self.arm.model
        self.data = self.model.createData()
        self.fid = self.arm.endpoint_frame
        self.stall_time = float(stall_time)
        b = obj.block
        self._cx, self._cy = b.center_xy
        self._hx, self._hy = 0.5 * b.size_xy[0], 0.5 * b.size_xy[1]
        self._top, self._bottom, self._h = b.top_z, b.bottom_z, b.thickness
        m = obj.material
        self._ke, self._fc, self._mu, self._b = (m.contact_stiffness, m.fracture_force,
                                                 m.friction_per_depth, m.viscosity)
        self._tau = np.zeros(7)
        self.force = np.zeros(3)
        self.reset()

    def reset(self) -> None:
        """A fresh, uncut block."""
        self.front_z = self._top
        self.success = False
        self.in_contact = False
        self.cutting = False
        self.tip = np.zeros(3)
        self.penetration = 0.0
        self.force[:] = 0.0
        self.peak_force = 0.0
        self.t_last_advance = 0.0
        self.t = 0.0
        self.t_success = math.nan

    @property
    def depth(self) -> float:
        """Cut depth [m] (0 .. thickness)."""
        return self._top - self.front_z

    @property
    def progress(self) -> float:
        """Cut depth / thickness in [0, 1]."""
        return min(1.0, max(0.0, self.depth / self._h))

    @property
    def stalled(self) -> bool:
        """In contact, not through, and the front has not advanced for ``stall_time`` s."""
        return self.in_contact and not self.success and self.t - self.t_last_advance > self.stall_time

    def joint_torque(self, q: np.ndarray, qd: np.ndarray, t: float, dt: float) -> np.ndarray | None:
        """Contact torques J^T w at (q, qd) [N m]; advances the cut. See the module docstring."""
        self.t = t
        pin.forwardKinematics(self.model, self.data, q)
        p = pin.updateFramePlacement(self.model, self.data, self.fid).translation
        x, y, z = p[0], p[1], p[2]
        self.tip[0], self.tip[1], self.tip[2] = x, y, z
        pen = self.front_z - z
        if (self.success or pen <= 0.0 or abs(x - self._cx) > self._hx or abs(y - self._cy) > self._hy):
            self.penetration = max(pen, 0.0) if not self.success else 0.0
            if self.in_contact or self.force[2] != 0.0:
                self.in_contact = False
                self.cutting = False
                self.force[2] = 0.0
            return None
        J = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.LOCAL_WORLD_ALIGNED)
        jz = J[2]
        vz = float(jz @ qd)
        resistance = self._fc + self._mu * (self._top - self.front_z)
        f_el = self._ke * pen
        self.cutting = f_el > resistance
        if self.cutting:
            self.front_z = z + resistance / self._ke
            f_el = resistance
            self.t_last_advance = t
            if self.front_z <= self._bottom:
                self.front_z = self._bottom
                self.success = True
                self.t_success = t
        if not self.in_contact:
            self.t_last_advance = t
        self.in_contact = True
        self.penetration = self.front_z - z
        force = f_el - self._b * vz
        force = force if force > 0.0 else 0.0
        self.force[2] = force
        if force > self.peak_force:
            self.peak_force = force
        np.multiply(jz, force, out=self._tau)
        return self._tau

    def state(self) -> dict[str, float]:
        """Named task state (the values of ``/task/state``); booleans as 0.0/1.0."""
        return {
            "depth": self.depth, "progress": self.progress, "success": float(self.success),
            "force_z": float(self.force[2]), "front_z": self.front_z, "tip_z": float(self.tip[2]),
            "penetration": self.penetration, "in_contact": float(self.in_contact),
            "cutting": float(self.cutting), "stalled": float(self.stalled), "thickness": self._h,
            "peak_force_z": self.peak_force,
        }


# --------------------------------------------------------------------------- helpers
def vertical_knife_rotation(arm: LeftArm, q: np.ndarray) -> np.ndarray:
    """Rotation of ``left_gripper`` at ``q`` turned minimally so that its z axis points down."""
    R = arm.fk(q)[:3, :3]
    z = R[:, 2]
    target = np.array([0.0, 0.0, -1.0])
    axis = np.cross(z, target)
    s, c = np.linalg.norm(axis), float(z @ target)
    if s < 1e-12:
        return R.copy()
    return pin.exp3(axis / s * math.atan2(s, c)) @ R


def reference_cut(arm: LeftArm, motion: ReferenceMotion, *, q_seed: np.ndarray | None = None,
                  dt: float = 0.01, hold: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Joint trajectory of the reference cut: a vertical minimum-jerk line of the knife tip.

    From ``(xy, start_z)`` to ``(xy, end_z)`` in ``duration`` s with the knife vertical, solved by
    IK sample by sample (seeded with the previous one, initial seed: neutral). Returns
    ``(t (N,), q (N, 7))``; ``hold`` s of the final posture are appended.
    """
    q = arm.neutral.copy() if q_seed is None else np.asarray(q_seed, dtype=float).copy()
    R = vertical_knife_rotation(arm, q)
    n = int(round(motion.duration / dt)) + 1
    t = np.linspace(0.0, motion.duration, n)
    s = t / motion.duration
    shape = 10 * s**3 - 15 * s**4 + 6 * s**5
    z = motion.start_z + (motion.end_z - motion.start_z) * shape
    out = np.empty((n, 7))
    T = np.eye(4)
    T[:3, :3] = R
    T[0, 3], T[1, 3] = motion.xy
    for i in range(n):
        T[2, 3] = z[i]
        q, ok = arm.inverse_kinematics(T, q, tol=1e-9, free_yaw=True)
        if not ok:
            raise ValueError(f"reference cut: IK failed at z = {z[i]:.3f} m")
        out[i] = q
    if hold > 0:
        nh = int(round(hold / dt))
        t = np.concatenate([t, t[-1] + dt * np.arange(1, nh + 1)])
        out = np.vstack([out, np.repeat(out[-1:], nh, axis=0)])
    return t, out


def endpoint_stiffness_z(arm: LeftArm, q: np.ndarray, k_joint: np.ndarray) -> float:
    """Endpoint stiffness along base z of a joint stiffness (7,) [N/m]: 1 / (J K^-1 J^T)_zz."""
    return float(1.0 / arm.endpoint_compliance(q, np.asarray(k_joint, dtype=float))[2, 2])


def quasi_static_cut(arm: LeftArm, obj: CuttingObject, q_end: np.ndarray, k_joint: np.ndarray,
                     end_z: float) -> dict[str, float]:
    """Static prediction of the final cut depth for a joint impedance ending at ``end_z``.

    Series springs arm (k_z) + contact (k_e) pulled ``z_top - end_z`` down against
    ``R(d) = F_c + mu_d d``: ``d = (s (z_top - end_z) - F_c) / (s + mu_d)``, ``s = 1/(1/k_z + 1/k_e)``.
    """
    kz = endpoint_stiffness_z(arm, q_end, k_joint)
    m, b = obj.material, obj.block
    s = 1.0 / (1.0 / kz + 1.0 / m.contact_stiffness)
    d = (s * (b.top_z - end_z) - m.fracture_force) / (s + m.friction_per_depth)
    d = float(min(max(d, 0.0), b.thickness))
    return {"k_z": kz, "depth": d, "success": float(d >= b.thickness),
            "force_needed": m.fracture_force + m.friction_per_depth * b.thickness,
            "force_available": s * (b.bottom_z - end_z)}


def simulate_impedance_cut(obj: CuttingObject, k_joint: np.ndarray | None = None, *,
                           k_profile: np.ndarray | None = None, motion: ReferenceMotion | None = None,
                           trajectory: tuple[np.ndarray, np.ndarray] | None = None,
                           arm: LeftArm | None = None, zeta: float = 0.7, hold: float = 2.0,
                           dt_ref: float = 0.01) -> dict[str, Any]:
    """Offline cut with a joint impedance in TORQUE mode on :class:`~dmp_impedance.physics.ArmSimulator`.

    ``tau = K (q_d - q) + D (qd_d - qd)`` every 1 ms with ``D = 2 zeta sqrt(K diag M(q_d))`` (gravity
    compensation by the robot), along :func:`reference_cut` of ``motion`` (default: the object's)
    followed by ``hold`` s at the end, or along ``trajectory = (t, q)`` (uniform grid, any step
    that is a multiple of 1 ms; ``hold`` is appended too). ``k_joint`` (7,) constant, or
    ``k_profile`` (N, 7) on the reference grid (the last row is held). Returns the final task state, the time series (t, tip z, force z, depth) and
    the reference end posture.
    """
    from .physics import TORQUE_MODE, ArmSimulator  # noqa: PLC0415 - avoid a cycle at import

    arm = arm or LeftArm()
    if trajectory is not None:
        t_ref, q_ref = (np.asarray(a, dtype=float) for a in trajectory)
        dt_ref = float(t_ref[1] - t_ref[0])
        nh = int(round(hold / dt_ref))
        t_ref = np.concatenate([t_ref, t_ref[-1] + dt_ref * np.arange(1, nh + 1)])
        q_ref = np.vstack([q_ref, np.repeat(q_ref[-1:], nh, axis=0)])
    else:
        motion = motion or obj.motion
        if motion is None:
            raise ValueError(f"object {obj.name} has no reference_motion; pass motion= or trajectory=")
        t_ref, q_ref = reference_cut(arm, motion, dt=dt_ref, hold=hold)
    qd_ref = np.gradient(q_ref, t_ref, axis=0)
    if k_profile is None:
        if k_joint is None:
            raise ValueError("give k_joint or k_profile")
        k_profile = np.broadcast_to(np.asarray(k_joint, dtype=float), (len(t_ref), 7))
    elif len(k_profile) < len(t_ref):
        k_profile = np.vstack([k_profile, np.repeat(k_profile[-1:], len(t_ref) - len(k_profile), axis=0)])
    task = CuttingTask(obj, arm)
    sim = ArmSimulator(arm, q0=q_ref[0], contact=task)
    M_diag = np.array([np.diag(arm.mass_matrix(q)) for q in q_ref[:: max(1, len(q_ref) // 20)]]).mean(axis=0)
    steps_per_ref = int(round(dt_ref / sim.dt))
    log = np.empty((len(t_ref), 4))
    for i in range(len(t_ref)):
        K = k_profile[i]
        D = 2.0 * zeta * np.sqrt(K * M_diag)
        i1 = min(i + 1, len(t_ref) - 1)
        for j in range(steps_per_ref):
            a = j / steps_per_ref
            qd_des = (1 - a) * q_ref[i] + a * q_ref[i1]
            vd_des = (1 - a) * qd_ref[i] + a * qd_ref[i1]
            sim.command(TORQUE_MODE, K * (qd_des - sim.q) + D * (vd_des - sim.qd))
            sim.step()
        log[i] = (sim.t, task.tip[2], task.force[2], task.depth)
    out: dict[str, Any] = dict(task.state())
    out.update(t=log[:, 0], tip_z=log[:, 1], force=log[:, 2], depth_series=log[:, 3], q_end=q_ref[-1],
               q_final=sim.q.copy(), tip_final=task.tip.copy(),
               saturations=sim.saturations)
    return out
