#!/usr/bin/env bash
# The Debian package as cpack builds it: prefix /usr, units naming
# /usr/bin, the flag files as conffiles, the run-time libraries as
# dependencies, the user made on install. Usage: package_test.sh BUILD_DIR
set -euo pipefail
build=$1
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
fail() { echo "package_test: $*" >&2; exit 1; }
(cd "$build" && cpack -G DEB -B "$work" >/dev/null)
deb=$(ls "$work"/ccbeta_*.deb)
dpkg-deb -x "$deb" "$work/root"
dpkg-deb -e "$deb" "$work/control"
for f in usr/bin/ccbetad usr/bin/ccbeta usr/bin/ccbeta-bridge usr/lib/sysusers.d/ccbeta.conf \
         etc/ccbeta/ccbetad.flags etc/ccbeta/bridge.flags usr/share/doc/ccbeta/DEPLOY.md \
         usr/include/ccbeta/client/client.h usr/include/ccbeta/ccbeta/v1/ccbeta.pb.h \
         usr/lib/libccbeta_client.a usr/lib/cmake/ccbeta/ccbetaConfig.cmake \
         usr/lib/pkgconfig/ccbeta.pc; do
  [ -e "$work/root/$f" ] || fail "missing /$f"
done
# Every doc a shipped doc links to is shipped too.
docs=$work/root/usr/share/doc/ccbeta
for linked in $(grep -oh '([A-Za-z./-]*\.md)' "$docs"/*.md | tr -d '()' | xargs -n1 basename | sort -u); do
  [ -e "$docs/$linked" ] || fail "a shipped doc links to $linked, which is not shipped"
done
grep -qx "ExecStart=/usr/bin/ccbetad --flagfile=/etc/ccbeta/ccbetad.flags" \
  "$work/root/usr/lib/systemd/system/ccbetad.service" || fail "ccbetad.service: wrong ExecStart"
grep -qx "/etc/ccbeta/ccbetad.flags" "$work/control/conffiles" || fail "flags are not conffiles"
depends=$(dpkg-deb -f "$deb" Depends)
for lib in libgrpc++1.51 libprotobuf32 libsqlite3-0 libsystemd0 libabsl20220623; do
  [[ "$depends" == *"$lib"* ]] || fail "Depends lacks $lib: $depends"
done
grep -q "systemd-sysusers" "$work/control/postinst" || fail "postinst does not make the user"
echo "package_test: $(basename "$deb") is complete"
