#!/usr/bin/env bash
# Distributed run of `dmp-impedance demo` across two "hosts" made of Linux network namespaces.
#
#   host "robot"  (netns dmp_robot, 10.213.7.1/30 on veth dmp_r): fake_baxter, impedance_bridge
#   host "learn"  (netns dmp_learn, 10.213.7.2/30 on veth dmp_l): emg_publisher, stiffness_estimator,
#                 dmp_planner, bag_recorder, teleop_demonstrator and the demo orchestrator itself
#
# The two namespaces are joined by one veth pair (a point-to-point /30, private, made here). DDS
# (Fast DDS from the ROS 2 Jazzy wheels) is forced onto UDPv4 by config/dds/udp_only.xml
# (useBuiltinTransports=false: no shared memory, which would bypass the veth), discovery range
# SUBNET (multicast SPDP on the veth), one ROS_DOMAIN_ID. The orchestrator runs in dmp_learn and
# starts the robot-side nodes through `ip netns exec dmp_robot` (DMP_IMPEDANCE_NODE_PREFIX, read by
# dmp_impedance/experiment/config.py). The veth byte counters before/after prove the traffic crossed it.
#
# Usage (root; iproute2 is installed with apt-get when missing):
#   sudo bash benchmarks/distributed_demo.sh [--out DIR] [--domain-id N] [--local] [--results FILE]
#     --out DIR       demo output (default /tmp/dmp_distributed_demo)
#     --domain-id N   ROS_DOMAIN_ID on both hosts (default 142)
#     --local         also run the same demo on one host (no namespaces) for the timing comparison
#     --results FILE  write the Markdown results there (default: print them only)
# The namespaces, the veth and every process started in them are removed on exit, also on
# failure or Ctrl-C.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
py="$root/.venv/bin/python"
bin="$root/.venv/bin"
out=/tmp/dmp_distributed_demo
domain=142
local_run=0
results=""
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --domain-id) domain="$2"; shift 2 ;;
    --local) local_run=1; shift ;;
    --results) results="$2"; shift 2 ;;
    -h|--help) sed -n '2,24p' "$0"; exit 0 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done

NS_R=dmp_robot
NS_L=dmp_learn
VETH_R=dmp_r
VETH_L=dmp_l
IP_R=10.213.7.1
IP_L=10.213.7.2
# shellcheck source=netns_pair.sh
source "$here/netns_pair.sh"

[ "$(id -u)" = 0 ] || { echo "distributed_demo.sh: needs root (network namespaces)" >&2; exit 2; }
[ -x "$py" ] || { echo "no $py: run 'bash tools/run.sh test' (or create .venv) first" >&2; exit 2; }
if ! command -v ip >/dev/null 2>&1; then
  echo "[dist] installing iproute2"
  DEBIAN_FRONTEND=noninteractive apt-get install -y iproute2 >/dev/null || {
    apt-get update >/dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y iproute2 >/dev/null; }
fi

sampler_pid=""
cleanup() {
  set +e
  [ -n "$sampler_pid" ] && kill "$sampler_pid" 2>/dev/null
  netns_pair_down
}
trap cleanup EXIT
trap 'exit 130' INT TERM

cleanup  # leftovers of an earlier, killed run
echo "[dist] namespaces $NS_R ($IP_R) <-veth-> $NS_L ($IP_L)"
netns_pair_up

export ROS_DOMAIN_ID="$domain"
export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
export FASTRTPS_DEFAULT_PROFILES_FILE="$root/config/dds/udp_only.xml"
export DMP_IMPEDANCE_NODE_PREFIX="fake_baxter,impedance_bridge=ip netns exec $NS_R"
unset ROS_LOCALHOST_ONLY ROS_STATIC_PEERS
export PYTHONUNBUFFERED=1 MPLBACKEND=Agg

counters() {  # rx_bytes tx_bytes rx_packets tx_packets of the learning side's veth
  ip netns exec "$NS_L" cat /sys/class/net/$VETH_L/statistics/{rx_bytes,tx_bytes,rx_packets,tx_packets} | tr '\n' ' '
}
read -r rx0 tx0 rxp0 txp0 <<<"$(counters)"
rm -rf "$out"
mkdir -p "$out"
# which executables live in which namespace, sampled during the run
(
  while true; do
    for ns in "$NS_R" "$NS_L"; do
      for p in $(ip netns pids "$ns" 2>/dev/null); do
        c=$(tr '\0' ' ' <"/proc/$p/cmdline" 2>/dev/null | awk '{for(i=1;i<=NF;i++) if ($i ~ /\/\.venv\/bin\// && $i !~ /python[0-9.]*$/) {n=split($i,a,"/"); print a[n]; break}}')
        [ -n "$c" ] && echo "$ns $c"
      done
    done
    sleep 1
  done
) >"$out/.placement" 2>/dev/null &
sampler_pid=$!

