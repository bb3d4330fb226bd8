"""The command-ownership state machine (dmp_impedance.ownership), without ROS."""
from __future__ import annotations

from dmp_impedance.ownership import FOREIGN, OWNER, UNKNOWN, Ownership, Publisher

T = "/dmp/setpoint"
PLANNER = Publisher("dmp_planner", "/", b"P" * 16)
PLANNER2 = Publisher("dmp_planner", "/", b"Q" * 16)      # the planner restarted: same name, new GID
ROGUE = Publisher("rogue", "/", b"R" * 16)
OTHER = Publisher("teleop", "/", b"T" * 16)


def test_sole_publisher_becomes_owner_and_its_messages_apply() -> None:
    o = Ownership(T)
    assert o.owner is None and not o.held
    assert o.publishers([PLANNER])
    assert o.owner_node == "/dmp_planner" and o.hold_reason == ""
    assert o.message(PLANNER.gid) == OWNER
    assert not o.publishers([PLANNER])      # nothing changed


def test_second_publisher_is_an_intruder_counted_once_and_never_applied() -> None:
    o = Ownership(T)
    o.publishers([PLANNER])
    assert o.publishers([PLANNER, ROGUE])
    assert o.held and o.hold_reason == "intruder /rogue on /dmp/setpoint" and o.intruders == 1
    assert o.message(ROGUE.gid) == FOREIGN and o.dropped == 1
    assert o.message(PLANNER.gid) == OWNER      # the node decides what it does while held
    o.publishers([PLANNER, ROGUE])
    assert o.intruders == 1                      # the same endpoint is not counted again
    assert o.publishers([PLANNER]) and not o.held and o.owner_node == "/dmp_planner"
    o.publishers([PLANNER, ROGUE])               # it comes back: a new episode
    assert o.intruders == 2 and o.held


def test_first_message_decides_between_publishers_seen_together() -> None:
    o = Ownership(T)
    o.publishers([PLANNER, ROGUE])
    assert o.owner is None and not o.held        # nobody has sent yet
    assert o.message(ROGUE.gid) == OWNER
    assert o.owner_node == "/rogue" and o.hold_reason == "intruder /dmp_planner on /dmp/setpoint"
    assert o.message(PLANNER.gid) == FOREIGN


def test_message_before_the_graph_showed_its_publisher() -> None:
    o = Ownership(T)
    assert o.message(PLANNER.gid, matched=1) == OWNER     # alone on the reader: first publisher seen
    assert o.owner_node == "?"
    o.publishers([PLANNER])
    assert o.owner_node == "/dmp_planner"
    assert o.message(ROGUE.gid) == UNKNOWN                # not in the snapshot: refresh and ask again
    o.publishers([PLANNER, ROGUE])
    assert o.message(ROGUE.gid) == FOREIGN and o.held
    o2 = Ownership(T)
    assert o2.message(ROGUE.gid, matched=2) == UNKNOWN    # two on the reader: not without the graph


def test_restarted_owner_is_accepted_while_the_dead_endpoint_lingers() -> None:
    o = Ownership(T)
    o.publishers([PLANNER])
    assert not o.publishers([PLANNER, PLANNER2])          # same node name: the owner, no hold
    assert o.message(PLANNER2.gid) == OWNER and not o.held
    assert not o.publishers([PLANNER2]) and o.message(PLANNER2.gid) == OWNER
    assert o.intruders == 0


def test_owner_lapses_when_its_node_left_the_graph() -> None:
    o = Ownership(T)
    o.publishers([PLANNER])
    o.publishers([])
    assert o.owner is None
    o.publishers([OTHER])
    assert o.owner_node == "/teleop" and not o.held


def test_named_owner_only_and_never_lapses() -> None:
    o = Ownership(T, "dmp_planner")
    o.publishers([ROGUE])
    assert o.owner is None and o.held and o.hold_reason == "intruder /rogue on /dmp/setpoint"
    assert o.message(ROGUE.gid) == FOREIGN
    o.publishers([ROGUE, PLANNER])
    assert o.owner_node == "/dmp_planner" and o.held
    o.publishers([PLANNER])
    assert not o.held
    o.publishers([])
    assert o.owner_node == "/dmp_planner"                # named: kept while it is away
    o.publishers([OTHER])
    assert o.held and o.message(OTHER.gid) == FOREIGN
    assert Ownership(T, "/ns/dmp_planner").message(PLANNER.gid) == UNKNOWN   # not /ns: not in graph
    ns = Ownership(T, "/ns/dmp_planner")
    ns.publishers([PLANNER, Publisher("dmp_planner", "/ns", b"N" * 16)])
    assert ns.owner_node == "/ns/dmp_planner" and ns.hold_reason == "intruder /dmp_planner on /dmp/setpoint"


def test_release_forgets_the_owner_and_the_next_first_publisher_becomes_owner() -> None:
    o = Ownership(T)
    o.publishers([PLANNER])
    o.publishers([PLANNER, ROGUE])
    o.release()
    assert o.owner is None and not o.held and o.releases == 1
    assert o.message(PLANNER.gid) == OWNER
    assert o.owner_node == "/dmp_planner" and o.held and o.intruders == 2   # the rogue, again
    o.publishers([PLANNER])
    assert not o.held
    o.release()                                           # alone: owner again at once
    assert o.owner_node == "/dmp_planner" and not o.held
    named = Ownership(T, "dmp_planner")
    named.publishers([PLANNER, ROGUE])
    named.release()
    assert named.owner_node == "/dmp_planner" and named.held


def test_path_without_gid_applies_only_when_alone_and_not_held() -> None:
    o = Ownership(T)
    assert o.message(None, matched=1) == OWNER
    assert o.message(None, matched=2) == FOREIGN
    o.publishers([PLANNER, ROGUE])
    o.message(PLANNER.gid)
    assert o.message(None, matched=1) == FOREIGN          # held: nothing without an identity


def test_publisher_without_a_node_name_yet_is_pending() -> None:
    o = Ownership(T)
    o.publishers([PLANNER])
    pending = Publisher("", "", b"X" * 16)
    assert not o.publishers([PLANNER, pending]) and not o.held
    assert o.message(pending.gid) == FOREIGN               # never applied
    o.publishers([PLANNER, Publisher("dmp_planner", "/", b"X" * 16)])
    assert not o.held and o.message(b"X" * 16) == OWNER    # the restarted owner, once named
