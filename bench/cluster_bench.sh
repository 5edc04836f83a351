#!/usr/bin/env bash
# The cluster figures of issue 21 (docs/PERFORMANCE.md, "Cluster"): one
# stream of durable batches of 256 into the small table, measured by
# ccbeta-bench against
#   - a ccbetad alone,
#   - a cluster of two nodes with --replication=off, async and sync
#     (one etcd member, every process on this machine, unix sockets).
# Each cluster runs fresh: its own etcd and databases. ccbeta-bench follows
# the table to the node that serves it.
#
#   bench/cluster_bench.sh BUILD_DIR [SECONDS] [REPEATS] [KEYS]
#
# Prints ccbeta-bench's durable lines per configuration, then a summary.
set -euo pipefail

build=${1:?usage: cluster_bench.sh BUILD_DIR [SECONDS] [REPEATS] [KEYS]}
seconds=${2:-3}
repeats=${3:-3}
keys=${4:-uniform}
ccbetad=$build/server/ccbetad
bench=$build/bench/ccbeta-bench
for b in "$ccbetad" "$bench"; do
  [[ -x $b ]] || { echo "cluster_bench.sh: no $b (build first)" >&2; exit 2; }
done
command -v etcd >/dev/null || { echo "cluster_bench.sh: no etcd (deploy/install-deps.sh)" >&2; exit 2; }

dir=$(mktemp -d /tmp/ccbeta-cluster-bench-XXXXXX)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$dir"
}
trap cleanup EXIT

# Waits (at most 30 s) until FILE holds TEXT.
wait_for() {
  for _ in $(seq 300); do
    grep -q "$2" "$1" 2>/dev/null && return 0
    sleep 0.1
  done
  echo "cluster_bench.sh: $1 never said \"$2\":" >&2
  cat "$1" >&2
  exit 1
}

# Runs ccbeta-bench's durable section against TARGET; its lines to stdout
# and the updates/s of its one point into $dir/LABEL.rate.
measure() {
  local label=$1 target=$2
  echo "== $label"
  "$bench" --target "$target" --sections durable --tables small --keys "$keys" --drain 30 \
    --durable_streams 1 --seconds "$seconds" --repeats "$repeats" | tee "$dir/$label.out"
  awk '$1 == "synchronous=full" { print $5 }' "$dir/$label.out" | tail -1 > "$dir/$label.rate"
}

stop_all() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
  pids=()
}

# Alone.
"$ccbetad" --db "$dir/alone.db" --listen "unix:$dir/alone.sock" > "$dir/alone.log" 2>&1 &
pids+=($!)
wait_for "$dir/alone.log" "serving on"
measure alone "unix:$dir/alone.sock"
stop_all

for mode in off async sync; do
  run=$dir/$mode
  mkdir -p "$run"
  env -C "$run" etcd --name m --data-dir m.etcd --listen-client-urls unix://c:0 \
    --advertise-client-urls unix://c:0 --listen-peer-urls unix://p:0 \
    --initial-advertise-peer-urls unix://p:0 --initial-cluster m=unix://p:0 \
    > "$run/etcd.log" 2>&1 &
  pids+=($!)
  wait_for "$run/etcd.log" "ready to serve client requests"
  for n in a b; do
    "$ccbetad" --db "$run/$n.db" --listen "unix:$run/$n.sock" --etcd "unix:$run/c:0" \
      --node_id "node-$n" --advertise "unix:$run/$n.sock" --replicas 1 --replication "$mode" \
      > "$run/$n.log" 2>&1 &
    pids+=($!)
  done
  for n in a b; do wait_for "$run/$n.log" "registered in etcd"; done
  sleep 1  # each node's view has both
  measure "$mode" "unix:$run/a.sock"
  stop_all
done

alone=$(cat "$dir/alone.rate")
echo
echo "one stream, durable batches of 256, small table, $keys keys (updates/s, median of $repeats):"
printf '  %-26s %12s\n' "alone" "$alone"
for mode in off async sync; do
  rate=$(cat "$dir/$mode.rate")
  printf '  %-26s %12s  (%s of alone)\n' "cluster, replication $mode" "$rate" \
    "$(awk -v a="$alone" -v r="$rate" 'BEGIN { printf "%.0f%%", 100 * r / a }')"
done
echo "  (targets: replication off within 10% of alone; sync at least 50% of alone)"
