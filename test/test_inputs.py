"""Input-gap bookkeeping and the bridge's hold state (dmp_impedance.inputs, no ROS)."""
from __future__ import annotations

import math

from dmp_impedance.inputs import HOLDING, NO_STATE, TRACKING, WAITING, InputWatch, bridge_state
from dmp_impedance.qos_check import Endpoint, unmatched_pairs


def test_gap_causes_from_middleware_timestamps() -> None:
    w = InputWatch("/x", 0.05)
    assert w.received(0.00, 0.00, 0.00, 0.001, 0.002) is None
    assert w.received(0.01, 0.01, 0.01, 0.011, 0.012) is None          # 10 ms: no gap
    # the publisher wrote nothing for 0.5 s
    g = w.received(0.51, 0.51, 0.51, 0.511, 0.512)
    assert g is not None and g.cause == "publisher" and math.isclose(g.rx_gap_s, 0.5)
    # written 10 ms later, received by DDS 0.49 s late: transport (e.g. a reliable repair)
    g = w.received(1.01, 0.52, 0.52, 1.005, 1.006)
    assert g.cause == "transport" and math.isclose(g.stamp_gap_s, 0.01) and math.isclose(g.transit_s, 0.485)
    # received by DDS on time, taken 0.4 s later: the receiving node was starved
    g = w.received(1.45, 0.53, 0.53, 1.031, 1.45)
    assert g.cause == "receiver" and math.isclose(g.wait_s, 0.419)
    assert w.gaps == 3 and w.gaps_by_cause == {"publisher": 1, "transport": 1, "receiver": 1}
    assert w.count == 5 and math.isclose(w.longest_gap_s, 0.5)
    assert "cause receiver" in g.describe() and "stamped 0.530000" in g.describe()


def test_gap_without_message_info_uses_stamps() -> None:
    w = InputWatch("/x", 0.05)
    w.received(0.0, 0.0)
    assert w.received(0.3, 0.01).cause == "late"
    assert w.received(0.6, 0.31).cause == "publisher"


def test_bridge_state() -> None:
    inf = math.inf
    # ages: joint states, setpoint, stiffness [s] (inf = never received); timeouts state, setpoint [s]
    assert bridge_state(0.01, inf, inf, 0.1, 0.1) == (WAITING, "setpoint,stiffness")
    assert bridge_state(inf, 0.01, 0.01, 0.1, 0.1) == (WAITING, "joint_states")   # no NO_STATE before the first
    assert bridge_state(0.01, 0.01, inf, 0.1, 0.1) == (WAITING, "stiffness")      # no hold before the first
    assert bridge_state(0.01, 0.01, 0.01, 0.1, 0.1) == (TRACKING, "")
    assert bridge_state(0.01, 0.2, 0.01, 0.1, 0.1) == (HOLDING, "setpoint")
    assert bridge_state(0.01, 0.2, 0.3, 0.1, 0.1) == (HOLDING, "setpoint,stiffness")
    assert bridge_state(0.2, 0.01, 0.01, 0.1, 0.1) == (NO_STATE, "joint_states")


def test_qos_pairs() -> None:
    rel, be = "reliable", "best_effort"
    pub_rel = Endpoint("/a", rel, "volatile")
    pub_be = Endpoint("/b", be, "volatile")
    # a reliable subscriber gets nothing from a best-effort publisher; best-effort takes both
    assert unmatched_pairs([pub_rel, pub_be], [Endpoint("/r", rel, "volatile")]) == [(pub_be, "/r")]
    assert unmatched_pairs([pub_rel, pub_be], [Endpoint("/s", be, "volatile")]) == []
    # transient-local needs a transient-local publisher, unless the node also subscribes volatile
    latched = Endpoint("/n", rel, "transient_local")
    assert unmatched_pairs([pub_rel], [latched]) == [(pub_rel, "/n")]
    assert unmatched_pairs([pub_rel], [latched, Endpoint("/n", rel, "volatile")]) == []
