"""Geometry of the arm view (``/robot/markers``): links, knife, block and cut, force, stiffness.

Plain numpy/Pinocchio, no rclpy: :func:`arm_scene` returns :class:`Shape` records (pose, scale,
colour, points, in the ``base`` frame, SI units) that ``fake_baxter`` copies into a
``visualization_msgs/MarkerArray`` and that ``dmp-impedance plot --animate`` draws.

Scales (documented in docs/FAKE_BAXTER.md#markers):

* links: a line strip through the frames :data:`~dmp_impedance.robot.baxter.LINK_FRAMES`
  (arm mount, the seven joint frames, ``left_hand``, ``left_gripper``), 3 cm wide; a 5 cm
  sphere at each point;
* knife: the blade as a box at the tool frame ``left_gripper`` (the tip): edge along base x
  (the task's edge direction) made orthogonal to the tool z axis, :data:`BLADE_HEIGHT` up the
  tool's -z, the object's blade thickness across;
* block: a cube of the object's footprint and thickness; cut: a cube in the kerf plane
  ``y = y_k`` from the top face down to the cut front (hidden before the crack starts);
* force: an arrow from the tip (the contact point) along the contact force on the knife,
  :data:`FORCE_SCALE` = 0.01 m per N (hidden below :data:`MIN_FORCE`);
* stiffness: the translational endpoint compliance of the joint springs
  ``C = J_v K_q^-1 J_v^T`` (3x3, ``J_v`` the 3x7 positional Jacobian; ``C^-1`` is the
  endpoint stiffness ``K_x`` of the paper's eq. (7), same eigenvectors, inverse eigenvalues),
  drawn as the ellipsoid of endpoint displacements under a :data:`ELLIPSOID_LOAD` = 10 N load in
  any direction: semi-axis ``i`` = 10 N x ``c_i`` = 10 N / ``k_i`` along eigenvector ``i``, so a
  stiff direction is thin (a 1000 N/m direction: 1 cm semi-axis). Each semi-axis is clamped to
  [:data:`MIN_SEMI_AXIS`, :data:`MAX_SEMI_AXIS`].
"""
from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import pinocchio as pin

from dmp_impedance.robot.baxter import LINK_FRAMES, LeftArm
from dmp_impedance.robot.task import CuttingObject

# visualization_msgs/Marker type constants (the values are the message's, fixed)
ARROW, CUBE, SPHERE, LINE_STRIP, SPHERE_LIST = 0, 1, 2, 4, 7

FORCE_SCALE = 0.01          # m per N of contact force (arrow length)
MIN_FORCE = 0.05            # N: below this no arrow
ELLIPSOID_LOAD = 10.0       # N: the ellipsoid is the endpoint displacement under this load
MIN_SEMI_AXIS = 0.002       # m
MAX_SEMI_AXIS = 0.5         # m
LINK_WIDTH = 0.03           # m
JOINT_DIAMETER = 0.05       # m
BLADE_HEIGHT = 0.04         # m, blade from the edge up toward the hand
BLADE_LENGTH_MIN = 0.10     # m, along the edge (at least 1.5 x the engaged edge)
DEFAULT_BLADE_THICKNESS = 0.002   # m, without a task object

COLORS: dict[str, tuple[float, float, float, float]] = {
    "arm": (0.25, 0.35, 0.55, 1.0), "joints": (0.85, 0.2, 0.2, 1.0),
    "knife": (0.75, 0.75, 0.8, 1.0), "block": (0.95, 0.8, 0.3, 0.45),
    "cut": (0.6, 0.1, 0.1, 0.9), "force": (0.1, 0.7, 0.2, 1.0), "stiffness": (0.3, 0.5, 0.95, 0.4),
}
#: the markers of every scene, in this order (namespace, type); each has id 0
LAYOUT: tuple[tuple[str, int], ...] = (
    ("arm", LINE_STRIP), ("joints", SPHERE_LIST), ("knife", CUBE), ("block", CUBE), ("cut", CUBE),
    ("force", ARROW), ("stiffness", SPHERE),
)
_NO_POINTS = np.zeros((0, 3))
_IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Shape:
    """One marker: ``kind`` a Marker type, pose (position, quaternion x y z w), ``scale`` as the
    Marker's (full extents; a line's width in x; an arrow's shaft/head diameters), ``points``
    (N, 3) for strips/lists/arrows; ``visible=False`` = delete it (nothing to show)."""

    ns: str
    kind: int
    position: np.ndarray
    orientation: np.ndarray
    scale: np.ndarray
    color: tuple[float, float, float, float]
    points: np.ndarray = field(default_factory=lambda: _NO_POINTS)
    visible: bool = True
    text: str = ""


