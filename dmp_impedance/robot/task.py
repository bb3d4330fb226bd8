r"""Cutting task environment inside the physics loop (no ROS imports).

A block of material rests on two supports that leave the cut line free (the knife passes below
the block once it is cut through). The knife is the ``left_gripper`` tip of a straight blade
held vertically; its edge runs along base **x** (the block's ``size_xy[0]``, the engaged edge
length ``w``), so the kerf is the plane ``y = y_k`` and base **y** is the kerf normal. The blade is
longer than the block, so the whole width ``w`` is engaged once the crack has started.

Mechanics (push cutting of a soft solid, no chip; Atkins, *The Science and Engineering of
Cutting*, 2009, energy balance of sec. 1.1 of ``shared/reference/cutting.md``; the same three
terms as Mu, Xue & Jia, ICRA 2019: fracture + strain energy + friction)::

    cut depth           d   = z_top - z_f                 (z_f: cut front, z: knife-tip height)
    blade in material   d_b = clip(z_top - z, 0, d)       (length of blade inside the kerf)
    toughness           G(v) = G_c max(1, v / v_0)^n      [J/m^2 = N/m]  rate term (Forte et al.
                                                           2015: Gc of gelatin ~ rate^0.5 above v_0)
    flank pressure      p_c = E t_b / (2 a)               [Pa]   each kerf wall pushed aside by
                                                           half the blade thickness t_b over the
                                                           half-width a = size_xy[1] / 2
    edge contact        F_e = k_e (z_f - z),  k_e = E w   [N]    indentation by the edge
    kerf wall (y)       F_y = -k_w (y - y_k) - k_w tau_v v_y,  k_w = 2 E w d_b / a
    flank normal force  N   = 2 p_c w d_b + |F_y|         [N]    both flanks
    flank friction      F_t = Coulomb friction in the kerf plane (x, z), |F_t| <= mu N: an
                        elasto-plastic stick spring k_w about an anchor that slides when the
                        limit is reached (static friction holds a stalled knife, kinetic
                        friction opposes sliding), damped with tau_v while sticking

The front advances (the crack grows) while the edge force would exceed the fracture resistance:
if ``k_e (z_f - z) > G(v) w`` then ``z_f = z + G(v) w / k_e`` (``F_e = G(v) w``), ``v`` the
downward tip speed. The quasi-static resistance to pushing the knife down at depth ``d`` is
therefore ``R(d) = G_c w + mu (2 p_c w d + |F_y|)`` (:meth:`CuttingObject.resistance`), the
fracture term plus the friction on the blade flanks growing with depth (Atkins' form
``F = R w + mu p_c 2 w d``). The wrench on the arm is ``tau_ext = J_v(q)^T F`` (point contact at
the tip, no moment). The task succeeds (latched) when the front reaches the block bottom: the
halves separate and exert no force. Before the crack starts the knife meets only the edge
contact; once started, the kerf holds the blade laterally (wall spring in y, friction in x).

Not modelled: crack initiation by a blunt edge (a sharp knife: the first advance happens at
``F_e = G w``), slicing (the knife moves along z only: slice-push ratio 0), adhesion of gels.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, cast

import numpy as np
import pinocchio as pin

from dmp_impedance.robot.baxter import LeftArm
from dmp_impedance.resources import config_path
from dmp_impedance.suggest import closest_hint
from dmp_impedance.yaml_files import read_yaml_mapping

STATE_FIELDS = ("depth", "progress", "success", "force_z", "front_z", "tip_z", "penetration",
                "in_contact", "cutting", "stalled", "thickness", "peak_force_z",
                "force_x", "force_y", "kerf_offset", "edge_slip", "resistance")
OBJECT_FILE_VERSION = 2


def _pair(value: Any) -> tuple[float, float]:
    """An (x, y) field of an object file as floats; its length is checked by ``validate()``."""
    return cast(tuple[float, float], tuple(float(x) for x in value))


def _check_keys(section: str, data: dict[str, Any], known: list[str], source: str) -> None:
    for key in data:
        if key not in known:
            raise ValueError(f"object file {source or '<dict>'}: unknown key '{section}{key}'"
                             f"{closest_hint(str(key), known)}")


@dataclass(frozen=True)
class Material:
    """Cutting material (SI units); the sources of each value are in the object files."""

    young_modulus: float              # E [Pa]
    toughness: float                  # G_c, quasi-static fracture toughness [J/m^2]
    friction_coefficient: float       # mu, blade flank - material [-]
    toughness_rate_exponent: float = 0.0    # n, G = G_c max(1, v/v_0)^n [-]
    toughness_rate_reference: float = 1.0e-3 / 6.0   # v_0 [m/s] (10 mm/min)
    damping_time: float = 0.005       # tau_v, Kelvin-Voigt time of the kerf wall and stick spring [s]
    material_class: str = ""          # e.g. "gelatin gel 10 % w/w"

    def validate(self) -> None:
        for k, v in asdict(self).items():
            if k == "material_class":
                continue
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"material.{k} must be finite and >= 0, got {v}")
        if self.young_modulus <= 0.0 or self.toughness_rate_reference <= 0.0:
            raise ValueError("material.young_modulus and material.toughness_rate_reference must be > 0")

    def toughness_at(self, speed: float) -> float:
        """G(v) = G_c max(1, v / v_0)^n [J/m^2] at the downward cutting speed ``speed`` [m/s]."""
        r = speed / self.toughness_rate_reference
        return self.toughness * (r ** self.toughness_rate_exponent if r > 1.0 else 1.0)


@dataclass(frozen=True)
class Knife:
    """Blade geometry [m]."""

    blade_thickness: float = 0.002     # t_b (spine) [m]

    def validate(self) -> None:
        if not (math.isfinite(self.blade_thickness) and self.blade_thickness > 0):
            raise ValueError("knife.blade_thickness must be > 0")


@dataclass(frozen=True)
class Block:
    """Block geometry in the base frame [m]: footprint centre/size (x, y), bottom height, thickness.

    ``size_xy[0]`` is the length of the knife edge engaged (the edge runs along x), ``size_xy[1]``
    the width across the kerf.
    """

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
    """The vertical cut the demonstration performs."""

    xy: tuple[float, float]
    start_z: float
    end_z: float
    duration: float

    def validate(self) -> None:
        if self.duration <= 0 or not self.start_z > self.end_z:
            raise ValueError("reference_motion: duration > 0 and start_z > end_z required")


@dataclass(frozen=True)
class CuttingObject:
    """One object file of ``config/objects/`` (version 2: material class, knife, block)."""

    name: str
    block: Block
    material: Material
    knife: Knife = Knife()
    motion: ReferenceMotion | None = None
    description: str = ""
    source: str = ""

    # ------------------------------------------------------------------ derived mechanics
    @property
    def edge_length(self) -> float:
        """w: knife edge engaged in the block [m]."""
        return float(self.block.size_xy[0])

    @property
    def half_width(self) -> float:
        """a: half the block width across the kerf [m]."""
        return 0.5 * float(self.block.size_xy[1])

    @property
    def flank_pressure(self) -> float:
        """p_c = E t_b / (2 a): clamping pressure of the kerf walls on the blade flanks [Pa]."""
        return self.material.young_modulus * self.knife.blade_thickness / (2.0 * self.half_width)

    @property
    def edge_stiffness(self) -> float:
        """k_e = E w: indentation stiffness of the edge contact [N/m]."""
        return self.material.young_modulus * self.edge_length

    @property
    def wall_stiffness_per_depth(self) -> float:
        """k_w / d_b = 2 E w / a: lateral kerf-wall stiffness per metre of blade in the kerf [N/m^2]."""
        return 2.0 * self.material.young_modulus * self.edge_length / self.half_width

    def fracture_force(self, speed: float = 0.0) -> float:
        """G(v) w: force that advances the crack at downward speed ``speed`` [N]."""
        return self.material.toughness_at(speed) * self.edge_length

    def friction_force(self, depth: float, lateral: float = 0.0) -> float:
        """mu N: flank friction limit at blade depth ``depth`` [m] with lateral wall force [N]."""
        return self.material.friction_coefficient * (
            2.0 * self.flank_pressure * self.edge_length * depth + abs(lateral))

    def resistance(self, depth: float, lateral: float = 0.0, speed: float = 0.0) -> float:
        """R = G(v) w + mu (2 p_c w d + |F_y|): force to push the knife on at depth ``depth`` [N]."""
        return self.fracture_force(speed) + self.friction_force(depth, lateral)

    # ------------------------------------------------------------------ files
    @staticmethod
    def from_dict(d: dict[str, Any], source: str = "") -> "CuttingObject":
        src = source or "<dict>"
        _check_keys("", d, ["version", "name", "description", "block", "material", "knife",
                            "reference_motion"], source)
        version = d.get("version", OBJECT_FILE_VERSION)
        if version != OBJECT_FILE_VERSION:
            raise ValueError(f"object file {src}: version {version} not supported (this code reads "
                             f"version {OBJECT_FILE_VERSION}: material class, knife, block)")
        mat_keys = [f.name for f in fields(Material)]
        try:
            b, m = d["block"], d["material"]
            if not isinstance(b, dict) or not isinstance(m, dict):
                raise TypeError("block and material must be mappings")
            _check_keys("block.", b, ["center_xy", "size_xy", "bottom_z", "thickness"], source)
            _check_keys("material.", m, mat_keys, source)
            block = Block(_pair(b["center_xy"]), _pair(b["size_xy"]),
                          float(b["bottom_z"]), float(b["thickness"]))
            mat_kw: dict[str, Any] = {k: (str(v) if k == "material_class" else float(v)) for k, v in m.items()}
            material = Material(**mat_kw)
            kn = d.get("knife") or {}
            _check_keys("knife.", kn, ["blade_thickness"], source)
            knife = Knife(**{k: float(v) for k, v in kn.items()})
            motion = None
            if d.get("reference_motion"):
                r = d["reference_motion"]
                _check_keys("reference_motion.", r, ["xy", "start_z", "end_z", "duration"], source)
                motion = ReferenceMotion(_pair(r["xy"]), float(r["start_z"]),
                                         float(r["end_z"]), float(r["duration"]))
        except (KeyError, TypeError, ValueError) as exc:
            if str(exc).startswith("object file"):          # an unknown key: already one line
                raise ValueError(str(exc)) from None
            raise ValueError(f"object file {src}: missing or bad field ({exc})") from None
        obj = CuttingObject(str(d.get("name", Path(source).stem if source else "object")), block, material,
                            knife, motion, str(d.get("description", "")), source)
        try:
            block.validate()
            material.validate()
            knife.validate()
            if motion is not None:
                motion.validate()
        except ValueError as exc:
            raise ValueError(f"object file {src}: {exc}") from None
        return obj

    @staticmethod
    def load(name_or_path: str) -> "CuttingObject":
        """Load ``config/objects/<name>.yaml`` or a YAML file path."""
        path = Path(name_or_path)
        if not path.suffix:
            path = config_path("objects", f"{name_or_path}.yaml")
        if not path.is_file():
            raise ValueError(f"object file not found: {path}")
        data = read_yaml_mapping(path, "object file")
        return CuttingObject.from_dict(data, str(path))


class CuttingTask:
    """The cutting block as a :class:`dmp_impedance.robot.physics.ContactModel`.

    ``joint_torque`` is called once per physics step; it advances the cut front and the friction
    anchor and returns ``J_v^T F`` (or ``None`` without contact). Read the outcome from
    :meth:`state` / the attributes ``depth``, ``success``, ``force`` (contact force on the knife,
    base axes [N]), ``kerf_y`` (the kerf plane, set when the crack starts).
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
        self._mat = m
        self._w = obj.edge_length
        self._gw0 = obj.fracture_force(0.0)           # G_c w, the quasi-static fracture force
        self._ke = obj.edge_stiffness
        self._kw_per_d = obj.wall_stiffness_per_depth
        self._pc2w = 2.0 * obj.flank_pressure * obj.edge_length
        self._mu = m.friction_coefficient
        self._tv = m.damping_time
        self._tau = np.zeros(7)
        self._f6 = np.zeros(6)
        self.force = np.zeros(3)
        self.reset()

    def reset(self) -> None:
        """A fresh, uncut block."""
        self.front_z = self._top
        self.success = False
        self.in_contact = False
        self.cutting = False
        self.engaged = False
        self.kerf_y = math.nan
        self.kerf_x0 = math.nan
        self.anchor = np.zeros(2)          # stick point of the flank friction in (x, z) [m]
        self.slipping = False
        self.tip = np.zeros(3)
        self.penetration = 0.0
        self.force[:] = 0.0
        self.peak_force = 0.0
        self.max_kerf_offset = 0.0
        self.max_edge_slip = 0.0
        self.t_last_advance = 0.0
        self.t = 0.0
        self.t_success = math.nan
        self.t_first_contact = math.nan
        self.resistance_now = 0.0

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

    @property
    def kerf_offset(self) -> float:
        """Tip distance from the kerf plane, y - y_k [m] (0 before the crack starts)."""
        return 0.0 if not self.engaged else float(self.tip[1] - self.kerf_y)

    @property
    def edge_slip(self) -> float:
        """Tip travel along the edge since the crack started, x - x_0 [m]."""
        return 0.0 if not self.engaged else float(self.tip[0] - self.kerf_x0)

    def _no_contact(self) -> None:
        if self.in_contact or self.force.any():
            self.in_contact = False
            self.cutting = False
            self.force[:] = 0.0

    def joint_torque(self, q: np.ndarray, qd: np.ndarray, t: float, dt: float) -> np.ndarray | None:  # noqa: ARG002 - the physics.ContactModel signature
        """Contact torques J_v^T F at (q, qd) [N m]; advances the cut. See the module docstring."""
        self.t = t
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q)
        p = pin.updateFramePlacement(model, data, self.fid).translation
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        self.tip[0], self.tip[1], self.tip[2] = x, y, z
        pen = self.front_z - z
        if self.success:
            self.penetration = 0.0
            self._no_contact()
            return None
        over = abs(x - self._cx) <= self._hx and abs(y - self._cy) <= self._hy
        # blade inside the kerf: the part of the knife below the top face, down to the front
        d_b = min(max(self._top - z, 0.0), self._top - self.front_z) if self.engaged else 0.0
        if (pen <= 0.0 or not over) and d_b <= 0.0:
            self.penetration = max(pen, 0.0)
            self._no_contact()
            if self.engaged and self._top - z <= 0.0:
                self.anchor[0], self.anchor[1] = x, z     # knife lifted out of the kerf
            return None
        J = pin.computeFrameJacobian(model, data, q, self.fid, pin.LOCAL_WORLD_ALIGNED)
        v = J[:3] @ qd
        vx, vy, vz = float(v[0]), float(v[1]), float(v[2])
        if not self.in_contact:
            self.t_last_advance = t
            if math.isnan(self.t_first_contact):
                self.t_first_contact = t
        self.in_contact = True
        fx = fy = fz = 0.0
        # --- edge contact and crack growth
        self.cutting = False
        if pen > 0.0 and over:
            f_frac = self._mat.toughness_at(-vz if vz < 0.0 else 0.0) * self._w
            f_e = self._ke * pen
            if f_e > f_frac:
                self.cutting = True
                self.front_z = z + f_frac / self._ke
                f_e = f_frac
                self.t_last_advance = t
                if not self.engaged:
                    self.engaged = True
                    self.kerf_y, self.kerf_x0 = y, x
                    self.anchor[0], self.anchor[1] = x, z
                if self.front_z <= self._bottom:
                    self.front_z = self._bottom
                    self.success = True
                    self.t_success = t
                    self.penetration = 0.0
                    self._no_contact()
                    return None
            fz += f_e
        self.penetration = max(self.front_z - z, 0.0)
        # --- kerf: wall spring across, Coulomb friction (stick spring) along the kerf plane
        if self.engaged:
            d_b = min(max(self._top - z, 0.0), self._top - self.front_z)    # the front may have moved
            if d_b > 0.0:
                kw = self._kw_per_d * d_b
                off = y - self.kerf_y
                fy = -kw * (off + self._tv * vy)
                n_force = self._pc2w * d_b + abs(fy)
                limit = self._mu * n_force
                ex, ez = x - self.anchor[0], z - self.anchor[1]
                tx = -kw * (ex + self._tv * vx)
                tz = -kw * (ez + self._tv * vz)
                mag = math.hypot(tx, tz)
                self.slipping = mag > limit
                if self.slipping:
                    # sliding: kinetic friction mu N against the stretch; anchor follows the tip
                    el = math.hypot(ex, ez)
                    if el > 0.0 and kw > 0.0:
                        s = limit / (kw * el)
                        self.anchor[0], self.anchor[1] = x - s * ex, z - s * ez
                        tx, tz = -limit * ex / el, -limit * ez / el
                    else:
                        tx, tz = tx * limit / mag, tz * limit / mag
                fx += tx
                fz += tz
                # R at the front's depth (CuttingObject.resistance, from the cached terms)
                self.resistance_now = self._gw0 + self._mu * (self._pc2w * (self._top - self.front_z) + abs(fy))
                if abs(off) > self.max_kerf_offset:
                    self.max_kerf_offset = abs(off)
                slip = abs(x - self.kerf_x0)
                if slip > self.max_edge_slip:
                    self.max_edge_slip = slip
        f = self.force
        f[0], f[1], f[2] = fx, fy, fz
        if fz > self.peak_force:
            self.peak_force = fz
        f6 = self._f6
        f6[:3] = f
        np.matmul(J.T, f6, out=self._tau)
        return self._tau

    def state(self) -> dict[str, float]:
        """Named task state (the values of ``/task/state``); booleans as 0.0/1.0."""
        return {
            "depth": self.depth, "progress": self.progress, "success": float(self.success),
            "force_z": float(self.force[2]), "front_z": self.front_z, "tip_z": float(self.tip[2]),
            "penetration": self.penetration, "in_contact": float(self.in_contact),
            "cutting": float(self.cutting), "stalled": float(self.stalled), "thickness": self._h,
            "peak_force_z": self.peak_force, "force_x": float(self.force[0]),
            "force_y": float(self.force[1]), "kerf_offset": self.kerf_offset,
            "edge_slip": self.edge_slip, "resistance": self.resistance_now,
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
