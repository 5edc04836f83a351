#!/usr/bin/env bash
# The C++ SDK as a user gets it: `cmake --install` into a staging folder,
# then a project outside the tree (tests/deploy/sdk_project) configured
# with find_package(ccbeta CONFIG) and built against it, and the same source
# built with pkg-config; both run against a real ccbetad on a unix socket.
# Usage: sdk_test.sh SOURCE_DIR BUILD_DIR
set -euo pipefail
src=$1
build=$2
work=$(mktemp -d)
daemon=
cleanup() { [[ -n $daemon ]] && kill "$daemon" 2>/dev/null; rm -rf "$work"; }
trap cleanup EXIT
fail() { echo "sdk_test: $*" >&2; exit 1; }

DESTDIR=$work/stage cmake --install "$build" --prefix /usr/local >/dev/null
prefix=$work/stage/usr/local
lib=lib/$(gcc -print-multiarch) # Debian's multiarch folder
for f in include/ccbeta/client/client.h include/ccbeta/client/rules.h \
         include/ccbeta/base/backoff.h include/ccbeta/ccbeta/v1/ccbeta.grpc.pb.h \
         $lib/libccbeta_client.a $lib/libccbeta_proto.a $lib/cmake/ccbeta/ccbetaConfig.cmake \
         $lib/pkgconfig/ccbeta.pc; do
  [[ -e $prefix/$f ]] || fail "missing /usr/local/$f"
done
! grep -rn "$src\|$build" "$prefix/$lib/cmake/ccbeta" || fail "the package names the build tree"
# Shipped without debug information.
! readelf -S "$prefix/$lib/libccbeta_client.a" | grep -q '\.debug_info' || fail "the archives keep debug info"

# CMake: a fresh project that knows only the install prefix.
cmake -S "$src/tests/deploy/sdk_project" -B "$work/user" -G Ninja \
      -DCMAKE_PREFIX_PATH="$prefix" >"$work/configure.log" 2>&1 ||
  { cat "$work/configure.log"; fail "the outside project does not configure"; }
cmake --build "$work/user" >"$work/build.log" 2>&1 ||
  { cat "$work/build.log"; fail "the outside project does not build"; }
# pkg-config: the same source, one compiler line.
PKG_CONFIG_PATH=$prefix/$lib/pkgconfig
export PKG_CONFIG_PATH
# shellcheck disable=SC2046
g++ -std=c++17 -o "$work/q_user_pc" "$src/tests/deploy/sdk_project/main.cc" \
    $(pkg-config --cflags --libs ccbeta) 2>"$work/pc.log" ||
  { cat "$work/pc.log"; fail "pkg-config's flags do not build it"; }

"$build/server/ccbetad" --listen="unix:$work/sock" --db="$work/db" >"$work/ccbetad.log" 2>&1 &
daemon=$!
for _ in $(seq 300); do [[ -S $work/sock ]] && break; sleep 0.1; done
out=$("$work/user/q_user" "unix:$work/sock") || fail "q_user failed: $out"
echo "$out"
[[ $out == "server $("$build/server/ccbetad" --version | cut -d' ' -f2); entry 5: estimate "*" after 3 updates" ]] ||
  fail "unexpected output: $out"
out=$("$work/q_user_pc" "unix:$work/sock") || fail "q_user (pkg-config) failed: $out"
[[ $out == *"after 6 updates" ]] || fail "unexpected output (pkg-config): $out"
echo "sdk_test: built against the installed package (CMake and pkg-config) and ran"
