"""The 1 kHz integrator and Baxter's joint controller (dmp_impedance.robot.physics): no ROS."""
from __future__ import annotations

import numpy as np
import pytest

from dmp_impedance.robot.baxter import EFFORT_LIMIT, NEUTRAL, POSITION_UPPER, VELOCITY_LIMIT, LeftArm
from dmp_impedance.robot.physics import (
    POSITION_MODE,
    TORQUE_MODE,
    VELOCITY_MODE,
    ArmSimulator,
    PhysicsParams,
)


def free_sim(q0: np.ndarray, gravity: bool = True, dt: float = 1e-3) -> ArmSimulator:
    """Zero torque, no damping, no walls, no gravity compensation, no timeout."""
    p = PhysicsParams(dt=dt, damping=np.zeros(7), walls=False, command_timeout=0.0, suppress_timeout=1e9)
    sim = ArmSimulator(LeftArm(), p, q0=q0)
    if not gravity:
        sim.model.gravity.linear[:] = 0.0
    sim.command(TORQUE_MODE, np.zeros(7))
    sim.suppress_gravity()
    return sim


def energy_error(sim: ArmSimulator, seconds: float = 10.0) -> tuple[float, float]:
    e0 = sim.energy()
    worst, vmax = 0.0, 0.0
    for _ in range(int(round(seconds / 0.1))):
        sim.step(int(round(0.1 / sim.dt)))
        worst = max(worst, abs(sim.energy() - e0))
        vmax = max(vmax, float(np.abs(sim.qd).max()))
    return worst, vmax


def test_energy_drift_inertial_motion_zero_torque_no_damping_10s() -> None:
    """Free inertial motion (Coriolis only): |E(t) - E(0)| <= 1 % of E over 10 s at 1 kHz."""
    sim = free_sim(NEUTRAL, gravity=False)
    sim.qd[:] = 0.5 * np.array([1.0, -1.0, 1.0, -1.0, 2.0, -2.0, 2.0])
    e0 = sim.energy()
    worst, vmax = energy_error(sim)
    assert vmax > 1.0
    assert worst <= 0.01 * e0, (worst, e0)


def test_energy_drift_swinging_under_gravity_zero_torque_no_damping_10s() -> None:
    """Pendulum swing about the hanging posture (the light wrist whips at > 10 rad/s).

    Stated bound: |E(t) - E(0)| <= 10 % of the swing energy over 10 s at dt = 1 ms (measured 6.5 %),
    and the error is first order in dt (halving dt at least halves it: a consistent scheme).
    """
    hang = np.array([0.0, 1.452, -0.004, 0.102, -0.022, -0.033, -0.001])   # g(q) ~ 0
    q0 = hang + 0.3 * np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
    arm = LeftArm()
    swing = arm.potential_energy(q0) - arm.potential_energy(hang)
    worst, vmax = energy_error(free_sim(q0))
    assert vmax > 5.0
    assert worst <= 0.10 * swing, (worst, swing)
    worst_half, _ = energy_error(free_sim(q0, dt=5e-4), seconds=2.0)
    worst_full, _ = energy_error(free_sim(q0), seconds=2.0)
    assert worst_half <= 0.6 * worst_full


def test_gravity_compensation_holds_the_arm_in_torque_mode() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams(command_timeout=0.0))
    q0 = sim.q.copy()
    sim.command(TORQUE_MODE, np.zeros(7))
    sim.step(2000)
    assert np.abs(sim.q - q0).max() < 1e-9
    np.testing.assert_allclose(sim.tau_motor, sim.arm.gravity(sim.q), atol=1e-9)


def test_without_gravity_compensation_the_arm_falls() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams(command_timeout=0.0, suppress_timeout=10.0))
    sim.command(TORQUE_MODE, np.zeros(7))
    sim.suppress_gravity()
    z0 = sim.arm.fk(sim.q)[2, 3]
    sim.step(300)
    assert sim.arm.fk(sim.q)[2, 3] < z0 - 0.01


