"""Real-time threads: :class:`PeriodicLoop` (absolute deadlines, skipped periods, thread name,
optional SCHED_FIFO) and :func:`name_native_thread`.

Used by the wall-clock loops of the nodes: impedance_bridge's control loop (one period per
wake-up, :meth:`PeriodicLoop.wait`) and fake_baxter's physics pacing (several steps per
wake-up against ``real_time_factor``, :meth:`PeriodicLoop.due` and :meth:`PeriodicLoop.sleep_until`;
its resync and ``max_lag`` skip-ahead re-anchor the loop). The lockstep loops are paced by
messages, not by this clock.
"""
from __future__ import annotations

import contextlib
import math
import os
import threading
import time
from bisect import bisect_left, insort
from collections import deque
from typing import Any

import numpy as np

#: periods whose wake-up lateness :class:`PeriodicLoop` keeps (the newest ones)
LATENESS_WINDOW = 4096


def name_native_thread() -> None:
    """Give the calling OS thread its Python thread name (``top -H``, /proc/<pid>/task/*/comm).

    Python 3.11 does not do this itself (3.14 does); Linux only, at most 15 bytes, a no-op elsewhere.
    """
    try:
        with open(f"/proc/self/task/{threading.get_native_id()}/comm", "w") as f:
            f.write(threading.current_thread().name[:15])
    except OSError:
        pass


def realtime_thread(priority: int, logger: Any = None, what: str = "thread", *,
                    middleware: bool = False) -> bool:
    """With ``priority`` > 0, run the calling thread SCHED_FIFO at that priority; whether it
    does. With ``middleware``, once it does, also this process's middleware receive threads one
    priority lower (:func:`raise_middleware_threads`: the thread's inputs are delivered before
    it needs them). Without the right (CAP_SYS_NICE, rtprio limits) a warning on ``logger`` and
    normal scheduling."""
    if priority <= 0:
        return False
    try:
        os.sched_setscheduler(threading.get_native_id(), os.SCHED_FIFO, os.sched_param(priority))
    except (OSError, AttributeError) as exc:
        if logger is not None:
            logger.warning(f"realtime_priority {priority} not applied ({exc}); normal scheduling")
        return False
    if logger is not None:
        logger.info(f"{what}: SCHED_FIFO priority {priority}")
    if middleware:
        lower = max(1, priority - 1)
        raised = raise_middleware_threads(lower, logger)
        if logger is not None:
            logger.info(f"{raised} Fast DDS threads at SCHED_FIFO priority {lower}")
    return True


def raise_middleware_threads(priority: int, logger: Any = None, prefix: str = "dds.") -> int:
    """Run this process's middleware threads (Fast DDS names them ``dds.shm.<port>``,
    ``dds.udp.<port>``, ``dds.ev.<n>`` ...: the threads that take a sample off shared memory or a
    socket into the reader's history) SCHED_FIFO at ``priority``; returns how many were raised.

    A control thread at FIFO priority runs on time, but its inputs only reach it after a
    receive thread ran; under the normal scheduler that thread waits behind every other runnable
    task for a slice (the tail of the input's delivery). Without the right: a warning on
    ``logger``, nothing changed."""
    raised = 0
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return 0
    for tid in tasks:
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
            if name.startswith(prefix):
                os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(priority))
                raised += 1
        except (OSError, AttributeError, ValueError) as exc:
            if logger is not None:
                logger.warning(f"middleware thread {tid} not raised to SCHED_FIFO {priority} ({exc})")
            return raised
    return raised


