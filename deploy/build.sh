#!/usr/bin/env bash
# Configures and builds one build tree. Usage: deploy/build.sh [normal|sanitize|tsan]
#   normal:   build/       g++, RelWithDebInfo
#   sanitize: build-asan/  clang++ with AddressSanitizer + UndefinedBehaviorSanitizer
#                          and -Wthread-safety
#   tsan:     build-tsan/  clang++ with ThreadSanitizer: ccbetad and ccbeta-soak only,
#                          against a TSan build of Debian's abseil
set -euo pipefail
cd "$(dirname "$0")/.."
kind="${1:-normal}"
jobs="${CCBETA_JOBS:-2}"
case "$kind" in
  normal)
    dir=build
    cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo >/dev/null
    ;;
  sanitize)
    dir=build-asan
    cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=Debug -DCCBETA_SANITIZE=ON \
      -DCMAKE_CXX_COMPILER=clang++ >/dev/null
    ;;
  tsan)
    # ThreadSanitizer: only the server and the soak that drives it, against
    # Debian's abseil and gRPC rebuilt with TSan (deploy/build-tsan-deps.sh),
    # which the binaries load in place of the system's (an RPATH, not a RUNPATH,
    # so libgrpc's own abseil dependencies resolve there too).
    dir=build-tsan
    prefix="${CCBETA_TSAN_PREFIX:-/opt/ccbeta-tsan}"
    deploy/build-tsan-deps.sh
    cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCCBETA_TSAN=ON \
      -DCCBETA_BUILD_BENCHMARKS=OFF -DCMAKE_CXX_COMPILER=clang++ \
      -DCMAKE_PREFIX_PATH="$prefix" \
      "-DCMAKE_EXE_LINKER_FLAGS=-Wl,-rpath,$prefix/lib -Wl,--disable-new-dtags" >/dev/null
    cmake --build "$dir" -j "$jobs" --target ccbetad ccbeta-soak
    exit 0
    ;;
  *)
    echo "usage: deploy/build.sh [normal|sanitize|tsan]" >&2
    exit 2
    ;;
esac
cmake --build "$dir" -j "$jobs"
