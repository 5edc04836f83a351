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
work=$(mktemp -d)
daemon=
cleanup() {
  [ -n "$daemon" ] && kill -TERM "$daemon" 2>/dev/null && wait "$daemon" 2>/dev/null
  rm -rf "$work"
}
trap cleanup EXIT
"$build/server/ccbetad" --listen=127.0.0.1:0 --db="$work/ccbeta.db" 2>"$work/ccbetad.log" &
daemon=$!
for _ in $(seq 100); do grep -q "serving on" "$work/ccbetad.log" && break; sleep 0.1; done
port=$(sed -n 's/.*(port \([0-9]*\)).*/\1/p' "$work/ccbetad.log")
[ -n "$port" ] || { echo "run_bench: ccbetad did not start: $(cat "$work/ccbetad.log")" >&2; exit 1; }
"$build/bench/ccbeta-bench" --target="127.0.0.1:$port" "$@"
