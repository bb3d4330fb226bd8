#!/usr/bin/env bash
# Fault campaign across two network namespaces joined by a veth pair (see fault_campaign.py).
#
#   netns dmp_frobot (10.213.8.1/30, veth dmp_fr): fake_baxter, impedance_bridge, emg_publisher
#   netns dmp_flearn (10.213.8.2/30, veth dmp_fl): stiffness_estimator, dmp_planner, bag_recorder,
#                                                  the campaign's monitor
# DDS over UDPv4 only (config/dds/udp_only.xml), discovery range SUBNET, one ROS_DOMAIN_ID.
# Node kills + restarts, loss / outage / congestion on the veth (nftables, tc tbf; tc netem is
# tried and reported), and a full disk (a 1 MiB tmpfs mounted here) while recording.
#
# Usage (root): bash benchmarks/fault_campaign.sh [--out DIR] [--only kills,network,full_disk]
#   DDS_PROFILE=file.xml overrides the Fast DDS profile (default config/dds/udp_only.xml).
# iproute2 and nftables are installed with apt-get when missing. Everything made here (namespaces,
# veth, tmpfs, processes) is removed on exit, also on failure or Ctrl-C.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
py="$root/.venv/bin/python"
out=/tmp/dmp_fault_campaign
extra=()
while [ $# -gt 0 ]; do
  case "$1" in
    --out) out="$2"; shift 2 ;;
    --only) extra+=(--only "$2"); shift 2 ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) echo "unknown option $1" >&2; exit 2 ;;
  esac
done
NS_R=dmp_frobot; NS_L=dmp_flearn; VETH_R=dmp_fr; VETH_L=dmp_fl
IP_R=10.213.8.1; IP_L=10.213.8.2
FULL=/tmp/dmp_fault_tmpfs
# shellcheck source=netns_pair.sh
source "$here/netns_pair.sh"

[ "$(id -u)" = 0 ] || { echo "fault_campaign.sh: needs root (namespaces, tc, nft, mount)" >&2; exit 2; }
[ -x "$py" ] || { echo "no $py: create .venv first (bash tools/run.sh test)" >&2; exit 2; }
need=()
command -v ip >/dev/null 2>&1 || need+=(iproute2)
command -v tc >/dev/null 2>&1 || need+=(iproute2)
command -v nft >/dev/null 2>&1 || need+=(nftables)
if [ ${#need[@]} -gt 0 ]; then
  echo "[faults] installing ${need[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get install -y "${need[@]}" >/dev/null || { apt-get update >/dev/null && apt-get install -y "${need[@]}" >/dev/null; }
fi

cleanup() {
  set +e
  netns_pair_down
  mountpoint -q "$FULL" && umount "$FULL"
  return 0
}
trap cleanup EXIT
trap 'exit 130' INT TERM
cleanup

netns_pair_up
mkdir -p "$FULL"
mount -t tmpfs -o size=1m tmpfs "$FULL"

export ROS_DOMAIN_ID=143 ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET PYTHONUNBUFFERED=1 MPLBACKEND=Agg
export FASTRTPS_DEFAULT_PROFILES_FILE="${DDS_PROFILE:-$root/config/dds/udp_only.xml}"
unset ROS_LOCALHOST_ONLY ROS_STATIC_PEERS
rm -rf "$out"; mkdir -p "$out"
ip netns exec "$NS_L" "$py" "$here/fault_campaign.py" --out "$out" --robot-ns "$NS_R" --learn-ns "$NS_L" \
  --robot-dev "$VETH_R" --learn-dev "$VETH_L" --full-dir "$FULL" "${extra[@]}"
