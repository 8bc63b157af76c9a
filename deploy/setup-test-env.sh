#!/usr/bin/env bash
# Set up this machine to run the test suite: Debian packages, the project's virtual
# environment (.venv) with the test extras, and the host settings the real-transport
# tests need (socket buffers from deploy/sysctl, loopback addresses for fake cameras).
# Idempotent; needs root for apt, sysctl and ip (it skips those steps, saying so, without).
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)

mapfile -t apt_packages < <(grep -vE '^\s*(#|$)' deploy/packages/test-apt.txt)
missing=()
for p in "${apt_packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" -eq 0 ]; then
    echo "setup: installing Debian packages: ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
  else
    echo "setup: not root; missing Debian packages (tests needing them will skip): ${missing[*]}" >&2
  fi
fi

python=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$python" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# train: torch (CPU wheel) and onnx for the pose-model training and export tests; lsl: the pose stream's LSL outlet
.venv/bin/python -m pip install -q -e ".[dev,harvesters,aravis,train,lsl]"

# The pose stream's Node.js client (clients/node) and its test: Node.js with npm. Not in
# test-apt.txt: a NodeSource nodejs already bundles npm and conflicts with Debian's npm.
if ! command -v npm >/dev/null 2>&1; then
  if [ "$(id -u)" -eq 0 ]; then
    echo "setup: installing Debian packages: nodejs npm"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs npm >/dev/null
  else
    echo "setup: not root; no npm (the Node.js client test will skip)" >&2
  fi
fi
if command -v npm >/dev/null 2>&1; then
  # zeromq 6 ships its prebuilt addon inside the npm package: no download at install time
  (cd clients/node && npm ci --no-audit --no-fund --loglevel=error)
fi

if [ "$(id -u)" -eq 0 ]; then
  for f in deploy/sysctl/*.conf; do
    [ -e "$f" ] || continue
    sysctl -q -p "$f" || echo "setup: could not apply $f (tests that need it will say so)" >&2
  done
  if [ -x deploy/loopback-cameras.sh ]; then
    deploy/loopback-cameras.sh add
  fi
fi
echo "setup: ready in $repo/.venv"
