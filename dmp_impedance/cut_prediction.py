r"""Offline predictions of a cut with a joint impedance: static balance, quasi-static evolution, dynamics.

No ROS imports. The robot compensates gravity, so at rest the arm is a set of joint springs
``tau = K (q_r - q)`` about the reference posture ``q_r``. With the tip held at a point ``p*``
the posture and the contact force follow from the constrained minimum of the spring energy (the
KKT conditions of the static balance ``J_v(q)^T f = K (q - q_r)``)::

    min_q 1/2 (q - q_r)^T K (q - q_r)   s.t.   p(q) = p*                    -> q*, f (3,)

solved by Gauss-Newton on the constraint (:func:`constrained_equilibrium`; exact at convergence,
geometric stiffness included). ``f`` is the force of the block on the knife; the arm pushes
down with ``f_z``. Three models of the same experiment build on it:

* :func:`quasi_static_cut`, the **held-blade balance**: the knife held at its kerf entry
  ``(x_k, y_k)`` with the front at depth ``d`` (tip at ``z_top - d - G_c w / k_e``); it cuts on
  while ``F(d) = f_z > R(d) = G_c w + mu (2 p_c w d + |f_y|)``. ``F`` falls and ``R`` grows with
  depth, so the stall depth is the root of ``F - R`` (bisection). Fast: the phase diagram and the
  stiffness figures use it.
* :func:`quasi_static_evolution`, **the static prediction**: the same contact mechanics as the
  simulation without inertia, along the plan: the knife sticks while the contact carries the
  force needed to hold it (edge up to ``G_c w``, flank friction inside its Coulomb cone) and
  slides along the unbalanced force otherwise, so it also predicts the slide along the edge.
* :func:`simulate_impedance_cut`, **the dynamics**: the bridge's joint impedance law in torque mode
  at 1 kHz on :class:`~dmp_impedance.robot.physics.ArmSimulator` with the cutting task in the loop.

The rate term of the toughness vanishes at a stall (v = 0), so the static models leave it out.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Sequence, cast

import numpy as np

from dmp_impedance.robot.baxter import LeftArm
from dmp_impedance.robot.task import CuttingObject, CuttingTask, ReferenceMotion, reference_cut

if TYPE_CHECKING:  # imported where used (heavy, or an import cycle at module level)
    from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
    from dmp_impedance.robot.stiffness_map import StiffnessMapping


# --------------------------------------------------------------------------- static model
def constrained_equilibrium(arm: LeftArm, q_ref: np.ndarray, k_joint: np.ndarray, target: np.ndarray,
                            *, q0: np.ndarray | None = None, iterations: int = 60,
                            tol: float = 1e-11) -> tuple[np.ndarray, np.ndarray]:
    """Static posture of joint springs ``K`` about ``q_ref`` with the tip held at ``target`` [m].

    Returns ``(q, f)``: the joint angles [rad] and the force of the constraint on the tip (base
    axes) [N], with ``J_v(q)^T f = K (q - q_ref)``. Raises ``ValueError`` if it does not converge.
    """
    k = np.asarray(k_joint, dtype=float)
    kinv = 1.0 / k
    q = np.array(q_ref if q0 is None else q0, dtype=float)
    target = np.asarray(target, dtype=float)
    for _ in range(iterations):
        J = arm.jacobian(q)[:3]
        p = arm.fk(q)[:3, 3]
        JK = J * kinv                                      # J K^-1
        lam = np.linalg.solve(JK @ J.T, target - p - J @ (q_ref - q))
        q_new = q_ref + kinv * (J.T @ lam)
        step = float(np.max(np.abs(q_new - q)))
        q = q_new
        if step < tol:
            break
    else:
        if step > 1e-8:
            raise ValueError(f"static equilibrium did not converge (last step {step:.2e} rad)")
    f = np.linalg.lstsq(arm.jacobian(q)[:3].T, k * (q - q_ref), rcond=None)[0]
    return q, f


def translational_compliance(arm: LeftArm, q: np.ndarray, k_joint: np.ndarray) -> np.ndarray:
    """``C = J_v K^-1 J_v^T`` (3x3) [m/N]: tip displacement per tip force, rotation free."""
    J = arm.jacobian(q)[:3]
    return (J / np.asarray(k_joint, dtype=float)) @ J.T


def held_endpoint_stiffness(arm: LeftArm, q: np.ndarray, k_joint: np.ndarray) -> np.ndarray:
    """Translational endpoint stiffness with the tip rotation free, ``C^-1`` (3x3) [N/m].

    Its zz entry is the vertical stiffness with x and y held (a knife in its kerf); ``1 / C_zz``
    of the compliance (:func:`translational_compliance`) is the vertical stiffness with x, y free.
    """
    return np.linalg.inv(translational_compliance(arm, q, k_joint))


@dataclass(frozen=True)
class StaticCut:
    """Result of :func:`quasi_static_cut` (SI units)."""

    success: bool
    final_depth_m: float
    force_available_n: float      # F(h): push of the arm with the front at the block bottom
    resistance_n: float           # R(h)
    margin: float                 # F(h) / R(h)
    k_z_held: float               # N/m, vertical stiffness with x, y held, at the end posture
    lateral_force_n: float        # f_y at the final depth
    along_edge_force_n: float     # f_x at the final depth


def quasi_static_cut(arm: LeftArm, obj: CuttingObject, q_end: np.ndarray, k_joint: np.ndarray,
                     kerf_xy: Sequence[float] | None = None, *, tol_m: float = 1e-5) -> StaticCut:
    """Static prediction of the cut for joint springs ``k_joint`` about the end posture ``q_end``.

    ``kerf_xy`` defaults to the tip's (x, y) at ``q_end`` (the reference cut is vertical). See
    the module docstring for the equations.
    """
    k = np.asarray(k_joint, dtype=float)
    b = obj.block
    xy = arm.fk(q_end)[:2, 3] if kerf_xy is None else np.asarray(kerf_xy, dtype=float)
    pen = obj.fracture_force(0.0) / obj.edge_stiffness
    q_seed = [np.asarray(q_end, dtype=float)]

    def balance(d: float) -> tuple[float, float, np.ndarray]:
        target = np.array([xy[0], xy[1], b.top_z - d - pen])
        q_seed[0], f = constrained_equilibrium(arm, q_end, k, target, q0=q_seed[0])
        return float(f[2]), obj.resistance(d, float(f[1])), f

    F_h, R_h, f_h = balance(b.thickness)
    if F_h >= R_h:
        d_final, f_final = b.thickness, f_h
    else:
        F_0, R_0, f_0 = balance(0.0)
        if F_0 <= R_0:
            d_final, f_final = 0.0, f_0
        else:
            lo, hi = 0.0, b.thickness
            f_final = f_0
            while hi - lo > tol_m:
                mid = 0.5 * (lo + hi)
                F, R, f = balance(mid)
                if F > R:
                    lo, f_final = mid, f
                else:
                    hi = mid
            d_final = lo
    return StaticCut(
        success=bool(F_h >= R_h), final_depth_m=float(d_final), force_available_n=F_h, resistance_n=R_h,
        margin=F_h / R_h, k_z_held=float(held_endpoint_stiffness(arm, q_end, k)[2, 2]),
        lateral_force_n=float(f_final[1]), along_edge_force_n=float(f_final[0]),
    )


@dataclass(frozen=True)
class QuasiStaticCut:
    """Result of :func:`quasi_static_evolution` (SI units)."""

    success: bool
    final_depth_m: float
    edge_slip_m: float            # slide along the edge from the kerf entry
    margin: float                 # F(h) / R_eff(h) at the bottom, knife where it slid to


def quasi_static_evolution(arm: LeftArm, obj: CuttingObject, t: np.ndarray, q_ref: np.ndarray,
                           k_profile: np.ndarray, *, hold: float = 2.0, step_m: float = 2e-4) -> QuasiStaticCut:
    """Inertia-free evolution of the cut along a plan: the static model with friction hysteresis.

    At each sample of the plan ``(t, q_ref, k_profile)`` (plus ``hold`` s of its end) the arm is
    the joint springs about ``q_ref[i]``. In free air the tip is at the reference. In contact the
    knife sticks while the force needed to hold it, ``f`` (:func:`constrained_equilibrium`), is
    carried by the contact: the edge up to ``G_c w`` and the flank friction inside its cone,
    ``|(f_x, f_z - F_e)| <= mu N``. Otherwise it slides in steps of ``step_m`` along the net push
    ``-(f_x, f_z - G_c w)`` (Coulomb: the slip is along the unbalanced force), advancing the
    front while it moves down, until the friction cone holds it again. The kerf holds y. This is
    the quasi-static limit of :func:`simulate_impedance_cut`, the same mechanics without inertia,
    rate term and the stick spring's pre-sliding.
    """
    b = obj.block
    gw = obj.fracture_force(0.0)
    pen = gw / obj.edge_stiffness
    dt = float(t[1] - t[0])
    stride = max(1, int(round(0.01 / dt)))          # inertia-free: 10 ms between references is enough
    n_hold = int(round(hold / dt))
    idx = np.r_[np.arange(0, len(t), stride), [len(t) - 1], np.full(-(-n_hold // stride), len(t) - 1)]
    cx, cy = b.center_xy
    hx, hy = 0.5 * b.size_xy[0], 0.5 * b.size_xy[1]
    front = b.top_z
    engaged, success = False, False
    p = arm.fk(q_ref[0])[:3, 3].copy()
    x0 = p[0]
    q_seed = q_ref[0]
    for i in idx:
        qr, K = q_ref[i], k_profile[i]
        free = arm.fk(qr)[:3, 3]
        if success:
            continue
        over = abs(free[0] - cx) <= hx and abs(free[1] - cy) <= hy
        if not engaged and (free[2] >= front - pen or not over):
            p = free.copy()
            q_seed = qr
            continue
        if not engaged:                       # first contact: the edge on the top face
            p = np.array([free[0], free[1], front - pen])
            engaged, x0 = True, free[0]
        for _ in range(5000):
            q_seed, f = constrained_equilibrium(arm, qr, K, p, q0=q_seed)
            if f[2] < 0.0 and p[2] >= b.top_z:        # the arm lifts the knife out
                engaged, p = False, free.copy()
                break
            d_b = min(max(b.top_z - p[2], 0.0), b.top_z - front)
            f_e = min(max(f[2], 0.0), gw)
            tx, tz = f[0], f[2] - f_e
            mu_n = obj.friction_force(d_b, float(f[1]))
            tn = math.hypot(tx, tz)
            if tn <= mu_n:                            # the contact carries it: the knife sticks
                break
            if f[2] <= gw:                            # edge not cutting: slide along the edge only
                ux, uz = -math.copysign(1.0, tx), 0.0
            else:
                ux, uz = -tx / tn, -tz / tn
            p[0] += ux * step_m
            p[2] += uz * step_m
            if p[2] + pen < front:
                front = p[2] + pen
                if front <= b.bottom_z:
                    front, success = b.bottom_z, True
                    break
    d = b.top_z - front
    F_h = R_h = math.nan
    if engaged or success:
        # margin: the push the arm can make with the front at the bottom (knife where it slid to)
        # over the most the contact can carry there, the edge G_c w plus the friction left in
        # the cone after the push along the edge: R_eff = G_c w + sqrt((mu N)^2 - f_x^2)
        target = np.array([p[0], p[1], b.bottom_z - pen])
        _, f_h = constrained_equilibrium(arm, q_ref[-1], k_profile[-1], target)
        mu_n = obj.friction_force(b.thickness, float(f_h[1]))
        F_h = float(f_h[2])
        R_h = gw + math.sqrt(max(mu_n * mu_n - float(f_h[0]) ** 2, 0.0))
    return QuasiStaticCut(success=success, final_depth_m=float(d), edge_slip_m=float(p[0] - x0),
                          margin=F_h / R_h if R_h == R_h else math.nan)


# --------------------------------------------------------------------------- dynamic model
def simulate_impedance_cut(obj: CuttingObject, k_joint: np.ndarray | None = None, *,
                           k_profile: np.ndarray | None = None, motion: ReferenceMotion | None = None,
                           trajectory: tuple[np.ndarray, np.ndarray] | None = None,
                           arm: LeftArm | None = None, mapping: StiffnessMapping | None = None, zeta: float = 0.7,
                           hold: float = 2.0, dt_ref: float = 0.01,
                           first_contact_window: float = 0.3) -> dict[str, Any]:
    """Offline cut with the bridge's joint impedance law in TORQUE mode on
    :class:`~dmp_impedance.robot.physics.ArmSimulator`.

    Every 1 ms the law of ``impedance_bridge`` (:class:`~dmp_impedance.robot.impedance.JointImpedanceLaw`:
    ``tau = clip(K (q_d - q) + D (qd_d - qd), +-tau_max)``, ``D = 2 zeta sqrt(K M_jj(q))`` with
    ``M_jj`` refreshed every 10 ms, ``K`` rate-limited and clamped by ``mapping``, default
    config/stiffness_mapping.yaml) is applied with the robot's gravity compensation, along
    :func:`~dmp_impedance.robot.task.reference_cut` of ``motion`` (default: the object's) followed by
    ``hold`` s at the end, or along ``trajectory = (t, q)`` (uniform grid, any step that is a
    multiple of 1 ms; ``hold`` is appended too). ``k_joint`` (7,) constant, or ``k_profile``
    (N, 7) on the reference grid (the last row is held); the law starts at the first row.

    Returns the final task state and: the time series (``t``, ``tip_z``, ``force``, ``depth_series``),
    ``q_end`` (reference end posture), ``q_final``, ``tip_final``, ``max_kerf_offset`` and
    ``max_edge_slip`` [m], ``peak_force_first_contact`` (largest F_z within ``first_contact_window``
    s of the first contact) [N], ``effort`` = sum_j int |tau_j| dt of the impedance torque [N m s].
    """
    from dmp_impedance.robot.baxter import EFFORT_LIMIT  # noqa: PLC0415
    from dmp_impedance.robot.impedance import JointImpedanceLaw  # noqa: PLC0415
    from dmp_impedance.robot.physics import TORQUE_MODE, ArmSimulator  # noqa: PLC0415 - avoid a cycle at import
    from dmp_impedance.robot.stiffness_map import load_mapping  # noqa: PLC0415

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
    law = JointImpedanceLaw(mapping or load_mapping(), EFFORT_LIMIT, damping_ratio=zeta,
                            inertia_diag=lambda q: np.diag(arm.mass_matrix(q)))
    law.reset(k_profile[0])
    steps_per_ref = int(round(dt_ref / sim.dt))
    log = np.empty((len(t_ref), 4))
    effort = 0.0
    peak_first = 0.0
    q_des, v_des = np.empty(7), np.empty(7)
    for i in range(len(t_ref)):
        K = k_profile[i]
        i1 = min(i + 1, len(t_ref) - 1)
        for j in range(steps_per_ref):
            a = j / steps_per_ref
            np.add((1 - a) * q_ref[i], a * q_ref[i1], out=q_des)
            np.add((1 - a) * qd_ref[i], a * qd_ref[i1], out=v_des)
            tau = law.torque(sim.q, sim.qd, q_des, v_des, K, sim.dt)
            if tau is None:
                raise ValueError("non-finite state or plan in the offline simulation")
            sim.command(TORQUE_MODE, tau)
            sim.step()
            effort += float(np.abs(tau).sum()) * sim.dt
            if sim.t - task.t_first_contact <= first_contact_window and task.force[2] > peak_first:
                peak_first = float(task.force[2])
        log[i] = (sim.t, task.tip[2], task.force[2], task.depth)
    out: dict[str, Any] = dict(task.state())
    out.update(t=log[:, 0], tip_z=log[:, 1], force=log[:, 2], depth_series=log[:, 3], q_end=q_ref[-1],
               q_final=sim.q.copy(), tip_final=task.tip.copy(), saturations=sim.saturations,
               max_kerf_offset=task.max_kerf_offset, max_edge_slip=task.max_edge_slip,
               peak_force_first_contact=peak_first, effort=effort, t_first_contact=task.t_first_contact,
               kerf_y=task.kerf_y)
    return out


# --------------------------------------------------------------------------- trials offline
def offline_skill(arm: LeftArm | None = None) -> ImpedanceDMP:
    """The :class:`~dmp_impedance.dmp.impedance_dmp.ImpedanceDMP` of the built-in demonstration
    (as ``demo --offline``)."""
    from .experiment.demonstration import CutDemonstration  # noqa: PLC0415 - heavy, only when asked
    from .dmp.impedance_dmp import ImpedanceDMP  # noqa: PLC0415

    arm = arm or LeftArm()
    t, q, p = CutDemonstration().sample(1000.0, arm)
    return ImpedanceDMP(7, 1, 50, joint_names=list(arm.joint_names),
                        stiffness_names=["stiffness_indicator"]).fit(t, q, p)


def plan_cut(skill: ImpedanceDMP, mapping: StiffnessMapping, goal: float, *, tau: float | None = None,
             hold: float = 0.0, dt: float = 0.001) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, q, K)`` of the skill generalised to the stiffness-indicator goal ``goal``.

    ``q`` (N, 7) rad on the uniform grid ``t`` (N,) s (t = 0 at plan start) over ``tau`` (default:
    the demonstrated duration) plus ``hold`` s: past ``tau`` the DMP keeps converging to its goal,
    as ``dmp_planner`` keeps stepping it after DONE. ``K`` (N, 7) N m/rad from the indicator
    profile through ``mapping`` (as ``dmp_planner`` does).
    """
    assert skill.dmp.tau is not None  # a fitted skill (offline_skill() or a model file)
    tau_eff = float(skill.dmp.tau if tau is None else tau)
    plan = skill.rollout(k_goal=np.array([goal]), tau=tau, dt=dt, duration=tau_eff + hold)
    return plan.t, plan.q, mapping.stiffness(plan.k[:, 0])


def predict_trial(obj: CuttingObject, skill: ImpedanceDMP, mapping: StiffnessMapping, goal: float, *,
                  arm: LeftArm | None = None,
                  hold: float = 2.0, zeta: float = 0.7) -> dict[str, Any]:
    """Offline trial: the dynamic simulation of the generalised plan, and the static prediction.

    Returns ``goal``, ``success``, ``final_depth_m``, ``peak_force_z_n`` (dynamic); the static
    prediction (:func:`quasi_static_evolution`: ``static_*`` and its force ``margin``); the force
    balance with the blade held at its kerf entry (:func:`quasi_static_cut`: ``held_*``,
    ``k_z_held_n_per_m``); the largest kerf offset and along-edge slip, the effort and the force
    peak at first contact of the dynamic run; ``series`` (t, depth, force_z arrays) of the dynamic run.
    """
    arm = arm or LeftArm()
    t, q, K = plan_cut(skill, mapping, goal, hold=hold)
    dyn = simulate_impedance_cut(obj, k_profile=K, trajectory=(t, q), arm=arm, mapping=mapping, hold=0.0,
                                 zeta=zeta)
    qs = quasi_static_evolution(arm, obj, t, q, K, hold=0.0)
    st = quasi_static_cut(arm, obj, q[-1], K[-1])
    return {
        "goal": float(goal), "success": bool(dyn["success"]), "final_depth_m": float(dyn["depth"]),
        "peak_force_z_n": float(dyn["peak_force_z"]), "thickness_m": obj.block.thickness,
        "static_success": qs.success, "static_final_depth_m": qs.final_depth_m, "margin": qs.margin,
        "static_edge_slip_m": qs.edge_slip_m,
        "held_margin": st.margin, "held_final_depth_m": st.final_depth_m,
        "k_z_held_n_per_m": st.k_z_held, "max_kerf_offset_m": float(dyn["max_kerf_offset"]),
        "max_edge_slip_m": float(dyn["max_edge_slip"]), "effort_nms": float(dyn["effort"]),
        "peak_force_first_contact_n": float(dyn["peak_force_first_contact"]),
        "series": {"t": dyn["t"], "depth": dyn["depth_series"], "force_z": dyn["force"]},
    }


def with_material(obj: CuttingObject, **changes: float) -> CuttingObject:
    """``obj`` with some material fields replaced (e.g. ``toughness=20.0``)."""
    import dataclasses  # noqa: PLC0415

    # the names are Material fields (replace() rejects others); mypy would match every value
    # against every field's type, material_class (str) included
    fields_changed = cast(dict[str, Any], changes)
    return dataclasses.replace(obj, material=dataclasses.replace(obj.material, **fields_changed))


def phase_row(args: tuple[CuttingObject, StiffnessMapping, np.ndarray, np.ndarray, float]
              ) -> tuple[np.ndarray, np.ndarray]:
    """One toughness row of :func:`phase_diagram`: (success (n_goals,), depth (n_goals,))."""
    obj, mapping, q_end, goals, toughness = args
    arm = LeftArm()
    o = with_material(obj, toughness=float(toughness))
    res = [quasi_static_cut(arm, o, q_end, mapping.stiffness(float(g))) for g in goals]
    return np.array([r.success for r in res]), np.array([r.final_depth_m for r in res])


def constant_baselines(obj: CuttingObject, skill: ImpedanceDMP, mapping: StiffnessMapping, *,
                       arm: LeftArm | None = None,
                       hold: float = 2.0, zeta: float = 0.7) -> list[dict[str, Any]]:
    """Constant-stiffness baselines along the demonstrated joint plan: ``k_min``, the mean of the
    demonstrated stiffness profile ``mean_t K(p(t))`` and ``k_max``; same outputs as
    :func:`predict_trial` (``goal`` is NaN, ``profile`` names the baseline)."""
    arm = arm or LeftArm()
    t, q, K_demo = plan_cut(skill, mapping, float(skill.k_goal[0]), hold=hold)
    assert skill.dmp.tau is not None  # a fitted skill (plan_cut() checked it)
    n_demo = int(round(float(skill.dmp.tau) / float(t[1] - t[0]))) + 1
    rows = []
    for name, k in (("constant k_min", mapping.k_min), ("constant demonstrated mean", K_demo[:n_demo].mean(axis=0)),
                    ("constant k_max", mapping.k_max)):
        dyn = simulate_impedance_cut(obj, np.asarray(k, dtype=float), trajectory=(t, q), arm=arm,
                                     mapping=mapping, hold=0.0, zeta=zeta)
        st = quasi_static_cut(arm, obj, q[-1], np.asarray(k, dtype=float))
        rows.append({
            "profile": name, "goal": float("nan"), "k_joint": [float(x) for x in k],
            "success": bool(dyn["success"]), "final_depth_m": float(dyn["depth"]),
            "peak_force_z_n": float(dyn["peak_force_z"]), "margin": st.margin,
            "peak_force_first_contact_n": float(dyn["peak_force_first_contact"]),
            "effort_nms": float(dyn["effort"]), "max_kerf_offset_m": float(dyn["max_kerf_offset"]),
            "max_edge_slip_m": float(dyn["max_edge_slip"]),
            "series": {"t": dyn["t"], "depth": dyn["depth_series"], "force_z": dyn["force"]},
        })
    return rows


# --------------------------------------------------------------------------- robustness
#: (section, field) of every hand-chosen or cited value varied by the robustness table
VARIED_PARAMETERS: tuple[tuple[str, str], ...] = (
    ("material", "young_modulus"), ("material", "toughness"), ("material", "friction_coefficient"),
    ("material", "toughness_rate_exponent"), ("material", "toughness_rate_reference"),
    ("material", "damping_time"), ("knife", "blade_thickness"), ("block", "thickness"), ("block", "edge"),
    ("block", "width"), ("mapping", "k_min"), ("mapping", "k_max"), ("mapping", "p_min"), ("control", "zeta"),
)


def varied_object(obj: CuttingObject, section: str, name: str, factor: float) -> CuttingObject:
    """``obj`` with one value scaled by ``factor`` (mapping/control entries leave it unchanged)."""
    import dataclasses  # noqa: PLC0415

    if section == "material":
        return with_material(obj, **{name: getattr(obj.material, name) * factor})
    if section == "knife":
        knife = dataclasses.replace(obj.knife, **{name: getattr(obj.knife, name) * factor})
        return dataclasses.replace(obj, knife=knife)
    if section == "block":
        b = obj.block
        if name == "thickness":
            return dataclasses.replace(obj, block=dataclasses.replace(b, thickness=b.thickness * factor))
        sx, sy = b.size_xy
        size = (sx * factor, sy) if name == "edge" else (sx, sy * factor)
        return dataclasses.replace(obj, block=dataclasses.replace(b, size_xy=size))
    return obj


def varied_mapping(mapping: StiffnessMapping, section: str, name: str, factor: float) -> StiffnessMapping:
    """``mapping`` with ``k_min``/``k_max`` (all joints) or ``p_min`` scaled by ``factor``."""
    if section != "mapping":
        return mapping
    from dmp_impedance.robot.stiffness_map import StiffnessMapping  # noqa: PLC0415

    d = mapping.to_dict()
    if name == "p_min":
        d["p_min"] = d["p_min"] * factor
    else:
        d[name] = [v * factor for v in d[name]]
        d["k_min"] = [min(a, b) for a, b in zip(d["k_min"], d["k_max"])]
        d["k_safe"] = [min(max(s, lo), hi) for s, lo, hi in zip(d["k_safe"], d["k_min"], d["k_max"])]
    return StiffnessMapping.from_dict(d, source=mapping.source)


def pattern_case(args: tuple[Any, ...]) -> dict[str, Any]:
    """One row of the robustness table: the paper's pattern under one varied value.

    ``args = (hard, demo, skill, mapping, section, name, factor, dynamic, hold)``. The pattern:
    the demonstration object cut at 0.65; the firmer object stalls at 0.65 and 0.8 and is cut
    through at 0.9. Returns the margins F(h)/R(h) (static) and, with ``dynamic``, the outcomes of
    the 1 kHz simulation of the generalised plans.
    """
    hard, demo, skill, mapping, section, name, factor, dynamic, hold = args
    arm = LeftArm()
    h = varied_object(hard, section, name, factor)
    d = varied_object(demo, section, name, factor)
    m = varied_mapping(mapping, section, name, factor)
    zeta = 0.7 * factor if section == "control" else 0.7
    row: dict[str, Any] = {"parameter": name, "factor": factor}
    cases = (("demo", d, 0.65, True), ("hard", h, 0.65, False), ("hard", h, 0.8, False), ("hard", h, 0.9, True))
    holds = True
    for tag, obj, g, want in cases:
        t, q, K = plan_cut(skill, m, g, hold=hold)
        st = quasi_static_evolution(arm, obj, t, q, K, hold=0.0)
        row[f"{tag}_{g}_margin"] = st.margin
        row[f"{tag}_{g}_static"] = st.success
        ok = st.success == want
        if dynamic:
            dyn = simulate_impedance_cut(obj, k_profile=K, trajectory=(t, q), arm=arm, mapping=m, hold=0.0,
                                         zeta=zeta)
            row[f"{tag}_{g}_dynamic"] = bool(dyn["success"])
            row[f"{tag}_{g}_depth_m"] = float(dyn["depth"])
            ok = ok and bool(dyn["success"]) == want
        holds = holds and ok
    row["pattern_holds"] = holds
    return row
