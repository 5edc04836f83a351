#!/usr/bin/env bash
# Starts a ccbetad on a free loopback port with a fresh database, runs
# ccbeta-bench against it (and its built-in bare gRPC echo), and stops it.
# Extra arguments go to ccbeta-bench, e.g. --seconds=3 --keys=skewed.
# Needs a normal build (deploy/build.sh normal), or CCBETA_BUILD_DIR naming
# another build tree.
#   bench/run_bench.sh [--csv=var/bench.csv] [ccbeta-bench flags...]
set -euo pipefail
cd "$(dirname "$0")/.."
build="${CCBETA_BUILD_DIR:-build}"
source bench/ccbetad.bash
ccbetad_start 127.0.0.1:0
"$build/bench/ccbeta-bench" --target="127.0.0.1:$ccbetad_port" "$@"
