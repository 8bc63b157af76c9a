#!/usr/bin/env bash
# Set up one OpenMonkeyStudio machine (root; idempotent):
#   deploy/install.sh local HOST --rig RIG.toml --keys DIR [--prefix /opt/oms] [--dry-run]
#   deploy/install.sh global     --rig RIG.toml --keys DIR [--prefix /opt/oms] [--dry-run]
# local: a camera host running `oms local-server --host HOST` (sysctl socket buffers,
#        the recording volume owned by the service user, oms-local-server@HOST enabled);
# global: the GPU machine running the global server (oms-global-server enabled).
# The keys folder comes from `oms keys init DIR`; a local host gets client.key_secret and
# server.key, the global one server.key_secret and allowed_clients/. Camera NICs are set
# separately with deploy/nic-settings.sh apply IFACE (it needs the interface names).
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
repo=$(dirname "$here")
prefix=/opt/oms
rig=""
keys=""
dry_run=0
user=oms

usage() { echo "usage: $0 local HOST|global --rig RIG.toml --keys DIR [--prefix DIR] [--dry-run]" >&2; exit 2; }
die() { echo "install: $*" >&2; exit 2; }
run() {  # every change goes through here, so --dry-run shows exactly what would happen
  if [ "$dry_run" = 1 ]; then printf '+ %s\n' "$*"; else "$@"; fi
}

[ $# -ge 1 ] || usage
role=$1; shift
host=""
case "$role" in
  local) [ $# -ge 1 ] || usage; host=$1; shift ;;
  global) ;;
  *) die "role must be 'local' or 'global', got '$role'" ;;
esac
while [ $# -gt 0 ]; do
  case "$1" in
    --rig) rig=${2:-}; shift 2 ;;
    --keys) keys=${2:-}; shift 2 ;;
    --prefix) prefix=${2:-}; shift 2 ;;
    --dry-run) dry_run=1; shift ;;
    *) die "unknown option '$1'" ;;
  esac
done
[ -f "$rig" ] || die "--rig: no rig file '$rig'"
[ -d "$keys" ] || die "--keys: no key folder '$keys' (make one with 'oms keys init DIR')"
case "$prefix" in /*) ;; *) die "--prefix must be an absolute path, got '$prefix'" ;; esac
if [ "$role" = local ]; then
  grep -Eq "^[[:space:]]*name[[:space:]]*=[[:space:]]*\"$host\"" "$rig" || die "--rig: '$rig' declares no [[host]] named '$host'"
  [ -f "$keys/client.key_secret" ] || die "--keys: '$keys' has no client.key_secret (a local server's key)"
  [ -f "$keys/server.key" ] || die "--keys: '$keys' has no server.key (the global server's public key)"
else
  [ -f "$keys/server.key_secret" ] || die "--keys: '$keys' has no server.key_secret (the global server's key)"
  [ -d "$keys/allowed_clients" ] || die "--keys: '$keys' has no allowed_clients/"
fi
[ "$dry_run" = 1 ] || [ "$(id -u)" = 0 ] || die "run as root (or with --dry-run to see the steps)"

python=${PYTHON:-python3}
extras="harvesters,aravis"
[ "$role" = global ] && extras="harvesters"

# the service user, the software, the configuration
id -u "$user" >/dev/null 2>&1 || run useradd --system --home-dir "$prefix" --shell /usr/sbin/nologin "$user"
run mkdir -p "$prefix" /etc/oms/keys
run "$python" -m venv "$prefix/venv"
run "$prefix/venv/bin/pip" install --upgrade "${repo}[${extras}]"
run install -m 0644 "$rig" /etc/oms/rig.toml
run cp -r "$keys/." /etc/oms/keys/
run chown -R "$user:$user" /etc/oms/keys
run chmod 0700 /etc/oms/keys
run mkdir -p "$prefix/share/docs"
run cp "$repo"/docs/*.md "$prefix/share/docs/"

if [ "$role" = local ]; then
  # socket buffers for the GigE streams; the recording volume (the rig's [storage] volume)
  run install -m 0644 "$here/sysctl/60-oms-camera-network.conf" /etc/sysctl.d/60-oms-camera-network.conf
  run sysctl -p /etc/sysctl.d/60-oms-camera-network.conf
  volume=$(sed -n 's/^[[:space:]]*volume[[:space:]]*=[[:space:]]*"\(.*\)".*/\1/p' "$rig" | head -n 1)
  [ -n "$volume" ] || die "--rig: '$rig' has no [storage] volume"
  run mkdir -p "$volume"
  run chown "$user:$user" "$volume"
  unit=oms-local-server@.service
  instance="oms-local-server@$host.service"
else
  unit=oms-global-server.service
  instance=$unit
fi

# the unit, with the prefix it was installed under
if [ "$dry_run" = 1 ]; then
  printf '+ sed s#/opt/oms#%s#g %s > /etc/systemd/system/%s\n' "$prefix" "$here/systemd/$unit" "$unit"
else
  sed "s#/opt/oms#$prefix#g" "$here/systemd/$unit" > "/etc/systemd/system/$unit"
fi
run systemctl daemon-reload
run systemctl enable --now "$instance"
echo "installed $role${host:+ $host}: $instance under $prefix"
