"""Validation of Baxter's joint commands (``baxter_core_msgs/JointCommand`` semantics carried in a
``sensor_msgs/JointState``: joint names plus exactly one filled array of position [rad], velocity
[rad/s] or effort [N m] values; see docs/FAKE_BAXTER.md).

:class:`JointCommandCheck` turns one command into ``(mode, joint indices, mask, values)`` or a
:class:`Rejection` (a counter key and a one-line reason). It runs at the command rate (up to
1 kHz), so name lists are validated once and remembered (by the tuple of names, and by the CDR
bytes of the name section for commands read from bytes), and the finiteness check is one
``isfinite`` into a kept mask and a bytes comparison.
No rclpy: the node only counts and logs the rejections.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from dmp_impedance.robot.physics import MODE_NAMES, POSITION_MODE, TORQUE_MODE, VELOCITY_MODE



@dataclass(frozen=True)
class Rejection:
    """A refused command: ``key`` counts it, ``reason`` says why in one line."""

    key: str
    reason: str


#: joint indices into the arm's joint order, and the same as a boolean mask over the arm's joints
Resolved = tuple[np.ndarray, np.ndarray]


class JointCommandCheck:
    """Validates joint commands for an arm with the joints ``joint_names`` (in the arm's order).

    ``cache_size`` bounds the name lists remembered (beyond it they are validated every time,
    so a publisher that varies its names cannot grow the memory).
    """

    def __init__(self, joint_names: Sequence[str], cache_size: int = 64) -> None:
        self.joint_names = tuple(joint_names)
        self.cache_size = cache_size
        self._index = {n: i for i, n in enumerate(self.joint_names)}
        self._by_names: dict[tuple[str, ...], Resolved] = {}
        #: validated name lists by the CDR bytes of their name section (filled by :meth:`remember_cdr`)
        self.by_cdr: dict[bytes, Resolved] = {}
        # check_values' scratch mask and the bytes of an all-True one, by command length (at most
        # one per joint count: the values of a command are as many as its distinct joint names)
        self._finite_scratch: dict[int, tuple[np.ndarray, bytes]] = {}

    def resolve(self, names: Sequence[str]) -> Resolved | Rejection:
        """(joint indices, mask) of a command's names, or why they are refused."""
        key = tuple(names)
        cached = self._by_names.get(key)
        if cached is not None:
            return cached
        idx = [self._index.get(n, -1) for n in names]
        if -1 in idx:
            bad = [n for n, i in zip(names, idx) if i < 0]
            return Rejection("unknown_joint", f"unknown joint name(s) {bad}; expected a subset of "
                                              f"{list(self.joint_names)}")
        if len(set(idx)) != len(idx):
            return Rejection("duplicate_joint", "joint command names a joint twice")
        mask = np.zeros(len(self.joint_names), dtype=bool)
        mask[idx] = True
        resolved = (np.array(idx), mask)
        if len(self._by_names) < self.cache_size:
            self._by_names[key] = resolved
        return resolved

    def remember_cdr(self, name_section: bytes, names: Sequence[str]) -> None:
        """Remember the CDR name section of an accepted command whose names were ``names``."""
        cached = self._by_names.get(tuple(names))
        if cached is not None and len(self.by_cdr) < self.cache_size:
            self.by_cdr[name_section] = cached

    def check(self, names: Sequence[str], resolved: Resolved | None, position: Sequence[float],
              velocity: Sequence[float], effort: Sequence[float]
              ) -> tuple[int, Resolved, np.ndarray] | Rejection:
        """``(mode, (indices, mask), values)`` of one command, or why it is refused.

        ``resolved``: the (indices, mask) of names validated before (then ``names`` is not read),
        or ``None`` to resolve ``names``.
        """
        n_names = len(names) if resolved is None else len(resolved[0])
        if n_names == 0:
            return Rejection("no_names", "joint command without joint names")
        n_vel, n_eff = len(velocity), len(effort)
        n_filled = (len(position) > 0) + (n_vel > 0) + (n_eff > 0)
        if n_filled != 1:
            return Rejection("mode", f"joint command must fill exactly one of position/velocity/effort, "
                                     f"got {n_filled}")
        mode, vals = ((TORQUE_MODE, effort) if n_eff else (VELOCITY_MODE, velocity) if n_vel
                      else (POSITION_MODE, position))
        if len(vals) != n_names:
            return Rejection("length", f"{MODE_NAMES[mode]} has {len(vals)} values for {n_names} names")
        if resolved is None:
            got = self.resolve(names)
            if isinstance(got, Rejection):
                return got
            resolved = got
        values = np.asarray(vals, dtype=float)
        bad = self.check_values(mode, values)
        return (mode, resolved, values) if bad is None else bad

    def check_values(self, mode: int, values: np.ndarray) -> Rejection | None:
        """The value check of :meth:`check` alone (float64 ``values``): a Rejection if one is NaN
        or infinite. For a stream whose names, mode and lengths were checked once (the same
        CDR layout, :meth:`dmp_impedance.wire.cdr.JointStateReader.values`)."""
        # np.isfinite into a mask kept per length, compared as bytes with an all-True one: about
        # half the time of a sum reduction on the 1 kHz path (no overflow of large finite
        # values, no floating-point warning for NaN/inf). One thread at a time (the node's
        # physics thread takes every joint command).
        n = len(values)
        scratch = self._finite_scratch.get(n)
        if scratch is None:
            scratch = self._finite_scratch.setdefault(n, (np.zeros(n, dtype=bool), b"\x01" * n))
        np.isfinite(values, scratch[0])
        if scratch[0].tobytes() != scratch[1]:
            return Rejection("non_finite", f"{MODE_NAMES[mode]} command contains NaN/inf")
        return None
