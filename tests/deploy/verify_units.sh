#!/usr/bin/env bash
# systemd-analyze verify on the shipped unit files, filled in as installing
# fills them but with ExecStart pointed at this build's binaries (verify
# insists that the program exists).
# Usage: verify_units.sh SOURCE_DIR BUILD_DIR
set -euo pipefail
src=$1
build=$2
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fill() {
  sed -e "s|@CCBETA_BINDIR@/ccbetad|$build/server/ccbetad|" \
      -e "s|@CCBETA_BINDIR@/ccbeta-bridge|$build/robot/bridge/ccbeta-bridge|" \
      -e "s|@CCBETA_CONFDIR@|/etc/ccbeta|g" -e "s|@CCBETA_DOCDIR@|/usr/local/share/doc/ccbeta|g" \
      "$src/deploy/systemd/$1.service.in" >"$work/$1.service"
  if grep -n "@CCBETA_" "$work/$1.service"; then
    echo "verify_units: $1.service has a placeholder left" >&2
    exit 1
  fi
}
fill ccbetad
fill ccbeta-bridge
# A cluster node's: the unit with the cluster drop-in's settings
# (deploy/cluster/ccbetad.service.d/cluster.conf) merged in.
mkdir "$work/cluster"
awk 'FNR == NR { if ($0 ~ /^[A-Za-z]+=/) extra = extra $0 "\n"; next }
     { print } /^\[Unit\]$/ { printf "%s", extra }' \
  "$src/deploy/cluster/ccbetad.service.d/cluster.conf" "$work/ccbetad.service" \
  > "$work/cluster/ccbetad.service"
grep -q "^After=etcd.service" "$work/cluster/ccbetad.service"
systemd-analyze verify "$work/ccbetad.service" "$work/ccbeta-bridge.service" \
  "$work/cluster/ccbetad.service"
echo "verify_units: both unit files pass systemd-analyze verify (and the cluster node's)"
