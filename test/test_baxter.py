"""Independent checks of the Baxter left-arm model (dmp_impedance.robot.baxter): no ROS."""
from __future__ import annotations

import numpy as np
import pytest

from dmp_impedance.robot.baxter import (
    EFFORT_LIMIT,
    JOINT_NAMES,
    NEUTRAL,
    POSITION_LOWER,
    POSITION_UPPER,
    LeftArm,
    dh_transform,
)

RNG = np.random.default_rng(7)


def random_q(n: int) -> np.ndarray:
    return RNG.uniform(POSITION_LOWER, POSITION_UPPER, size=(n, 7))


@pytest.fixture(scope="module")
def arm() -> LeftArm:
    return LeftArm()


def dh_fk(q: np.ndarray, tool: float) -> np.ndarray:
    """FK from the published standard DH table of baxter.md 3.4 (independent of the URDF build)."""
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    T = np.array([[c, -s, 0, 0.064027], [s, c, 0, 0.259027], [0, 0, 1, 0.129626], [0, 0, 0, 1.0]])
    table = [(q[0], 0.27035, 0.069, -np.pi / 2), (q[1] + np.pi / 2, 0.0, 0.0, np.pi / 2),
             (q[2], 0.36442, 0.069, -np.pi / 2), (q[3], 0.0, 0.0, np.pi / 2),
             (q[4], 0.37429, 0.010, -np.pi / 2), (q[5], 0.0, 0.0, np.pi / 2),
             (q[6], 0.229525 + tool, 0.0, 0.0)]
    for theta, d, a, alpha in table:
        T = T @ dh_transform(theta, d, a, alpha)
    return T


@pytest.mark.parametrize("gripper,tool", [("none", 0.025), ("electric", 0.1577)])
def test_fk_equals_published_dh_chain(gripper: str, tool: float) -> None:
    arm = LeftArm(gripper)
    worst_p = worst_r = 0.0
    for q in random_q(200):
        T, Tdh = arm.fk(q), dh_fk(q, tool)
        worst_p = max(worst_p, np.abs(T[:3, 3] - Tdh[:3, 3]).max())
        worst_r = max(worst_r, np.abs(T[:3, :3] - Tdh[:3, :3]).max())
    # rounding of pi/2 (1.57079632679) and pi/4 (0.7854) in the URDF: ~1e-5 m over a 1 m arm
    assert worst_p < 2e-5
    assert worst_r < 2e-5


def test_names_limits_and_published_figures(arm: LeftArm) -> None:
    assert arm.joint_names == JOINT_NAMES == ("left_s0", "left_s1", "left_e0", "left_e1",
                                              "left_w0", "left_w1", "left_w2")
    assert np.all(arm.limits.lower < arm.limits.upper)
    assert arm.limits.effort.tolist() == [50, 50, 50, 50, 15, 15, 15]
    assert arm.limits.velocity.tolist() == [1.5, 1.5, 1.5, 1.5, 4.0, 4.0, 4.0]
    assert LeftArm("none").total_mass == pytest.approx(19.71, abs=0.01)   # baxter.md: 19.71 kg
    # static S1 torque with the arm horizontal (q = 0): 52.9 N m in baxter.md (no gripper)
    assert abs(LeftArm("none").gravity(np.zeros(7))[1]) == pytest.approx(52.9, abs=0.1)
    assert arm.fk(NEUTRAL)[2, 2] < -0.99          # neutral: gripper pointing down


def test_gravity_is_gradient_of_potential_energy(arm: LeftArm) -> None:
    h = 1e-6
    for q in random_q(20):
        grad = np.array([(arm.potential_energy(q + h * e) - arm.potential_energy(q - h * e)) / (2 * h)
                         for e in np.eye(7)])
        np.testing.assert_allclose(arm.gravity(q), grad, atol=1e-6)


def test_jacobian_matches_finite_differences_of_fk(arm: LeftArm) -> None:
    h = 1e-7
    for q in random_q(10):
        J = arm.jacobian(q)
        T0 = arm.fk(q)
        for k in range(7):
            T1 = arm.fk(q + h * np.eye(7)[k])
            np.testing.assert_allclose(J[:3, k], (T1[:3, 3] - T0[:3, 3]) / h, atol=1e-6)
            W = (T1[:3, :3] @ T0[:3, :3].T - np.eye(3)) / h
            np.testing.assert_allclose(J[3:, k], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-6)


def test_mass_matrix_symmetric_positive_definite(arm: LeftArm) -> None:
    for q in random_q(50):
        M = arm.mass_matrix(q)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M).min() > 0.0
        # armature on the diagonal: M - diag(armature) is still PSD (a rigid-body inertia)
        assert np.linalg.eigvalsh(M - np.diag(arm.armature)).min() > -1e-12


