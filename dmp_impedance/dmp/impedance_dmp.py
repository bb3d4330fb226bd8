"""Stiffness (:class:`ImpedanceDMP`): the stiffness group is encoded as ``y = ln(k)`` (default) and
decoded as ``k = clip(exp(y), k_min, k_max)``, so any goal yields a positive stiffness inside the
bounds; ``"linear"`` encoding (``y = k``, then clipped) is available.

Both groups share the canonical system and ``tau`` of one :class:`~dmp_impedance.dmp.dmp.DMP`
(phase-synchronised); :class:`ImpedanceDMP` only encodes, decodes and names them.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence, cast

import numpy as np
import numpy.typing as npt

from dmp_impedance.dmp.dmp import DMP
from dmp_impedance.dmp.online import OnlineState
from dmp_impedance.dmp.model_file import EQUATIONS_TEXT, MODEL_FORMAT, read_model, write_model
from dmp_impedance.dmp.validation import as_finite_array, as_vector


@dataclass
class Plan:
    """Rollout of an :class:`ImpedanceDMP` on the shared phase.

    ``t`` (N,) s; ``q``, ``qd``, ``qdd`` (N, n_joints) rad, rad/s, rad/s^2; ``k`` (N, n_stiffness)
    stiffness in the model's units, ``kd`` its time derivative; ``s`` (N,) phase.
    """

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray | None     # None after rollout(derivatives=False)
    qdd: np.ndarray | None
    k: np.ndarray
    kd: np.ndarray | None
    s: np.ndarray



STIFFNESS_ENCODINGS = ("log", "linear")
#: several demonstrations for :meth:`ImpedanceDMP.fit`: ``[(t_1, q_1, k_1), ...]``
ImpedanceDemos = Sequence[tuple[npt.ArrayLike, npt.ArrayLike, npt.ArrayLike]]


@dataclass
class StepOutput:
    """One online step of :class:`ImpedanceDMP` (arrays are views reused by the next step).

    ``q`` rad, ``qd`` rad/s, ``qdd`` rad/s^2 (n_joints,); ``k`` stiffness and ``kd`` its rate
    (n_stiffness,), clipped to the bounds; ``s`` the shared phase.
    """

    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    k: np.ndarray
    kd: np.ndarray
    s: float


class ImpedanceDMP:
    """Joint trajectory + stiffness profile as two transformation systems on one phase.

    Dimensions ``0..n_joints-1`` are joint positions (rad), the next ``n_stiffness`` are the
    stiffness (one indicator ``p`` as in the paper, or one value per joint). Both groups share
    the canonical system and ``tau`` (phase-synchronised); each group has its own formulation
    and gains. Stiffness is learned in the ``stiffness_encoding`` space (``"log"``: ``ln k``) and
    decoded with clipping to ``[k_min, k_max]`` (per stiffness dimension), so every plan is
    positive and bounded whatever the goal.
    """

    def __init__(
        self,
        n_joints: int = 7,
        n_stiffness: int = 1,
        n_basis: int = 50,
        *,
        joint_formulation: str = "pastor",
        stiffness_formulation: str = "pastor",
        joint_alpha_z: float = 25.0,
        stiffness_alpha_z: float = 25.0,
        k_min: float | Sequence[float] | None = None,
        k_max: float | Sequence[float] | None = None,
        stiffness_encoding: str = "log",
        joint_names: Sequence[str] | None = None,
        stiffness_names: Sequence[str] | None = None,
        stiffness_units: str | None = None,
        **dmp_options: Any,
    ) -> None:
        if int(n_joints) != n_joints or n_joints < 1:
            raise ValueError(f"n_joints must be a positive integer, got {n_joints!r}")
        if int(n_stiffness) != n_stiffness or n_stiffness < 1:
            raise ValueError(f"n_stiffness must be a positive integer, got {n_stiffness!r}")
        if stiffness_encoding not in STIFFNESS_ENCODINGS:
            raise ValueError(f"stiffness_encoding must be one of {STIFFNESS_ENCODINGS}")
        self.n_joints, self.n_stiffness = int(n_joints), int(n_stiffness)
        indicator = self.n_stiffness == 1
        self.k_min = as_vector("k_min", (1e-3 if indicator else 1.0) if k_min is None else k_min,
                             self.n_stiffness)
        self.k_max = as_vector("k_max", (1.0 if indicator else 1e4) if k_max is None else k_max,
                             self.n_stiffness)
        if np.any(self.k_max <= self.k_min):
            raise ValueError("k_max must be > k_min for every stiffness dimension")
        if stiffness_encoding == "log" and np.any(self.k_min <= 0):
            raise ValueError("log stiffness encoding needs k_min > 0")
        self.stiffness_encoding = stiffness_encoding
        self.joint_names = list(joint_names) if joint_names is not None else \
            [f"joint_{i}" for i in range(self.n_joints)]
        self.stiffness_names = list(stiffness_names) if stiffness_names is not None else \
            (["stiffness_indicator"] if indicator else [f"k_{n}" for n in self.joint_names])
        if len(self.joint_names) != self.n_joints:
            raise ValueError(f"joint_names needs {self.n_joints} names")
        if len(self.stiffness_names) != self.n_stiffness:
            raise ValueError(f"stiffness_names needs {self.n_stiffness} names")
        self.stiffness_units = stiffness_units or ("1" if indicator else "N m/rad")
        n = self.n_joints + self.n_stiffness
        forms = [joint_formulation] * self.n_joints + [stiffness_formulation] * self.n_stiffness
        alpha = [joint_alpha_z] * self.n_joints + [stiffness_alpha_z] * self.n_stiffness
        self.dmp = DMP(n, n_basis, forms, alpha_z=alpha, **dmp_options)
        self._jk = slice(0, self.n_joints)
        self._ks = slice(self.n_joints, n)
        # online output (views of the DMP's online state) and work buffers, bound by step()
        self._out: StepOutput | None = None
        self._out_state: OnlineState | None = None
        self._ys = self._yds = self._raw = self._same = np.empty(0)

    # ------------------------------------------------------------------ encoding
    def encode(self, k: np.ndarray) -> np.ndarray:
        """Stiffness -> internal coordinate (clipped into the bounds first)."""
        kc = np.clip(k, self.k_min, self.k_max)
        return np.log(kc) if self.stiffness_encoding == "log" else kc

    def decode(self, y: np.ndarray, yd: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Internal coordinate (and its rate) -> stiffness clipped to bounds (and dk/dt)."""
        raw = np.exp(y) if self.stiffness_encoding == "log" else y
        k = np.clip(raw, self.k_min, self.k_max)
        if yd is None:
            return k, None
        inside = (raw >= self.k_min) & (raw <= self.k_max)
        kd = (raw * yd if self.stiffness_encoding == "log" else yd) * inside
        return k, kd

    # ------------------------------------------------------------------ learning
    def fit(self, t: npt.ArrayLike | ImpedanceDemos, q: npt.ArrayLike | None = None,
            k: npt.ArrayLike | None = None) -> "ImpedanceDMP":
        """Learn from ``t`` (N,), ``q`` (N, n_joints) rad and ``k`` (N, n_stiffness).

        Several demonstrations: ``fit([(t1, q1, k1), (t2, q2, k2), ...])``.
        """
        if q is not None:  # one demonstration (a missing k is rejected below, as NaN)
            triples = [(cast(npt.ArrayLike, t), q, cast(npt.ArrayLike, k))]
        else:              # t is the sequence of (t_i, q_i, k_i) demonstrations
            triples = list(cast(ImpedanceDemos, t))
        demos: list[tuple[npt.ArrayLike, npt.ArrayLike]] = []
        for i, trip in enumerate(triples):
            if len(trip) != 3:
                raise ValueError("each demonstration must be a (t, q, k) triple")
            ti, qi, ki = trip
            tag = "" if len(triples) == 1 else f" (demo {i})"
            qi = as_finite_array(f"q{tag}", qi)
            ki = as_finite_array(f"k{tag}", ki)
            if ki.ndim == 1:
                ki = ki[:, None]
            if qi.ndim != 2 or qi.shape[1] != self.n_joints:
                raise ValueError(f"q{tag} must have shape (N, {self.n_joints}), got {qi.shape}")
            if ki.ndim != 2 or ki.shape[1] != self.n_stiffness:
                raise ValueError(f"k{tag} must have shape (N, {self.n_stiffness}), got {ki.shape}")
            if qi.shape[0] != ki.shape[0]:
                raise ValueError(f"q{tag} has {qi.shape[0]} samples but k has {ki.shape[0]}")
            demos.append((ti, np.hstack([qi, self.encode(ki)])))
        self.dmp.fit(demos)
        return self

    @property
    def tau(self) -> float | None:
        return self.dmp.tau

    def _require_fitted(self) -> tuple[np.ndarray, np.ndarray]:
        """The demonstrated start and goal (encoded) of the fitted DMP; RuntimeError before."""
        d = self.dmp
        d.require_fitted()
        assert d.y0 is not None and d.goal is not None  # set together with the weights
        return d.y0, d.goal

    @property
    def q_start(self) -> np.ndarray:
        y0, _ = self._require_fitted()
        return y0[self._jk].copy()

    @property
    def q_goal(self) -> np.ndarray:
        _, goal = self._require_fitted()
        return goal[self._jk].copy()

    @property
    def k_start(self) -> np.ndarray:
        y0, _ = self._require_fitted()
        return self.decode(y0[self._ks])[0]

    @property
    def k_goal(self) -> np.ndarray:
        _, goal = self._require_fitted()
        return self.decode(goal[self._ks])[0]

    def _full(self, q: npt.ArrayLike | None, k: npt.ArrayLike | None, default: np.ndarray,
              what: str) -> np.ndarray:
        y = default.copy()
        if q is not None:
            y[self._jk] = as_vector(f"q_{what}", q, self.n_joints)
        if k is not None:
            kv = as_vector(f"k_{what}", k, self.n_stiffness)
            if np.any(kv < self.k_min) or np.any(kv > self.k_max):
                raise ValueError(f"k_{what} {kv.tolist()} outside the stiffness bounds "
                                 f"[{self.k_min.tolist()}, {self.k_max.tolist()}]")
            y[self._ks] = self.encode(kv)
        return y

    # ------------------------------------------------------------------ rollout
    def rollout(self, *, q_goal: npt.ArrayLike | None = None, k_goal: npt.ArrayLike | None = None,
                tau: float | None = None, dt: float | None = None, q0: npt.ArrayLike | None = None,
                k0: npt.ArrayLike | None = None, qd0: npt.ArrayLike | None = None,
                duration: float | None = None, derivatives: bool = True) -> Plan:
        """Plan the joint trajectory and stiffness profile for new goals / duration / start.

        ``derivatives=False``: positions and stiffness only (``qd``, ``qdd``, ``kd`` are None)."""
        d = self.dmp
        demo_y0, demo_goal = self._require_fitted()
        goal = self._full(q_goal, k_goal, demo_goal, "goal")
        y0 = self._full(q0, k0, demo_y0, "start")
        yd0 = None
        if qd0 is not None:
            yd0 = np.zeros(d.n_dims)
            yd0[self._jk] = as_vector("qd0", qd0, self.n_joints)
        tr = d.rollout(y0=y0, goal=goal, tau=tau, dt=dt, yd0=yd0, duration=duration,
                       derivatives=derivatives)
        if not derivatives:
            k, _ = self.decode(tr.y[:, self._ks])
            return Plan(tr.t, tr.y[:, self._jk], None, None, k, None, tr.s)
        assert tr.yd is not None and tr.ydd is not None  # rollout(derivatives=True)
        k, kd = self.decode(tr.y[:, self._ks], tr.yd[:, self._ks])
        return Plan(tr.t, tr.y[:, self._jk], tr.yd[:, self._jk], tr.ydd[:, self._jk], k, kd, tr.s)

    # ------------------------------------------------------------------ online
    def reset(self, q0: npt.ArrayLike | None = None, k0: npt.ArrayLike | None = None,
              q_goal: npt.ArrayLike | None = None, k_goal: npt.ArrayLike | None = None,
              tau: float | None = None, qd0: npt.ArrayLike | None = None) -> None:
        """Start online execution (e.g. from the measured joint state)."""
        d = self.dmp
        demo_y0, demo_goal = self._require_fitted()
        yd0 = np.zeros(d.n_dims)
        if qd0 is not None:
            yd0[self._jk] = as_vector("qd0", qd0, self.n_joints)
        d.reset(self._full(q0, k0, demo_y0, "start"), self._full(q_goal, k_goal, demo_goal, "goal"),
                tau, yd0)

    def set_goal(self, q_goal: npt.ArrayLike | None = None, k_goal: npt.ArrayLike | None = None) -> None:
        """Change joint and/or stiffness goal during execution (smooth)."""
        st = self.dmp.online
        self.dmp.set_goal(self._full(q_goal, k_goal, st.goal_target, "goal"))

    def set_tau(self, tau: float) -> None:
        self.dmp.set_tau(tau)

    def step(self, dt: float, tracking_error: float = 0.0) -> "StepOutput":
        """Advance by ``dt`` s; ``tracking_error`` (>= 0) slows the shared phase.

        Returns a :class:`StepOutput` whose arrays are views reused by the next call.
        """
        self.dmp.step(dt, tracking_error)
        st = self.dmp.online
        out = self._out
        if out is None or self._out_state is not st:
            out = self._bind_output(st)
        raw, same = self._raw, self._same
        k, kd = out.k, out.kd
        if self.stiffness_encoding == "log":
            np.exp(self._ys, out=raw)
            np.multiply(raw, self._yds, out=kd)      # dk/dt = k d(ln k)/dt
        else:
            raw[:] = self._ys
            kd[:] = self._yds
        np.clip(raw, self.k_min, self.k_max, out=k)
        np.equal(k, raw, out=same)                  # clipped dimensions do not move
        kd *= same
        out.s = st.s
        return out

    def _bind_output(self, st: OnlineState) -> StepOutput:
        """Views of the online state ``st`` for :meth:`step`, and its work buffers; returns the
        new output (also kept as ``_out``)."""
        jk, ks = self._jk, self._ks
        n = self.n_stiffness
        self._out_state = st
        self._out = StepOutput(st.y[jk], st.yd[jk], st.ydd[jk], np.empty(n), np.empty(n), st.s)
        self._ys, self._yds = st.y[ks], st.yd[ks]          # encoded stiffness and its rate (views)
        self._raw = np.empty(n)                             # decoded stiffness before clipping
        self._same = np.empty(n, dtype=bool)                # not-clipped mask
        return self._out

    # ------------------------------------------------------------------ model file
    def save(self, path: str | Path) -> None:
        """Write the model as one versioned, human-readable YAML file."""
        body = {
            "joint_names": self.joint_names,
            "stiffness_names": self.stiffness_names,
            "units": {"time": "s", "joints": "rad", "stiffness": self.stiffness_units},
            "n_joints": self.n_joints,
            "n_stiffness": self.n_stiffness,
            "stiffness_encoding": self.stiffness_encoding,
            "k_min": self.k_min.tolist(),
            "k_max": self.k_max.tolist(),
            "demo_start": {"q": self.q_start.tolist(), "k": self.k_start.tolist()},
            "demo_goal": {"q": self.q_goal.tolist(), "k": self.k_goal.tolist()},
            "tau": self.tau,
            "dmp": self.dmp.to_dict(),
        }
        write_model(path, MODEL_FORMAT, body, EQUATIONS_TEXT)

    @classmethod
    def load(cls, path: str | Path) -> "ImpedanceDMP":
        """Read a model written by :meth:`save`; malformed files raise ValueError saying why."""
        doc = read_model(path, MODEL_FORMAT)
        where = str(path)
        try:
            d = doc["dmp"]
            n_j, n_k = int(doc["n_joints"]), int(doc["n_stiffness"])
            if not isinstance(d, dict):
                raise ValueError(f"{where}: field 'dmp' must be a mapping")
            forms = list(d["formulation"])
            alpha = list(d["alpha_z"])
            if len(forms) != n_j + n_k or len(alpha) != n_j + n_k:
                raise ValueError(f"{where}: dmp has {len(forms)} dims, expected {n_j + n_k}")
            skill = cls(
                n_j, n_k, int(d["n_basis"]),
                joint_formulation=forms[0], stiffness_formulation=forms[n_j],
                joint_alpha_z=alpha[0], stiffness_alpha_z=alpha[n_j],
                k_min=doc["k_min"], k_max=doc["k_max"],
                stiffness_encoding=doc["stiffness_encoding"],
                joint_names=doc["joint_names"], stiffness_names=doc["stiffness_names"],
                stiffness_units=doc["units"]["stiffness"],
            )
        except KeyError as exc:
            raise ValueError(f"{where}: missing field {exc}") from None
        except (TypeError, AttributeError) as exc:
            raise ValueError(f"{where}: malformed field: {exc}") from None
        skill.dmp = DMP.from_dict(d, where=where)
        return skill
