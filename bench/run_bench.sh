#!/usr/bin/env bash
# Starts what ccbeta-bench measures, on free loopback ports with fresh
# databases, runs it, and stops everything:
#  - a ccbetad with the default synchronous=full, the main target;
#  - a ccbetad with --synchronous=normal, for the durable figures;
#  - a ccbetad with --metrics_listen, for what the metrics hooks cost;
#  - a redis-server without persistence, for the Lua baseline.
#  - the bare gRPC echo (ccbeta-bench --serve_echo), a process of its own.
# ccbeta-bench also starts a ccbetad of its own for the memory, database and
# start-up figures.
# Needs a normal build (deploy/build.sh normal), or CCBETA_BUILD_DIR naming
# another build tree. --plot=FILE.png (this script's own flag) also draws
# throughput against batch size and streams with gnuplot; other arguments go
# to ccbeta-bench, e.g. --seconds=3 --tables=small.
#   bench/run_bench.sh [--plot=var/bench.png] [--csv=var/bench.csv] [ccbeta-bench flags...]
set -euo pipefail
cd "$(dirname "$0")/.."
build="${CCBETA_BUILD_DIR:-build}"
plot=
csv=
bench_args=()
for a in "$@"; do
  case "$a" in
    --plot=*) plot=${a#--plot=} ;;
    --csv=*) csv=${a#--csv=}; bench_args+=("$a") ;;
    *) bench_args+=("$a") ;;
  esac
done
source bench/ccbetad.bash
if [[ -n "$plot" && -z "$csv" ]]; then
  csv="$work/bench.csv"
  bench_args+=("--csv=$csv")
fi
ccbetad_start 127.0.0.1:0
full_port=$ccbetad_port
ccbetad_start 127.0.0.1:0 --synchronous=normal
normal_port=$ccbetad_port
ccbetad_start 127.0.0.1:0 --metrics_listen=127.0.0.1:0
metrics_port=$ccbetad_port

# The bare gRPC echo, in a process of its own as ccbetad is.
"$build/bench/ccbeta-bench" --serve_echo=127.0.0.1:0 2>"$work/echo.log" &
bench_started $!
for _ in $(seq 100); do grep -q "echo serving on" "$work/echo.log" && break; sleep 0.1; done
echo_target=$(sed -n 's/.*echo serving on //p' "$work/echo.log")
[[ -n "$echo_target" ]] || { echo "run_bench: the echo did not start: $(cat "$work/echo.log")" >&2; exit 1; }

# Redis for the Lua baseline, on a unix socket of its own, no persistence
# (the in-memory comparison; ccbetad's durability is measured on its own).
# Not a probed free port: another test could take it between the probe and
# Redis's bind (issue 18: the smoke test failed so under parallel ctest).
redis-server --port 0 --unixsocket "$work/redis.sock" --save "" --appendonly no \
  --daemonize no --dir "$work" >"$work/redis.log" 2>&1 &
bench_started $!
for _ in $(seq 100); do grep -qi "ready to accept connections" "$work/redis.log" && break; sleep 0.1; done
grep -qi "ready to accept connections" "$work/redis.log" ||
  { echo "run_bench: redis-server did not start: $(cat "$work/redis.log")" >&2; exit 1; }

"$build/bench/ccbeta-bench" --target="127.0.0.1:$full_port" --echo="$echo_target" \
  --target_normal="127.0.0.1:$normal_port" --target_metrics="127.0.0.1:$metrics_port" \
  --redis="unix:$work/redis.sock" --redis_script=bench/ccbeta.lua \
  --ccbetad="$build/server/ccbetad" "${bench_args[@]}"
if [[ -n "$plot" ]]; then
  gnuplot -e "csv='$csv'; out='$plot'" bench/plot_bench.gp
  echo "plotted $plot"
fi
