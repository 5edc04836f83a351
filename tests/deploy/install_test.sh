#!/usr/bin/env bash
# `cmake --install` into a staging folder, as deploy/install.sh and the
# Debian package do: every file where it belongs, the units naming the
# installed programs, the flag files valid for their programs, and an edited
# flag file kept on reinstalling. Usage: install_test.sh BUILD_DIR
set -euo pipefail
build=$1
stage=$(mktemp -d)
trap 'rm -rf "$stage"' EXIT
fail() { echo "install_test: $*" >&2; exit 1; }

DESTDIR=$stage cmake --install "$build" --prefix /usr/local >/dev/null
for f in bin/ccbetad bin/ccbeta bin/ccbeta-bridge bin/ccbeta-fakebot \
         lib/systemd/system/ccbetad.service lib/systemd/system/ccbeta-bridge.service \
         lib/sysusers.d/ccbeta.conf share/doc/ccbeta/DEPLOY.md \
         share/doc/ccbeta/ROBOT-PROTOCOL.md share/doc/ccbeta/ccbeta.proto \
         share/man/man1/ccbetad.1.gz share/man/man1/ccbeta-fakebot.1.gz; do
  [ -e "$stage/usr/local/$f" ] || fail "missing /usr/local/$f"
done
# The Python client where Debian's python3 looks for local installs.
site=$(/usr/bin/python3 -c "import sys; print('lib/python%d.%d/dist-packages' % sys.version_info[:2])")
[ -e "$stage/usr/local/$site/ccbeta/v1/ccbeta_pb2.py" ] || fail "missing /usr/local/$site/ccbeta"
/usr/bin/python3 -c "import sys; sys.exit('/usr/local/$site' not in sys.path)" ||
  fail "/usr/local/$site is not on Debian's python3 path"
# A manual page says what the program's --help says.
zcat "$stage/usr/local/share/man/man1/ccbeta-fakebot.1.gz" | grep -q 'lockstep' ||
  fail "ccbeta-fakebot.1 does not document --lockstep"
for f in ccbetad.flags bridge.flags; do
  [ -e "$stage/etc/ccbeta/$f" ] || fail "missing /etc/ccbeta/$f"
done
grep -qx "ExecStart=/usr/local/bin/ccbetad --flagfile=/etc/ccbeta/ccbetad.flags" \
  "$stage/usr/local/lib/systemd/system/ccbetad.service" || fail "ccbetad.service: wrong ExecStart"
grep -qx "ExecStart=/usr/local/bin/ccbeta-bridge --flagfile=/etc/ccbeta/bridge.flags" \
  "$stage/usr/local/lib/systemd/system/ccbeta-bridge.service" || fail "bridge unit: wrong ExecStart"
! grep -n "@CCBETA_" "$stage"/usr/local/lib/systemd/system/*.service || fail "a placeholder left"
# Every flag in the shipped flag files is one the program knows.
"$stage/usr/local/bin/ccbetad" --flagfile="$stage/etc/ccbeta/ccbetad.flags" --version >/dev/null ||
  fail "ccbetad.flags does not parse"
"$stage/usr/local/bin/ccbeta-bridge" --flagfile="$stage/etc/ccbeta/bridge.flags" --version \
  >/dev/null || fail "bridge.flags does not parse"
# Reinstalling keeps an edited flag file and puts the new defaults beside it.
echo "--listen=unix:/run/ccbeta/ccbetad.sock" >>"$stage/etc/ccbeta/ccbetad.flags"
DESTDIR=$stage cmake --install "$build" --prefix /usr/local >/dev/null
grep -q "unix:/run/ccbeta/ccbetad.sock" "$stage/etc/ccbeta/ccbetad.flags" ||
  fail "reinstalling overwrote an edited flag file"
[ -e "$stage/etc/ccbeta/ccbetad.flags.dist" ] || fail "no ccbetad.flags.dist beside the kept file"
echo "install_test: installed and reinstalled correctly"
