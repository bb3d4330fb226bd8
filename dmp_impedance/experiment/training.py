r"""From a recorded demonstration bag to a learned :class:`~dmp_impedance.dmp.impedance_dmp.ImpedanceDMP`.

No rclpy import: messages are read with :func:`dmp_impedance.bags.reader.read_messages` and decoded with
the pure-Python ``rosbags`` CDR deserializer.

Steps (all documented thresholds are arguments of :func:`demonstration_from_bag`):

1. Joint positions of the arm's joints (by name) from ``/robot/joint_states``
   (``sensor_msgs/JointState``) and the stiffness stream of ``stiffness_estimator`` (the
   indicator ``/stiffness/indicator`` or per-joint ``/stiffness/joint``, ``JointState`` named
   vectors, values in ``position``), each on its **header stamp** (source time) — unless the
   two sources' clocks disagree by more than 50 ms (the median difference of their
   stamp-to-receive offsets at the same source time, so a simulation clock that runs faster or
   slower than the wall clock is one clock; e.g. a skewed host), then both on the recorder's
   receive time.
2. One time grid at ``rate_hz`` (default: the joint-state rate, at most 100 Hz: the smoothing
   below keeps nothing above 8 Hz, and a 1 kHz stream would only multiply the fit's samples) over the overlap of both
   streams; joints are interpolated linearly, stiffness linearly (stamps pair exactly when the
   streams share a clock).
3. Zero-phase low-pass (Butterworth, ``filtfilt``; offline, so no lag) before differentiation:
   joints at ``smooth_hz`` (8 Hz), stiffness at ``stiffness_smooth_hz`` (1 Hz: the sEMG
   envelope's residual fluctuation, ~5 % at 2 Hz envelope bandwidth, is not part of the skill).
4. Idle start and end trimmed by motion detection: the joint speed ``|qd|_2`` must exceed
   ``speed_threshold`` (default 0.02 rad/s); ``margin_s`` (default 0.3 s) of rest is kept on
   both sides so that the demonstration starts and ends at rest, as a DMP expects.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from dmp_impedance import topics
from dmp_impedance.bags.errors import BagError
from dmp_impedance.bags.reader import read_messages
from dmp_impedance.dmp.impedance_dmp import ImpedanceDMP

SPEED_THRESHOLD = 0.02   # rad/s, motion detection on |qd|_2
MARGIN_S = 0.3           # s of rest kept before and after the motion
SMOOTH_HZ = 8.0          # Hz, zero-phase low-pass of the joints before fitting
CLOCK_SKEW_LIMIT_S = 0.05  # s, larger stamp-clock disagreement -> align on receive times
MAX_RATE_HZ = 100.0        # Hz, default grid rate at most (step 2)
STIFFNESS_SMOOTH_HZ = 1.0  # Hz, zero-phase low-pass of the stiffness (sEMG envelope fluctuations)


@dataclass
class Demonstration:
    """A time-aligned demonstration: ``t`` (N,) s from 0, ``q`` (N, n_joints) rad,
    ``k`` (N, n_stiffness) stiffness, and where it came from."""

    t: np.ndarray
    q: np.ndarray
    k: np.ndarray
    joint_names: list[str]
    stiffness_names: list[str]
    source: str = ""
    trimmed: tuple[float, float] = (0.0, 0.0)   # [s] start/end of the kept window in bag time


def _typestore():
    from dmp_impedance.wire.msgdefs import jazzy_typestore  # noqa: PLC0415

    return jazzy_typestore()   # built once per process


def _named_series(path: str | Path, topic: str, names: Sequence[str] | None, indicator_only: bool = False
                  ) -> tuple[np.ndarray, np.ndarray, list[str], np.ndarray]:
    """Stamps (M,) [s], values (M, len(names)), names and receive times (M,) [s] (the bag's
    log_time) of a JointState named-vector topic."""
    ts = _typestore()
    stamps, rows, logs = [], [], []
    order: list[int] | None = None
    chosen: list[str] = list(names) if names else []
    for _, type_name, log_ns, data in read_messages(path, [topic]):
        if type_name != "sensor_msgs/msg/JointState":
            raise BagError(f"{path}: topic {topic} has type {type_name}, expected sensor_msgs/msg/JointState")
        msg = ts.deserialize_cdr(data, type_name)
        msg_names = list(msg.name)
        if not chosen:
            # the estimator's indicator message is [p, per-pair indices...]: keep p only
            chosen = (["p"] if "p" in msg_names else msg_names[:1]) if indicator_only else msg_names
        try:
            order = [msg_names.index(n) for n in chosen]
        except ValueError:
            continue  # a message without our joints (e.g. another limb's state): skip
        pos = np.asarray(msg.position, dtype=float)
        if len(pos) != len(msg_names):
            continue
        values = pos[order]
        if not np.all(np.isfinite(values)):
            continue
        stamps.append(msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
        rows.append(values)
        logs.append(log_ns * 1e-9)
    if not rows:
        raise ValueError(f"{path}: no usable {topic} messages with {chosen or 'any'} names")
    t = np.asarray(stamps)
    v = np.asarray(rows)
    lt = np.asarray(logs)
    order_idx = np.argsort(t, kind="stable")
    t, v, lt = t[order_idx], v[order_idx], lt[order_idx]
    keep = np.concatenate([[True], np.diff(t) > 0])   # drop duplicate stamps
    return t[keep], v[keep], chosen, lt[keep]


def _monotonic(t: np.ndarray) -> np.ndarray:
    """Receive times made strictly increasing (equal receive times are spread by 1 ns)."""
    return np.maximum.accumulate(t) + np.arange(len(t)) * 1e-9


def lowpass(t: np.ndarray, x: np.ndarray, cutoff_hz: float) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass along axis 0 (uniform grid ``t``)."""
    fs = 1.0 / float(np.median(np.diff(t)))
    if cutoff_hz <= 0 or cutoff_hz >= 0.5 * fs or len(t) < 16:
        return x
    import scipy.signal  # noqa: PLC0415 - ~1 s to import; the goal checks import this module without it

    sos = scipy.signal.butter(2, cutoff_hz, fs=fs, output="sos")
    return scipy.signal.sosfiltfilt(sos, x, axis=0)


