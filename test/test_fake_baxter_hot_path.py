"""fake_baxter's hot-path bookkeeping without a process: the joint_states jitter p99 from the
ring of periods equals the p99 over the last 1000 publication times it replaced."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from dmp_impedance.nodes.fake_baxter import FakeBaxter
from dmp_impedance.nodes.periodic import PeriodWindow


def _node() -> SimpleNamespace:
    return SimpleNamespace(_js_periods=PeriodWindow(999), _pub_every=10,
                           sim=SimpleNamespace(dt=0.001), params={"real_time_factor": 1.0})


@pytest.mark.parametrize("count", [1, 2, 3, 10, 999, 1000, 1001, 2345])
def test_jitter_p99_equals_the_p99_over_the_last_1000_publication_times(count: int) -> None:
    rng = np.random.default_rng(count)
    times = 100.0 + np.cumsum(rng.uniform(0.008, 0.013, count))
    node = _node()
    for t in times:
        FakeBaxter._note_js_wall(node, float(t))  # type: ignore[arg-type]  # the bookkeeping alone
    got = FakeBaxter.joint_states_jitter_p99(node)  # type: ignore[arg-type]
    if count < 3:
        assert math.isnan(got)
        return
    last = times[-1000:]                         # the former computation: the last <= 1000 times
    assert got == float(np.percentile(np.abs(np.diff(last) - 0.01), 99))
