"""Are two ``dmp-impedance demo`` outputs the same run? (docs/LOCKSTEP.md)

    python benchmarks/lockstep_compare.py OUT_A OUT_B

Compares ``summary.json`` (without ``wall_time_s`` and ``ros_domain_id``, which differ by design)
and, in every bag, the messages of every data topic bit for bit, keyed by header stamp (a bag is
in receive order, which may differ between runs; the content per stamp may not). A trial's
recording stops at a wall-clock moment after its analysis window, so one bag may go on for some
steps after the other's last stamp: that tail is reported, not counted as a difference; a stamp
missing *within* the common span is. Prints one line per bag and topic and exits 0 only when the
summaries are identical, every common stamp has the same bytes, neither bag misses a stamp inside
the common span and no stamp was recorded twice with different content. Status topics (rates,
wall-clock jitter, counters) are not compared.
"""
from __future__ import annotations

import argparse
import json
import struct
import sys
from pathlib import Path

from dmp_impedance.bags.reader import read_messages

TOPICS = ["/robot/joint_states", "/task/state", "/robot/limb/left/joint_command", "/dmp/setpoint",
          "/dmp/stiffness", "/dmp/stiffness_indicator", "/dmp/progress", "/emg/raw", "/emg/envelope",
          "/stiffness/indicator", "/stiffness/joint", "/robot/limb/left/endpoint_state/pose",
          "/robot/limb/left/endpoint_state/wrench"]
_STAMP = struct.Struct("<iI")   # header.stamp right after the 4-byte CDR encapsulation


def summary(out: Path) -> dict:
    s = json.loads((out / "summary.json").read_text())
    for key in ("wall_time_s", "ros_domain_id"):
        s.pop(key, None)
    return s


def by_stamp(bag: Path) -> dict[str, dict[int, set[bytes]]]:
    """topic -> header stamp [ns] -> the distinct payloads recorded with that stamp."""
    out: dict[str, dict[int, set[bytes]]] = {}
    for topic, _, _, data in read_messages(bag, TOPICS):
        sec, nanosec = _STAMP.unpack_from(data, 4)
        out.setdefault(topic, {}).setdefault(sec * 1_000_000_000 + nanosec, set()).add(bytes(data))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    args = ap.parse_args(argv)
    ok = summary(args.a) == summary(args.b)
    print("summary.json: " + ("identical" if ok else f"DIFFERENT\n  {summary(args.a)}\n  {summary(args.b)}"))
    for bag in sorted(p.name for p in (args.a / "bags").iterdir()):
        x_all, y_all = by_stamp(args.a / "bags" / bag), by_stamp(args.b / "bags" / bag)
        for topic in sorted(set(x_all) | set(y_all)):
            x, y = x_all.get(topic, {}), y_all.get(topic, {})
            end = min(max(x, default=0), max(y, default=0))        # the common span ends here
            differ = sorted(s for s in set(x) & set(y) if x[s] != y[s])
            missing = sorted(s for s in set(x) ^ set(y) if s <= end)
            tail = len([s for s in set(x) ^ set(y) if s > end])
            twice = sum(len(v) > 1 for v in (*x.values(), *y.values()))
            ok = ok and not differ and not missing and not twice
            print(f"{bag:16s} {topic:40s} {len(x):6d} / {len(y):6d} stamps, "
                  + (f"{len(differ)} DIFFER (first at {differ[0] * 1e-9:.3f} s)" if differ else "identical")
                  + (f", {len(missing)} MISSING in one (first at {missing[0] * 1e-9:.3f} s)" if missing else "")
                  + (f" (+{tail} after {end * 1e-9:.3f} s in one)" if tail else "")
                  + (f", {twice} stamps with two contents" if twice else ""))
    print("IDENTICAL" if ok else "NOT IDENTICAL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
