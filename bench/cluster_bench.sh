#!/usr/bin/env bash
# The cluster figures of issue 21 (docs/PERFORMANCE.md, "Cluster"): one
# stream of durable batches of 256 into the small table, measured by
# ccbeta-bench against
#   - a ccbetad alone,
#   - a cluster of two nodes with --replication=off, async and sync
#     (one etcd member, every process on this machine, unix sockets);
# and failover: a cluster of three (sync, --node_lease=2s) whose table's
# primary is SIGKILLed 1 s or more into a producer's 10 s stream, once its
# replicas are in sync (ccbeta-bench --sections failover): how long the
# producer's durable_seq stood still.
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
cli=$build/client/ccbeta
for b in "$ccbetad" "$bench" "$cli"; do
  [[ -x $b ]] || { echo "cluster_bench.sh: no $b (build first)" >&2; exit 2; }
done
command -v etcd >/dev/null || { echo "cluster_bench.sh: no etcd (deploy/install-deps.sh)" >&2; exit 2; }

dir=$(mktemp -d -t ccbeta-cluster-bench-XXXXXX)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$dir"
}
trap cleanup EXIT

# shellcheck source=deploy/wait_for.sh
source "$(dirname "$0")/../deploy/wait_for.sh"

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

# A fresh etcd member and nodes NODES... in RUN, with the flags after "--".
start_cluster() {
  local run=$1
  shift
  local nodes=()
  while [[ $1 != -- ]]; do nodes+=("$1"); shift; done
  shift
  mkdir -p "$run"
  env -C "$run" etcd --name m --data-dir m.etcd --listen-client-urls unix://c:0 \
    --advertise-client-urls unix://c:0 --listen-peer-urls unix://p:0 \
    --initial-advertise-peer-urls unix://p:0 --initial-cluster m=unix://p:0 \
    > "$run/etcd.log" 2>&1 &
  pids+=($!)
  wait_for "$run/etcd.log" "ready to serve client requests"
  for n in "${nodes[@]}"; do
    "$ccbetad" --db "$run/$n.db" --listen "unix:$run/$n.sock" --etcd "unix:$run/c:0" \
      --node_id "node-$n" --advertise "unix:$run/$n.sock" "$@" > "$run/$n.log" 2>&1 &
    pids+=($!)
    echo "$!" > "$run/$n.pid"
  done
  for n in "${nodes[@]}"; do wait_for "$run/$n.log" "registered in etcd"; done
  sleep 1  # each node's view has them all
}

for mode in off async sync; do
  start_cluster "$dir/$mode" a b -- --replicas 1 --replication "$mode"
  measure "$mode" "unix:$dir/$mode/a.sock"
  stop_all
done

# Failover, $repeats times, each on a fresh cluster.
for r in $(seq "$repeats"); do
  run=$dir/failover$r
  start_cluster "$run" a b c -- --replicas 2 --node_lease 2s
  echo "== failover, run $r"
  "$bench" --target "unix:$run/a.sock" --sections failover --tables small --keys uniform \
    --seeds "unix:$run/a.sock,unix:$run/b.sock,unix:$run/c.sock" --failover_seconds 10 \
    --drain 60 > "$run/bench.out" 2>&1 &
  bench_pid=$!
  pids+=("$bench_pid")
  wait_for "$run/bench.out" "failover: one producer"
  began=$EPOCHREALTIME
  sleep 1
  # The primary is killed once both replicas are in sync: the figure is a
  # failover's. (A table whose in-sync set is empty waits for its primary,
  # by design: no unclean election. A replica that lagged out of the set
  # is waited for here, and said.)
  primary=
  for _ in $(seq 120); do
    primary=$("$cli" --server "unix:$run/b.sock" cluster status -o json | python3 -c '
import json, sys
t = [t for t in json.load(sys.stdin)["tables"] if t["table"] == "bench.small"][0]
print(t["primary"] if sorted(t["in_sync"]) == sorted(t["replicas"]) else "")')
    [[ -n $primary ]] && break
    echo "bench.small: a replica is out of sync; waiting ($(awk -v a="$began" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.1f", b - a }') s into the stream)"
    sleep 0.25
  done
  [[ -n $primary ]] || {
    "$cli" --server "unix:$run/b.sock" cluster status
    echo "cluster_bench.sh: bench.small's replicas not in sync after 30 s" >&2
    exit 1
  }
  kill -9 "$(cat "$run/${primary#node-}.pid")"
  echo "killed the primary, $primary, $(awk -v a="$began" -v b="$EPOCHREALTIME" 'BEGIN { printf "%.1f", b - a }') s into the stream"
  wait "$bench_pid" || {
    cat "$run/bench.out"
    for n in a b c; do [[ $n == "${primary#node-}" ]] || "$cli" --server "unix:$run/$n.sock" cluster status; done
    for n in a b c; do echo "== $n.log"; tail -20 "$run/$n.log"; done
    echo "cluster_bench.sh: the failover run failed" >&2
    exit 1
  }
  cat "$run/bench.out"
  # A run whose producer never reconnected measured no failover (the kill
  # came after its stream).
  if grep -q ' 0 reconnects' "$run/bench.out"; then
    echo "cluster_bench.sh: the producer never lost its primary: the kill came too late" >&2
    exit 1
  fi
  awk '$1 == "longest" { print $5 }' "$run/bench.out" >> "$dir/failover.waits"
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
echo "failover, the primary SIGKILLed mid-stream, --node_lease=2s: the producer's longest wait" \
  "for durability (s), each run: $(sort -n "$dir/failover.waits" | tr '\n' ' ')"
echo "  median $(sort -n "$dir/failover.waits" | awk '{ a[NR] = $1 } END { print a[int((NR + 1) / 2)] }') s" \
  "(target: at most 5 s)"
