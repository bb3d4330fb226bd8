"""PeriodicLoop (nodes/periodic.py): absolute deadlines, skipped periods, the lateness record; PeriodWindow."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from dmp_impedance.nodes.periodic import LATENESS_WINDOW, PeriodicLoop, PeriodWindow


def test_lateness_is_recorded_per_wakeup_and_never_negative() -> None:
    loop = PeriodicLoop(0.001)
    assert math.isnan(loop.lateness_percentiles((99.0,))[0])
    loop.anchor()
    for _ in range(50):
        loop.wait()
    assert loop.wakeups == 50
    late = loop.lateness[:50]
    # time.sleep never returns before its deadline, and a skipped period's lateness is measured
    # from the deadline of the period actually run: every value is >= 0
    assert np.all(late >= 0.0)
    assert tuple(loop.lateness_percentiles((0.0, 100.0))) == (late.min(), late.max())


def test_a_stall_skips_the_periods_already_past_and_counts_them() -> None:
    loop = PeriodicLoop(0.001)
    loop.anchor()
    loop.wait()                 # returns at or after the deadline of period 1
    skipped = loop.skipped
    n_before = loop.n
    time.sleep(0.0105)          # the thread is held up: at least 9 more deadlines pass
    loop.wait()
    assert loop.skipped - skipped >= 9
    assert loop.n - n_before == 1 + loop.skipped - skipped    # the periods past are skipped, not run
    assert loop.lateness[1] >= 0.0


def test_the_lateness_window_is_a_ring() -> None:
    loop = PeriodicLoop(1e-6)       # every deadline already past: no sleeping
    loop.anchor()
    for _ in range(LATENESS_WINDOW + 10):
        loop.wait()
    assert loop.wakeups == LATENESS_WINDOW + 10
    assert np.isfinite(loop.lateness_percentiles((50.0,))[0])


def test_the_work_of_each_period_is_recorded_from_its_wake_up_to_the_next_wait() -> None:
    loop = PeriodicLoop(0.005)
    late, work = loop.percentiles((50.0, 99.0))
    assert np.isnan(late).all() and np.isnan(work).all()      # nothing before the first period
    loop.anchor()
    loop.wait()                     # period 1 starts
    late, work = loop.percentiles((50.0,))
    assert np.isfinite(late).all() and np.isnan(work).all()   # its work is known once it ends
    for busy in (0.002, 0.0, 0.002):
        end = time.monotonic() + busy
        while time.monotonic() < end:     # the period's work: busy, not sleeping
            pass
        loop.wait()
    work = loop.work[:3]
    # measured with time.monotonic: at least the busy time (whatever else the machine does),
    # the idle period not negative
    assert work[0] >= 0.002 and work[2] >= 0.002 and work[1] >= 0.0
    _, (w0, w100) = loop.percentiles((0.0, 100.0))
    assert w0 == work.min() and w100 == work.max()


def test_percentiles_equal_numpys_to_the_bit() -> None:
    """The status's percentiles (one partition on the ranks needed) are np.percentile's values
    exactly, for any ring fill and quantiles, and NaN before the first value."""
    rng = np.random.default_rng(18)
    loop = PeriodicLoop(0.001)
    assert np.isnan(loop.lateness_percentiles((50.0, 99.0))).all()
    assert np.isnan(loop.work_percentiles((50.0, 99.0))).all()
    for n in (1, 2, 3, 7, 100, LATENESS_WINDOW - 1, LATENESS_WINDOW):
        loop.wakeups = n
        loop.lateness[:n] = rng.exponential(1e-4, n)
        loop.work[:n] = rng.lognormal(-8.0, 1.0, n)
        for qs in ((50.0, 99.0), (0.0, 100.0), (99.9,), (12.5, 50.0, 99.0), (33.3,)):
            assert np.array_equal(loop.lateness_percentiles(qs), np.percentile(loop.lateness[:n], qs))
            assert np.array_equal(loop.work_percentiles(qs), np.percentile(loop.work[:max(n - 1, 0)], qs)
                                  if n > 1 else np.full(len(qs), np.nan), equal_nan=True)
            late, work = loop.percentiles(qs)
            assert np.array_equal(late, loop.lateness_percentiles(qs))
            assert np.array_equal(work, loop.work_percentiles(qs), equal_nan=True)


@pytest.mark.parametrize("size", [1, 2, 5, 999])
def test_period_window_deviation_percentile_equals_numpys_to_the_bit(size: int) -> None:
    """PeriodWindow's percentile of |period - nominal| (read from the ends of the sorted periods)
    is np.percentile's value exactly over the last ``size`` periods, at every fill, for
    nominals inside, below and above the periods, with repeated periods, and NaN before one."""
    rng = np.random.default_rng(size)
    window = PeriodWindow(size)
    assert math.isnan(window.deviation_percentile(99.0, 0.01))
    times = [100.0]
    window.note(times[0])
    assert len(window) == 0 and math.isnan(window.deviation_percentile(99.0, 0.01))
    steps = np.round(rng.uniform(0.007, 0.014, 3 * size + 20), 4)   # rounded: ties among the periods
    for k, step in enumerate(steps):
        times.append(times[-1] + float(step))
        window.note(times[-1])
        if k % max(1, size // 7) and k != len(steps) - 1:
            continue
        periods = np.diff(np.array(times))[-size:]
        assert len(window) == len(periods) and window.count == len(times)
        for nominal in (0.01, 0.0, 0.02, float(periods[0])):
            for q in (99.0, 50.0, 0.0, 100.0, 99.9, 12.5):
                want = float(np.percentile(np.abs(periods - nominal), q))
                assert window.deviation_percentile(q, nominal) == want, (k, nominal, q)


def test_ranks_cache_keeps_the_steady_count_after_a_window_filled() -> None:
    """A window that fills (one new count per status, more counts than the cache holds) and then
    stays full: the full window's ranks are remembered (they were recomputed at every status
    when the cache kept only its first keys), and the percentiles stay np.percentile's."""
    from dmp_impedance.nodes import periodic

    rng = np.random.default_rng(7)
    values = rng.exponential(1e-4, 500)
    qs = (50.0, 99.0)
    for n in range(1, 2 * periodic._RANKS_MAX + 2):
        assert np.array_equal(periodic.percentiles_of(values[:n], qs), np.percentile(values[:n], qs))
    for _ in range(3):
        assert np.array_equal(periodic.percentiles_of(values, qs), np.percentile(values, qs))
    assert (len(values), qs) in periodic._RANKS
    assert len(periodic._RANKS) <= periodic._RANKS_MAX
