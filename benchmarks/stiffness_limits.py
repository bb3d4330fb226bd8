#!/usr/bin/env python3
"""Largest stable joint stiffness of the sampled joint impedance law in the ArmSimulator.

Law (per joint, computed every 1 ms step from the state ``n`` steps old, torque held over the
step = ZOH, gravity compensation added by the robot)::

    tau = K (q_d - q[k-n]) + D (0 - qd[k-n]),    D = 2 zeta sqrt(K M_jj(q_d))

Per joint j: the other joints at Rethink's default stiffness (10, 15, 5, 5, 3, 2, 1.5 N m/rad,
zeta 0.7), K_j bisected on a log scale in [1, 1e5] N m/rad. A run starts at rest with joint j
offset by ``e0`` and lasts 2 s of sim time; it is *stable* if max|q_j - q_d| over the last
0.5 s < over the first 0.5 s, no joint's deviation in the last 0.5 s exceeds e0, and there was
no NaN, no torque saturation (|tau| > effort limit at any step, counted by this script: in
TORQUE_MODE the simulator clips silently) and no joint-limit wall hit. Two offsets are bisected:

* ``e0 = 0.02 rad`` (the protocol of the brief): saturation rejects every K > tau_max / 0.02;
* ``e0 = 1e-6 rad`` (small signal): |tau| stays far below the effort limits up to 1e5 N m/rad,
  so the dynamic (linear) stability limit is measured.

Analytic cross-checks (linearised about the posture at rest; gravity is compensated exactly at
the current q, Coriolis is quadratic, so the linearisation is exact to first order):

* 1-DoF, I = M_jj: semi-implicit Euler as the simulator, ``(I + dt b) a = tau - b qd``,
  ``qd += dt a``, ``q += dt qd``, b = 0.7 N m s/rad, n-step delay; characteristic polynomial
  ``(z - a)(z - 1) z^n + c (K dt z + D (z - 1)) = 0``, a = I/(I + dt b), c = dt/(I + dt b),
  roots by numpy.roots;
* the same with I = 1/(M^-1)_jj (the inertia joint j sees when the other, soft joints are free);
* the 7-DoF linearised simulator step (M(q_d) + dt B, all joints' gains, delay), eigenvalues
  of the augmented closed-loop matrix;
* 1-DoF with the *exact* ZOH discretisation of the continuous plant I qdd + b qd = tau (what a
  continuous arm would do; the simulator's integrator is not exact ZOH).

Run: ``.venv/bin/python benchmarks/stiffness_limits.py [--quick] [--jobs 2] [--json out.json]``
(``--quick``: 6 bisection iterations instead of 12, about half the time).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from dmp_impedance.robot.baxter import EFFORT_LIMIT, JOINT_NAMES, URDF_DAMPING, LeftArm
from dmp_impedance.robot.physics import TORQUE_MODE, ArmSimulator

DT = 1e-3
K_OTHER = np.array([10.0, 15.0, 5.0, 5.0, 3.0, 2.0, 1.5])    # Rethink defaults, N m/rad
ZETA_OTHER = 0.7
ZETAS = (0.3, 0.7, 1.0)
DELAYS = (0, 1, 2)
K_LO, K_HI = 1.0, 1e5
T_RUN = 2.0
WINDOW = 0.5
OFFSETS = {"protocol": 0.02, "small": 1e-6}
B_PHYS = float(URDF_DAMPING[0])                               # 0.7 N m s/rad
#: Rethink's quoted SEA spring stiffness (unverified), N m/rad
SEA = np.array([843.0, 843.0, 843.0, 843.0, 250.0, 250.0, 250.0])
GAIN_MARGIN = 4.0
SHORT = [n.replace("left_", "") for n in JOINT_NAMES]


# --------------------------------------------------------------------------- postures
#: reference_cut(hard_object) end / middle samples as computed at commit 9ce77f1 (fallback only)
_CUT_9CE77F1 = [-0.24334440638658345, -0.656532248835092, -0.02391401524604825, 1.363168598687093,
                0.024900475020298924, 0.8644513375616237, -0.2724487961922639]
_MID_9CE77F1 = [-0.24137299688186759, -0.8084926708639335, -0.02680702602262516, 1.3894304963089406,
                0.022140598848286116, 0.9901504171892204, -0.27125396683220976]
POSTURE_SOURCE = ""


def postures() -> dict[str, np.ndarray]:
    """cut = last, mid-cut = middle sample of reference_cut(hard_object); neutral."""
    global POSTURE_SOURCE
    arm = LeftArm()
    try:
        from dmp_impedance.robot.task import CuttingObject, reference_cut
        obj = CuttingObject.load("hard_object")
        _, q = reference_cut(arm, obj.motion)
        cut, mid = q[-1].copy(), q[len(q) // 2].copy()
        POSTURE_SOURCE = "computed now with dmp_impedance.robot.task.reference_cut(hard_object)"
    except Exception as exc:  # noqa: BLE001 - the task module / object files may be mid-edit
        cut, mid = np.array(_CUT_9CE77F1), np.array(_MID_9CE77F1)
        POSTURE_SOURCE = (f"reference_cut failed in this checkout ({type(exc).__name__}: {exc}); "
                          "using the postures it gives at commit 9ce77f1")
    return {"cut": cut, "mid-cut": mid, "neutral": arm.neutral.copy()}


# --------------------------------------------------------------------------- simulation
def gains(M_diag: np.ndarray, j: int, Kj: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    K = K_OTHER.copy()
    Z = np.full(7, ZETA_OTHER)
    K[j], Z[j] = Kj, zeta
    return K, 2.0 * Z * np.sqrt(K * M_diag)


def run(q_d: np.ndarray, j: int, Kj: float, zeta: float, delay: int, e0: float,
        T: float = T_RUN, K_all: np.ndarray | None = None, D_all: np.ndarray | None = None) -> dict:
    """One 2 s step-response run; returns the verdict and its reasons."""
    arm = LeftArm()
    M_diag = np.diag(arm.mass_matrix(q_d))
    if K_all is None:
        K, D = gains(M_diag, j, Kj, zeta)
    else:
        K, D = K_all, D_all
    q0 = q_d.copy()
    if K_all is None:
        q0[j] += e0
    else:                                     # all joints offset by e0 (alternating signs)
        q0 += e0 * np.array([1, -1, 1, -1, 1, -1, 1.0])
    sim = ArmSimulator(arm, q0=q0)
    nb = delay + 1
    qbuf = np.tile(sim.q, (nb, 1))            # ring buffer of sampled states
    vbuf = np.tile(sim.qd, (nb, 1))
    n_steps = int(round(T / DT))
    nw = int(round(WINDOW / DT))
    inv_eff = 1.0 / EFFORT_LIMIT
    mask = np.ones(7, dtype=bool)
    tau = np.empty(7)
    tmp = np.empty(7)
    dev = np.empty((n_steps, 7))
    vmax = np.maximum.reduce
    out = {"stable": False, "reason": "", "ratio": float("nan"), "max_tau": 0.0}
    max_tau = 0.0
    grow = 50.0 * e0
    q, qd = sim.q, sim.qd
    for k in range(n_steps):
        slot = k % nb
        qbuf[slot] = q
        vbuf[slot] = qd
        old = (k + 1) % nb                   # = k - delay (the oldest entry)
        np.subtract(q_d, qbuf[old], out=tau)
        tau *= K
        np.multiply(D, vbuf[old], out=tmp)
        tau -= tmp
        np.abs(tau, out=tmp)
        tmp *= inv_eff
        m = float(vmax(tmp))                 # max |tau| / tau_max (NaN propagates)
        if not m <= 1.0:
            out["reason"] = "nan" if m != m else "saturation"
            out["max_tau"] = m
            return out
        if m > max_tau:
            max_tau = m
        sim.command(TORQUE_MODE, tau, mask)
        sim.step()
        if sim.wall_hits:
            out["reason"] = "wall"
            return out
        e = dev[k]
        np.subtract(q, q_d, out=e)
        ej = e[j] if K_all is None else vmax(np.abs(e))
        if not abs(ej) <= grow:              # also catches NaN
            out["reason"] = "nan" if ej != ej else "diverged"
            return out
    cols = slice(j, j + 1) if K_all is None else slice(None)
    first = np.max(np.abs(dev[:nw, cols]))
    last = np.max(np.abs(dev[-nw:, cols]))
    last_all = np.max(np.abs(dev[-nw:]))
    out["ratio"] = float(last / first)
    out["max_tau"] = max_tau
    if last < first and last_all < e0:
        out["stable"] = True
    else:
        out["reason"] = "no decay"
    return out


def bisect(q_d: np.ndarray, j: int, zeta: float, delay: int, e0: float, iters: int) -> dict:
    """Log bisection in [K_LO, K_HI]; returns the largest K found stable (and the bracket)."""
    lo, hi = math.log10(K_LO), math.log10(K_HI)
    last_unstable = ""
    if e0 * K_HI < float(np.min(EFFORT_LIMIT)) and run(q_d, j, K_HI, zeta, delay, e0)["stable"]:
        # small signal: stable at the top of the range already (saves 12 full runs)
        return {"k": K_HI, "k_hi": K_HI, "why_above": "", "flag": ">"}
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        r = run(q_d, j, 10 ** mid, zeta, delay, e0)
        if r["stable"]:
            lo = mid
        else:
            hi = mid
            last_unstable = r["reason"]
    res = {"k": 10 ** lo, "k_hi": 10 ** hi, "why_above": last_unstable, "flag": ""}
    # never stable above K_LO: check K_LO itself
    if lo == math.log10(K_LO) and not run(q_d, j, K_LO, zeta, delay, e0)["stable"]:
        res["flag"] = "<"
    if (hi == math.log10(K_HI) and e0 * K_HI >= float(np.min(EFFORT_LIMIT))   # never unstable
            and run(q_d, j, K_HI, zeta, delay, e0)["stable"]):
        res["flag"] = ">"
        res["k"] = K_HI
    return res


def _task(args):
    name, q_d, j, zeta, delay, mode, iters = args
    t0 = time.perf_counter()
    r = bisect(np.asarray(q_d), j, zeta, delay, OFFSETS[mode], iters)
    r.update(posture=name, joint=j, zeta=zeta, delay=delay, mode=mode, secs=time.perf_counter() - t0)
    return r


# --------------------------------------------------------------------------- analytic
def poly_1dof(I: float, K: float, D: float, n: int, b: float = B_PHYS, dt: float = DT) -> np.ndarray:
    """Coefficients of (z - a)(z - 1) z^n + c (K dt z + D (z - 1)) (semi-implicit Euler)."""
    a = I / (I + dt * b)
    c = dt / (I + dt * b)
    p = np.polymul([1.0, -a], [1.0, -1.0])
    p = np.concatenate([p, np.zeros(n)])
    p[-2] += c * (K * dt + D)
    p[-1] += -c * D
    return p


def rho_1dof(I, K, zeta, n, b=B_PHYS):
    D = 2.0 * zeta * math.sqrt(K * I)
    return float(np.max(np.abs(np.roots(poly_1dof(I, K, D, n, b)))))


def closed_loop(Ad: np.ndarray, Bd: np.ndarray, F: np.ndarray, n: int) -> np.ndarray:
    """x+ = Ad x + Bd u, u_k = -F x_{k-n}: the augmented closed-loop matrix."""
    m = Ad.shape[0]
    A = np.zeros(((n + 1) * m, (n + 1) * m))
    A[:m, :m] = Ad
    A[:m, n * m:] -= Bd @ F
    for i in range(n):
        A[(i + 1) * m:(i + 2) * m, i * m:(i + 1) * m] = np.eye(m)
    return A


def rho_zoh_1dof(I, K, zeta, n, b=B_PHYS, dt=DT):
    """Exact ZOH discretisation of I qdd + b qd = tau, sampled state delayed n steps."""
    beta = b / I
    e = math.exp(-beta * dt)
    Ad = np.array([[1.0, (1 - e) / beta], [0.0, e]])
    Bd = np.array([[(dt - (1 - e) / beta) / b], [(1 - e) / b]])
    D = 2.0 * zeta * math.sqrt(K * I)
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop(Ad, Bd, np.array([[K, D]]), n)))))


def rho_7dof(M: np.ndarray, K: np.ndarray, D: np.ndarray, n: int, b: float = B_PHYS, dt: float = DT) -> float:
    """Linearised simulator step: (M + dt B) a = tau - B qd, qd += dt a, q += dt qd."""
    Mi = np.linalg.inv(M + dt * b * np.eye(7))
    Av = np.eye(7) - dt * b * Mi
    Ad = np.block([[np.eye(7), dt * Av], [np.zeros((7, 7)), Av]])
    Bd = np.vstack([dt * dt * Mi, dt * Mi])
    F = np.hstack([np.diag(K), np.diag(D)])
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop(Ad, Bd, F, n)))))


def limit(rho, lo=1e-1, hi=1e7, n_grid=81) -> tuple[float, bool]:
    """First K where rho(K) >= 1 (grid + bisection); also whether it is stable again above it."""
    ks = np.logspace(math.log10(lo), math.log10(hi), n_grid)
    st = np.array([rho(k) < 1.0 for k in ks])
    if not st[0]:
        return 0.0, False
    if st.all():
        return float("inf"), False
    i = int(np.argmin(st))
    a, c = math.log10(ks[i - 1]), math.log10(ks[i])
    for _ in range(40):
        m = 0.5 * (a + c)
        if rho(10 ** m) < 1.0:
            a = m
        else:
            c = m
    return 10 ** a, bool(st[i:].any())


def analytic_limits(q_d: np.ndarray, j: int, zeta: float, n: int, armature: float = 0.01) -> dict:
    arm = LeftArm(armature=armature)
    M = arm.mass_matrix(q_d)
    Md = np.diag(M)
    I_free = 1.0 / np.linalg.inv(M)[j, j]
    out = {}
    out["1dof"], nm1 = limit(lambda k: rho_1dof(Md[j], k, zeta, n))
    out["1dof_free"], nm2 = limit(lambda k: rho_1dof_free(Md[j], I_free, k, zeta, n))
    out["7dof"], nm3 = limit(lambda k: rho_7dof(M, *gains(Md, j, k, zeta), n))
    out["zoh"], nm4 = limit(lambda k: rho_zoh_1dof(Md[j], k, zeta, n))
    out["non_monotone"] = nm1 or nm2 or nm3 or nm4
    out["M_jj"], out["I_free"] = float(Md[j]), float(I_free)
    return out


def rho_1dof_free(I_design: float, I_plant: float, K: float, zeta: float, n: int) -> float:
    """1-DoF plant of inertia I_plant, damping designed with I_design (= M_jj, as the law)."""
    D = 2.0 * zeta * math.sqrt(K * I_design)
    return float(np.max(np.abs(np.roots(poly_1dof(I_plant, K, D, n)))))


def _atask(args):
    name, q_d, j, zeta, n = args
    r = analytic_limits(np.asarray(q_d), j, zeta, n)
    r.update(posture=name, joint=j, zeta=zeta, delay=n)
    return r


# --------------------------------------------------------------------------- formatting
def fmt(k: float, flag: str = "") -> str:
    if k == float("inf"):
        return ">1e7"
    if k == 0 or not math.isfinite(k):
        s = f"{k:g}"
    elif abs(k) >= 1e5:
        s = f"{k:.2e}".replace("e+0", "e")
    elif abs(k) >= 100:
        s = f"{round(k, 2 - int(math.floor(math.log10(abs(k))))):.0f}"
    else:
        s = f"{k:.3g}"
    return {"<": "<1", ">": ">1e5"}.get(flag, s)


def table(rows: list[str], header: list[str], data: list[list[str]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for r, d in zip(rows, data):
        out.append("| " + " | ".join([r] + d) + " |")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="6 bisection iterations instead of 12")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--json", help="write all results to this JSON file")
    args = ap.parse_args()
    iters = 6 if args.quick else 12
    t_start = time.perf_counter()
    P = postures()
    arm = LeftArm()
    print(f"# Joint stiffness limits of the sampled impedance law ({'quick, ' if args.quick else ''}"
          f"{iters} bisection iterations, {args.jobs} processes)\n")
    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.platform()}\n")
    print("## Postures\n")
    print(f"Source: {POSTURE_SOURCE}.\n")
    hdr = ["posture"] + SHORT + ["tip xyz [m]"]
    rows = []
    for q in P.values():
        rows.append([f"{v:.4f}" for v in q] + [" ".join(f"{v:.3f}" for v in arm.fk(q)[:3, 3])])
    print(table(list(P), hdr, rows))
    print("\nM_jj (armature 0.01 included) and 1/(M^-1)_jj [kg m^2]:\n")
    rows = []
    for q in P.values():
        M = arm.mass_matrix(q)
        rows.append([f"{a:.4f} / {b:.4f}" for a, b in zip(np.diag(M), 1 / np.diag(np.linalg.inv(M)))])
    print(table(list(P), ["posture"] + SHORT, rows))

    # ---- simulation bisections (in parallel) and analytic limits
    tasks = [(name, P[name].tolist(), j, z, n, mode, iters)
             for mode in ("small", "protocol") for name in P for j in range(7) for z in ZETAS for n in DELAYS]
    atasks = [(name, P[name].tolist(), j, z, n) for name in P for j in range(7) for z in ZETAS for n in DELAYS]
    with ProcessPoolExecutor(max_workers=args.jobs) as ex:
        afut = list(ex.map(_atask, atasks, chunksize=8))
        sims = list(ex.map(_task, tasks, chunksize=1))
    S = {(r["mode"], r["posture"], r["joint"], r["zeta"], r["delay"]): r for r in sims}
    A = {(r["posture"], r["joint"], r["zeta"], r["delay"]): r for r in afut}
    cols = [f"z{z} n{n}" for z in ZETAS for n in DELAYS]

    print("\n## Simulated stable limit, small signal (e0 = 1e-6 rad) [N m/rad]\n")
    print("Columns: zeta (z) and state delay in 1 ms periods (n). Bisection in [1, 1e5], "
          f"{iters} iterations: resolution x{10 ** (5 / 2 ** iters):.4f}.\n")
    for name in P:
        print(f"### {name}\n")
        print(table(SHORT, ["joint"] + cols,
                    [[fmt(S["small", name, j, z, n]["k"], S["small", name, j, z, n]["flag"])
                      for z in ZETAS for n in DELAYS] for j in range(7)]))
        print()
    print("## Simulated limit with the brief's protocol (e0 = 0.02 rad, saturation rejects)\n")
    print("Bounded by tau_max/0.02 = 2500 (s0-e1) and 750 (w0-w2) N m/rad wherever the dynamic limit is "
          "higher; reason for the first rejected K in brackets (sat = saturation).\n")
    for name in P:
        print(f"### {name}\n")
        data = []
        for j in range(7):
            row = []
            for z in ZETAS:
                for n in DELAYS:
                    r = S["protocol", name, j, z, n]
                    tag = {"saturation": " (sat)", "": ""}.get(r["why_above"], "")
                    row.append(fmt(r["k"], r["flag"]) + tag)
            data.append(row)
        print(table(SHORT, ["joint"] + cols, data))
        print()

    print("## Analytic cross-check at the cut pose, zeta 0.7 [N m/rad]\n")
    print("sim = small-signal bisection; 1-DoF I=M_jj (numpy.roots, semi-implicit Euler as the "
          "simulator); 1-DoF I=1/(M^-1)_jj (plant inertia with the other joints free, D still from "
          "M_jj); 7-DoF = linearised simulator step with all gains; ZOH = exact ZOH of the "
          "continuous plant (1-DoF, I=M_jj).\n")
    hdr = ["joint", "n", "sim", "1-DoF M_jj", "1-DoF free", "7-DoF lin", "exact ZOH", "sim/7-DoF"]
    lines = ["| " + " | ".join(hdr) + " |", "|" + "---|" * len(hdr)]
    worst = 0.0
    for j in range(7):
        for n in DELAYS:
            r = S["small", "cut", j, 0.7, n]
            a = A["cut", j, 0.7, n]
            ratio = "-" if r["flag"] else f"{r['k'] / a['7dof']:.3f}"
            lines.append(f"| {SHORT[j]} | {n} | {fmt(r['k'], r['flag'])} | {fmt(a['1dof'])} | "
                         f"{fmt(a['1dof_free'])} | {fmt(a['7dof'])} | {fmt(a['zoh'])} | {ratio} |")
    print("\n".join(lines))
    n_cmp = n_in = n_top = 0
    outliers = []
    for key, r in S.items():
        if key[0] != "small":
            continue
        a = A[key[1:]]["7dof"]
        if r["flag"] == ">":
            n_top += 1
            n_in += a > K_HI
            n_cmp += 1
            continue
        worst = max(worst, abs(math.log(r["k"] / a)))
        n_cmp += 1
        inside = r["k"] <= a * 1.005 and a <= r["k_hi"] * 1.005
        n_in += inside
        if not inside:
            outliers.append(f"{key[1]} {SHORT[key[2]]} z{key[3]} n{key[4]}: sim {r['k']:.0f} vs {a:.0f} "
                            f"({r['k'] / a - 1:+.2%}, above: {r['why_above']})")
    nonmono = [k for k, r in A.items() if r["non_monotone"]]
    print(f"\nAll {n_cmp} small-signal cases (3 postures x 7 joints x 3 zeta x 3 delays): the 7-DoF linear "
          f"limit lies inside the simulated bracket [stable, unstable] (+-0.5 %) in {n_in}; "
          f"{n_top} are stable at 1e5 (7-DoF limit > 1e5 for those); largest |log(sim/7-DoF)| = "
          f"{worst:.4f} (bisection resolution log {math.log(10 ** (5 / 2 ** iters)):.4f}). "
          f"Non-monotone analytic stability (stable again above the first limit): {nonmono or 'none'}.")
    if outliers:
        print("\nOutside the bracket: " + "; ".join(outliers) + ".")

    # ---- armature sensitivity (7-DoF linear, cut pose, zeta 0.7, n = 1)
    print("\n## Armature sensitivity (7-DoF linear model, cut pose, zeta 0.7, 1-step delay) [N m/rad]\n")
    arms = (0.003, 0.01, 0.03)
    data = []
    for j in range(7):
        row = []
        for am in arms:
            M = LeftArm(armature=am).mass_matrix(P["cut"])
            row.append(fmt(limit(lambda k: rho_7dof(M, *gains(np.diag(M), j, k, 0.7), 1))[0]))
        data.append(row)
    print(table(SHORT, ["joint"] + [f"armature {am}" for am in arms], data))

    # ---- bounds and the proposal
    tau = EFFORT_LIMIT
    meas_min = np.array([min(S["small", p, j, 0.7, 1]["k"] for p in P) for j in range(7)])
    cs = {T: 2 * B_PHYS / T for T in (1e-3, 1e-2)}
    meas2 = np.array([min(S["small", p, j, 0.7, 2]["k"] for p in P) for j in range(7)])
    top = [all(S["small", p, j, 0.7, 1]["flag"] == ">" for p in P) for j in range(7)]
    bounds = {
        "measured limit, n=1, zeta 0.7, min over postures": meas_min,
        "  (n=2, for reference)": meas2,
        f"  / gain margin {GAIN_MARGIN:g}": meas_min / GAIN_MARGIN,
        "SEA spring (Rethink, unverified)": SEA,
        "  SEA / 3": SEA / 3,
        "Colgate-Schenkel 2b/T, T = 1 ms (B = 0)": np.full(7, cs[1e-3]),
        "Colgate-Schenkel 2b/T, T = 10 ms (B = 0)": np.full(7, cs[1e-2]),
        "tau_max / 0.1 rad": tau / 0.1,
        "tau_max / 0.25 rad": tau / 0.25,
    }
    k_max = np.minimum.reduce([meas_min / GAIN_MARGIN, SEA / 3, tau / 0.25])
    Mc = np.diag(arm.mass_matrix(P["cut"]))
    D_kmax = 2 * 0.7 * np.sqrt(k_max * Mc)
    bounds["Colgate-Schenkel 2(b - D)/T, T = 1 ms, B = law's D at k_max"] = 2 * (B_PHYS - D_kmax) / 1e-3
    print("\n## Bounds and proposed k_max [N m/rad]\n")
    print("k_max = min(measured n=1 zeta-0.7 limit (min over the 3 postures) / 4, SEA / 3, tau_max / 0.25).\n")
    print(table(list(bounds) + ["**proposed k_max**", "margin: n=1 limit / k_max", "margin: n=2 limit / k_max",
                                "law's D at k_max, cut pose [N m s/rad]"], ["bound"] + SHORT,
                [[fmt(v, ">" if (i == 0 and top[j]) else "") for j, v in enumerate(b)]
                 for i, b in enumerate(bounds.values())] + [[f"**{fmt(v)}**" for v in k_max]]
                + [[(">" if top[j] else "") + f"{v:.0f}" for j, v in enumerate(meas_min / k_max)],
                   [f"{v:.0f}" for v in meas2 / k_max],
                   [f"{v:.2f}" for v in D_kmax]]))

    # ---- damping-ratio range at k_max (7-DoF linear, all joints at k_max at once)
    print("\n## Damping ratio at k_max (7-DoF linear, all joints at k_max simultaneously)\n")
    zs = np.round(np.arange(0.0, 3.01, 0.05), 3)
    for name in P:
        M = arm.mass_matrix(P[name])
        Md = np.diag(M)
        parts = []
        for n in DELAYS:
            for scale in (1.0, GAIN_MARGIN):
                ok = [z for z in zs if rho_7dof(M, scale * k_max, 2 * z * np.sqrt(scale * k_max * Md), n) < 1.0]
                rng = f"{min(ok):.2f}-{max(ok):.2f}" if ok else "none"
                parts.append(f"n={n} K={'4' if scale > 1 else '1'}x: zeta {rng}")
        print(f"- {name}: " + "; ".join(parts))
    print("\n(zeta grid 0-3 in 0.05 steps; a range ending at 3.00 means stable up to the grid end. "
          "zeta is the law's ratio; the physical 0.7 N m s/rad adds b/(2 sqrt(K M_jj)).)")
    M = arm.mass_matrix(P["cut"])
    zphys = B_PHYS / (2 * np.sqrt(k_max * np.diag(M)))
    print("\nphysical damping ratio b/(2 sqrt(k_max M_jj)) at the cut pose: "
          + ", ".join(f"{s} {v:.2f}" for s, v in zip(SHORT, zphys)))

    # ---- simulator verification at k_max (all joints at once, offsets on all joints)
    print("\n## Simulator check at k_max, zeta 0.7, all joints at once "
          "(every joint offset by +-0.02 rad; 1e-6 rad at 4 k_max)\n")
    for name in P:
        Md = np.diag(arm.mass_matrix(P[name]))
        res = []
        for n in DELAYS:
            for scale in (1.0, GAIN_MARGIN):
                K = scale * k_max
                D = 2 * 0.7 * np.sqrt(K * Md)
                e0 = 0.02 if scale == 1.0 else 1e-6
                oks = [run(P[name], 0, 0.0, 0.7, n, e0, K_all=K, D_all=D)]
                ok = all(o["stable"] for o in oks)
                res.append(f"n={n} K={'4x' if scale > 1 else '1x'}{'' if scale == 1 else ' (1e-6 rad)'}: "
                           f"{'stable' if ok else 'UNSTABLE ' + str([o['reason'] for o in oks])}"
                           + (f", max |tau|/tau_max {max(o['max_tau'] for o in oks):.2f}" if scale == 1.0 else ""))
        print(f"- {name}: " + "; ".join(res))

    # ---- delay margin at k_max (7-DoF linear) + simulator check
    print("\n## Delay margin at k_max (7-DoF linear model, all joints at k_max)\n")
    print("Largest state delay n [1 ms periods] that keeps the loop stable.\n")
    zd = (0.3, 0.5, 0.7, 1.0)
    data, n_ok = [], {}
    for name in P:
        M = arm.mass_matrix(P[name])
        Md = np.diag(M)
        row = []
        for z in zd:
            n = 0
            while n < 40 and rho_7dof(M, k_max, 2 * z * np.sqrt(k_max * Md), n + 1) < 1.0:
                n += 1
            n_ok[name, z] = n
            row.append(str(n))
        data.append(row)
    print(table(list(P), ["posture"] + [f"zeta {z}" for z in zd], data))
    M = arm.mass_matrix(P["cut"])
    Md = np.diag(M)
    row = []
    for j in range(7):
        K = K_OTHER.copy()
        K[j] = k_max[j]
        D = 2 * np.full(7, ZETA_OTHER) * np.sqrt(K * Md)
        n = 0
        while n < 40 and rho_7dof(M, K, D, n + 1) < 1.0:
            n += 1
        row.append(str(n))
    print("\nPer joint (that joint at k_max, the others at k_min, zeta 0.7, cut pose): "
          + ", ".join(f"{s_} {r_}" for s_, r_ in zip(SHORT, row)) + ".")
    chk = []
    for name in P:
        Md_ = np.diag(arm.mass_matrix(P[name]))
        D = 2 * 0.7 * np.sqrt(k_max * Md_)
        n = n_ok[name, 0.7]
        a_ = run(P[name], 0, 0.0, 0.7, n, 1e-6, K_all=k_max, D_all=D)
        b_ = run(P[name], 0, 0.0, 0.7, n + 1, 1e-6, K_all=k_max, D_all=D)
        chk.append(f"{name}: n={n} {'stable' if a_['stable'] else 'UNSTABLE'} (ratio {a_['ratio']:.2g}), "
                   f"n={n + 1} {'stable' if b_['stable'] else 'unstable'} ({b_['reason'] or b_['ratio']})")
    print("\nSimulator (zeta 0.7, all joints offset 1e-6 rad): " + "; ".join(chk) + ".")

    # ---- endpoint stiffness at the cut pose
    print("\n## Endpoint translational stiffness at the cut pose\n")
    k_min = K_OTHER
    qc = P["cut"]
    for label, kj in (("k_min", k_min), ("k_max", k_max)):
        C = arm.endpoint_compliance(qc, kj)[:3, :3]
        Kt = np.linalg.inv(C)
        Kt = 0.5 * (Kt + Kt.T)
        w, V = np.linalg.eigh(Kt)
        print(f"**{label}** = ({', '.join(fmt(v) for v in kj)}) N m/rad:\n")
        print("| eigenvalue [N/m] | axis (base x, y, z) |\n|---|---|")
        for i in range(3):
            v = V[:, i] * np.sign(V[np.argmax(np.abs(V[:, i])), i])
            print(f"| {w[i]:.1f} | ({v[0]:+.3f}, {v[1]:+.3f}, {v[2]:+.3f}) |")
        print(f"\nz stiffness free (1/C_zz): {1 / C[2, 2]:.1f} N/m; x,y held ((C_t^-1)_zz): {Kt[2, 2]:.1f} N/m\n")
    print(f"total wall time {time.perf_counter() - t_start:.1f} s; "
          f"sim bisections {sum(r['secs'] for r in sims):.1f} CPU-s")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"postures": {k: v.tolist() for k, v in P.items()},
                       "sim": [{k: v for k, v in r.items()} for r in sims],
                       "analytic": afut, "k_max": k_max.tolist()}, fh, indent=1)


if __name__ == "__main__":
    main()
