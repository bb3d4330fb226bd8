"""Fixed-step rigid-body simulation of the Baxter left arm with Baxter's joint controller.

One :meth:`ArmSimulator.step` advances the arm by ``dt`` (1 ms = Baxter's realtime motor loop):

1. robot side torques: ``tau_motor = clip(tau_user, +-effort) + g(q)`` (gravity compensation while
   enabled and not suppressed) plus the joint controller of the active mode
   (POSITION / VELOCITY: a joint PD ``k (q_ref - q) + c (qd_ref - qd)`` toward a speed-limited
   reference; TORQUE: none);
2. contact torques of an optional task environment ``tau_ext = J(q)^T w`` (explicit);
3. semi-implicit Euler with every diagonal spring-damper treated implicitly (joint viscous damping
   ``B``, the PD of position/velocity mode, and the joint-limit walls)::

       (M(q) + dt*diag(C + dt*K)) a = tau - h(q, qd) + K (r - q - dt qd) + C (w - qd)
       qd+ = qd + dt a,   q+ = q + dt qd+

   ``C``/``K`` are the summed diagonal damping/stiffness of those elements, ``r``/``w`` their
   reference position/velocity. Since ``C``/``K`` are diagonal, the left side is ABA with the
   rotor armature increased by ``dt (C + dt K)``: one O(n) ABA per step, unconditionally stable
   for these elements (the 0.35 kg wrist with c = 1.7 N m s/rad would otherwise need
   dt < 2 I / c). Coriolis, gravity and contact forces are explicit.

Joint-limit walls are one-sided spring-dampers (``wall_stiffness``, ``wall_damping``) acting only
while a joint is past its limit; their damping acts only while moving further in, and a joint
that leaves its wall within a step has that step recomputed without the wall (so an implicit
wall never pulls). If the controller torque of a joint would exceed its effort limit, the step
is recomputed with that joint's controller replaced by the saturated torque.

The hot loop allocates no arrays (preallocated buffers, in-place numpy, one ABA call). Its numpy
calls take the cheapest form with the same result to the bit (it runs at 1 kHz, most of it call
overhead on 7-element arrays): ufuncs with a positional ``out`` (``minimum``/``maximum`` keep
``out=``: numpy 2.4 warns on a positional one), ``dt`` as an array rather than a Python float
(converted at every call), and a mask tested by comparing its bytes rather than by a reduction.
Times are simulation seconds: command timeout and gravity-compensation suppression lapse in sim
time.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import pinocchio as pin
from numpy._core import umath as _umath


from dmp_impedance.robot.baxter import (EFFORT_LIMIT, N_JOINTS, POSITION_LOWER, POSITION_UPPER, URDF_DAMPING,
                                        VELOCITY_LIMIT, LeftArm)

POSITION_MODE = 1
VELOCITY_MODE = 2
TORQUE_MODE = 3
MODE_NAMES = {POSITION_MODE: "position", VELOCITY_MODE: "velocity", TORQUE_MODE: "torque"}
_NONE_PAST = bytes(2 * N_JOINTS)   # the bytes of the walls' (upper, lower) masks with no joint past a limit
_NONE_SATURATED = bytes(N_JOINTS)  # the bytes of the saturation mask with no joint saturated
#: numpy's clip ufunc, ``clip(x, lo, hi, out)`` = ``min(max(x, lo), hi)`` per element (what
#: ``np.clip`` calls after ~4 us of Python-level dispatch); numpy is pinned (constraints.txt)
_clip: np.ufunc = _umath.clip  # type: ignore[attr-defined]  # not in numpy's stubs


class ContactModel(Protocol):
    """A task environment inside the physics loop."""

    def joint_torque(self, q: np.ndarray, qd: np.ndarray, t: float, dt: float) -> np.ndarray | None:
        """External joint torques J^T w [N m] at (q, qd) (or None without contact); advances its state."""


@dataclass
class PhysicsParams:
    """Simulation and robot-controller parameters (SI units, per joint arrays of length 7)."""

    dt: float = 1e-3                                  # s, fixed step
    damping: np.ndarray = field(default_factory=lambda: URDF_DAMPING.copy())   # N m s/rad
    #: position-mode PD of Baxter's joint controller (stiff; implicit so stable at any value)
    kp: np.ndarray = field(default_factory=lambda: np.array([1500.0, 1500.0, 1000.0, 1000.0, 300.0, 300.0, 200.0]))
    kd: np.ndarray = field(default_factory=lambda: np.array([120.0, 120.0, 50.0, 50.0, 8.0, 8.0, 3.0]))
    wall_stiffness: float = 5000.0                    # N m/rad, joint-limit walls
    wall_damping: float = 20.0                        # N m s/rad, while inside a wall
    effort_limit: np.ndarray = field(default_factory=lambda: EFFORT_LIMIT.copy())
    velocity_limit: np.ndarray = field(default_factory=lambda: VELOCITY_LIMIT.copy())
    command_timeout: float = 0.2                      # s, velocity/torque -> hold position
    suppress_timeout: float = 0.2                     # s, gravity-comp suppression lapse
    speed_ratio: float = 0.3                          # position-mode fraction of velocity_limit
    walls: bool = True


class ArmSimulator:
    """Left-arm plant + Baxter joint controller; see the module docstring for the equations.

    Inputs are set with :meth:`command`, :meth:`suppress_gravity`, :meth:`set_enabled`; call
    :meth:`step` from one thread (the caller serialises access, e.g. with a lock).
    State: ``q``, ``qd`` [rad, rad/s], ``t`` [s sim], ``mode``; outputs after each step:
    ``tau_motor`` (user + gravity comp + controller, what joint_states reports as effort),
    ``tau_gravity`` (gravity comp applied), ``tau_ext`` (task contact), ``tau_wall``.
    """

    def __init__(self, arm: LeftArm | None = None, params: PhysicsParams | None = None,
                 q0: np.ndarray | None = None, contact: ContactModel | None = None) -> None:
        self.arm = (arm or LeftArm()).copy()
        self.p = params or PhysicsParams()
        self.model = self.arm.model
        self.data = self.model.createData()
        self._armature0 = np.array(self.model.armature)
        self._armature = self.model.armature          # live view into the model
        self.contact = contact
        self.dt = float(self.p.dt)
        n = N_JOINTS
        self.q = np.array(self.arm.neutral if q0 is None else q0, dtype=float)
        self.qd = np.zeros(n)
        self.t = 0.0
        self.steps = 0
        self.enabled = True
        self.mode = POSITION_MODE
        # commands (full vectors; the node merges partial commands)
        self.q_cmd = self.q.copy()
        self.v_cmd = np.zeros(n)
        self.tau_cmd = np.zeros(n)
        self.speed_ratio = float(self.p.speed_ratio)
        self.command_timeout = float(self.p.command_timeout)
        self.t_last_cmd = 0.0
        self.t_suppress = -np.inf
        self.timeouts = 0
        self.wall_hits = 0
        # controller reference
        self.q_ref = self.q.copy()
        self.qd_ref = np.zeros(n)
        # outputs
        self.tau_motor = np.zeros(n)
        #: the gravity torques are pinocchio's own ``data.g`` (a view: computeGeneralizedGravity
        #: writes them in place; no other algorithm used here touches it), no copy per step
        self.tau_gravity = self.data.g
        self.tau_gravity.fill(0.0)
        self.tau_ext = np.zeros(n)
        self.tau_wall = np.zeros(n)
        self.tau_ctrl = np.zeros(n)
        # scratch buffers (allocation-free hot loop)
        self._K = np.zeros(n)
        self._C = np.zeros(n)
        self._Kr = np.zeros(n)
        self._Cw = np.zeros(n)
        self._tau = np.zeros(n)
        self._tmp = np.zeros(n)
        self._tmp2 = np.zeros(n)
        self._tmp3 = np.zeros(n)
        self._kt = np.zeros(n)
        self._ct = np.zeros(n)
        self._sat = np.zeros(n, dtype=bool)
        # the upper- and lower-wall masks in one buffer: one bytes comparison tells whether any
        # joint is past a limit (hot loop: ~0.1 us against ~1 us for logical_or + any)
        self._pen = np.zeros(2 * n, dtype=bool)
        self._pen_hi = self._pen[:n]
        self._pen_lo = self._pen[n:]
        self._lo = POSITION_LOWER.copy()
        self._hi = POSITION_UPPER.copy()
        self._zeros = np.zeros(n)
        #: dt in every element: a ufunc on two arrays skips the conversion of a Python float (the
        #: same products to the bit)
        self._dtv = np.full(n, self.dt)
        self._inv_dtv = np.full(n, 1.0 / self.dt)
        self._damp = np.asarray(self.p.damping, dtype=float).copy()
        self._kp = np.asarray(self.p.kp, dtype=float).copy()
        self._kd = np.asarray(self.p.kd, dtype=float).copy()
        self._effort = np.asarray(self.p.effort_limit, dtype=float).copy()
        self._vmax = np.asarray(self.p.velocity_limit, dtype=float).copy()
        self._nvmax = -self._vmax
        self._cmd_clip = np.zeros(n)                  # command(): the clipped targets
        self._q_save = np.zeros(n)
        self._qd_save = np.zeros(n)
        self._Kw = np.zeros(n)
        self._vstep = np.zeros(n)
        self._nvstep = np.zeros(n)
        self._vstep_ratio: float | None = None
        self._neffort = -self._effort
        self._gain_key: object = None
        self._grav_applied = False
        self._ext_applied = False
        self._ctrl_nonzero = False
        self._wall_nonzero = False
        self.saturations = 0

    # ------------------------------------------------------------------ inputs
    def reset(self, q: np.ndarray | None = None) -> None:
        """Place the arm at ``q`` (default neutral) at rest, POSITION mode holding it."""
        self.q[:] = self.arm.neutral if q is None else q
        self.qd[:] = 0.0
        self.hold_position()

    def hold_position(self) -> None:
        """POSITION mode holding the current joint angles (Baxter's fallback)."""
        self.mode = POSITION_MODE
        self.q_cmd[:] = self.q
        self.q_ref[:] = self.q
        self.qd_ref[:] = 0.0
        self.v_cmd[:] = 0.0
        self.tau_cmd[:] = 0.0

    def command(self, mode: int, values: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Apply a joint command at the current sim time.

        ``values`` (7,) in joint order; ``mask`` (7,) bool selects the joints named in the message
        (others: position keeps its previous target, velocity/torque get 0). Changing mode
        re-initialises the targets of the unnamed joints.
        """
        mask = np.ones(N_JOINTS, dtype=bool) if mask is None else mask
        if mode != self.mode:
            if mode in (POSITION_MODE, VELOCITY_MODE):
                self.q_cmd[:] = self.q
                self.q_ref[:] = self.q
                self.qd_ref[:] = 0.0
                self.v_cmd[:] = 0.0
            self.tau_cmd[:] = 0.0
            self.mode = mode
        # np.clip(values, lo, hi) is maximum then minimum (the same values to the bit), here
        # without np.clip's ~4 us of Python-level dispatch and its temporaries (up to 1 kHz)
        clipped = self._cmd_clip
        if mode == POSITION_MODE:
            np.maximum(values, self._lo, out=clipped)
            np.minimum(clipped, self._hi, out=clipped)
            np.copyto(self.q_cmd, clipped, where=mask)
        elif mode == VELOCITY_MODE:
            np.maximum(values, self._nvmax, out=clipped)
            np.minimum(clipped, self._vmax, out=clipped)
            np.copyto(self.v_cmd, clipped, where=mask)
        elif mode == TORQUE_MODE:
            np.copyto(self.tau_cmd, values, where=mask)
        else:
            raise ValueError(f"unknown mode {mode}")
        self.t_last_cmd = self.t

    def command_torque(self, values: np.ndarray, order: np.ndarray | None = None) -> bool:
        """:meth:`command` of a torque command that names every joint, while in TORQUE mode
        (the steady 1 kHz stream): ``values`` [N m], ``values[i]`` for joint ``order[i]`` (None:
        in joint order). The same targets as ``command(TORQUE_MODE, full)`` with ``full[order] =
        values``, without the scatter, the mask and the mode logic. Returns False, and changes
        nothing, in another mode (then use :meth:`command`)."""
        if self.mode != TORQUE_MODE:
            return False
        if order is None:
            np.copyto(self.tau_cmd, values)
        else:
            self.tau_cmd[order] = values
        self.t_last_cmd = self.t
        return True

    def suppress_gravity(self) -> None:
        """Gravity compensation off until ``suppress_timeout`` s after the last call."""
        self.t_suppress = self.t

    @property
    def gravity_suppressed(self) -> bool:
        """True while gravity compensation is suppressed (last request < suppress_timeout ago)."""
        return self.t - self.t_suppress <= self.p.suppress_timeout

    def set_enabled(self, enabled: bool) -> None:
        """Enable (POSITION mode holding q) or disable (joints frozen, nothing applied)."""
        if enabled and not self.enabled:
            self.qd[:] = 0.0
            self.hold_position()
        if not enabled:
            self.qd[:] = 0.0
        self.enabled = bool(enabled)

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        """Advance ``n`` fixed steps of ``dt``."""
        for _ in range(n):
            self._step()

    def _set_gains(self, mode: int, pen_hi: np.ndarray | None, pen_lo: np.ndarray) -> None:
        """Diagonal implicit elements for ``mode`` (+ active walls) and the matching armature."""
        on = mode != TORQUE_MODE
        self._kt[:] = self._kp if on else 0.0
        self._ct[:] = self._kd if on else 0.0
        np.add(self._ct, self._damp, out=self._C)
        self._K[:] = self._kt
        self._Kw.fill(0.0)
        if pen_hi is not None:
            kw, cw = self.p.wall_stiffness, self.p.wall_damping
            pen = pen_hi | pen_lo
            into = (pen_hi & (self.qd > 0.0)) | (pen_lo & (self.qd < 0.0))   # damping never pulls
            self._K[pen] += kw
            self._C[into] += cw
            self._Kw[pen_hi] = kw * self._hi[pen_hi]
            self._Kw[pen_lo] = kw * self._lo[pen_lo]
        self._update_armature()
        self._gain_key = (mode if pen_hi is None else
                          (mode, (pen_hi.tobytes(), pen_lo.tobytes(), (self.qd > 0.0).tobytes())))

    def _update_armature(self) -> None:
        dt = self.dt
        np.multiply(self._K, dt, out=self._armature)
        self._armature += self._C
        self._armature *= dt
        self._armature += self._armature0

    def _step(self) -> None:
        dt = self.dt
        self.t += dt
        self.steps += 1
        if not self.enabled:
            self.tau_motor.fill(0.0)
            self.tau_gravity.fill(0.0)
            self.tau_ext.fill(0.0)
            self.qd.fill(0.0)
            return
        q, qd = self.q, self.qd
        mode = self.mode
        # command timeout: velocity/torque revert to position hold
        if mode != POSITION_MODE and self.command_timeout > 0.0 and self.t - self.t_last_cmd > self.command_timeout:
            self.hold_position()
            self.timeouts += 1
            mode = POSITION_MODE
        if (mode == TORQUE_MODE and self.contact is None and not self._ext_applied and self.p.walls
                and self._gain_key == TORQUE_MODE):
            # no joint past a limit: q clipped to the limits is q, to the bit (a joint past one is
            # clipped to it; NaN stays NaN and, as in the comparisons below, is past no limit)
            _clip(q, self._lo, self._hi, self._tmp)
            if self._tmp.tobytes() == q.tobytes():
                self._free_torque_step()
                return
        tau, tmp, tmp2 = self._tau, self._tmp, self._tmp2
        q_ref, qd_ref = self.q_ref, self.qd_ref
        # --- joint-limit walls (one-sided: only joints past a limit)
        # pen_hi: the upper-wall mask while a joint is past a limit, else None (no wall active);
        # pen_lo, the lower-wall mask, is read only when pen_hi is not None
        pen_hi: np.ndarray | None = None
        pen_lo = self._pen_lo
        if self.p.walls:
            np.greater(q, self._hi, self._pen_hi)
            np.less(q, self._lo, self._pen_lo)
            if self._pen.tobytes() != _NONE_PAST:
                pen_hi = self._pen_hi
                self.wall_hits += 1
        key = mode if pen_hi is None else (mode, (pen_hi.tobytes(), pen_lo.tobytes(), (qd > 0.0).tobytes()))
        if self._gain_key != key:
            self._set_gains(mode, pen_hi, pen_lo)
        # --- controller reference
        if mode == POSITION_MODE:
            if self.speed_ratio != self._vstep_ratio:
                np.multiply(self._vmax, self.speed_ratio * dt, out=self._vstep)
                np.negative(self._vstep, out=self._nvstep)
                self._vstep_ratio = self.speed_ratio
            np.subtract(self.q_cmd, q_ref, tmp)
            np.minimum(tmp, self._vstep, out=tmp)
            np.maximum(tmp, self._nvstep, out=tmp)
            np.add(q_ref, tmp, q_ref)
            np.multiply(tmp, self._inv_dtv, qd_ref)
            tau.fill(0.0)
        elif mode == VELOCITY_MODE:
            np.multiply(self.v_cmd, self._dtv, tmp)
            np.add(q_ref, tmp, q_ref)
            np.minimum(q_ref, self._hi, out=q_ref)
            np.maximum(q_ref, self._lo, out=q_ref)
            qd_ref[:] = self.v_cmd
            tau.fill(0.0)
        else:
            np.minimum(self.tau_cmd, self._effort, out=tau)
            np.maximum(tau, self._neffort, out=tau)
        self._add_gravity(q, tau)   # --- gravity compensation (its own channel, not clipped)
        # --- task contact (explicit)
        if self.contact is not None:
            ext = self.contact.joint_torque(q, qd, self.t, dt)
            if ext is None:
                if self._ext_applied:
                    self.tau_ext.fill(0.0)
                    self._ext_applied = False
            else:
                self.tau_ext[:] = ext
                tau += ext
                self._ext_applied = True
        # --- implicit diagonal elements: damping + controller PD + limit walls
        kt, ct = self._kt, self._ct
        if mode != TORQUE_MODE:
            np.multiply(kt, q_ref, self._Kr)
            np.multiply(ct, qd_ref, self._Cw)
            if pen_hi is not None:
                self._Kr += self._Kw
                self._q_save[:] = q
                self._qd_save[:] = qd
            else:
                np.copyto(self._q_save, q)
                np.copyto(self._qd_save, qd)
        elif pen_hi is not None:
            self._Kr[:] = self._Kw
            self._Cw.fill(0.0)
            self._q_save[:] = q
            self._qd_save[:] = qd
        if mode == TORQUE_MODE and pen_hi is None:
            self._damped_step(tau)        # no spring and no reference: the same step, 6 calls fewer
        else:
            self._implicit_step(tau)
        if pen_hi is not None:
            # one-sided walls: a joint that leaves its wall within the step must not be pulled
            # back by the implicit spring evaluated outside it; redo the step without that wall
            exited = (pen_hi & (q < self._hi)) | (pen_lo & (q > self._lo))
            if exited.any():
                kw, cw = self.p.wall_stiffness, self.p.wall_damping
                into = (pen_hi & (self._qd_save > 0.0)) | (pen_lo & (self._qd_save < 0.0))
                q[:] = self._q_save
                qd[:] = self._qd_save
                self._K[exited] -= kw
                self._C[exited & into] -= cw
                self._Kr[exited & pen_hi] -= kw * self._hi[exited & pen_hi]
                self._Kr[exited & pen_lo] -= kw * self._lo[exited & pen_lo]
                self._update_armature()
                self._implicit_step(tau)
                self._gain_key = None
                pen_hi &= ~exited
                pen_lo &= ~exited
        if mode != TORQUE_MODE:
            # controller torque actually applied (implicit: evaluated at the new state)
            ctrl = self.tau_ctrl
            np.subtract(q_ref, q, ctrl)
            np.multiply(ctrl, kt, ctrl)
            np.subtract(qd_ref, qd, tmp2)
            np.multiply(tmp2, ct, tmp2)
            np.add(ctrl, tmp2, ctrl)
            np.abs(ctrl, tmp2)
            np.greater(tmp2, self._effort, self._sat)
            if self._sat.tobytes() != _NONE_SATURATED:
                # effort saturation: redo with the saturated joints' controller explicit
                sat = self._sat.copy()
                lim = np.clip(ctrl, -self._effort, self._effort)
                q[:] = self._q_save
                qd[:] = self._qd_save
                tau[sat] += lim[sat]
                self._K[sat] -= kt[sat]
                self._C[sat] -= ct[sat]
                self._Kr[sat] -= kt[sat] * q_ref[sat]
                self._Cw[sat] = 0.0
                self._update_armature()
                self._implicit_step(tau)
                kt2 = np.where(sat, 0.0, kt)
                ct2 = np.where(sat, 0.0, ct)
                ctrl[:] = kt2 * (q_ref - q) + ct2 * (qd_ref - qd)
                ctrl[sat] = lim[sat]
                self.saturations += 1
                self._gain_key = None          # restore the unsaturated gains next step
            np.add(ctrl, self.tau_gravity, self.tau_motor)
        else:
            if self._ctrl_nonzero:
                self.tau_ctrl.fill(0.0)
            # tau holds clipped user + gravity comp + contact; the motors apply the first two
            # (without contact a copy: tau - 0.0 is tau to the bit, -0.0 included)
            if self._ext_applied:
                np.subtract(tau, self.tau_ext, self.tau_motor)
            else:
                self.tau_motor[:] = tau
        self._ctrl_nonzero = mode != TORQUE_MODE
        if pen_hi is not None:
            kw, cw = self.p.wall_stiffness, self.p.wall_damping
            self.tau_wall.fill(0.0)
            self.tau_wall[pen_hi] = np.minimum(
                kw * (self._hi[pen_hi] - q[pen_hi]) - cw * np.maximum(qd[pen_hi], 0.0), 0.0)
            self.tau_wall[pen_lo] = np.maximum(
                kw * (self._lo[pen_lo] - q[pen_lo]) - cw * np.minimum(qd[pen_lo], 0.0), 0.0)
        elif self._wall_nonzero:
            self.tau_wall.fill(0.0)
        self._wall_nonzero = pen_hi is not None

    def _add_gravity(self, q: np.ndarray, tau: np.ndarray) -> None:
        """Gravity compensation, its own channel (not clipped): ``tau += g(q)`` [N m] into
        ``tau_gravity`` (pinocchio's ``data.g``), unless suppressed within ``suppress_timeout``
        s (then ``tau_gravity`` is zero)."""
        grav = self.t - self.t_suppress > self.p.suppress_timeout
        if grav:
            pin.computeGeneralizedGravity(self.model, self.data, q)   # into tau_gravity (data.g)
            np.add(tau, self.tau_gravity, tau)
        elif self._grav_applied:
            self.tau_gravity.fill(0.0)
        self._grav_applied = grav

    def _free_torque_step(self) -> None:
        """The step of :meth:`_step` in torque mode without a contact model, with no joint past a
        limit and the torque-mode gains set (the 1 kHz torque stream of the impedance bridge):
        the same operations on the same values, so the same results to the bit, with fewer
        calls. The motor torque is summed in ``tau_motor`` itself (the general step sums it in a
        scratch buffer and copies it there); the clip to the effort limits is one ``clip`` ufunc
        (``min(max(x, -e), e)``: with ``e > 0`` the value of ``max(min(x, e), -e)``, signed zeros
        included); :meth:`_damped_step` and :meth:`_integrate` inline."""
        q, qd, dtv, tmp3 = self.q, self.qd, self._dtv, self._tmp3
        tau = self.tau_motor
        _clip(self.tau_cmd, self._neffort, self._effort, tau)
        self._add_gravity(q, tau)
        tmp = self._tmp2
        np.multiply(self._C, qd, tmp3)
        np.subtract(tau, tmp3, tmp)
        a = pin.aba(self.model, self.data, q, qd, tmp)
        np.multiply(a, dtv, tmp3)
        np.add(qd, tmp3, qd)
        np.multiply(qd, dtv, tmp3)
        np.add(q, tmp3, q)
        if self._ctrl_nonzero:
            self.tau_ctrl.fill(0.0)
            self._ctrl_nonzero = False
        if self._wall_nonzero:
            self.tau_wall.fill(0.0)
            self._wall_nonzero = False

    def _implicit_step(self, tau_explicit: np.ndarray) -> None:
        """qd += dt a, q += dt qd with a from ABA on armature + dt (C + dt K) (see module doc)."""
        q, qd, tmp, tmp3 = self.q, self.qd, self._tmp2, self._tmp3
        # spring-damper torque evaluated explicitly at (q + dt qd, qd); the implicit part is the armature
        np.multiply(qd, self._dtv, tmp)
        np.add(tmp, q, tmp)
        np.multiply(tmp, self._K, tmp)
        np.subtract(self._Kr, tmp, tmp)
        np.add(tmp, self._Cw, tmp)
        np.multiply(self._C, qd, tmp3)
        np.subtract(tmp, tmp3, tmp)
        np.add(tmp, tau_explicit, tmp)
        self._integrate(tmp)

    def _damped_step(self, tau_explicit: np.ndarray) -> None:
        """:meth:`_implicit_step` with K = 0, K r = 0, C w = 0 (torque mode, no wall): the explicit
        torque is ``tau - C qd`` (bit-identical to the general form with those zeros)."""
        tmp, tmp3 = self._tmp2, self._tmp3
        np.multiply(self._C, self.qd, tmp3)
        np.subtract(tau_explicit, tmp3, tmp)
        self._integrate(tmp)

    def _integrate(self, tau: np.ndarray) -> None:
        """a = ABA(q, qd, tau) on the current armature; qd += dt a; q += dt qd (in place)."""
        dtv, q, qd, tmp3 = self._dtv, self.q, self.qd, self._tmp3
        a = pin.aba(self.model, self.data, q, qd, tau)
        np.multiply(a, dtv, tmp3)
        np.add(qd, tmp3, qd)
        np.multiply(qd, dtv, tmp3)
        np.add(q, tmp3, q)

    # ------------------------------------------------------------------ energy (tests)
    def energy(self) -> float:
        """Kinetic (with the rotor armature) + gravitational potential energy [J].

        A pure query: the mass matrix is taken with the rotor armature alone, and the live
        armature (rotor + the implicit ``dt (C + dt K)`` of the current gains) is put back, so
        the next step integrates exactly as if this had not been called."""
        live = self._armature.copy()
        self._armature[:] = self._armature0
        try:
            M = pin.crba(self.model, self.data, self.q)
        finally:
            self._armature[:] = live
        M = np.triu(M) + np.triu(M, 1).T
        return float(0.5 * self.qd @ M @ self.qd + pin.computePotentialEnergy(self.model, self.data, self.q))
