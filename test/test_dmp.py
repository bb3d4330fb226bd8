"""Unit tests of the DMP core (no ROS): accuracy, generalisation, stiffness safety, online
stepping, model files and input validation."""
from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from scipy.integrate import solve_ivp

from dmp_impedance.dmp.discretization import foh_coefficients as _foh_coefficients
from dmp_impedance.dmp.dmp import DMP
from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP
from dmp_impedance.dmp.model_file import MODEL_VERSION
from scipy.linalg import expm


# ----------------------------------------------------------------------------- demos
def min_jerk(x: np.ndarray) -> np.ndarray:
    return 10 * x**3 - 15 * x**4 + 6 * x**5


def joint_demo(T: float = 10.0, n: int = 10001, n_joints: int = 7) -> tuple[np.ndarray, np.ndarray]:
    """Smooth 7-joint demo starting and ending at rest (rad)."""
    t = np.linspace(0.0, T, n)
    x = t / T
    mj = min_jerk(x)
    amp = np.linspace(-0.6, 0.9, n_joints)
    wiggle = np.sin(np.pi * x) ** 4 * np.sin(3 * np.pi * x)  # zero velocity/acc at both ends
    q = 0.1 * np.arange(n_joints) + np.outer(mj, amp) + 0.15 * np.outer(wiggle, np.cos(np.arange(n_joints)))
    return t, q


def indicator_demo(T: float = 10.0, n: int = 10001) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness indicator as in the paper's cut: rest 0.3, a co-contraction bump, end 0.65."""
    t = np.linspace(0.0, T, n)
    x = t / T
    p = 0.3 + 0.35 * min_jerk(x) + 0.25 * np.sin(np.pi * x) ** 4
    return t, p[:, None]


