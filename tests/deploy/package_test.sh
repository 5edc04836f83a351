#!/usr/bin/env bash
# The Debian packages as cpack builds them (ccbeta, its -dbgsym, ccbeta-dev,
# python3-ccbeta): their contents, lintian with no error or warning, the
# programs stripped with their debug information in the -dbgsym, and then
# their life with dpkg in a throwaway root: installed, the user made there,
# ccbetad started from it and spoken to with its ccbeta and the packaged
# Python client, an edited conffile kept across a reinstall, and purged to
# nothing. Usage: package_test.sh BUILD_DIR MAX_INSTALLED_KIB
set -euo pipefail
build=$1
max_kib=$2
work=$(mktemp -d)
daemon=
cleanup() { [[ -n $daemon ]] && kill "$daemon" 2>/dev/null; rm -rf "$work"; }
trap cleanup EXIT
fail() { echo "package_test: $*" >&2; exit 1; }
(cd "$build" && cpack -G DEB -B "$work" >/dev/null)
version=$(sed -n 's/^CMAKE_PROJECT_VERSION:STATIC=//p' "$build/CMakeCache.txt")
arch=$(dpkg --print-architecture)
deb=$work/ccbeta_${version}_$arch.deb
dev=$work/ccbeta-dev_${version}_$arch.deb
py=$work/python3-ccbeta_${version}_all.deb
dbg=$work/ccbeta-dbgsym_${version}_$arch.ddeb
for f in "$deb" "$dev" "$py" "$dbg"; do [[ -e $f ]] || fail "cpack made no $(basename "$f")"; done

# --- contents ---
for p in "$deb" "$dev" "$py"; do dpkg-deb -x "$p" "$work/root"; done
dpkg-deb -e "$deb" "$work/control"
for f in usr/bin/ccbetad usr/bin/ccbeta usr/bin/ccbeta-bridge usr/bin/ccbeta-fakebot \
         usr/lib/sysusers.d/ccbeta.conf etc/ccbeta/ccbetad.flags etc/ccbeta/bridge.flags \
         usr/share/doc/ccbeta/DEPLOY.md usr/share/man/man1/ccbetad.1.gz \
         usr/share/man/man1/ccbeta.1.gz usr/share/doc/ccbeta/copyright \
         usr/share/doc/ccbeta/changelog.gz usr/share/doc/ccbeta-dev/copyright \
         usr/share/doc/python3-ccbeta/copyright usr/include/ccbeta/client/client.h \
         usr/include/ccbeta/ccbeta/v1/ccbeta.pb.h "usr/lib/$(gcc -print-multiarch)/libccbeta_client.a" \
         "usr/lib/$(gcc -print-multiarch)/cmake/ccbeta/ccbetaConfig.cmake" \
         "usr/lib/$(gcc -print-multiarch)/pkgconfig/ccbeta.pc" \
         usr/lib/python3/dist-packages/ccbeta/client.py \
         usr/lib/python3/dist-packages/ccbeta/v1/ccbeta_pb2_grpc.py; do
  [ -e "$work/root/$f" ] || fail "missing /$f"
done
! find "$work/root" -name __pycache__ | grep -q . || fail "bytecode was packaged"
! dpkg-deb -c "$deb" | grep -q "usr/include\|\.a$\|dist-packages" || fail "ccbeta carries another package's files"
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
[[ $(dpkg-deb -f "$py" Depends) == *python3-grpcio* ]] || fail "python3-ccbeta does not depend on python3-grpcio"
grep -q "systemd-sysusers" "$work/control/postinst" || fail "postinst does not make the user"

# --- stripped, the debug information in the -dbgsym ---
file "$work/root/usr/bin/ccbetad" | grep -q ", stripped" || fail "ccbetad is not stripped"
id=$(readelf -n "$work/root/usr/bin/ccbetad" | sed -n 's/.*Build ID: //p')
dpkg-deb -x "$dbg" "$work/dbg"
debug=$work/dbg/usr/lib/debug/.build-id/${id:0:2}/${id:2}.debug
[[ -e $debug ]] || fail "the -dbgsym has no /usr/lib/debug/.build-id/${id:0:2}/${id:2}.debug"
readelf -S "$debug" 2>/dev/null | grep -q '\.debug_info' || fail "ccbetad's .debug file has no debug information"
installed=$(dpkg-deb -f "$deb" Installed-Size)
(( installed <= max_kib )) || fail "ccbeta installs $installed KiB, more than $max_kib"