def motion_window(t: np.ndarray, q: np.ndarray, speed_threshold: float = SPEED_THRESHOLD,
                  margin_s: float = MARGIN_S) -> slice:
    """Indices of the motion (``|qd|_2 > speed_threshold``) plus ``margin_s`` on both sides."""
    speed = np.linalg.norm(np.gradient(q, t, axis=0), axis=1)
    moving = np.flatnonzero(speed > speed_threshold)
    if moving.size == 0:
        raise ValueError(f"no motion above {speed_threshold} rad/s in the demonstration")
    t0 = t[moving[0]] - margin_s
    t1 = t[moving[-1]] + margin_s
    i0 = int(np.searchsorted(t, t0, side="left"))
    i1 = int(np.searchsorted(t, t1, side="right"))
    return slice(max(i0, 0), min(i1, len(t)))


def demonstration_from_bag(
    path: str | Path,
    *,
    joint_names: Sequence[str] = topics.LEFT_JOINT_NAMES,
    joint_topic: str = topics.JOINT_STATES,
    stiffness_topic: str = topics.STIFFNESS_INDICATOR,
    rate_hz: float | None = None,
    speed_threshold: float = SPEED_THRESHOLD,
    margin_s: float = MARGIN_S,
    smooth_hz: float = SMOOTH_HZ,
    stiffness_smooth_hz: float = STIFFNESS_SMOOTH_HZ,
) -> Demonstration:
    """Read, align, smooth and trim a demonstration bag (see the module docstring)."""
    tq, q, names, lq = _named_series(path, joint_topic, list(joint_names))
    # the estimator's indicator message is [p, per-pair indices...]: the skill learns p only
    tk, k, knames, lk = _named_series(path, stiffness_topic, None,
                                      indicator_only=stiffness_topic == topics.STIFFNESS_INDICATOR)
    # One time base. Header stamps pair exactly when both sources share a clock; a simulator
    # that fell behind the wall clock (sim time) or a skewed host does not: then both streams
    # are put on the recorder's receive clock instead (off by the transport latency, ~ms).
    skew = float(np.median((lk - tk) - np.interp(tk, tq, lq - tq)))
    if abs(skew) > CLOCK_SKEW_LIMIT_S:
        tq, tk = _monotonic(lq), _monotonic(lk)
    start, end = max(tq[0], tk[0]), min(tq[-1], tk[-1])
    if end - start <= 0:
        raise ValueError(f"{path}: {joint_topic} and {stiffness_topic} do not overlap in time")
    if rate_hz is None:
        rate_hz = min(MAX_RATE_HZ, 1.0 / float(np.median(np.diff(tq))))
    n = int(np.floor((end - start) * rate_hz)) + 1
    t = start + np.arange(n) / rate_hz
    qg = np.column_stack([np.interp(t, tq, q[:, j]) for j in range(q.shape[1])])
    kg = np.column_stack([np.interp(t, tk, k[:, j]) for j in range(k.shape[1])])
    qg = lowpass(t, qg, smooth_hz)
    kg = lowpass(t, kg, stiffness_smooth_hz)
    win = motion_window(t, qg, speed_threshold, margin_s)
    tt = t[win]
    return Demonstration(tt - tt[0], qg[win], kg[win], names, knames, str(path),
                         (float(tt[0]), float(tt[-1])))


