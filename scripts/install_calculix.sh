#!/usr/bin/env bash
# Make the CalculiX solver `ccx` available for the FEA path (flexarm_ros.fea, `flexarm model fea`).
#
# Usage: scripts/install_calculix.sh
#   Does nothing when `ccx` (or $FLEXARM_CCX) is already on PATH. Otherwise, as root, installs the
#   Debian package calculix-ccx (CalculiX 2.20 on Debian 12) with apt-get; as another user it prints
#   what to run and exits with 1. Exit status 0 means `ccx` is on PATH afterwards.
# Environment: FLEXARM_CCX (name or path of the executable to look for, default ccx).
set -euo pipefail

ccx=${FLEXARM_CCX:-ccx}
log() { echo "install_calculix: $*" >&2; }
# `ccx -v` prints the version but exits with a non-zero status.
version() { { "$1" -v 2>/dev/null || true; } | grep -o 'Version [0-9.]*' | head -n 1; }

if command -v "$ccx" >/dev/null 2>&1; then
  log "$(command -v "$ccx") is already installed ($(version "$ccx"))."
  exit 0
fi

if [[ $(id -u) -ne 0 ]]; then
  log "'$ccx' is not on PATH and this is not root; run as root:"
  log "  apt-get update && apt-get install -y calculix-ccx"
  exit 1
fi

if ! command -v apt-get >/dev/null 2>&1; then
  log "'$ccx' is not on PATH and apt-get is missing; install CalculiX 2.20 (ccx) by other means."
  exit 1
fi

log "installing calculix-ccx with apt-get"
export DEBIAN_FRONTEND=noninteractive
apt-get update
apt-get install -y --no-install-recommends calculix-ccx

if ! command -v "$ccx" >/dev/null 2>&1; then
  log "calculix-ccx was installed but '$ccx' is still not on PATH."
  exit 1
fi
log "installed $(command -v "$ccx") ($(version "$ccx"))."
