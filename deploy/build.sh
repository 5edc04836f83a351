#!/usr/bin/env bash
# Configures and builds one build tree. Usage: deploy/build.sh [normal|sanitize]
#   normal:   build/       g++, RelWithDebInfo
#   sanitize: build-asan/  clang++ with AddressSanitizer + UndefinedBehaviorSanitizer
#                          and -Wthread-safety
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
  *)
    echo "usage: deploy/build.sh [normal|sanitize]" >&2
    exit 2
    ;;
esac
cmake --build "$dir" -j "$jobs"