# --- lintian: no error, no warning ---
# lintian leaves mldbm-* files in TMPDIR: give it one that cleanup removes.
mkdir "$work/tmp"
TMPDIR=$work/tmp lintian "$deb" "$dev" "$py" >"$work/lintian" 2>&1 ||
  { cat "$work/lintian"; fail "lintian failed"; }
if grep -E '^[EW]: ' "$work/lintian"; then fail "lintian reports the above"; fi

# --- the packages' life in a throwaway root ---
# The root has no Debian of its own: dependencies are this system's (apt
# resolves them below), maintainer scripts run outside it with DPKG_ROOT.
root=$work/sysroot
mkdir -p "$root/var/lib/dpkg/info" "$root/var/lib/dpkg/updates" "$root/etc"
touch "$root/var/lib/dpkg/status" "$root/var/lib/dpkg/available"
dpkg_root() { dpkg --root="$root" --force-depends --force-script-chrootless --log=/dev/null "$@"; }
apt-get install --simulate --no-download "$deb" "$dev" "$py" >"$work/apt" 2>&1 ||
  { cat "$work/apt"; fail "apt cannot satisfy the packages' dependencies on this system"; }
dpkg_root -i "$deb" "$dev" "$py" >"$work/dpkg" 2>&1 || { cat "$work/dpkg"; fail "dpkg -i failed"; }
for p in ccbeta ccbeta-dev python3-ccbeta; do
  [[ $(dpkg-query --root="$root" -W -f='${Status}' "$p") == "install ok installed" ]] ||
    fail "$p is not installed"
done
grep -q '^ccbeta:' "$root/etc/passwd" || fail "postinst made no ccbeta user in the root"
"$root/usr/bin/ccbetad" --listen="unix:$work/sock" --db="$work/ccbeta.db" 2>"$work/ccbetad.log" &
daemon=$!
for _ in $(seq 300); do [[ -S $work/sock ]] && break; sleep 0.1; done
out=$("$root/usr/bin/ccbeta" --server="unix:$work/sock" version) || fail "ccbeta version: $out"
[[ $out == *"ccbetad $version "* ]] || fail "ccbeta version: $out"
PYTHONPATH=$root/usr/lib/python3/dist-packages /usr/bin/python3 - "unix:$work/sock" "$root" <<'PY' ||
import sys
import ccbeta
assert ccbeta.__file__.startswith(sys.argv[2]), ccbeta.__file__
with ccbeta.Client(sys.argv[1]) as client:
    client.create_table("deb", shape=[2], rule=ccbeta.fixed_rule(0.5))
    assert list(client.table("deb", producer_id="deb").apply([1], [4.0]).estimates) == [2.0]
PY
  fail "the packaged Python client failed"
[[ $("$root/usr/bin/ccbeta" --server="unix:$work/sock" get deb 1 -o csv) == *",2,"* ]] ||
  fail "ccbeta get does not see the update"
kill "$daemon"; wait "$daemon" || true; daemon=
# An edited conffile survives reinstalling; purging leaves nothing.
echo "--commit_interval=7ms" >>"$root/etc/ccbeta/ccbetad.flags"
dpkg_root --force-confold -i "$deb" >"$work/dpkg" 2>&1 || { cat "$work/dpkg"; fail "reinstall failed"; }
grep -qx -- "--commit_interval=7ms" "$root/etc/ccbeta/ccbetad.flags" || fail "reinstalling lost the edited flags"
dpkg_root --purge python3-ccbeta ccbeta-dev ccbeta >"$work/dpkg" 2>&1 || { cat "$work/dpkg"; fail "purge failed"; }
left=$(cd "$root" && find usr etc/ccbeta -type f 2>/dev/null || true)
[[ -z $left ]] || fail "purge left: $left"
echo "package_test: $(basename "$deb"), $(basename "$dev"), $(basename "$py") and $(basename "$dbg") are complete, lintian-clean, installed, used and purged"
