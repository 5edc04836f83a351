#!/usr/bin/env bash
# The Figures 7-8 sweep (2 learners x 2 rules x RUNS runs x 10,000 steps),
# timed in process and through a ccbetad started here, on a unix socket and
# on TCP loopback; best of REPEATS each. Checks that every path wrote the
# same figures, bit for bit. Usage: bench/hexapod_sweep.sh [REPEATS] [RUNS]
# (defaults 3 and 5). Needs a normal build (deploy/build.sh normal).
set -euo pipefail
cd "$(dirname "$0")/.."
repeats="${1:-3}"
runs="${2:-5}"
build="${CCBETA_BUILD_DIR:-build}"
hexapod="$build/sim/ccbeta-hexapod"
source bench/ccbetad.bash

# Seconds of the fastest of $repeats sweeps; the figures land in $work/$1.
best() {
  local name=$1
  shift
  local fastest=
  for _ in $(seq "$repeats"); do
    local t
    t=$("$hexapod" figures --runs "$runs" --out "$work/$name" "$@" |
        sed -n 's/.* learned and plotted in \([0-9.]*\) s/\1/p')
    fastest=$(echo "$t ${fastest:-$t}" | awk '{print ($1 < $2) ? $1 : $2}')
  done
  echo "$fastest"
}

in_process=$(best local)
ccbetad_start "unix:$work/sock"
unix=$(best unix --server="unix:$work/sock")
ccbetad_stop
ccbetad_start 127.0.0.1:0  # a free port, read back from its log
tcp=$(best tcp --server="127.0.0.1:$ccbetad_port")
ccbetad_stop
for path in unix tcp; do
  cmp -s "$work/local/figure7.csv" "$work/$path/figure7.csv" &&
    cmp -s "$work/local/figure8.csv" "$work/$path/figure8.csv" ||
    { echo "hexapod_sweep: the $path sweep learned differently" >&2; exit 1; }
done
awk -v l="$in_process" -v u="$unix" -v t="$tcp" -v r="$runs" -v n="$repeats" 'BEGIN {
  printf "Figures 7-8 sweep, 2 learners x 2 rules x %d runs x 10000 steps, best of %d:\n", r, n
  printf "  in process            %6.2f s\n", l
  printf "  ccbetad, unix socket  %6.2f s  (%.1fx)\n", u, u / l
  printf "  ccbetad, TCP loopback %6.2f s  (%.1fx)\n", t, t / l
  print  "  all three learned bit for bit alike"
}'
