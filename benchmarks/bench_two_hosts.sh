#!/usr/bin/env bash
# A cell split over two "hosts" on this machine: two Linux network namespaces joined by a veth pair,
# DDS over UDPv4 only (Fast DDS's shared memory off, so nothing passes between them but the link).
# The simulators and the probe run in one namespace, the controllers and autotunes in the other;
# every cell is autotuned across the link and the loop rate, missed cycles and state-to-drive latency
# are printed (bench_two_hosts.py). Needs root (ip netns, ip link); removes what it created on exit.
#
#   sudo benchmarks/bench_two_hosts.sh [--cells N] [--actuator NAME] [--window S]
set -euo pipefail
if [ "$(id -u)" != 0 ]; then
  echo "bench_two_hosts.sh: needs root (it creates network namespaces and a veth pair): run it with sudo" >&2
  exit 1
fi
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
set +u  # colcon's setup scripts read unset variables
# shellcheck disable=SC1091
. "$ROOT/env.sh"
set -u
SIMS="pos_sims_$$" CONTROL="pos_ctrl_$$" LINK_S="vps$$" LINK_C="vpc$$"
SUBNET=10.214.$(( $$ % 250 ))
cleanup() {
  ip netns del "$SIMS" 2>/dev/null || true   # deleting a namespace deletes its end of the veth pair, and so both
  ip netns del "$CONTROL" 2>/dev/null || true
}
trap cleanup EXIT
ip netns add "$SIMS"
ip netns add "$CONTROL"
ip link add "$LINK_S" type veth peer name "$LINK_C"
ip link set "$LINK_S" netns "$SIMS"
ip link set "$LINK_C" netns "$CONTROL"
for side in "$SIMS:$LINK_S:1" "$CONTROL:$LINK_C:2"; do
  IFS=: read -r ns dev host <<<"$side"
  ip -n "$ns" link set lo up
  ip -n "$ns" addr add "$SUBNET.$host/24" dev "$dev"
  ip -n "$ns" link set "$dev" up multicast on
  ip -n "$ns" route add 224.0.0.0/4 dev "$dev"   # SPDP discovery is multicast
done
export FASTDDS_BUILTIN_TRANSPORTS=UDPv4          # no shared memory between the "hosts"
export ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( 100 + $$ % 100 ))}"
echo "namespaces $SIMS ($SUBNET.1: simulators, probe) and $CONTROL ($SUBNET.2: controllers, autotunes)," \
     "veth $LINK_S-$LINK_C, ROS_DOMAIN_ID $ROS_DOMAIN_ID, UDPv4 only"
ip netns exec "$SIMS" python "$ROOT/benchmarks/bench_two_hosts.py" --control-ns "$CONTROL" "$@"