def test_implicit_damping_keeps_the_light_wrist_stable_without_armature() -> None:
    """c_w2 = 1.0 + 0.7 URDF on a 6e-4 kg m^2 link: explicit Euler needs dt < 2I/c = 0.7 ms."""
    arm = LeftArm(armature=0.0)
    sim = ArmSimulator(arm, PhysicsParams(command_timeout=0.0))
    q0 = sim.q.copy()
    k = np.array([30.0, 30.0, 15.0, 15.0, 9.0, 4.0, 4.0])
    c = np.array([10.0, 7.5, 7.5, 5.0, 1.5, 1.5, 1.0])
    sim.qd[6] = 2.0
    for _ in range(3000):
        sim.command(TORQUE_MODE, k * (q0 - sim.q) - c * sim.qd)
        sim.step()
    assert np.abs(sim.qd).max() < 1e-3
    assert np.abs(sim.q - q0).max() < 1e-3


def test_user_torque_clipped_to_effort_limits() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams(command_timeout=0.0))
    sim.command(TORQUE_MODE, np.array([100.0, -100.0, 80.0, -80.0, 40.0, -40.0, 20.0]))
    sim.step(1)
    applied = sim.tau_motor - sim.tau_gravity
    np.testing.assert_allclose(np.abs(applied), EFFORT_LIMIT)


def test_joint_limit_is_a_stiff_one_sided_wall() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams(command_timeout=0.0))
    tau = np.zeros(7)
    tau[5] = 15.0                       # push w1 up against its upper limit at full effort
    for _ in range(3000):
        sim.command(TORQUE_MODE, tau)
        sim.step()
    pen = sim.q[5] - POSITION_UPPER[5]
    assert 0.0 < pen < 15.0 / 5000.0 * 1.2       # ~ effort / wall stiffness
    assert abs(sim.qd[5]) < 1e-3
    assert sim.tau_wall[5] == pytest.approx(-15.0, rel=0.05)
    # the wall is one-sided: it only pushes out, and released, the joint leaves it
    pushes = []
    for _ in range(100):
        sim.command(TORQUE_MODE, -0.1 * tau)
        sim.step()
        pushes.append(sim.tau_wall[5])
        assert sim.tau_ext[5] == 0.0
    assert max(pushes) <= 0.0
    assert sim.q[5] < POSITION_UPPER[5]
    assert sim.tau_wall[5] == 0.0


def test_position_mode_speed_ratio_and_accuracy() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams())
    target = NEUTRAL + np.array([0.3, -0.2, 0.3, 0.2, 0.5, -0.4, 0.6])
    sim.speed_ratio = 0.3
    vmax = 0.0
    sim.command(POSITION_MODE, target)
    for _ in range(40):
        sim.step(100)
        vmax = max(vmax, float(np.max(np.abs(sim.qd) / VELOCITY_LIMIT)))
    # the reference moves at speed_ratio * limit; the PD overshoots it briefly at the start
    assert vmax <= 0.3 * 1.3
    np.testing.assert_allclose(sim.q, target, atol=1e-4)


def test_partial_position_command_keeps_other_joints() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams())
    q0 = sim.q.copy()
    mask = np.zeros(7, dtype=bool)
    mask[3] = True
    sim.command(POSITION_MODE, np.full(7, 1.0), mask)
    sim.step(4000)
    assert sim.q[3] == pytest.approx(1.0, abs=1e-4)
    np.testing.assert_allclose(np.delete(sim.q, 3), np.delete(q0, 3), atol=2e-3)


