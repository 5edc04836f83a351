#!/usr/bin/env bash
# Starts two ccbetads on free loopback ports with fresh databases (the
# default synchronous=full, and synchronous=normal for the durable figures)
# and a redis-server (for the Lua baseline), runs ccbeta-bench against them
# and its built-in bare gRPC echo, and stops them.
# Extra arguments go to ccbeta-bench, e.g. --seconds=3 --keys=skewed.
# Needs a normal build (deploy/build.sh normal), or CCBETA_BUILD_DIR naming
# another build tree.
#   bench/run_bench.sh [--csv=var/bench.csv] [ccbeta-bench flags...]
set -euo pipefail
cd "$(dirname "$0")/.."
build="${CCBETA_BUILD_DIR:-build}"
source bench/ccbetad.bash
# The default synchronous=full, and a second with normal for the durable figures.
ccbetad_start 127.0.0.1:0
full_port=$ccbetad_port
ccbetad_start 127.0.0.1:0 --synchronous=normal
normal_port=$ccbetad_port

# Redis for the Lua baseline, on a free loopback port, no persistence (the
# in-memory comparison; ccbetad's durability is measured on its own).
redis_port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
redis-server --bind 127.0.0.1 --port "$redis_port" --save "" --appendonly no \
  --daemonize no --dir "$work" >"$work/redis.log" 2>&1 &
bench_started $!
for _ in $(seq 100); do grep -q "Ready to accept connections" "$work/redis.log" && break; sleep 0.1; done
grep -q "Ready to accept connections" "$work/redis.log" ||
  { echo "run_bench: redis-server did not start: $(cat "$work/redis.log")" >&2; exit 1; }

"$build/bench/ccbeta-bench" --target="127.0.0.1:$full_port" \
  --target_normal="127.0.0.1:$normal_port" --redis="127.0.0.1:$redis_port" \
  --redis_script=bench/ccbeta.lua "$@"