class PeriodicLoop:
    """Periods of ``period`` seconds on ``time.monotonic``, at absolute deadlines.

    The deadline of period ``n`` is ``t0 + n * period`` (``t0``: the anchor, see :meth:`anchor`),
    so sleeping never accumulates drift. :attr:`skipped` counts the periods :meth:`wait` skipped
    because they were already past when the loop came round (a burst of periods computed from the
    same state helps nobody).
    """

    def __init__(self, period: float) -> None:
        self.period = float(period)
        #: periods skipped by :meth:`wait` because their deadline had passed
        self.skipped = 0
        self.t0 = time.monotonic()
        self.n = 0
        #: wake-up lateness of the newest periods of :meth:`wait` [s]: time from a period's
        #: deadline to the moment the loop runs it (ring buffer, :data:`LATENESS_WINDOW` long)
        self.lateness = np.zeros(LATENESS_WINDOW)
        #: work time of the same periods [s]: from the wake-up to the next :meth:`wait` (what
        #: the period computed and published; above ``period`` the next one starts late)
        self.work = np.zeros(LATENESS_WINDOW)
        self.wakeups = 0
        self._woke = 0.0

    def enter(self, logger: Any = None, priority: int = 0, what: str = "thread", *,
              middleware: bool = False) -> None:
        """Set up the calling thread (call first thing in the loop's thread): its OS name
        (:func:`name_native_thread`) and, with ``priority`` > 0, SCHED_FIFO at that priority
        (``middleware``: the middleware threads too; see :func:`realtime_thread`)."""
        name_native_thread()
        realtime_thread(priority, logger, what, middleware=middleware)

    def anchor(self, now: float | None = None, period: float | None = None) -> None:
        """Period 0 starts at ``now`` (default: ``time.monotonic()``); optionally a new period."""
        if period is not None:
            self.period = float(period)
        self.t0 = time.monotonic() if now is None else now
        self.n = 0

    def due(self, now: float) -> int:
        """How many whole periods have passed since the anchor at ``now``."""
        return int((now - self.t0) / self.period)

    def sleep_until(self, n: int) -> None:
        """Sleep until the deadline of period ``n`` (no sleep when it has passed)."""
        delay = self.t0 + n * self.period - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def wait(self) -> None:
        """End of one period (one period per wake-up): sleep until the next deadline; when it
        has passed, skip the periods already past (counted in :attr:`skipped`) and only hand
        the GIL to other threads."""
        self.n += 1
        now = time.monotonic()
        if self.wakeups:
            self.work[(self.wakeups - 1) % LATENESS_WINDOW] = now - self._woke
        delay = self.t0 + self.n * self.period - now
        if delay > 0:
            time.sleep(delay)
        else:
            missed = int(-delay / self.period)
            if missed:
                self.skipped += missed
                self.n += missed
            time.sleep(0)
        self._woke = time.monotonic()
        self.lateness[self.wakeups % LATENESS_WINDOW] = self._woke - (self.t0 + self.n * self.period)
        self.wakeups += 1

    def percentiles(self, qs: tuple[float, ...] = (50.0, 99.0)) -> tuple[np.ndarray, np.ndarray]:
        """(wake-up lateness, work time) at the percentiles ``qs`` over the newest periods
        [s], each an array like ``qs`` (NaN before the first period; the work time of a
        period is known once it ended). One sort per ring."""
        return self.lateness_percentiles(qs), self.work_percentiles(qs)

    def lateness_percentiles(self, qs: tuple[float, ...] = (50.0, 99.0)) -> np.ndarray:
        """The wake-up lateness at the percentiles ``qs`` over the newest periods [s] (NaN
        before the first period)."""
        return percentiles_of(self.lateness[:min(self.wakeups, LATENESS_WINDOW)], qs)

    def work_percentiles(self, qs: tuple[float, ...] = (50.0, 99.0)) -> np.ndarray:
        """The work time at the percentiles ``qs`` over the newest ended periods [s] (NaN
        before the first ended)."""
        return percentiles_of(self.work[:min(max(self.wakeups - 1, 0), LATENESS_WINDOW)], qs)


#: percentiles_of's ranks by (count, percentiles): (lo, hi, kth, t, 1 - t, t >= 0.5)
_RANKS: dict[tuple[int, tuple[float, ...]], tuple[np.ndarray, ...]] = {}
#: (count, percentiles) pairs remembered; beyond, the oldest entry makes room. (The counts grow
#: while a window fills, one key per status: a cache that only kept its first 64 keys never held
#: the steady count of the full window, whose ranks were then computed at every status.)
_RANKS_MAX = 64


def _ranks(n: int, qs: tuple[float, ...]) -> tuple[np.ndarray, ...]:
    """The ranks of :func:`percentiles_of` for ``n`` values (computed once per ``(n, qs)`` while
    it stays among the newest :data:`_RANKS_MAX` keys)."""
    key = (n, qs)
    got = _RANKS.get(key)
    if got is None:
        rank = (n - 1) * (np.asarray(qs, dtype=float) / 100.0)   # numpy's order of operations
        lo = np.floor(rank).astype(np.intp)
        hi = np.minimum(lo + 1, n - 1)
        t = rank - lo
        got = (lo, hi, np.union1d(lo, hi), t, 1.0 - t, t >= 0.5)
        if len(_RANKS) >= _RANKS_MAX:
            # the oldest key (dicts keep insertion order); another thread may make room meanwhile
            with contextlib.suppress(KeyError, RuntimeError, StopIteration):
                del _RANKS[next(iter(_RANKS))]
        _RANKS[key] = got
    return got