def test_velocity_mode_then_timeout_falls_back_to_position_hold() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams(command_timeout=0.2))
    v = np.zeros(7)
    v[4] = 0.5
    sim.command(VELOCITY_MODE, v)
    t_cmd = sim.t
    sim.step(150)
    assert sim.mode == VELOCITY_MODE
    assert sim.qd[4] == pytest.approx(0.5, abs=0.02)
    while sim.mode == VELOCITY_MODE:
        sim.step()
    assert sim.t - t_cmd == pytest.approx(0.2, abs=1.5e-3)
    assert sim.timeouts == 1
    q_hold = sim.q.copy()
    sim.step(1000)
    assert sim.mode == POSITION_MODE
    assert np.abs(sim.q - q_hold).max() < 0.01         # holds where it was when it timed out


def test_gravity_suppression_lapses_after_its_timeout() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams(suppress_timeout=0.2, command_timeout=0.0))
    sim.command(TORQUE_MODE, np.zeros(7))
    sim.suppress_gravity()
    sim.step(100)
    assert sim.gravity_suppressed and not sim.tau_gravity.any()
    sim.step(101)
    assert not sim.gravity_suppressed
    np.testing.assert_allclose(sim.tau_gravity, sim.arm.gravity(sim.q), atol=0.05)   # (at the step start)


def test_disabled_arm_is_frozen_and_enable_holds_position() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams())
    sim.set_enabled(False)
    q0 = sim.q.copy()
    sim.step(500)
    np.testing.assert_array_equal(sim.q, q0)
    assert not sim.tau_motor.any()
    sim.set_enabled(True)
    assert sim.mode == POSITION_MODE
    sim.step(500)
    assert np.abs(sim.q - q0).max() < 1e-9


def test_position_controller_effort_saturates() -> None:
    sim = ArmSimulator(LeftArm(), PhysicsParams())
    sim.speed_ratio = 1.0
    far = sim.q.copy()
    far[0] += 1.0
    sim.command(POSITION_MODE, far)
    peak = 0.0
    for _ in range(300):
        sim.step()
        peak = max(peak, float(np.max(np.abs(sim.tau_motor - sim.tau_gravity) - EFFORT_LIMIT)))
    assert peak <= 1e-9


def test_energy_is_a_pure_query_the_implicit_gains_stay() -> None:
    """``energy()`` must not change the simulation: after a call the position-mode PD still runs
    implicitly (armature ``armature0 + dt (C + dt K)``), so a run that calls it every step is
    bit-identical to one that never does."""
    target = NEUTRAL + 0.2
    quiet, probed = ArmSimulator(LeftArm()), ArmSimulator(LeftArm())
    for sim in (quiet, probed):
        sim.command(POSITION_MODE, target)
        sim.step(5)
    armature = np.array(probed.model.armature)
    rotor = np.array(LeftArm().model.armature)
    assert np.all(armature > rotor) and armature.max() > 0.1   # the PD's implicit part
    probed.energy()
    np.testing.assert_array_equal(np.array(probed.model.armature), armature)
    for _ in range(200):
        quiet.step()
        probed.step()
        probed.energy()
    np.testing.assert_array_equal(probed.q, quiet.q)
    np.testing.assert_array_equal(probed.qd, quiet.qd)


# ---------------------------------------------------------------- the step against the old formulation
def _reference_module():
    """``test/physics_reference.py``: dmp_impedance/robot/physics.py as of commit 827f0f5 (the
    formulation before the torque step's fast path, the clip ufunc and data.g as tau_gravity)."""
    import importlib.util
    import sys
    from pathlib import Path

    name = "dmp_impedance_test_physics_reference"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("physics_reference.py"))
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod          # (its dataclasses look their module up there)
    spec.loader.exec_module(mod)
    return mod


_STATE = ("q", "qd", "tau_motor", "tau_gravity", "tau_ext", "tau_wall", "tau_ctrl", "q_ref", "qd_ref", "q_cmd",
          "v_cmd", "tau_cmd")
_COUNTERS = ("t", "steps", "mode", "timeouts", "wall_hits", "saturations", "t_last_cmd", "enabled")


