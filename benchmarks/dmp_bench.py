#!/usr/bin/env python3
r"""Side-by-side benchmark of the dmp_impedance DMP core against movement_primitives and pydmps.

Run (benchmark-only environment, the anchors are not project dependencies)::

    bash benchmarks/setup_bench_env.sh
    benchmarks/.venv-bench/bin/python benchmarks/dmp_bench.py            # writes benchmarks/RESULTS.md
    benchmarks/.venv-bench/bin/python benchmarks/dmp_bench.py --quick    # fewer repetitions, no file

Workload (identical for every library, all in ONE process, repetitions interleaved round-robin
so that machine noise hits every candidate alike):

* demonstration: 14 dimensions = 7 joint positions (rad) + 7 joint stiffness values (N m/rad,
  between 50 and 600), 10 s sampled at 1 kHz (10 001 samples), analytic and smooth: a
  minimum-jerk transition plus a ``sin(pi u)^3``-windowed wiggle for the joints, a minimum-jerk
  transition plus a ``sin(pi u)^4``-windowed bump for the stiffness (u = t / 10 s);
* 50 basis functions per dimension, rollout / online step at dt = 1 ms;
* learn time (fit from the 10 001 samples), full open-loop rollout time (10 s at 1 ms), online
  ``step()`` time (per 1 ms step, whole 10 s run), reproduction RMSE against the demonstration
  (joints in rad, stiffness in N m/rad), goal error at t = tau for a NEW goal
  ``g' = g + 0.2 * range`` per dimension, relative to that dimension's demonstrated range.

Timing: ``time.perf_counter`` around one call, gc disabled during the call, BLAS/OpenMP pinned
to one thread (environment variables set before numpy is imported + threadpoolctl), one
untimed warm-up call per candidate, medians of >= 9 repetitions (>= 5 for calls slower than
0.5 s).
"""
from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
             "NUMEXPR_NUM_THREADS", "VECLIB_MAXIMUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import cProfile  # noqa: E402
import datetime  # noqa: E402
import gc  # noqa: E402
import io  # noqa: E402
import math  # noqa: E402
import platform  # noqa: E402
import pstats  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Callable  # noqa: E402

import numpy as np  # noqa: E402
import scipy  # noqa: E402
import scipy.linalg  # noqa: E402
import scipy.signal  # noqa: E402

try:
    from threadpoolctl import threadpool_info, threadpool_limits
except ImportError:  # still pinned through the environment variables above
    threadpool_info = None
    threadpool_limits = None

from dmp_impedance.dmp.dmp import DMP  # noqa: E402
from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP  # noqa: E402

HERE = Path(__file__).resolve().parent

# ============================================================================ workload
DURATION = 10.0     # s
DT = 1e-3           # s (demo sampling, rollout and step period)
N_BASIS = 50
N_J = 7
N_K = 7
GOAL_SHIFT = 0.2    # new goal = demo goal + 0.2 * demo range (per dimension)
K_MIN, K_MAX = 10.0, 1000.0   # bounds given to ImpedanceDMP (N m/rad)
DEMO_STATS: dict[str, float] = {}
NOTES_MARKER = "<!-- hand-written notes below this line are kept when dmp_bench.py rewrites the file -->"

# Targets of issue 2
TARGET_LEARN_SPEEDUP = 5.0
TARGET_ROLLOUT_SPEEDUP = 50.0
TARGET_STEP_US = 12.0
TARGET_RMSE_FRACTION = 0.5
TARGET_GOAL_ERR = 1e-3