def _rank(n: int, q: float) -> tuple[int, int, float]:
    """``(lo, hi, t)`` of :func:`_ranks` for one percentile ``q`` of ``n`` values, in Python
    floats: the same IEEE double operations as numpy's (``(n - 1) * (q / 100)``, its floor, the
    fraction), so the same values to the bit, without arrays."""
    rank = (n - 1) * (q / 100.0)
    lo = math.floor(rank)
    return lo, min(lo + 1, n - 1), rank - lo


def percentiles_of(values: np.ndarray, qs: tuple[float, ...]) -> np.ndarray:
    """``np.percentile(values, qs)`` (its default, linear method: the value at rank
    ``(n - 1) q / 100``, interpolated between its two neighbours), NaN for each when empty.

    By one ``np.partition`` on the needed ranks: the same values, in about 60 % of
    ``np.percentile``'s time on 4096 values (measured here: 120 against 196 us), which the
    bridge's control thread spends once per status (fake_baxter's physics thread: the
    joint_states jitter p99 of each /robot/state). The ranks, their neighbours and the
    interpolation weights depend only on ``(len(values), qs)``: they are computed once
    (:func:`_ranks`; ``np.union1d`` alone took most of the time left on 999 values)."""
    n = len(values)
    if not n:
        return np.full(len(qs), np.nan)
    lo, hi, kth, t, one_minus_t, upper = _ranks(n, qs)
    part = np.partition(values, kth)
    a, b = part[lo], part[hi]
    # numpy's own interpolation (from the nearer neighbour), so the values are equal to the bit
    d = b - a
    return np.where(upper, b - d * one_minus_t, a + d * t)


class PeriodWindow:
    """The wall periods between the newest ``size + 1`` events (:meth:`note` with each event's
    time [s]) and a percentile of their deviation from a nominal period, exactly as
    ``np.percentile(np.abs(periods - nominal), q)`` (:meth:`deviation_percentile`).

    fake_baxter's joint_states jitter p99, computed in the physics thread for every /robot/state
    (10 Hz): a partition of 999 values there cost ~270 us (ten times its tight-loop time: numpy's
    selection code is cold at that rate). The periods are kept sorted as well (an insertion and,
    once full, a removal per event: a binary search and a move of at most ``size`` pointers),
    so a high percentile of the deviations is read from the two ends of the sorted periods
    (``|p - nominal|`` falls, then rises, along them): about ``(1 - q/100) * size`` steps."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._ring: deque[float] = deque(maxlen=size)   # in the order of the events
        self._sorted: list[float] = []
        self._last = 0.0
        self.count = 0       #: events noted

    def note(self, now: float) -> None:
        """An event at ``now`` [s]: the period since the previous one enters the window."""
        if self.count:
            period = now - self._last
            ring, ordered = self._ring, self._sorted
            if len(ring) == self.size:
                del ordered[bisect_left(ordered, ring[0])]   # the oldest leaves (the deque drops it)
            ring.append(period)
            insort(ordered, period)
        self._last = now
        self.count += 1

    def __len__(self) -> int:
        return len(self._sorted)

    def deviation_percentile(self, q: float, nominal: float) -> float:
        """``np.percentile(np.abs(periods - nominal), q)`` over the periods in the window (its
        linear method, the same value to the bit); NaN without a period."""
        ordered = self._sorted
        m = len(ordered)
        if not m:
            return math.nan
        lo, hi, t = _rank(m, q)
        # ascending ranks lo <= hi are the (m-1-lo)-th and (m-1-hi)-th largest deviations
        want_b, want_a = m - 1 - hi, m - 1 - lo
        i, j = 0, m - 1
        b = 0.0
        for k in range(want_a + 1):          # the deviations in descending order, from both ends
            left, right = abs(ordered[i] - nominal), abs(ordered[j] - nominal)
            if left >= right:
                dev = left
                i += 1
            else:
                dev = right
                j -= 1
            if k == want_b:
                b = dev
        a = dev
        d = b - a
        # numpy's interpolation (percentiles_of), in float64 as numpy does it
        return b - d * (1.0 - t) if t >= 0.5 else a + d * t
