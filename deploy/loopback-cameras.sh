#!/usr/bin/env bash
# Loopback addresses for fake GigE Vision cameras, one address per camera:
# 127.0.0.2 .. 127.0.0.(1+N). Aravis finds a camera's interface by its address, so each
# address must be on lo (the kernel's 127/8 route alone is not enough).
#   deploy/loopback-cameras.sh add|remove|status [N]   (N defaults to 8; add/remove need root)
set -euo pipefail
action=${1:-status}
count=${2:-${OMS_FAKE_CAMERAS:-8}}
case "$count" in ''|*[!0-9]*) echo "loopback-cameras: N must be a number, got '$count'" >&2; exit 2;; esac
if [ "$count" -lt 1 ] || [ "$count" -gt 250 ]; then
  echo "loopback-cameras: N must be within 1..250, got $count" >&2; exit 2
fi
for i in $(seq 2 $((count + 1))); do
  address="127.0.0.$i"
  case "$action" in
    add) ip addr replace "$address/8" dev lo ;;
    remove) ip addr del "$address/8" dev lo 2>/dev/null || true ;;
    status)
      if ip -o -4 addr show dev lo | grep -qw "$address"; then echo "$address present"; else echo "$address absent"; fi ;;
    *) echo "loopback-cameras: action must be add, remove or status, got '$action'" >&2; exit 2 ;;
  esac
done
[ "$action" = status ] || echo "loopback-cameras: $action done for 127.0.0.2..127.0.0.$((count + 1))"