echo "[dist] demo on domain $domain, robot side in $NS_R, learning side in $NS_L"
t0=$(date +%s.%N)
set +e
ip netns exec "$NS_L" "$bin/dmp-impedance" demo --out "$out" --domain-id "$domain" 2>&1 | tee "$out/demo_stdout.txt"
rc=${PIPESTATUS[0]}
set -e
t1=$(date +%s.%N)
kill "$sampler_pid" 2>/dev/null || true
wait "$sampler_pid" 2>/dev/null || true
sampler_pid=""
read -r rx1 tx1 rxp1 txp1 <<<"$(counters)"
sort -u "$out/.placement" >"$out/placement.txt"; rm -f "$out/.placement"
dist_wall=$(awk -v a="$t0" -v b="$t1" 'BEGIN{printf "%.1f", b - a}')
echo "[dist] exit code $rc, ${dist_wall%.*} s; veth $VETH_L rx $((rx1 - rx0)) B / tx $((tx1 - tx0)) B"

local_wall=""
local_out="${out}_local"
if [ "$local_run" = 1 ]; then
  echo "[dist] reference: the same demo on one host (default transports, LOCALHOST discovery)"
  rm -rf "$local_out"
  t2=$(date +%s.%N)
  set +e
  env -u FASTRTPS_DEFAULT_PROFILES_FILE -u DMP_IMPEDANCE_NODE_PREFIX ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
    "$bin/dmp-impedance" demo --out "$local_out" --domain-id "$((domain + 1))" >"$out/local_stdout.txt" 2>&1
  lrc=$?
  set -e
  t3=$(date +%s.%N)
  local_wall=$(awk -v a="$t2" -v b="$t3" 'BEGIN{printf "%.1f", b - a}')
  echo "[dist] local run exit code $lrc, ${local_wall%.*} s"
fi

"$py" - "$out" "$rc" "$dist_wall" "$((rx1 - rx0))" "$((tx1 - tx0))" "$((rxp1 - rxp0))" "$((txp1 - txp0))" \
  "$local_out" "$local_wall" "$results" <<'EOF'
import json, platform, subprocess, sys, time
from pathlib import Path
out, rc, wall, rxb, txb, rxp, txp, local_out, local_wall, results = sys.argv[1:11]
out = Path(out)
lines = []
def table(summary):
    rows = ["| goal file | goal p | outcome | final depth | peak \\|Fz\\| | duration |", "|---|---|---|---|---|---|"]
    for r in summary["trials"]:
        rows.append(f"| {r['goal_file']} | {r['goal_stiffness_indicator']:.2f} | "
                    f"{'cut through' if r['success'] else 'stalled'} | {1e3 * r['final_depth_m']:.1f} / "
                    f"{1e3 * r['thickness_m']:.0f} mm | {r['peak_force_z_n']:.2f} N | {r['duration_s']:.1f} s |")
    return rows
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
lines += [f"- date: {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}",
          f"- machine: {platform.node()}, {cpu}, {subprocess.run(['nproc'], capture_output=True, text=True).stdout.strip()} cores, "
          f"Linux {platform.release()}",
          f"- demo exit code: {rc}; wall time of `dmp-impedance demo` across the veth: {float(wall):.1f} s"]
s = out / "summary.json"
if s.exists():
    summary = json.loads(s.read_text())
    lines += [f"- demo-internal wall time (summary.json): {summary['wall_time_s']} s", ""]
    lines += table(summary)
else:
    lines += ["", "**no summary.json: the distributed demo failed** (see the logs in the output directory)"]
rate = (int(rxb) + int(txb)) / max(float(wall), 1e-9)
lines += ["", f"Traffic on the learning host's veth during the run: received {int(rxb) / 1e6:.2f} MB "
          f"({rxp} packets), sent {int(txb) / 1e6:.2f} MB ({txp} packets); {rate / 1e3:.0f} kB/s on average."]
pl = (out / "placement.txt").read_text().split("\n") if (out / "placement.txt").exists() else []
by_ns = {}
for l in pl:
    if l.strip():
        ns, exe = l.split()
        by_ns.setdefault(ns, set()).add(exe)
lines += ["", "Processes seen in each namespace during the run (sampled every second):", ""]
for ns, exes in sorted(by_ns.items()):
    lines.append(f"- `{ns}`: {', '.join(sorted(exes))}")
if local_wall:
    ls = Path(local_out) / "summary.json"
    lines += ["", f"Reference, same demo on one host (shared memory + loopback, LOCALHOST discovery): "
              f"wall time {float(local_wall):.1f} s" + (f", demo-internal {json.loads(ls.read_text())['wall_time_s']} s" if ls.exists() else " (failed)"), ""]
    if ls.exists():
        lines += table(json.loads(ls.read_text()))
text = "\n".join(lines) + "\n"
print(text)
if results:
    Path(results).write_text(text)
EOF
exit "$rc"
