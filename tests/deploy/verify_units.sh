#!/usr/bin/env bash
# systemd-analyze verify on the shipped unit files, with ExecStart pointed
# at this build's binaries (verify insists that the program exists).
# Usage: verify_units.sh SOURCE_DIR BUILD_DIR
set -euo pipefail
src=$1
build=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
sed "s|/usr/local/bin/ccbetad|$build/server/ccbetad|" "$src/deploy/systemd/ccbetad.service" \
  >"$work/ccbetad.service"
sed "s|/usr/local/bin/ccbeta-bridge|$build/client/bridge/ccbeta-bridge|" \
  "$src/deploy/systemd/ccbeta-bridge.service" >"$work/ccbeta-bridge.service"
systemd-analyze verify "$work/ccbetad.service" "$work/ccbeta-bridge.service"
echo "verify_units: both unit files pass systemd-analyze verify"