def dop853_solution(dmp: DMP, t_eval: np.ndarray, y0: np.ndarray, goal: np.ndarray, tau: float,
                    velocity: bool = False) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Independent high-accuracy solve of the documented ODE (forcing from the model's dense
    basis, not the banded evaluation the rollout uses): y (and dy/dt)."""
    n = dmp.n_dims

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        y, v = x[:n], x[n:]
        s = math.exp(-dmp.alpha_s * t / tau)
        a1, b0 = dmp._forcing_parts(goal, y0)
        F = a1 * (dmp.basis.features(np.array([s])) @ dmp.weights)[0] + b0 * s ** dmp.goal_gate_power
        return np.concatenate([v / tau, (dmp.K * (goal - y) - dmp.D * v + F) / tau])

    sol = solve_ivp(rhs, (0.0, t_eval[-1]), np.concatenate([y0, np.zeros(n)]), method="DOP853",
                    rtol=1e-10, atol=1e-12, t_eval=t_eval)
    assert sol.success
    return (sol.y[:n].T, sol.y[n:].T / tau) if velocity else sol.y[:n].T


# ----------------------------------------------------------------------------- core accuracy
def test_reproduction_rmse_of_smooth_10s_demo() -> None:
    t, q = joint_demo()
    dmp = DMP(7, n_basis=50).fit(t, q)
    tt, Y, Yd, Ydd = dmp.rollout()
    assert tt.shape == t.shape and np.allclose(tt, t)
    rmse = np.sqrt(np.mean((Y - q) ** 2))
    assert rmse < 1e-4, rmse
    # velocities match the numerical derivative of the demo too
    assert np.max(np.abs(Yd - np.gradient(q, t, axis=0))) < 5e-3


@pytest.mark.parametrize("tau", [3.0, 5.0, 10.0, 20.0])
def test_rollout_matches_dop853_for_several_tau(tau: float) -> None:
    t, q = joint_demo(n_joints=3)
    dmp = DMP(3, n_basis=50).fit(t, q)
    goal = dmp.goal + np.array([0.3, -0.2, 0.1])
    y0 = dmp.y0 - 0.05
    tr = dmp.rollout(y0=y0, goal=goal, tau=tau, dt=1e-3)
    ref, ref_v = dop853_solution(dmp, tr.t[::10], y0, goal, tau, velocity=True)
    assert np.max(np.abs(tr.y[::10] - ref)) <= 1e-6
    assert np.max(np.abs(tr.yd[::10] - ref_v)) <= 1e-5


@pytest.mark.parametrize("tau, dt, duration", [(20.0, 1e-4, 20.0), (5.0, 1e-3, 8.0)])
def test_rollout_tiny_step_and_past_tau_match_dop853(tau: float, dt: float, duration: float) -> None:
    """dt/tau = 5e-6 takes the second-filter velocity path; duration > tau puts phases past
    the last basis centre (dense basis evaluation)."""
    t, q = joint_demo(n_joints=3)
    dmp = DMP(3, n_basis=50).fit(t, q)
    goal = dmp.goal + np.array([-0.2, 0.25, 0.05])
    tr = dmp.rollout(goal=goal, tau=tau, dt=dt, duration=duration)
    every = int(round(0.01 / dt))
    ref, ref_v = dop853_solution(dmp, tr.t[::every], dmp.y0, goal, tau, velocity=True)
    assert np.max(np.abs(tr.y[::every] - ref)) <= 1e-6
    assert np.max(np.abs(tr.yd[::every] - ref_v)) <= 1e-5
    # the acceleration output is the ODE's right-hand side at the returned state
    F = dmp._forcing(tr.s, goal, dmp.y0)
    rhs = (dmp.K * (goal - tr.y) - dmp.D * tau * tr.yd + F) / tau**2
    assert np.max(np.abs(tr.ydd - rhs)) <= 1e-9 * max(1.0, np.max(np.abs(rhs)))


def test_positions_only_rollout_equals_full_rollout() -> None:
    skill, t, q, p = make_skill()
    full = skill.rollout(k_goal=[0.9], tau=7.0)
    pos = skill.rollout(k_goal=[0.9], tau=7.0, derivatives=False)
    assert pos.qd is None and pos.qdd is None and pos.kd is None
    assert np.max(np.abs(pos.q - full.q)) <= 1e-12 and np.max(np.abs(pos.k - full.k)) <= 1e-12
    d = DMP(2, 20, ["pastor", "ijspeert"], alpha_z=[25.0, 10.0]).fit(t, np.hstack([q[:, :1], p]))
    a, b = d.rollout(duration=12.0), d.rollout(duration=12.0, derivatives=False)
    assert b.yd is None and np.max(np.abs(a.y - b.y)) <= 1e-12


@pytest.mark.parametrize("n_basis, overlap", [(10, 0.5), (50, 0.5), (50, 0.1), (50, 0.8), (200, 0.5)])
def test_banded_basis_equals_dense(n_basis: int, overlap: float) -> None:
    from dmp_impedance.dmp.basis import Basis
    basis = Basis.equidistant_in_time(n_basis, math.log(100.0), overlap)
    if n_basis >= 50:
        assert 0 < basis.band_width < n_basis        # the band is actually used
    s = np.exp(-math.log(100.0) * np.linspace(0.0, 1.5, 20001))   # up to t = 1.5 tau
    rng = np.random.default_rng(3)
    W = rng.standard_normal((n_basis, 6))
    T = rng.standard_normal((s.size, 6))
    X = basis.features(s)
    ref = X @ W
    assert np.max(np.abs(basis.weighted_sum(s, W) - ref)) <= 1e-12
    assert np.max(np.abs(basis.weighted_sum(s, W, transposed=True).T - ref)) <= 1e-12
    A, XtT = basis.normal_equations(s, T)
    assert np.max(np.abs(A - X.T @ X)) <= 1e-12 * np.max(np.abs(X.T @ X))
    assert np.max(np.abs(XtT - X.T @ T)) <= 1e-12 * np.max(np.abs(X.T @ T))


def test_foh_coefficients_equal_matrix_exponential() -> None:
    for K, D, h in [(156.25, 25.0, 1e-4), (100.0, 5.0, 0.01), (100.0, 40.0, 0.03)]:
        A = np.array([[0.0, 1.0, 0.0, 0.0], [-K, -D, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0 / h], [0, 0, 0, 0.0]])
        E = expm(A * h)
        p11, p12, p21, p22, a0, a1, b0, b1 = _foh_coefficients(K, D, h)
        np.testing.assert_allclose([[p11, p12], [p21, p22]], E[:2, :2], rtol=1e-9, atol=1e-14)
        # u(t) = u_k + (u_{k+1} - u_k) t/h  ->  G0 = E[:2, 2] - E[:2, 3], G1 = E[:2, 3]
        np.testing.assert_allclose([a0, b0], E[:2, 2] - E[:2, 3], rtol=1e-7, atol=1e-15)
        np.testing.assert_allclose([a1, b1], E[:2, 3], rtol=1e-7, atol=1e-15)


@pytest.mark.parametrize("formulation", ["pastor", "ijspeert"])
def test_generalisation_reaches_new_goal_at_tau(formulation: str) -> None:
    t, q = joint_demo()
    dmp = DMP(7, formulation=formulation).fit(t, q)
    rng = np.ptp(q, axis=0)
    for goal_shift, tau in [(0.3, 10.0), (-0.5, 6.0), (0.8, 15.0)]:
        goal = dmp.goal + goal_shift * rng
        tr = dmp.rollout(goal=goal, tau=tau)
        assert abs(tr.t[-1] - tau) < 1e-9
        err = np.abs(tr.y[-1] - goal) / rng
        assert np.all(err <= 1e-3), (formulation, goal_shift, err)
        assert np.all(np.isfinite(tr.ydd))


def test_plain_pastor_gate_leaves_larger_goal_error() -> None:
    """The documented reason for goal_gate_power = 3: the published gate (power 1) lags."""
    t, q = joint_demo(n_joints=2)
    goal_change = np.array([0.5, -0.5])
    errs = {}
    for power in (1.0, 3.0):
        dmp = DMP(2, goal_gate_power=power).fit(t, q)
        tr = dmp.rollout(goal=dmp.goal + goal_change)
        errs[power] = np.max(np.abs(tr.y[-1] - (dmp.goal + goal_change)) / np.abs(goal_change))
    assert errs[1.0] > 0.02        # ~2.5 % of the goal change with the plain Pastor gate
    assert errs[3.0] < 5e-4


def test_ijspeert_scales_shape_affinely() -> None:
    t, q = joint_demo(n_joints=3)
    dmp = DMP(3, formulation="ijspeert").fit(t, q)
    base = dmp.rollout()
    y0 = dmp.y0
    for factor in (0.5, 2.0, -1.0):
        goal = y0 + factor * (dmp.goal - y0)
        tr = dmp.rollout(goal=goal)
        expected = y0 + factor * (base.y - y0)
        assert np.max(np.abs(tr.y - expected)) < 1e-9 * max(1.0, abs(factor)) + 1e-12


def test_pastor_keeps_absolute_shape_for_new_goal() -> None:
    """A new goal adds a smooth shift; the demonstrated wiggle keeps its sign and size."""
    t, q = joint_demo(n_joints=1)
    dmp = DMP(1).fit(t, q)
    base = dmp.rollout().y[:, 0]
    for new_goal in (dmp.y0 + 0.2, dmp.y0, dmp.y0 + 1e-6, dmp.goal - 0.3):  # crossing, == and ~ start
        moved = dmp.rollout(goal=new_goal).y[:, 0]
        # the difference is the critically damped response to the goal shift: monotone towards
        # the shift, never beyond it (no amplification, no mirroring of the wiggle)
        delta = float(new_goal[0] - dmp.goal[0])
        diff = moved - base
        assert np.all(np.sign(delta) * np.diff(diff) >= -1e-12)
        assert np.max(np.abs(diff)) <= abs(delta) * (1 + 1e-9) + 1e-12


def test_multiple_demos_of_different_durations() -> None:
    t1, q1 = joint_demo(T=8.0, n=8001, n_joints=2)
    t2, q2 = joint_demo(T=12.0, n=6001, n_joints=2)
    dmp = DMP(2).fit([(t1, q1), (t2, q2)])
    assert abs(dmp.tau - 10.0) < 1e-12
    # same normalised shape -> reproduces either demo when run with its own duration
    for t, q in ((t1, q1), (t2, q2)):
        tr = dmp.rollout(tau=t[-1], dt=t[1] - t[0])
        assert np.sqrt(np.mean((tr.y - q) ** 2)) < 2e-4


# ----------------------------------------------------------------------------- stiffness safety
def make_skill(**kw) -> tuple[ImpedanceDMP, np.ndarray, np.ndarray, np.ndarray]:
    t, q = joint_demo()
    _, p = indicator_demo()
    skill = ImpedanceDMP(7, 1, 50, **kw).fit(t, q, p)
    return skill, t, q, p


def test_impedance_dmp_reproduces_joints_and_indicator() -> None:
    skill, t, q, p = make_skill()
    plan = skill.rollout()
    assert plan.q.shape == (len(t), 7) and plan.k.shape == (len(t), 1)
    assert np.sqrt(np.mean((plan.q - q) ** 2)) < 1e-4
    assert np.sqrt(np.mean((plan.k - p) ** 2)) < 1e-4
    assert plan.qd.shape == plan.qdd.shape == plan.q.shape
    np.testing.assert_allclose(plan.s, np.exp(-skill.dmp.alpha_s * plan.t / skill.tau))


@pytest.mark.parametrize("k_goal", [0.8, 0.9, 0.3, 0.2, 0.301, 1e-3, 1.0])
def test_stiffness_goal_generalisation_is_valid_and_keeps_shape(k_goal: float) -> None:
    skill, t, q, p = make_skill()
    plan = skill.rollout(k_goal=k_goal)
    k = plan.k[:, 0]
    assert np.all(np.isfinite(k)) and np.all(k >= skill.k_min) and np.all(k <= skill.k_max)
    assert abs(k[-1] - k_goal) <= 1e-3 * max(np.ptp(p), 1e-12) + 1e-12 or k_goal in (1e-3, 1.0)
    # shape kept: in log space the plan is the demo plus a monotone shift towards the new goal,
    # never larger than the goal shift (the bump is not amplified, mirrored or negated)
    clipped = bool(np.any(k >= skill.k_max) or np.any(k <= skill.k_min))
    assert clipped == (k_goal in (0.9, 1.0))  # 0.9 lifts the demo's 0.73 peak above 1.0
    if not clipped:
        delta = math.log(k_goal) - math.log(p[-1, 0])
        diff = np.log(k) - np.log(skill.rollout().k[:, 0])  # minus the reproduction
        assert np.all(np.sign(delta) * np.diff(diff) >= -1e-9)
        assert np.max(np.abs(diff)) <= abs(delta) + 1e-4


def test_goal_close_to_start_in_ijspeert_is_guarded() -> None:
    """A profile that returns to its baseline (g ~ y0) would blow up with (g - y0) scaling."""
    t = np.linspace(0, 10, 10001)
    x = t / 10
    p = 0.3 + 0.5 * np.sin(np.pi * x) ** 4 + 1e-5 * min_jerk(x)
    skill = ImpedanceDMP(1, 1, 50, stiffness_formulation="ijspeert").fit(t, np.zeros((len(t), 1)) + x[:, None], p)
    assert skill.dmp.guarded[1]
    plan = skill.rollout(k_goal=0.5)
    assert np.all(np.isfinite(plan.k)) and plan.k.max() <= 1.0 and plan.k.min() > 0
    assert abs(plan.k[-1, 0] - 0.5) < 1e-3


def test_per_joint_stiffness_with_bounds() -> None:
    t, q = joint_demo()
    _, p = indicator_demo()
    K = 30.0 + 500.0 * p * np.linspace(1.0, 0.3, 7)            # N m/rad per joint
    skill = ImpedanceDMP(7, 7, 50, k_min=20.0, k_max=600.0).fit(t, q, K)
    plan = skill.rollout(k_goal=np.full(7, 590.0))
    assert plan.k.shape == (len(t), 7)
    assert plan.k.min() >= 20.0 and plan.k.max() <= 600.0
    with pytest.raises(ValueError, match="outside the stiffness bounds"):
        skill.rollout(k_goal=np.full(7, 700.0))


# ----------------------------------------------------------------------------- online stepping
def test_step_reproduces_rollout() -> None:
    skill, t, q, p = make_skill()
    plan = skill.rollout()
    skill.reset()
    qs, ks, qdds = [], [], []
    for _ in range(len(t) - 1):
        out = skill.step(1e-3)
        qs.append(out.q.copy())
        ks.append(out.k.copy())
        qdds.append(out.qdd.copy())
    assert np.max(np.abs(np.array(qs) - plan.q[1:])) < 1e-9
    assert np.max(np.abs(np.array(ks) - plan.k[1:])) < 1e-9
    assert np.max(np.abs(np.array(qdds) - plan.qdd[1:])) < 1e-6


def test_step_with_two_gain_groups_reproduces_rollout() -> None:
    t, q = joint_demo()
    _, p = indicator_demo()
    skill = ImpedanceDMP(7, 1, 50, joint_alpha_z=25.0, stiffness_alpha_z=40.0).fit(t, q, p)
    plan = skill.rollout(k_goal=0.85, tau=7.0)
    skill.reset(k_goal=0.85, tau=7.0)
    last = None
    for _ in range(len(plan.t) - 1):
        last = skill.step(1e-3)
    assert np.max(np.abs(last.q - plan.q[-1])) < 1e-9
    assert abs(last.k[0] - plan.k[-1, 0]) < 1e-9


def _acc_jump(skill: ImpedanceDMP, dt: float, change) -> tuple[float, float]:
    skill.reset()
    qdd_prev = None
    jumps = []
    n = int(round(4.0 / dt))
    for i in range(n):
        if i == n // 2:
            change(skill)
        out = skill.step(dt)
        if qdd_prev is not None:
            jumps.append(np.max(np.abs(out.qdd - qdd_prev)))
        qdd_prev = out.qdd.copy()
    return jumps[n // 2 - 1], float(np.median(jumps))


def test_goal_change_mid_run_has_no_acceleration_jump() -> None:
    skill, *_ = make_skill()
    dq = np.full(7, 0.5)
    goal = skill.q_goal + dq
    jump_1ms, _ = _acc_jump(skill, 1e-3, lambda s: s.set_goal(q_goal=goal, k_goal=0.9))
    jump_half, _ = _acc_jump(skill, 5e-4, lambda s: s.set_goal(q_goal=goal, k_goal=0.9))
    unfiltered = skill.dmp.K[0] * 0.5 / skill.tau**2      # acc step of an instant goal jump
    assert jump_1ms < 0.02 * unfiltered
    assert jump_half < 0.6 * jump_1ms                       # -> 0 with dt: continuous
    # and the new goals are reached
    skill.reset()
    skill.set_goal(q_goal=goal, k_goal=0.9)
    for _ in range(12000):
        out = skill.step(1e-3)
    assert np.max(np.abs(out.q - goal)) < 1e-3 and abs(out.k[0] - 0.9) < 1e-3


def test_tau_change_mid_run_is_smooth_and_rescales_duration() -> None:
    skill, *_ = make_skill()
    jump, _ = _acc_jump(skill, 1e-3, lambda s: s.set_tau(5.0))
    assert jump < 0.01 * np.max(np.abs(skill.rollout().qdd))
    skill.reset(tau=5.0)
    for _ in range(5000):
        out = skill.step(1e-3)
    assert abs(out.s - math.exp(-skill.dmp.alpha_s)) < 1e-9


def test_phase_stopping_holds_then_resumes() -> None:
    skill, *_ = make_skill()
    skill.reset()
    for _ in range(1000):
        out = skill.step(1e-3)
    s_before, q_before = out.s, out.q.copy()
    for _ in range(5000):                  # large tracking error: phase nearly stops
        out = skill.step(1e-3, tracking_error=100.0)
    assert out.s > 0.9 * s_before          # nominally it would have decayed to s_before * 0.1
    assert np.max(np.abs(out.q - q_before)) < 0.05
    for _ in range(20000):                 # error gone: finishes and reaches the goal
        out = skill.step(1e-3)
    assert np.max(np.abs(out.q - skill.q_goal)) < 1e-3
    # NaN / negative errors never stop or reverse the phase
    skill.reset()
    for _ in range(100):
        a = skill.step(1e-3, tracking_error=float("nan")).s
    skill.reset()
    for _ in range(100):
        b = skill.step(1e-3, tracking_error=-5.0).s
    assert a == b == pytest.approx(math.exp(-skill.dmp.alpha_s * 0.1 / skill.tau), rel=1e-12)


# ----------------------------------------------------------------------------- model files
def test_save_load_round_trip_is_exact(tmp_path) -> None:
    skill, *_ = make_skill(joint_names=[f"left_{n}" for n in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")])
    path = tmp_path / "model.yaml"
    skill.save(path)
    doc = yaml.safe_load(path.read_text())
    assert doc["version"] == MODEL_VERSION and "equations" in doc and doc["units"]["joints"] == "rad"
    loaded = ImpedanceDMP.load(path)
    a = skill.rollout(k_goal=0.9, tau=8.0)
    b = loaded.rollout(k_goal=0.9, tau=8.0)
    assert np.array_equal(a.q, b.q) and np.array_equal(a.k, b.k)
    assert np.array_equal(skill.dmp.weights, loaded.dmp.weights)
    assert loaded.joint_names == skill.joint_names


def test_load_rejects_bad_files(tmp_path) -> None:
    skill, *_ = make_skill()
    good = tmp_path / "good.yaml"
    skill.save(good)
    doc = yaml.safe_load(good.read_text())
    cases = {
        "version": (dict(doc, version=99), "version 99"),
        "format": (dict(doc, format="something/else"), "format"),
        "missing": ({k: v for k, v in doc.items() if k != "k_min"}, "missing field 'k_min'"),
        "weights": (dict(doc, dmp=dict(doc["dmp"], weights=[[1.0, 2.0]])), "weights"),
        "nan": (dict(doc, dmp=dict(doc["dmp"], demo=dict(doc["dmp"]["demo"], tau=float("nan")))), "tau"),
    }
    for name, (content, message) in cases.items():
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(content))
        with pytest.raises(ValueError, match=message):
            ImpedanceDMP.load(path)
    (tmp_path / "junk.yaml").write_text("{ not: [valid")
    with pytest.raises(ValueError, match="not valid YAML"):
        ImpedanceDMP.load(tmp_path / "junk.yaml")
    with pytest.raises(ValueError, match="cannot read"):
        ImpedanceDMP.load(tmp_path / "absent.yaml")


# ----------------------------------------------------------------------------- validation
def test_bad_inputs_raise_value_errors_naming_the_problem() -> None:
    t, q = joint_demo(n=2001, n_joints=2)
    d = DMP(2)
    bad = q.copy()
    bad[10, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        d.fit(t, bad)
    tb = t.copy()
    tb[5] = np.inf
    with pytest.raises(ValueError, match="NaN/inf"):
        d.fit(tb, q)
    tb = t.copy()
    tb[100] = tb[99]
    with pytest.raises(ValueError, match="strictly increasing"):
        d.fit(tb, q)
    with pytest.raises(ValueError, match="shape"):
        d.fit(t, q[:, :1])
    with pytest.raises(ValueError, match="samples"):
        d.fit(t[:-1], q)
    with pytest.raises(ValueError, match="n_basis"):
        d.fit(t[:20], q[:20])
    with pytest.raises(ValueError, match="strictly increasing"):
        d.fit(np.zeros(100), q[:100])
    d.fit(t, q)
    for kw, msg in [({"tau": 0.0}, "tau"), ({"tau": -1.0}, "tau"), ({"tau": float("nan")}, "tau"),
                    ({"dt": 0.0}, "dt"), ({"goal": [1.0]}, "goal"), ({"goal": [np.nan, 1.0]}, "goal")]:
        with pytest.raises(ValueError, match=msg):
            d.rollout(**kw)
    with pytest.raises(ValueError, match="formulation"):
        DMP(2, formulation="lwr")
    with pytest.raises(RuntimeError, match="reset"):
        DMP(2).fit(t, q).step(1e-3)
    d.reset()
    with pytest.raises(ValueError, match="dt"):
        d.step(-1e-3)
    with pytest.raises(ValueError, match="k_max"):
        ImpedanceDMP(7, 1, k_min=1.0, k_max=0.5)
    with pytest.raises(RuntimeError, match="not fitted"):
        ImpedanceDMP(7, 1).rollout()