def untrained_skill(joint_names: Sequence[str], stiffness_names: Sequence[str], *, n_basis: int = 50,
                    k_min: float | Sequence[float] | None = None, k_max: float | Sequence[float] | None = None,
                    **options: Any) -> ImpedanceDMP:
    """The :class:`ImpedanceDMP` that :func:`train` fits for a demonstration with these joints and
    stiffness dimensions (an indicator skill is bounded to [1e-3, 1]). Before fitting it already
    knows what a goal must look like (counts, bounds, units), so goals can be checked up front."""
    n_k = len(stiffness_names)
    if k_min is None and n_k == 1:
        k_min = 1e-3
    if k_max is None and n_k == 1:
        k_max = 1.0
    return ImpedanceDMP(len(joint_names), n_k, n_basis, k_min=k_min, k_max=k_max,
                        joint_names=list(joint_names), stiffness_names=list(stiffness_names), **options)


def train(demo: Demonstration, *, n_basis: int = 50, k_min: float | Sequence[float] | None = None,
          k_max: float | Sequence[float] | None = None, **options) -> ImpedanceDMP:
    """Fit an :class:`ImpedanceDMP` (joints + stiffness on one phase) to ``demo``."""
    skill = untrained_skill(demo.joint_names, demo.stiffness_names, n_basis=n_basis, k_min=k_min,
                            k_max=k_max, **options)
    k = np.clip(demo.k, skill.k_min, skill.k_max)
    return skill.fit(demo.t, demo.q, k)


def check_compatible(demos: Sequence[Demonstration]) -> None:
    """ValueError (one line, naming both sources) unless every demonstration has the first
    one's joint names and stiffness dimensions (names, in order): one skill learns them all."""
    if not demos:
        raise ValueError("no demonstration given")
    first = demos[0]
    for d in demos[1:]:
        if d.joint_names != first.joint_names:
            raise ValueError(f"incompatible demonstrations: {d.source} has joints {d.joint_names}, "
                             f"{first.source} has {first.joint_names}")
        if d.stiffness_names != first.stiffness_names:
            raise ValueError(f"incompatible demonstrations: {d.source} has {len(d.stiffness_names)} stiffness "
                             f"dimension(s) {d.stiffness_names}, {first.source} has "
                             f"{len(first.stiffness_names)} {first.stiffness_names}")


def train_several(demos: Sequence[Demonstration], *, n_basis: int = 50,
                  k_min: float | Sequence[float] | None = None, k_max: float | Sequence[float] | None = None,
                  **options) -> ImpedanceDMP:
    """Fit one :class:`ImpedanceDMP` to all ``demos`` (any durations: the DMP stacks them in
    normalised time, each with its own start and goal in its forcing target). The model's
    start, goal and tau are the means over the demonstrations (the stiffness in its encoding:
    log, so the indicator's start and goal are geometric means). One demonstration: the same
    numbers as :func:`train`."""
    check_compatible(demos)
    first = demos[0]
    skill = untrained_skill(first.joint_names, first.stiffness_names, n_basis=n_basis, k_min=k_min,
                            k_max=k_max, **options)
    return skill.fit([(d.t, d.q, np.clip(d.k, skill.k_min, skill.k_max)) for d in demos])