def test_forward_dynamics_equals_minv_tau_minus_h(arm: LeftArm) -> None:
    for q in random_q(30):
        qd = RNG.normal(size=7)
        tau = RNG.uniform(-EFFORT_LIMIT, EFFORT_LIMIT)
        expected = np.linalg.solve(arm.mass_matrix(q), tau - arm.nonlinear_effects(q, qd))
        np.testing.assert_allclose(arm.forward_dynamics(q, qd, tau), expected, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(arm.inverse_dynamics(q, qd, expected), tau, atol=1e-9)


def test_nonlinear_effects_coriolis_from_energy(arm: LeftArm) -> None:
    """Power balance: d/dt (0.5 qd' M qd) = qd' (tau - g) along free motion, by finite differences."""
    q = NEUTRAL.copy()
    qd = RNG.normal(size=7)
    tau = np.zeros(7)
    dt = 1e-6
    qdd = arm.forward_dynamics(q, qd, tau)
    e0 = arm.kinetic_energy(q, qd) + arm.potential_energy(q)
    e1 = arm.kinetic_energy(q + dt * qd, qd + dt * qdd) + arm.potential_energy(q + dt * qd)
    assert abs((e1 - e0) / dt) < 1e-3 * (1 + abs(e0))


def test_jacobian_derivative_analytic_vs_numeric(arm: LeftArm) -> None:
    h = 1e-6
    for q in random_q(5):
        dJ = arm.jacobian_derivative(q)
        for k in range(7):
            e = h * np.eye(7)[k]
            num = (arm.jacobian(q + e) - arm.jacobian(q - e)) / (2 * h)
            np.testing.assert_allclose(dJ[:, :, k], num, atol=1e-7)


def test_cct_geometric_term_is_derivative_of_jt_w(arm: LeftArm) -> None:
    q = NEUTRAL + 0.1
    w = np.array([3.0, -2.0, 10.0, 0.5, 0.2, -0.1])
    Kg = arm.geometric_stiffness(q, w)
    h = 1e-6
    num = np.column_stack([(arm.jacobian(q + h * e).T @ w - arm.jacobian(q - h * e).T @ w) / (2 * h)
                           for e in np.eye(7)])
    np.testing.assert_allclose(Kg, num, atol=1e-7)


def test_cct_forward_inverse_round_trip(arm: LeftArm) -> None:
    q = NEUTRAL + np.array([0.1, 0.2, -0.1, 0.3, 0.1, -0.2, 0.2])
    A = RNG.normal(size=(6, 6))
    Kx = A @ A.T + np.diag([800, 800, 800, 30, 30, 30.0])
    for wrench in (None, np.array([0.0, 0.0, -20.0]), np.array([5.0, 1.0, -20.0, 0.3, 0.0, 0.1])):
        Kj = arm.joint_stiffness(q, Kx, wrench, null_stiffness=5.0)
        if wrench is None or len(wrench) == 3:   # pure force: K_g is a Hessian, K_j symmetric
            np.testing.assert_allclose(Kj, Kj.T, atol=1e-9)
        np.testing.assert_allclose(arm.cartesian_stiffness(q, Kj, wrench), Kx, rtol=1e-8, atol=1e-6)


def test_cct_uniform_joint_stiffness_matches_exact_compliance(arm: LeftArm) -> None:
    """Eq. (7) equals the exact static compliance of the redundant arm for K_j = k I."""
    q = NEUTRAL
    Kx = arm.cartesian_stiffness(q, np.full(7, 200.0))
    C = arm.endpoint_compliance(q, np.full(7, 200.0))
    np.testing.assert_allclose(np.linalg.inv(C), Kx, rtol=1e-6, atol=1e-9)


def test_static_deflection_predicted_by_compliance(arm: LeftArm) -> None:
    """A small endpoint force on a joint spring: the solved static equilibrium moves the tip by C f."""
    q0 = NEUTRAL
    K = np.array([30.0, 30.0, 15.0, 15.0, 9.0, 4.0, 4.0])
    f = np.array([0.0, 0.0, -0.5, 0.0, 0.0, 0.0])
    q = q0.copy()
    for _ in range(50):  # Newton on K (q0 - q) + J(q)^T f = 0
        r = K * (q0 - q) + arm.jacobian(q).T @ f
        Jr = -np.diag(K) + arm.geometric_stiffness(q, f)
        q = q - np.linalg.solve(Jr, r)
    dx = arm.fk(q)[:3, 3] - arm.fk(q0)[:3, 3]
    pred = (arm.endpoint_compliance(q0, K) @ f)[:3]
    np.testing.assert_allclose(dx, pred, rtol=0.05, atol=2e-4)


def test_inverse_kinematics_reaches_a_reachable_pose(arm: LeftArm) -> None:
    q_true = NEUTRAL + np.array([0.2, -0.1, 0.1, 0.2, -0.1, 0.1, 0.3])
    q, ok = arm.inverse_kinematics(arm.fk(q_true), NEUTRAL)
    assert ok
    np.testing.assert_allclose(arm.fk(q), arm.fk(q_true), atol=1e-6)


def test_bad_input_shapes_rejected(arm: LeftArm) -> None:
    with pytest.raises(ValueError):
        arm.fk(np.zeros(6))
    with pytest.raises(ValueError):
        LeftArm("suction")
    with pytest.raises(ValueError):
        arm.cartesian_stiffness(NEUTRAL, np.full(7, 10.0), np.zeros(4))