@dataclass(frozen=True)
class Ellipsoid:
    """The stiffness ellipsoid: ``axes`` (3x3, right-handed, column i = eigenvector i of C),
    ``compliance`` c_i [m/N] and ``stiffness`` k_i = 1/c_i [N/m] (ascending compliance),
    ``semi_axes`` [m] (ELLIPSOID_LOAD x c_i, clamped)."""

    axes: np.ndarray
    compliance: np.ndarray
    stiffness: np.ndarray
    semi_axes: np.ndarray


def quaternion_xyzw(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w; w >= 0) of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    out = np.array(q)
    out /= math.sqrt(out.dot(out))   # = np.linalg.norm (its 1-D code), without its overhead
    return -out if out[3] < 0.0 else out


def rotation_from_quaternion(q: Sequence[float] | np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def translational_compliance(jacobian: np.ndarray, k_joint: np.ndarray) -> np.ndarray:
    """C = J_v K_q^-1 J_v^T (3x3) [m/N] from the 6x7 (or 3x7) endpoint Jacobian and the joint
    stiffness ``k_joint`` ((7,) diagonal or (7, 7)) [N m/rad]."""
    Jv = np.asarray(jacobian, dtype=float)[:3]
    K = np.asarray(k_joint, dtype=float)
    C = Jv @ (Jv.T / K[:, None]) if K.ndim == 1 else Jv @ np.linalg.solve(K, Jv.T)
    return 0.5 * (C + C.T)


def stiffness_ellipsoid(compliance: np.ndarray, load: float = ELLIPSOID_LOAD) -> Ellipsoid:
    """Eigen-decomposition of the 3x3 compliance, as an ellipsoid (see the module docstring)."""
    c, V = np.linalg.eigh(compliance)
    if np.linalg.det(V) < 0.0:
        V[:, 2] = -V[:, 2]                    # right-handed: a rotation
    c = np.maximum(c, 1e-12)
    semi = np.clip(load * c, MIN_SEMI_AXIS, MAX_SEMI_AXIS)
    return Ellipsoid(V, c, 1.0 / c, semi)


#: frame ids of LINK_FRAMES by model (a model's frames never change once built)
_LINK_FRAME_IDS: "weakref.WeakKeyDictionary[pin.Model, tuple[int, ...]]" = weakref.WeakKeyDictionary()


def _link_frame_ids(model: pin.Model) -> tuple[int, ...]:
    ids = _LINK_FRAME_IDS.get(model)
    if ids is None:
        for name in LINK_FRAMES:
            if not model.existFrame(name):
                raise ValueError(f"the model has no frame {name!r}")
        ids = _LINK_FRAME_IDS[model] = tuple(model.getFrameId(name) for name in LINK_FRAMES)
    return ids


def link_frames(arm: LeftArm, q: np.ndarray) -> np.ndarray:
    """Placements (len(LINK_FRAMES), 4, 4) of the link frames at ``q`` (one FK pass)."""
    model, data = arm.model, arm.data
    pin.forwardKinematics(model, data, np.asarray(q, dtype=float))
    out = np.empty((len(LINK_FRAMES), 4, 4))
    update = pin.updateFramePlacement
    for i, fid in enumerate(_link_frame_ids(model)):
        out[i] = update(model, data, fid).homogeneous
    return out


def blade_pose(tool: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rotation, centre offset direction) of the blade box: columns [edge, normal, up] with
    up = -z of the tool frame, edge = base x made orthogonal to up."""
    up = -tool[:3, 2]
    edge = np.array([1.0, 0.0, 0.0]) - up[0] * up
    n = math.sqrt(edge.dot(edge))
    edge = tool[:3, 0] if n < 1e-6 else edge / n
    normal = np.array([up[1] * edge[2] - up[2] * edge[1], up[2] * edge[0] - up[0] * edge[2],
                       up[0] * edge[1] - up[1] * edge[0]])     # up x edge (np.cross: 50 us)
    return np.column_stack([edge, normal, up]), up


def arm_scene(arm: LeftArm, q: np.ndarray, *, obj: CuttingObject | None = None,
              state: Mapping[str, float] | None = None, force: np.ndarray | None = None,
              k_joint: np.ndarray | None = None) -> list[Shape]:
    """The markers of :data:`LAYOUT` for joint angles ``q``: ``obj`` the cutting object (None: no
    block), ``state`` its ``/task/state`` values (front_z, kerf_offset), ``force`` the contact
    force on the knife [N] (base axes), ``k_joint`` the joint stiffness behind the ellipsoid
    ((7,) [N m/rad]; None: no ellipsoid)."""
    frames = link_frames(arm, q)
    pts = frames[:, :3, 3].copy()
    tool = frames[-1]
    tip = pts[-1]
    col = COLORS
    shapes = [
        Shape("arm", LINE_STRIP, np.zeros(3), _IDENTITY_Q, np.array([LINK_WIDTH, 0.0, 0.0]), col["arm"], pts),
        Shape("joints", SPHERE_LIST, np.zeros(3), _IDENTITY_Q, np.full(3, JOINT_DIAMETER), col["joints"],
              pts[:-1]),
    ]
    # knife
    thickness = obj.knife.blade_thickness if obj is not None else DEFAULT_BLADE_THICKNESS
    length = max(BLADE_LENGTH_MIN, 1.5 * obj.edge_length) if obj is not None else BLADE_LENGTH_MIN
    R, up = blade_pose(tool)
    shapes.append(Shape("knife", CUBE, tip + 0.5 * BLADE_HEIGHT * up, quaternion_xyzw(R),
                        np.array([length, thickness, BLADE_HEIGHT]), col["knife"]))
    # block and cut
    if obj is not None:
        b = obj.block
        cx, cy = b.center_xy
        shapes.append(Shape("block", CUBE, np.array([cx, cy, b.bottom_z + 0.5 * b.thickness]), _IDENTITY_Q,
                            np.array([b.size_xy[0], b.size_xy[1], b.thickness]), col["block"]))
        front = float(state["front_z"]) if state is not None else b.top_z
        depth = b.top_z - front
        kerf_y = float(tip[1] - state["kerf_offset"]) if state is not None else cy
        shapes.append(Shape("cut", CUBE, np.array([cx, kerf_y, 0.5 * (b.top_z + front)]), _IDENTITY_Q,
                            np.array([b.size_xy[0] + 0.002, max(thickness, 0.002), max(depth, 1e-4)]),
                            col["cut"], visible=depth > 1e-5))
    else:
        shapes.append(Shape("block", CUBE, np.zeros(3), _IDENTITY_Q, np.full(3, 1e-3), col["block"], visible=False))
        shapes.append(Shape("cut", CUBE, np.zeros(3), _IDENTITY_Q, np.full(3, 1e-3), col["cut"], visible=False))
    # contact force
    f = np.zeros(3) if force is None else np.asarray(force, dtype=float)
    fn = math.sqrt(f.dot(f))
    shapes.append(Shape("force", ARROW, np.zeros(3), _IDENTITY_Q, np.array([0.008, 0.016, 0.0]), col["force"],
                        np.vstack([tip, tip + FORCE_SCALE * f]), visible=fn >= MIN_FORCE,
                        text=f"{fn:.3f} N"))
    # stiffness ellipsoid
    ok = k_joint is not None and np.all(np.isfinite(k_joint)) and np.all(np.asarray(k_joint) > 0.0)
    ell = None
    if ok:
        assert k_joint is not None
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            C = translational_compliance(arm.jacobian(q), k_joint)
        if np.all(np.isfinite(C)):   # a stiffness so small that C overflows has no ellipsoid to show
            ell = stiffness_ellipsoid(C)
    if ell is not None:
        assert k_joint is not None
        shapes.append(Shape("stiffness", SPHERE, tip.copy(), quaternion_xyzw(ell.axes), 2.0 * ell.semi_axes,
                            col["stiffness"],
                            text="k_joint=" + ",".join(f"{k:.9g}" for k in np.asarray(k_joint, dtype=float))))
    else:
        shapes.append(Shape("stiffness", SPHERE, tip.copy(), _IDENTITY_Q, np.full(3, 1e-3), col["stiffness"],
                            visible=False))
    return shapes
