# Two "hosts" made of Linux network namespaces joined by one veth pair, for the root-only
# scripts distributed_demo.sh and fault_campaign.sh: source this file, set NS_R NS_L (namespace
# names), VETH_R VETH_L (the veth ends) and IP_R IP_L (their addresses in a /30), then call
# netns_pair_up, and netns_pair_down from the EXIT trap.

# netns_pair_up: the two namespaces; VETH_R (IP_R/30) in NS_R <-> VETH_L (IP_L/30) in NS_L;
# loopback and the veth up with multicast, multicast routed onto the veth (DDS SPDP leaves there).
netns_pair_up() {
  ip netns add "$NS_R"
  ip netns add "$NS_L"
  ip link add "$VETH_R" type veth peer name "$VETH_L"
  ip link set "$VETH_R" netns "$NS_R"
  ip link set "$VETH_L" netns "$NS_L"
  ip -n "$NS_R" addr add "$IP_R/30" dev "$VETH_R"
  ip -n "$NS_L" addr add "$IP_L/30" dev "$VETH_L"
  local pair ns dev
  for pair in "$NS_R:$VETH_R" "$NS_L:$VETH_L"; do
    ns=${pair%%:*}; dev=${pair##*:}
    ip -n "$ns" link set lo up
    ip -n "$ns" link set "$dev" multicast on up
    ip -n "$ns" route add 224.0.0.0/4 dev "$dev"
  done
}

# netns_pair_down: every process in the two namespaces stopped (SIGINT, 2 s, then SIGKILL), the
# namespaces and the veth deleted; whatever of it exists (leftovers of a killed run too). Never fails.
netns_pair_down() {
  local ns pids
  for ns in "$NS_R" "$NS_L"; do
    if ip netns list | grep -qw "$ns"; then
      pids=$(ip netns pids "$ns" 2>/dev/null)
      # shellcheck disable=SC2086  # one pid per word
      { [ -n "$pids" ] && kill -INT $pids 2>/dev/null && sleep 2; } || true
      pids=$(ip netns pids "$ns" 2>/dev/null)
      # shellcheck disable=SC2086
      { [ -n "$pids" ] && kill -KILL $pids 2>/dev/null; } || true
      ip netns del "$ns" || true
    fi
  done
  ip link del "$VETH_R" 2>/dev/null || true
}