def _same(a, b, k: int) -> None:
    for name in _STATE:
        x, y = getattr(a, name), getattr(b, name)
        assert x.tobytes() == y.tobytes(), f"step {k}: {name} {x} != {y}"
    for name in _COUNTERS:
        assert getattr(a, name) == getattr(b, name), f"step {k}: {name}"


def _contact_pair(arm: LeftArm):
    """Two identical cutting tasks with the knife pressed into a block that never cuts (edge
    contact, kerf wall and flank friction every step), and the joint angles there."""
    from dmp_impedance.cut_prediction import with_material
    from dmp_impedance.robot.task import CuttingObject, CuttingTask, reference_cut

    hard = with_material(CuttingObject.load("hard_object"), toughness=1e9)
    _, q = reference_cut(arm, hard.motion)
    tasks = []
    for _ in range(2):
        task = CuttingTask(hard, arm)
        tip = arm.fk(q[-1])[:3, 3]
        task.front_z = tip[2] + 0.001
        task.engaged, task.kerf_y, task.kerf_x0 = True, tip[1], tip[0]
        task.anchor[:] = (tip[0], tip[2])
        tasks.append(task)
    return tasks, q[-1]


@pytest.mark.parametrize("case", ["torque", "torque_walls", "contact", "modes"])
def test_every_step_equals_the_previous_formulation_to_the_bit(case: str) -> None:
    """Every step's state, outputs and counters equal those of the step before this session's
    changes (test/physics_reference.py), bit for bit: torque streams (by ``command`` and by
    ``command_torque``, in and out of joint order), gravity suppression, timeouts, joint-limit
    walls, enable/disable, contact with a cutting task, position/velocity modes with saturation
    and mode switches."""
    ref = _reference_module()
    arm = LeftArm()
    rng = np.random.default_rng({"torque": 1, "torque_walls": 2, "contact": 3, "modes": 4}[case])
    params = {"command_timeout": 0.05} if case != "contact" else {}
    q0 = None
    contacts: list = [None, None]
    if case == "contact":
        contacts, q0 = _contact_pair(arm)
    new = ArmSimulator(arm, PhysicsParams(**params), q0=q0, contact=contacts[0])
    old = ref.ArmSimulator(arm, ref.PhysicsParams(**params), q0=q0, contact=contacts[1])
    perm = np.array([2, 0, 1, 3, 6, 4, 5])
    scale = {"torque": 5.0, "torque_walls": 80.0, "contact": 3.0, "modes": 5.0}[case]
    for k in range(6000):
        r = rng.random()
        if case == "modes" and r < 0.02:
            mode = (POSITION_MODE, VELOCITY_MODE, TORQUE_MODE)[rng.integers(3)]
            mask = rng.random(7) < 0.7 if rng.random() < 0.5 else None
            big = 3.0 if mode == POSITION_MODE else (2.0 if mode == VELOCITY_MODE else scale)
            values = rng.normal(scale=big, size=7)
            new.command(mode, values, mask)
            old.command(mode, values, mask)
        elif r < 0.9 and k % 700 < 600:           # a gap of 100 steps now and then: timeouts
            values = rng.normal(scale=scale, size=7)
            if rng.random() < 0.5 and new.mode == TORQUE_MODE:
                order = perm if rng.random() < 0.5 else None
                assert new.command_torque(values, order)
                full = np.zeros(7)
                full[perm if order is not None else np.arange(7)] = values
                old.command(TORQUE_MODE, full)
            else:
                new.command(TORQUE_MODE, values)
                old.command(TORQUE_MODE, values)
        if rng.random() < 0.01:
            new.suppress_gravity()
            old.suppress_gravity()
        if case != "contact" and rng.random() < 0.002:
            on = bool(rng.random() < 0.6)
            new.set_enabled(on)
            old.set_enabled(on)
        new.step()
        old.step()
        _same(new, old, k)
    if case == "torque_walls":
        assert new.wall_hits > 0
    if case == "modes":
        assert new.saturations > 0
    assert new.timeouts > 0 or case == "contact"
