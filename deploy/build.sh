#!/usr/bin/env bash
# Configures and builds one build tree. Usage: deploy/build.sh [normal|sanitize|tsan]
#   normal:   build/       g++, RelWithDebInfo
#   sanitize: build-asan/  clang++ with AddressSanitizer + UndefinedBehaviorSanitizer
#                          and -Wthread-safety
#   tsan:     build-tsan/  clang++ with ThreadSanitizer: ccbetad and ccbeta-soak only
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
    # ThreadSanitizer: only the server and the soak that drives it.
    dir=build-tsan
    cmake -S . -B "$dir" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCCBETA_TSAN=ON \
      -DCCBETA_BUILD_BENCHMARKS=OFF -DCMAKE_CXX_COMPILER=clang++ >/dev/null
    cmake --build "$dir" -j "$jobs" --target ccbetad ccbeta-soak
    exit 0
    ;;
  *)
    echo "usage: deploy/build.sh [normal|sanitize|tsan]" >&2
    exit 2
    ;;
esac
cmake --build "$dir" -j "$jobs"
