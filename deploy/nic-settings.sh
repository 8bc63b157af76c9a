#!/usr/bin/env bash
# Camera-facing NIC settings for a local server (real hosts; not run in CI):
# jumbo frames (MTU 9000, so the cameras can send 8-9 kB stream packets: 6x fewer
# packets and interrupts than 1500), the largest RX/TX ring the driver allows (bursts of
# 10-11 cameras exposing on the same pulse arrive at once), interrupt coalescing for
# throughput, and pause frames off (a paused port delays every camera behind it).
#   deploy/nic-settings.sh apply IFACE [IFACE...]   (root; idempotent)
#   deploy/nic-settings.sh show IFACE [IFACE...]
# Socket buffers are in deploy/sysctl/60-oms-camera-network.conf; set the cameras'
# GevSCPSPacketSize to 8192-9000 in the rig file once the MTU is 9000 end to end
# (NIC, switch ports, cameras).
set -euo pipefail
MTU=${OMS_CAMERA_MTU:-9000}
usage() { echo "usage: $0 apply|show IFACE [IFACE...]" >&2; exit 2; }
[ $# -ge 2 ] || usage
action=$1; shift
command -v ethtool >/dev/null || { echo "nic-settings: ethtool is not installed (apt-get install ethtool)" >&2; exit 1; }

max_ring() {  # the driver's maximum for RX or TX ("RX:" under "Pre-set maximums")
  ethtool -g "$1" 2>/dev/null | awk -v key="$2:" '/^Pre-set maximums/{m=1} /^Current hardware/{m=0} m && $1==key {print $2; exit}'
}

for iface in "$@"; do
  [ -e "/sys/class/net/$iface" ] || { echo "nic-settings: no network interface '$iface'" >&2; exit 1; }
  case "$action" in
    show)
      echo "== $iface: mtu $(cat "/sys/class/net/$iface/mtu")"
      ethtool -g "$iface" || true
      ethtool -c "$iface" 2>/dev/null | grep -E '^(rx-usecs|adaptive-rx):' || true
      ethtool -a "$iface" 2>/dev/null || true
      ;;
    apply)
      [ "$(id -u)" -eq 0 ] || { echo "nic-settings: apply needs root" >&2; exit 1; }
      ip link set dev "$iface" mtu "$MTU"
      rx=$(max_ring "$iface" RX); tx=$(max_ring "$iface" TX)
      if [ -n "$rx" ] && [ -n "$tx" ]; then
        ethtool -G "$iface" rx "$rx" tx "$tx" || echo "nic-settings: $iface: ring sizes not changed" >&2
      else
        echo "nic-settings: $iface: the driver reports no ring sizes; left as they are" >&2
      fi
      # coalescing and pause frames are optional per driver: report, do not fail
      ethtool -C "$iface" adaptive-rx off rx-usecs 50 2>/dev/null || echo "nic-settings: $iface: coalescing not supported; left as is" >&2
      ethtool -A "$iface" rx off tx off 2>/dev/null || echo "nic-settings: $iface: pause frames not configurable; left as is" >&2
      echo "nic-settings: $iface: mtu $MTU, rings rx ${rx:-?} tx ${tx:-?}"
      ;;
    *) usage ;;
  esac
done