def make_demo() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic 14-D demonstration: t (N,), q (N, 7) rad, k (N, 7) N m/rad."""
    n = int(round(DURATION / DT)) + 1
    t = np.arange(n) * DT
    u = t / DURATION
    mj = 10 * u**3 - 15 * u**4 + 6 * u**5                  # minimum jerk 0 -> 1
    win3 = np.sin(np.pi * u) ** 3                          # zero value, slope, curvature at ends
    win4 = np.sin(np.pi * u) ** 4
    q0 = np.array([0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0])
    qg = np.array([0.6, -0.20, -0.4, 1.30, 0.5, 0.80, 0.9])
    qa = np.array([0.15, 0.10, 0.20, 0.12, 0.25, 0.08, 0.30])    # wiggle amplitude, rad
    qm = np.array([1.0, 2.0, 1.5, 3.0, 2.5, 1.0, 2.0])          # wiggle cycles over the demo
    qp = np.array([0.0, 0.3, 0.7, 1.1, 1.9, 2.3, 2.9])          # wiggle phase, rad
    q = q0 + (qg - q0) * mj[:, None] + qa * win3[:, None] * np.sin(
        2 * np.pi * qm * u[:, None] + qp)
    k0 = np.array([120.0, 150.0, 200.0, 250.0, 300.0, 100.0, 80.0])
    kg = np.array([300.0, 250.0, 120.0, 400.0, 150.0, 350.0, 200.0])
    kb = np.array([200.0, 250.0, 150.0, 150.0, 200.0, 180.0, 120.0])  # stiffening bump
    km = np.array([0.5, 1.0, 1.5, 0.5, 2.0, 1.0, 0.5])
    k = k0 + (kg - k0) * mj[:, None] + kb * win4[:, None] * (
        1.0 + 0.3 * np.sin(2 * np.pi * km * u[:, None]))
    assert k.min() >= 50.0 and k.max() <= 600.0, (k.min(), k.max())
    return t, q, k


# ============================================================================ candidates
@dataclass
class Candidate:
    """One library configuration. Callables return what they compute so nothing is optimised away.

    ``rollout()`` returns (t (N,), Y (N, 14)) with Y = [q rad | k N m/rad] at t = 0, dt, ..., tau;
    ``final_for_goal(goal14)`` the same for a new goal. ``step_run(n)`` resets the
    online execution and advances it n times by dt, returning the (n+1, 14) trajectory only
    when ``record`` is set (otherwise nothing is stored, the timed loop does just the steps).
    """

    name: str
    library: str
    formulation: str
    learn: Callable[[], Any]
    rollout: Callable[[], tuple[np.ndarray, np.ndarray]]
    final_for_goal: Callable[[np.ndarray], np.ndarray]
    step_prepare: Callable[[], None] | None = None
    step_once: Callable[[], Any] | None = None
    step_state: Callable[[], np.ndarray] | None = None
    ours: bool = False
    timed_step: bool = True
    notes: str = ""
    results: dict[str, Any] = field(default_factory=dict)


def ours_dmp(t, Y, formulation: str = "pastor", positions_only: bool = False) -> Candidate:
    """``positions_only``: rollout(derivatives=False), like movement_primitives' open_loop,
    which returns positions only (no online-step timing for this variant: same step())."""
    dmp = DMP(N_J + N_K, N_BASIS, formulation)
    deriv = not positions_only

    def learn():
        return dmp.fit(t, Y)

    def rollout():
        tr = dmp.rollout(dt=DT, derivatives=deriv)
        return tr.t, tr.y

    def final_for_goal(g):
        tr = dmp.rollout(goal=g, dt=DT, derivatives=deriv)
        return tr.t, tr.y

    state = {}

    def prep():
        dmp.reset()
        state["y"] = dmp.online.y

    def once():
        return dmp.step(DT)

    if positions_only:
        return Candidate(
            f"ours DMP 14-D ({formulation}), positions only", "dmp_impedance", formulation,
            learn, rollout, final_for_goal, ours=True, timed_step=False,
            notes="as above; rollout(derivatives=False) returns positions only, like "
                  "movement_primitives' open_loop")
    return Candidate(
        f"ours DMP 14-D ({formulation})", "dmp_impedance", formulation, learn, rollout,
        final_for_goal, prep, once, lambda: state["y"], ours=True,
        notes="one ridge LS solve (banded normal equations); exact FOH discretisation; "
              "stiffness learned linearly in N m/rad; rollout returns y, dy/dt, d2y/dt2")


def ours_impedance(t, q, k, positions_only: bool = False) -> Candidate:
    skill = ImpedanceDMP(n_joints=N_J, n_stiffness=N_K, n_basis=N_BASIS, k_min=K_MIN, k_max=K_MAX)
    deriv = not positions_only

    def learn():
        return skill.fit(t, q, k)

    def rollout():
        p = skill.rollout(dt=DT, derivatives=deriv)
        return p.t, np.hstack([p.q, p.k])

    def final_for_goal(g):
        p = skill.rollout(q_goal=g[:N_J], k_goal=g[N_J:], dt=DT, derivatives=deriv)
        return p.t, np.hstack([p.q, p.k])

    state = {}

    def prep():
        skill.reset()
        state["out"] = None

    def once():
        out = skill.step(DT)
        state["out"] = out
        return out

    def current():
        out = state["out"]
        if out is None:
            return np.concatenate([skill.q_start, skill.k_start])
        return np.concatenate([out.q, out.k])

    if positions_only:
        return Candidate(
            "ours ImpedanceDMP 7+7 (pastor, log-k), positions only", "dmp_impedance",
            "pastor (joints) + pastor on ln k", learn, rollout, final_for_goal, ours=True,
            timed_step=False, notes="as above; rollout(derivatives=False): q and k only")
    return Candidate(
        "ours ImpedanceDMP 7+7 (pastor, log-k)", "dmp_impedance", "pastor (joints) + pastor on ln k",
        learn, rollout, final_for_goal, prep, once, current, ours=True,
        notes=f"stiffness encoded as ln k, decoded with clip to [{K_MIN:g}, {K_MAX:g}] N m/rad")


def mp_dmp(t, Y, step_function: str, smooth_scaling: bool) -> Candidate:
    from movement_primitives.dmp import DMP as MPDMP

    d = MPDMP(n_dims=N_J + N_K, execution_time=DURATION, dt=DT, n_weights_per_dim=N_BASIS,
              smooth_scaling=smooth_scaling)
    demo_goal = {}

    def learn():
        d.imitate(t, Y)
        demo_goal["g"] = d.goal_y.copy()
        return d

    def rollout():
        T, Yr = d.open_loop(step_function=step_function)
        return T, Yr

    def final_for_goal(g):
        d.configure(goal_y=np.asarray(g, dtype=float).copy())
        try:
            T, Yr = d.open_loop(step_function=step_function)
        finally:
            d.configure(goal_y=demo_goal["g"].copy())
        return T, Yr

    state = {}

    def prep():
        d.configure(t=0.0, start_y=Y[0].copy(), goal_y=demo_goal["g"].copy())
        d.reset()
        state["y"], state["yd"] = d.current_y.copy(), d.current_yd.copy()

    def once():
        state["y"], state["yd"] = d.step(state["y"], state["yd"], step_function=step_function)
        return state["y"]

    form = ("Hoffmann-style f(z) without (g-y0) + Pastor term -K(g-y0)z" if smooth_scaling
            else "Hoffmann-style, absolute f(z), no (g-y0) factor")
    name = f"movement_primitives {step_function}" + (" smooth_scaling" if smooth_scaling else "")
    return Candidate(name, "movement_primitives 0.9.1", form, learn, rollout, final_for_goal,
                     prep, once, lambda: state["y"],
                     notes="ridge via pinv (lambda=0), overlap 0.8, alpha_z = ln 100")


def pydmps_dmp(t, Y) -> Candidate:  # noqa: ARG001 - the candidates' common signature
    from pydmps.dmp_discrete import DMPs_discrete

    # pydmps runs in normalised time (run_time = 1): dt = 1 ms / 10 s; tau argument = 1
    dtn = DT / DURATION
    d = DMPs_discrete(n_dmps=N_J + N_K, n_bfs=N_BASIS, dt=dtn)
    demo_goal = {}

    def learn():
        d.imitate_path(y_des=Y.T.copy())
        demo_goal["g"] = d.goal.copy()
        return d

    def rollout():
        y_track, _, _ = d.rollout()
        Yr = np.vstack([d.y0[None, :], y_track])   # y_track[k] is the state at (k+1) dt
        return np.arange(Yr.shape[0]) * DT, Yr

    def final_for_goal(g):
        d.goal = np.asarray(g, dtype=float).copy()
        try:
            y_track, _, _ = d.rollout()
        finally:
            d.goal = demo_goal["g"].copy()
        Yr = np.vstack([d.y0[None, :], y_track])   # last row: state at timesteps * dt = tau
        return np.arange(Yr.shape[0]) * DT, Yr

    state = {}

    def prep():
        d.reset_state()
        state["y"] = d.y

    def once():
        return d.step()

    return Candidate(
        "pydmps 0.2 defaults", "pydmps 0.2", "Ijspeert 2002: f = x (g-y0) sum(psi w)/sum(psi), ax = 1",
        learn, rollout, final_for_goal, prep, once, lambda: state["y"],
        notes="LWR per kernel, width heuristic n^1.5/c/ax, Euler, phase 0.37 at t = tau")


# ============================================================================ measurement
def timed(fn: Callable[[], Any]) -> float:
    gc.collect()
    gc.disable()
    try:
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0
    finally:
        gc.enable()


def round_robin(cands: list[Candidate], key: str, make_fn: Callable[[Candidate], Callable[[], Any]],
                reps_fast: int, reps_slow: int, slow_s: float = 0.5) -> None:
    """Warm up every candidate once, then interleave repetitions; store the samples (s)."""
    fns = {}
    reps = {}
    for c in cands:
        fn = make_fn(c)
        if fn is None:
            continue
        first = timed(fn)        # warm-up, also tells slow from fast
        fns[c.name] = fn
        reps[c.name] = reps_slow if first > slow_s else reps_fast
        c.results[key] = []
    for r in range(max(reps.values(), default=0)):
        for c in cands:
            if c.name in fns and r < reps[c.name]:
                c.results[key].append(timed(fns[c.name]))


def step_loop_fn(c: Candidate, n_steps: int) -> Callable[[], Any] | None:
    if c.step_once is None or not c.timed_step:
        return None
    once = c.step_once

    def run():
        c.step_prepare()
        # reset excluded from the timing: time only the stepping loop
        gc.disable()
        t0 = time.perf_counter()
        for _ in range(n_steps):
            once()
        c.results.setdefault("_step_loop_s", []).append(time.perf_counter() - t0)
    return run


def step_percentiles(c: Candidate, n_steps: int) -> dict[str, float]:
    """Per-call latency distribution over one 10 s run (us)."""
    c.step_prepare()
    once = c.step_once
    lat = np.empty(n_steps)
    clock = time.perf_counter_ns
    gc.collect()
    gc.disable()
    try:
        for i in range(n_steps):
            t0 = clock()
            once()
            lat[i] = clock() - t0
    finally:
        gc.enable()
    lat *= 1e-3
    return {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
            "max": float(lat.max())}


def step_trajectory(c: Candidate, n_steps: int) -> np.ndarray:
    c.step_prepare()
    out = np.empty((n_steps + 1, N_J + N_K))
    out[0] = c.step_state()
    for i in range(n_steps):
        c.step_once()
        out[i + 1] = c.step_state()
    return out


def accuracy(c: Candidate, t: np.ndarray, Y: np.ndarray) -> None:
    T, Yr = c.rollout()
    n = len(t)
    if Yr.shape[0] < n:
        raise RuntimeError(f"{c.name}: rollout has {Yr.shape[0]} samples, expected >= {n}")
    T, Yr = np.asarray(T)[:n], Yr[:n]
    if not np.allclose(T, t, atol=1e-9):
        raise RuntimeError(f"{c.name}: rollout times differ from the demo times")
    err = Yr - Y
    c.results["rmse_q"] = float(np.sqrt(np.mean(err[:, :N_J] ** 2)))
    c.results["rmse_k"] = float(np.sqrt(np.mean(err[:, N_J:] ** 2)))
    c.results["maxerr_q"] = float(np.abs(err[:, :N_J]).max())
    c.results["maxerr_k"] = float(np.abs(err[:, N_J:]).max())
    rng = np.ptp(Y, axis=0)
    g_new = Y[-1] + GOAL_SHIFT * rng
    Tg, Yg = c.final_for_goal(g_new)
    i_tau = int(np.argmin(np.abs(np.asarray(Tg) - DURATION)))
    if abs(Tg[i_tau] - DURATION) > 1e-9:
        raise RuntimeError(f"{c.name}: no sample at t = tau")
    final = Yg[i_tau]
    rel = np.abs(final - g_new) / rng
    # start transient for the new goal: peak |d2y/dt2| over the first 0.5 s (second differences
    # of the positions, the same for every library) relative to the demo's peak |d2y/dt2|
    acc_new = np.abs(np.diff(Yg[: int(round(0.5 / DT)) + 2], 2, axis=0)) / DT**2
    acc_demo = np.abs(np.diff(Y, 2, axis=0)).max(axis=0) / DT**2
    acc_rep = np.abs(np.diff(Yr[: int(round(0.5 / DT)) + 2], 2, axis=0)) / DT**2
    for key, acc_x, window in (("rjump", acc_rep, 0.01), ("jump", acc_new, 0.01),
                               ("start_acc", acc_new, 0.5)):
        rel_acc = acc_x[: int(round(window / DT))].max(axis=0) / acc_demo
        c.results[f"{key}_q"] = float(rel_acc[:N_J].max())
        c.results[f"{key}_k"] = float(rel_acc[N_J:].max())
    c.results["goal_err_q"] = float(rel[:N_J].max())
    c.results["goal_err_k"] = float(rel[N_J:].max())
    c.results["goal_err_k_abs"] = float(np.abs(final - g_new)[N_J:].max())
    # online step reproduces the open-loop rollout?
    if c.step_once is not None:
        S = step_trajectory(c, n - 1)
        c.results["step_vs_rollout"] = float(np.abs(S - Yr).max())


def median(xs: list[float]) -> float:
    return float(np.median(xs)) if xs else float("nan")


# ============================================================================ profile of our core
def _best_us(fn: Callable[[], Any], reps: int, batches: int = 7) -> float:
    """Best-of-batches mean time per call (us): robust against the noise of a shared machine."""
    best = math.inf
    for _ in range(batches):
        gc.disable()
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        best = min(best, (time.perf_counter() - t0) / reps)
        gc.enable()
    return best * 1e6


def profile_ours(t, q, k, Y) -> str:
    """Where the time of our learn / rollout / step goes: best-of timings of the operations that
    dmp.py performs (same calls, same shapes), plus cProfile of 10 000 ImpedanceDMP steps."""
    out = io.StringIO()
    w = out.write
    skill = ImpedanceDMP(n_joints=N_J, n_stiffness=N_K, n_basis=N_BASIS, k_min=K_MIN, k_max=K_MAX)
    skill.fit(t, q, k)
    dmp = DMP(N_J + N_K, N_BASIS)
    dmp.fit(t, Y)

    def table(title: str, rows: dict[str, Callable[[], Any]], reps: int, unit: str) -> None:
        w(f"#### {title} (best of 7 batches x {reps} calls)\n\n| operation | {unit} | share |\n|---|---:|---:|\n")
        vals = {}
        for name, fn in rows.items():
            try:
                vals[name] = _best_us(fn, reps)
            except Exception as exc:  # noqa: BLE001 - internals may change; keep the report going
                vals[f"{name} (failed: {exc})"] = float("nan")
        whole = next(iter(vals.values()))
        scale = 1e-3 if unit == "ms" else 1.0
        for name, v in vals.items():
            w(f"| {name} | {v * scale:.3f} | {v / whole * 100:.0f} % |\n")
        w("\n")

    # ---- fit
    tt = t - t[0]
    tau = float(tt[-1])
    s_demo = dmp.phase(tt, tau)
    yd = np.gradient(Y, tt, axis=0, edge_order=2)
    ydd = np.gradient(yd, tt, axis=0, edge_order=2)
    g, y0 = Y[-1], Y[0]
    F = tau * tau * ydd + dmp.D * tau * yd - dmp.K * (g - Y)
    Tg = F / dmp.K + (g - y0) * dmp.goal_gate(s_demo)[:, None]
    A, XtT = dmp.basis.normal_equations(s_demo, Tg)
    table("DMP.fit, 14-D, 10 001 samples", {
        "whole DMP.fit": lambda: dmp.fit(t, Y),
        f"basis.normal_equations: banded X^T X and X^T T ({len(dmp.basis.segments(s_demo))} "
        f"segments, band {dmp.basis.band_width} of {N_BASIS})": lambda: dmp.basis.normal_equations(s_demo, Tg),
        "(dense, for comparison) basis.features(s): (10001 x 50) exp + normalisation":
            lambda: dmp.basis.features(s_demo),
        "(dense, for comparison) X.T @ X with X (10001 x 50)":
            (lambda X=dmp.basis.features(s_demo): X.T @ X),
        "np.gradient x 2 (velocity, acceleration)": lambda: np.gradient(
            np.gradient(Y, DT, axis=0, edge_order=2), DT, axis=0, edge_order=2),
        "forcing target, in place (F / K + (g - y0) gamma(s))": lambda: (
            tau * tau / dmp.K * ydd + dmp.D * tau / dmp.K * yd + (Y - g) + np.multiply.outer(
                dmp.goal_gate(s_demo), g - y0)),
        "input validation + range": lambda: (dmp._demos(t, Y), np.ptp(Y.T, axis=1)),
        "Cholesky factor + solve": lambda: scipy.linalg.cho_solve(
            scipy.linalg.cho_factor(A + 1e-10 * np.eye(N_BASIS), lower=True, check_finite=False),
            XtT, check_finite=False),
    }, reps=5, unit="ms")

    # ---- rollout
    n = len(t)
    tr_t = np.arange(n + 1) * DT
    s_r = np.exp(-dmp.alpha_s * tr_t / tau)
    Fr = dmp._forcing(s_r, dmp.goal, dmp.y0, transposed=True)
    from dmp_impedance.dmp.discretization import expm_spring_damper
    Kg, Dg = dmp._gain_groups[0]
    a_ = np.array([1.0, -1.9, 0.9])
    b_ = np.array([0.0, 1e-3, 1e-3])
    table("DMP.rollout, 14-D, 10 001 samples at 1 ms (computed as (14, 10001) arrays)", {
        "whole DMP.rollout": lambda: dmp.rollout(dt=DT),
        "_forcing, banded (psi over the band, psi @ [W|1], scale, goal gate)":
            lambda: dmp._forcing(s_r, dmp.goal, dmp.y0, transposed=True),
        "(dense, for comparison) basis.features(s) on the rollout grid": lambda: dmp.basis.features(s_r),
        "1 x scipy.signal.lfilter over (14, 10002)": lambda: scipy.signal.lfilter(b_, a_, Fr, axis=-1),
        "homogeneous response exp(A t) sequences": lambda: expm_spring_damper(Kg, Dg, tr_t / tau),
        "one elementwise pass a * X + Y over (14, 10001)": lambda: 2.0 * Fr + Fr,
        "(layout) the same pass with a per-dimension row vector over (10001, 14)":
            (lambda Ft=np.ascontiguousarray(Fr.T): dmp.K * Ft + Ft),
    }, reps=5, unit="ms")

    # ---- step (restart every 10 s of simulated time so that the phase stays in [0.01, 1])
    def cycling(reset: Callable[[], Any], step: Callable[[], Any]) -> Callable[[], Any]:
        count = [0]

        def run():
            if count[0] == n_steps:
                reset()
                count[0] = 0
            count[0] += 1
            return step()
        return run

    n_steps = len(t) - 1
    dmp.reset()
    skill.reset()
    st = dmp.online
    xin = np.linspace(-5.0, 0.0, N_BASIS)
    xbuf = np.empty(N_BASIS)
    table("One online step (DMP.step, 14-D; ImpedanceDMP.step adds the stiffness decoding)", {
        "whole DMP.step (14-D)": cycling(dmp.reset, lambda: dmp.step(DT)),
        "whole ImpedanceDMP.step (7 + 7)": cycling(skill.reset, lambda: skill.step(DT)),
        "forcing _forcing_at: [1,s,s^2] @ E, exp, psi @ [W|1], scale, goal gate": lambda: st._forcing_at(0.5, st.S3),
        "state update np.dot(M (4x5), S (5x14), out=R)": lambda: np.dot(st.M[0], st.S, out=st.R),
        "state rotation: 2 slice copies": lambda: (st.S01.__setitem__(slice(None), st.R01),
                                                    st.S2.__setitem__(slice(None), st.S3)),
        "one np.exp(x, out=buf), 50 values": lambda: np.exp(xin, out=xbuf),
        "one np.dot (50) x (50 x 15), out=": lambda: np.dot(xbuf, st.W1, out=st.fw),
        "one (raw < k_min).any() on 7 values": lambda: (st.tmp[:7] < 1.0).any(),
        "Python call of an empty function": lambda: None,
    }, reps=20000, unit="us")

    pr = cProfile.Profile()
    skill.reset()
    pr.enable()
    for _ in range(10000):
        skill.step(DT)
    pr.disable()
    s = io.StringIO()
    pstats.Stats(pr, stream=s).sort_stats("tottime").print_stats(10)
    lines = [ln for ln in s.getvalue().splitlines() if ln.strip()]
    first = next((i for i, ln in enumerate(lines) if ln.lstrip().startswith("ncalls")), 0)
    text = "\n".join(ln.replace(sys.prefix + "/", "<venv>/").replace(str(HERE.parent) + "/", "")
                     for ln in lines[first:])
    w("#### cProfile of 10 000 ImpedanceDMP.step calls (sorted by own time; profiler overhead "
      "inflates absolute values)\n\n```\n" + text + "\n```\n\n")
    return out.getvalue()


# ============================================================================ report
def machine_info() -> dict[str, str]:
    info = {}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        for line in lscpu.splitlines():
            key, _, val = line.partition(":")
            if key.strip() in ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket",
                               "Hypervisor vendor", "L2 cache", "L3 cache"):
                info[key.strip()] = val.strip()
    except OSError:
        pass
    info["platform"] = platform.platform()
    info["python"] = platform.python_version()
    info["numpy"] = np.__version__
    info["scipy"] = scipy.__version__
    try:
        import movement_primitives
        info["movement_primitives"] = movement_primitives.__version__
    except ImportError:
        info["movement_primitives"] = "not installed"
    try:
        from importlib.metadata import version
        info["pydmps"] = version("pydmps")
    except Exception:  # noqa: BLE001
        info["pydmps"] = "not installed"
    if threadpool_info is not None:
        blas = [f"{p.get('internal_api')} {p.get('version')} ({p.get('num_threads')} thread(s))"
                for p in threadpool_info()]
        info["BLAS/OpenMP pools"] = "; ".join(blas) or "none found"
    try:
        rev = subprocess.run(["git", "-C", str(HERE.parent), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, check=False).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(HERE.parent), "status", "--porcelain",
                                "dmp_impedance/dmp"], capture_output=True, text=True,
                               check=False).stdout.strip()
        info["dmp_impedance commit"] = rev + (" (dmp/ modified)" if dirty else "")
    except OSError:
        pass
    return info


def fmt_ms(x: float) -> str:
    return f"{x * 1e3:.1f}" if x >= 0.01 else f"{x * 1e3:.2f}"


def fmt_e(x: float) -> str:
    return f"{x:.2e}"


def spread(xs: list[float]) -> str:
    if not xs:
        return ""
    q1, q3 = np.percentile(xs, [25, 75])
    return f"{(q3 - q1) / max(np.median(xs), 1e-300) * 100:.0f} %"


def build_report(cands: list[Candidate], info: dict[str, str], args, n_steps: int,
                 profile_text: str, wall_s: float) -> str:
    ours = [c for c in cands if c.ours]
    mps = [c for c in cands if c.library.startswith("movement_primitives")]
    pyd = [c for c in cands if c.library.startswith("pydmps")]
    L = []
    w = L.append
    now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    w("# DMP core benchmark: dmp_impedance vs movement_primitives vs pydmps\n")
    w(f"Generated by `benchmarks/dmp_bench.py` on {now} (whole run {wall_s:.0f} s). "
      "Re-run: `bash benchmarks/setup_bench_env.sh && benchmarks/.venv-bench/bin/python "
      "benchmarks/dmp_bench.py`.\n")
    w("## Machine and software\n")
    w("| item | value |\n|---|---|")
    for k_, v in info.items():
        w(f"| {k_} | {v} |")
    w("")
    w("## Workload\n")
    w(f"* Demonstration: {N_J + N_K} dimensions = {N_J} joint positions (rad) + {N_K} joint "
      f"stiffness values (N m/rad, 50..600), {DURATION:g} s at {1 / DT:g} Hz "
      f"({int(round(DURATION / DT)) + 1} samples), analytic: minimum-jerk transition + "
      "sin(pi u)^3-windowed wiggle (joints), minimum-jerk transition + sin(pi u)^4-windowed "
      "stiffening bump (stiffness); every dimension has goal != start.")
    w(f"* {N_BASIS} basis functions per dimension for every library; rollout and online step at "
      f"dt = {DT * 1e3:g} ms; one process, repetitions interleaved round-robin across libraries.")
    w("* Learn = fit from the 10 001 samples (incl. the libraries' own differentiation). Rollout = "
      "full open-loop 10 s plan at 1 ms. Step = one online 1 ms step (mean over a whole 10 s run of "
      f"{n_steps} steps, reset excluded); p99 from per-call timing of one extra run.")
    w("* Reproduction RMSE: rollout vs demonstration over all 10 001 samples, pooled over the 7 "
      "joints (rad) and over the 7 stiffness dims (N m/rad).")
    w(f"* Goal error: new goal g' = g + {GOAL_SHIFT:g} x range per dimension, state at t = tau "
      "(= 10 s), |y(tau) - g'| / range, max over the joints / over the stiffness dims.")
    w(f"* Medians of >= {args.reps} repetitions (>= {args.reps_slow} for calls slower than 0.5 s), "
      "BLAS/OpenMP pinned to 1 thread, gc disabled inside a timed call. "
      "`spread` = interquartile range / median. The machine is a shared 2-core VM: expect "
      "+-30 % run-to-run noise in absolute times; ratios within one run are more stable.\n")

    w("## Formulations and settings of each candidate\n")
    w("| candidate | formulation | notes |\n|---|---|---|")
    for c in cands:
        w(f"| {c.name} | {c.formulation} | {c.notes} |")
    w("")
    w("movement_primitives backend: the Cython extension `dmp_fast` built "
      + ("**yes**" if any(c.name.endswith("cython") for c in mps) else "**no**")
      + "; `rk4-cython` is its default step function, `euler-cython` its fastest "
      "(one Euler sub-step of int_dt = 1 ms per 1 ms step). pydmps is pure numpy, run with its "
      "defaults (ay = 25, by = ay/4, ax = 1) in its normalised time (dt = 1e-4 of run_time 1 = 1 ms of 10 s).\n")

    w("## Results (medians)\n")
    w("| candidate | learn ms | spread | rollout ms | spread | step us (p99) | RMSE q rad | "
      "RMSE k N m/rad | goal err q (rel) | goal err k (rel) | step vs rollout |")
    w("|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for c in cands:
        r = c.results
        st = r.get("step_us")
        st_s = f"{st:.1f} ({r['step_p']['p99']:.1f})" if st is not None else "n/a"
        w(f"| {c.name} | {fmt_ms(median(r.get('learn', [])))} | {spread(r.get('learn', []))} | "
          f"{fmt_ms(median(r.get('rollout', [])))} | {spread(r.get('rollout', []))} | {st_s} | "
          f"{fmt_e(r['rmse_q'])} | {fmt_e(r['rmse_k'])} | {fmt_e(r['goal_err_q'])} | "
          f"{fmt_e(r['goal_err_k'])} | {fmt_e(r.get('step_vs_rollout', float('nan')))} |")
    w("")
    w("Repetitions per candidate (learn / rollout / step): " + "; ".join(
        f"{c.name}: {len(c.results.get('learn', []))}/{len(c.results.get('rollout', []))}/"
        f"{len(c.results.get('_step_loop_s', []))}" for c in cands) + ".\n")
    w("Best-of (minimum) times, less sensitive to the other load on the machine:\n")
    w("| candidate | learn ms | rollout ms | step us |\n|---|---:|---:|---:|")
    for c in cands:
        r = c.results
        lo = r.get("_step_loop_s", [])
        w(f"| {c.name} | {fmt_ms(min(r.get('learn', [math.nan])))} | "
          f"{fmt_ms(min(r.get('rollout', [math.nan])))} | "
          f"{(min(lo) / n_steps * 1e6 if lo else math.nan):.1f} |")
    w("")
    w("`step vs rollout` = max |online step trajectory - open-loop rollout| over the 10 s "
      "(same library, same units: rad / N m/rad).\n")
    w("### Start transient\n")
    w("Peak |d2y/dt2| over a window after t = 0, divided by the demonstration's peak |d2y/dt2| "
      "(max over the joints / over the stiffness dims; second differences of the positions, the "
      "same for every library). The demonstration starts at rest with zero acceleration: its own "
      f"values are {DEMO_STATS['jump_q']:.3f} / {DEMO_STATS['jump_k']:.3f} (first 10 ms) and "
      f"{DEMO_STATS['start_acc_q']:.2f} / {DEMO_STATS['start_acc_k']:.2f} (first 0.5 s). "
      "Anything well above the 10 ms value is an acceleration step at t = 0.\n")
    w("| candidate | reproduction, first 10 ms (q / k) | new goal, first 10 ms (q / k) | "
      "new goal, first 0.5 s (q / k) |\n|---|---:|---:|---:|")
    for c in cands:
        r = c.results
        w(f"| {c.name} | {r['rjump_q']:.3f} / {r['rjump_k']:.3f} | {r['jump_q']:.3f} / "
          f"{r['jump_k']:.3f} | {r['start_acc_q']:.2f} / {r['start_acc_k']:.2f} |")
    w("")

    w("## Ratios: anchor / ours (speed-up; > 1 means ours is faster)\n")
    for o in ours:
        w(f"### {o.name}\n")
        w("| anchor | learn | rollout | step | RMSE q ratio (ours/anchor) | RMSE k ratio (ours/anchor) |")
        w("|---|---:|---:|---:|---:|---:|")
        for a in mps + pyd:
            def ratio(key):
                ao, oo = median(a.results.get(key, [])), median(o.results.get(key, []))
                return f"{ao / oo:.1f}x" if oo > 0 and ao == ao else "n/a"
            sr = (f"{a.results['step_us'] / o.results['step_us']:.1f}x"
                  if "step_us" in a.results and "step_us" in o.results else "n/a")
            w(f"| {a.name} | {ratio('learn')} | {ratio('rollout')} | {sr} | "
              f"{o.results['rmse_q'] / a.results['rmse_q']:.3f} | "
              f"{o.results['rmse_k'] / a.results['rmse_k']:.3f} |")
        w("")

    w("## Targets (issue 2)\n")
    w("Speed targets are checked against two movement_primitives configurations: its default "
      "step function (`rk4-cython`, also its most accurate one) and its fastest (`euler-cython`); "
      "the RMSE target against its lowest RMSE. Ratios of medians; the best-of (minimum) ratio "
      "is given in brackets because the machine is shared and noisy.\n")
    w("| target | candidate | vs | measured (best-of) | met? |\n|---|---|---|---|---|")

    def verdict(sp: float, target: float) -> str:
        return "yes" if sp >= target else f"NO (needs {target / sp:.2f}x more)"

    speed_refs = []
    if mps:
        default = next((a for a in mps if a.name == "movement_primitives rk4-cython"), None)
        fastest = min(mps, key=lambda a: median(a.results["rollout"]))
        speed_refs = [r for r in (default, fastest) if r is not None]
        if default is fastest:
            speed_refs = [default]
        for key, target, label in (("learn", TARGET_LEARN_SPEEDUP, "learning"),
                                   ("rollout", TARGET_ROLLOUT_SPEEDUP, "full rollout")):
            for o in ours:
                for ref in speed_refs:
                    sp = median(ref.results[key]) / median(o.results[key])
                    spb = min(ref.results[key]) / min(o.results[key])
                    w(f"| {label} >= {target:g}x faster | {o.name} | {ref.name} | {sp:.1f}x "
                      f"({spb:.1f}x) | {verdict(sp, target)} |")
        mp_rq = min(a.results["rmse_q"] for a in mps)
        mp_rk = min(a.results["rmse_k"] for a in mps)
    for o in ours:
        if "step_us" not in o.results:
            continue
        su = o.results["step_us"]
        w(f"| step() <= {TARGET_STEP_US:g} us for 14 dims | {o.name} | - | {su:.1f} us "
          f"(p99 {o.results['step_p']['p99']:.1f}) | "
          f"{'yes' if su <= TARGET_STEP_US else 'NO (' + f'{su / TARGET_STEP_US:.2f}x the budget' + ')'} |")
    if mps:
        for o in ours:
            fq, fk = o.results["rmse_q"] / mp_rq, o.results["rmse_k"] / mp_rk
            ok = fq <= TARGET_RMSE_FRACTION and fk <= TARGET_RMSE_FRACTION
            w(f"| reproduction RMSE <= {TARGET_RMSE_FRACTION:g} x mp's | {o.name} | mp's lowest | "
              f"q {fq:.3f}x, k {fk:.3f}x | {'yes' if ok else 'NO'} |")
    for o in ours:
        ge = max(o.results["goal_err_q"], o.results["goal_err_k"])
        w(f"| goal error at tau <= {TARGET_GOAL_ERR:g} of range (new goal +{GOAL_SHIFT * 100:g} %) | "
          f"{o.name} | - | {ge:.2e} | {'yes' if ge <= TARGET_GOAL_ERR else 'NO'} |")
    w("")
    w("For comparison, the anchors' goal error at tau (max over all 14 dims, relative): " + "; ".join(
        f"{a.name}: {max(a.results['goal_err_q'], a.results['goal_err_k']):.2e}" for a in mps + pyd)
      + ".\n")

    w("## Where our time goes (profile of this run)\n")
    w(profile_text)
    return "\n".join(L) + "\n"


# ============================================================================ main
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reps", type=int, default=21, help="repetitions of fast calls (>= 9)")
    ap.add_argument("--reps-slow", type=int, default=9, help="repetitions of calls > 0.5 s (>= 5)")
    ap.add_argument("--wait-idle", type=float, default=0.0, metavar="SECONDS",
                    help="wait up to SECONDS for the 1-min load average to drop below --idle-load")
    ap.add_argument("--idle-load", type=float, default=0.8, help="load average that counts as idle")
    ap.add_argument("--out", type=Path, default=HERE / "RESULTS.md", help="report file")
    ap.add_argument("--quick", action="store_true", help="3 repetitions, python rk4 skipped, no report file")
    ap.add_argument("--no-python-rk4", action="store_true",
                    help="skip movement_primitives' pure-Python rk4 backend")
    args = ap.parse_args(argv)
    if args.quick:
        args.reps, args.reps_slow, args.no_python_rk4 = 3, 3, True
    elif args.reps < 9 or args.reps_slow < 5:
        ap.error("use --reps >= 9 and --reps-slow >= 5 (or --quick for a smoke run)")

    if args.wait_idle > 0:
        t_end = time.monotonic() + args.wait_idle
        while os.getloadavg()[0] >= args.idle_load and time.monotonic() < t_end:
            print(f"[dmp_bench] waiting for an idle machine (load {os.getloadavg()[0]:.2f})",
                  file=sys.stderr)
            time.sleep(15)
    load_start = os.getloadavg()
    wall0 = time.perf_counter()
    limiter = threadpool_limits(1) if threadpool_limits is not None else None
    t, q, k = make_demo()
    Y = np.hstack([q, k])
    n_steps = len(t) - 1
    acc = np.abs(np.diff(Y, 2, axis=0)) / DT**2
    for key, window in (("jump", 0.01), ("start_acc", 0.5)):
        own = acc[: int(round(window / DT))].max(axis=0) / acc.max(axis=0)
        DEMO_STATS.update({f"{key}_q": float(own[:N_J].max()), f"{key}_k": float(own[N_J:].max())})

    cands = [ours_dmp(t, Y), ours_impedance(t, q, k), ours_dmp(t, Y, "ijspeert"),
             ours_dmp(t, Y, positions_only=True), ours_impedance(t, q, k, positions_only=True)]
    try:
        from movement_primitives.dmp._dmp import DMP_STEP_FUNCTIONS
        have_cython = "rk4-cython" in DMP_STEP_FUNCTIONS
        backends = ["rk4-cython", "euler-cython"] if have_cython else ["rk4", "euler"]
        for b in backends:
            cands.append(mp_dmp(t, Y, b, smooth_scaling=False))
        cands.append(mp_dmp(t, Y, backends[0], smooth_scaling=True))
        if have_cython and not args.no_python_rk4:
            c = mp_dmp(t, Y, "rk4", smooth_scaling=False)
            c.notes += "; pure-Python RK4 (reference for the Cython speed-up)"
            cands.append(c)
    except ImportError as exc:
        print(f"warning: movement_primitives not available ({exc}); run setup_bench_env.sh", file=sys.stderr)
    try:
        cands.append(pydmps_dmp(t, Y))
    except ImportError as exc:
        print(f"warning: pydmps not available ({exc})", file=sys.stderr)

    print(f"[dmp_bench] {len(cands)} candidates; learn ...", file=sys.stderr)
    round_robin(cands, "learn", lambda c: c.learn, args.reps, args.reps_slow)
    print("[dmp_bench] accuracy ...", file=sys.stderr)
    for c in cands:
        accuracy(c, t, Y)
    print("[dmp_bench] rollout ...", file=sys.stderr)
    round_robin(cands, "rollout", lambda c: c.rollout, args.reps, args.reps_slow)
    print("[dmp_bench] step ...", file=sys.stderr)
    round_robin(cands, "step", lambda c: step_loop_fn(c, n_steps), args.reps, args.reps_slow)
    for c in cands:
        loops = c.results.get("_step_loop_s", [])
        if loops:
            loops = loops[1:] if len(loops) > 1 else loops   # first is the warm-up
            c.results["_step_loop_s"] = loops
            c.results["step_us"] = median(loops) / n_steps * 1e6
            c.results["step_p"] = step_percentiles(c, n_steps)
    print("[dmp_bench] profile ...", file=sys.stderr)
    try:
        profile_text = profile_ours(t, q, k, Y)
    except Exception as exc:  # noqa: BLE001 - the profile reads dmp.py internals that may change
        profile_text = (f"Profile unavailable: {type(exc).__name__}: {exc} (the profile uses "
                        "internals of dmp_impedance/dmp.py; update profile_ours()).\n")
    info = machine_info()
    load_end = os.getloadavg()
    info["load average (1/5/15 min) at start / end"] = (
        " ".join(f"{x:.2f}" for x in load_start) + " / " + " ".join(f"{x:.2f}" for x in load_end)
        + " (2 cores)")
    if limiter is not None:
        limiter.unregister() if hasattr(limiter, "unregister") else None
    report = build_report(cands, info, args, n_steps, profile_text, time.perf_counter() - wall0)
    print(report)
    if not args.quick:
        notes = ""
        if args.out.exists():
            old = args.out.read_text()
            if NOTES_MARKER in old:
                notes = old.split(NOTES_MARKER, 1)[1]
        args.out.write_text(report + "\n" + NOTES_MARKER + (notes or "\n"))
        print(f"[dmp_bench] wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
