"""How long does one lost datagram stall a stream? Reliable vs best-effort, Fast DDS profiles.

Run as root (it creates a network namespace ``dmp_loss`` whose loopback it controls; nothing
outside the namespace is touched):

    .venv/bin/python benchmarks/dds_loss_bench.py [--seconds 20] [--rate 200]

One publisher process (reliable, keep-last 50, volatile: the package's stream QoS) at ``--rate``
Hz and two subscriber processes (reliable keep-last 50; best-effort keep-last 5) talk over UDPv4
on the namespace's loopback (shared memory switched off by the profile, so that a datagram can be
dropped). Once a second every UDP datagram is dropped for a short window (a tc u32 filter
redirects them to a veth that is down: ~10 ms, a few samples). Each subscriber reports the
receive-time gaps; a gap minus the loss window is the stall. Run once per profile:

* ``udp_default_times.xml`` (written to a temp dir): UDPv4 only, Fast DDS's default times
  (heartbeat period 3 s);
* ``config/dds/udp_only.xml``: UDPv4 only with the package's tuned times.

Results go to benchmarks/DDS_LOSS_RESULTS.md (by hand).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NS = "dmp_loss"
WINDOW_S = float(os.environ.get("DMP_LOSS_WINDOW_S", "0.002"))  # extra sleep inside a loss window

DEFAULT_TIMES_UDP = """<?xml version="1.0" encoding="UTF-8" ?>
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors><transport_descriptor><transport_id>udp</transport_id><type>UDPv4</type>
  </transport_descriptor></transport_descriptors>
  <participant profile_name="udp_default_times" is_default_profile="true"><rtps>
    <userTransports><transport_id>udp</transport_id></userTransports>
    <useBuiltinTransports>false</useBuiltinTransports></rtps></participant>
</profiles>
"""


def child_pub(rate: float, seconds: float) -> None:
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Header

    rclpy.init()
    node = rclpy.create_node("loss_pub")
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.VOLATILE)
    pub = node.create_publisher(Header, "/probe", qos)
    end = time.monotonic() + seconds
    period = 1.0 / rate
    nxt = time.monotonic()
    seq = 0
    while time.monotonic() < end:
        msg = Header(frame_id=str(seq))
        msg.stamp.sec, msg.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
        pub.publish(msg)
        seq += 1
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))
    node.destroy_node()
    rclpy.shutdown()


def child_sub(kind: str, seconds: float) -> None:
    import rclpy
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import Header

    rclpy.init()
    node = rclpy.create_node(f"loss_sub_{kind}")
    rel = ReliabilityPolicy.RELIABLE if kind == "reliable" else ReliabilityPolicy.BEST_EFFORT
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50 if kind == "reliable" else 5, reliability=rel,
                     durability=DurabilityPolicy.VOLATILE)
    rx: list[tuple[float, int]] = []
    node.create_subscription(Header, "/probe", lambda m: rx.append((time.monotonic(), int(m.frame_id))), qos)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    node.destroy_node()
    rclpy.shutdown()
    t = [a for a, _ in rx]
    gaps = sorted((b - a for a, b in zip(t, t[1:])), reverse=True)
    seqs = [s for _, s in rx]
    lost = (seqs[-1] - seqs[0] + 1 - len(set(seqs))) if seqs else 0
    print(json.dumps({"kind": kind, "received": len(rx), "lost": lost,
                      "gaps_ms_top": [round(g * 1e3, 1) for g in gaps[:25]]}))


def sh(cmd: str) -> None:
    subprocess.run(cmd, shell=True, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def run_profile(profile: Path, seconds: float, rate: float) -> dict:
    env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile), ROS_DOMAIN_ID="7",
               ROS_AUTOMATIC_DISCOVERY_RANGE="SUBNET", RMW_IMPLEMENTATION="rmw_fastrtps_cpp")
    me = [sys.executable, __file__]
    subs = [subprocess.Popen([*me, "--child", f"sub_{k}", "--seconds", str(seconds + 4)], env=env,
                             stdout=subprocess.PIPE, text=True) for k in ("reliable", "besteffort")]
    time.sleep(1.0)
    pub = subprocess.Popen([*me, "--child", "pub", "--seconds", str(seconds), "--rate", str(rate)], env=env)
    time.sleep(2.0)  # discovery
    windows = []
    t_end = time.monotonic() + seconds - 3.0
    while time.monotonic() < t_end:
        t0 = time.monotonic()
        sh("tc filter add dev lo ingress protocol ip prio 1 u32 match ip protocol 17 0xff "
           "action mirred egress redirect dev dmpdrop")
        time.sleep(WINDOW_S)
        sh("tc filter del dev lo ingress")
        windows.append(time.monotonic() - t0)
        time.sleep(1.0)
    pub.wait()
    out = {"profile": profile.name, "loss_windows": len(windows),
           "loss_window_ms_max": round(1e3 * max(windows), 1)}
    for s in subs:
        r = json.loads(s.communicate()[0].strip().splitlines()[-1])
        out[r["kind"]] = r
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--child", default="")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--profiles", nargs="*", default=[])
    a = ap.parse_args()
    if a.child == "pub":
        return child_pub(a.rate, a.seconds)
    if a.child.startswith("sub_"):
        return child_sub(a.child[4:], a.seconds)
    if os.environ.get("DMP_LOSS_IN_NS") != "1":
        sh(f"ip netns add {NS}")
        sh(f"ip netns exec {NS} ip link set lo up")
        sh(f"ip netns exec {NS} ip link add dmpdrop type veth peer name dmpdrop2")
        sh(f"ip netns exec {NS} tc qdisc add dev lo clsact")
        try:
            r = subprocess.run(["ip", "netns", "exec", NS, sys.executable, __file__, "--seconds", str(a.seconds),
                                "--rate", str(a.rate), "--profiles", *a.profiles],
                               env=dict(os.environ, DMP_LOSS_IN_NS="1"))
        finally:
            sh(f"ip netns del {NS}")
        sys.exit(r.returncode)
    tmp = Path(tempfile.mkdtemp())
    (tmp / "udp_default_times.xml").write_text(DEFAULT_TIMES_UDP)
    profiles = [Path(p) for p in a.profiles] or [tmp / "udp_default_times.xml", ROOT / "config/dds/udp_only.xml"]
    for prof in profiles:
        print(json.dumps(run_profile(prof, a.seconds, a.rate)), flush=True)


if __name__ == "__main__":
    main()
