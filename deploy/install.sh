#!/usr/bin/env bash
# Installs ccbeta on this machine: builds if needed, then `cmake --install`
# puts the programs in PREFIX/bin, the systemd units in
# PREFIX/lib/systemd/system, the services' user in PREFIX/lib/sysusers.d,
# the flag files in /etc/ccbeta (an edited one is kept; the new defaults go
# beside it as NAME.dist) and the docs in PREFIX/share/doc/ccbeta. Then it
# creates the user and tells systemd. It starts nothing: see docs/DEPLOY.md.
#
#   deploy/install.sh                  # PREFIX=/usr/local
#   PREFIX=/opt/ccbeta deploy/install.sh
#   DESTDIR=/tmp/stage deploy/install.sh   # stage only: no user, no systemd
set -euo pipefail
cd "$(dirname "$0")/.."
prefix="${PREFIX:-/usr/local}"

deploy/install-deps.sh
deploy/build.sh normal
cmake --install build --prefix "$prefix"

if [ -n "${DESTDIR:-}" ]; then
  echo "install: staged in $DESTDIR$prefix and $DESTDIR/etc/ccbeta"
  exit 0
fi
if command -v systemd-sysusers >/dev/null; then
  systemd-sysusers "$prefix/lib/sysusers.d/ccbeta.conf"
fi
if [ -d /run/systemd/system ]; then
  systemctl daemon-reload
  echo "install: done. Start the server with: systemctl enable --now ccbetad"
  echo "         and, beside a robot, the bridge: systemctl enable --now ccbeta-bridge"
else
  echo "install: done (systemd is not running here: start $prefix/bin/ccbetad by hand)"
fi
