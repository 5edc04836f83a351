#!/usr/bin/env bash
# A ccbeta cluster on this machine (docs/CLUSTER.md): a 3-member etcd and
# three ccbetad nodes, every one on loopback TCP (127.0.0.1, ports the
# system picks), sync replication with two replicas a table; then several
# simulated hexapods learn to walk against it at once, through node a
# (their tables spread over all three: the client follows them to their
# primaries). Shows `ccbeta cluster status` before and after, kills
# another node mid-way unless --no-kill (SIGKILL: its tables fail over to
# in-sync replicas, and the hexapods' streams, which know the other nodes,
# --seeds, resume there exactly once), and stops everything at the end.
#
#   deploy/cluster-demo.sh [BUILD_DIR] [--steps N] [--no-kill]
#
# Everything lives in a fresh folder under /tmp, removed at the end.
set -euo pipefail
cd "$(dirname "$0")/.."

build=build
steps=20000
kill_one=1
while (($#)); do
  case $1 in
    --steps) steps=$2; shift 2 ;;
    --no-kill) kill_one=0; shift ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) build=$1; shift ;;
  esac
done
for b in server/ccbetad client/ccbeta sim/ccbeta-hexapod; do
  [[ -x $build/$b ]] || { echo "cluster-demo: no $build/$b (deploy/build.sh normal)" >&2; exit 2; }
done
command -v etcd >/dev/null || { echo "cluster-demo: no etcd (deploy/install-deps.sh)" >&2; exit 2; }

dir=$(mktemp -d /tmp/ccbeta-cluster-demo-XXXXXX)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
  rm -rf "$dir"
}
trap cleanup EXIT

# Free loopback ports, as many as asked (the system picks them; a port
# taken in between fails that process's start, which says so).
free_ports() {
  python3 -c 'import socket, sys
s = [socket.socket() for _ in range(int(sys.argv[1]))]
for x in s: x.bind(("127.0.0.1", 0))
print(" ".join(str(x.getsockname()[1]) for x in s))' "$1"
}
read -r -a ports <<< "$(free_ports 9)"

# shellcheck source=deploy/wait_for.sh
source deploy/wait_for.sh

# etcd: three members.
initial=""
for i in 0 1 2; do
  initial+="${initial:+,}m$i=http://127.0.0.1:${ports[$((3 + i))]}"
done
endpoints=""
for i in 0 1 2; do
  etcd --name "m$i" --data-dir "$dir/m$i.etcd" \
    --listen-client-urls "http://127.0.0.1:${ports[$i]}" \
    --advertise-client-urls "http://127.0.0.1:${ports[$i]}" \
    --listen-peer-urls "http://127.0.0.1:${ports[$((3 + i))]}" \
    --initial-advertise-peer-urls "http://127.0.0.1:${ports[$((3 + i))]}" \
    --initial-cluster "$initial" --initial-cluster-token ccbeta-demo \
    > "$dir/m$i.log" 2>&1 &
  pids+=($!)
  endpoints+="${endpoints:+,}127.0.0.1:${ports[$i]}"
done
for i in 0 1 2; do wait_for "$dir/m$i.log" "ready to serve client requests"; done
echo "cluster-demo: etcd members on $endpoints"

# The nodes.
declare -A node_pid address
for n in a b c; do
  case $n in a) port=${ports[6]} ;; b) port=${ports[7]} ;; c) port=${ports[8]} ;; esac
  address[$n]=127.0.0.1:$port
  "$build/server/ccbetad" --listen "127.0.0.1:$port" --db "$dir/$n.db" --etcd "$endpoints" \
    --node_id "node-$n" --advertise "127.0.0.1:$port" --node_lease 2s \
    > "$dir/$n.log" 2>&1 &
  node_pid[$n]=$!
  pids+=($!)
done
for n in a b c; do wait_for "$dir/$n.log" "registered in etcd"; done
sleep 1  # each node's view has all three
cli="$build/client/ccbeta --server=${address[a]}"
echo "cluster-demo: nodes a, b, c on ${address[a]}, ${address[b]}, ${address[c]}"

# The hexapods: one learner and rule each (their tables are named after
# them).
hexapods=("ctrace-mv ccbeta" "ctrace-fv ccbeta" "q1 ccbeta" "ctrace-mv reducing")
hex_pids=()
for h in "${hexapods[@]}"; do
  read -r learner rule <<< "$h"
  "$build/sim/ccbeta-hexapod" run --server="${address[a]}" \
    --seeds="${address[b]},${address[c]}" --learner="$learner" \
    --rule="$rule" --steps="$steps" --runs=2 --jobs=2 --out="$dir/hexapod-$learner-$rule" \
    > "$dir/hexapod-$learner-$rule.log" 2>&1 &
  hex_pids+=($!)
  pids+=($!)
done
echo "cluster-demo: ${#hexapods[@]} hexapods learning ($steps steps, 2 runs each)"
sleep 2
echo
$cli cluster status
if ((kill_one)); then
  # Node b or c, whichever is primary of a table, killed: its tables fail
  # over (node a, the hexapods' own, stays).
  victim=$($cli cluster status -o json | python3 -c 'import json, sys
primaries = [t["primary"] for t in json.load(sys.stdin)["tables"]]
print("c" if "node-c" in primaries and "node-b" not in primaries else "b")')
  kill -KILL "${node_pid[$victim]}"
  wait "${node_pid[$victim]}" 2>/dev/null || true
  echo
  echo "cluster-demo: killed node-$victim (SIGKILL); its tables fail over to in-sync replicas"
fi
status=0
for i in "${!hex_pids[@]}"; do
  if ! wait "${hex_pids[$i]}"; then
    echo "cluster-demo: hexapod ${hexapods[$i]} failed:" >&2
    tail -5 "$dir/hexapod-$(echo "${hexapods[$i]}" | awk '{ print $1 "-" $2 }').log" >&2
    status=1
  fi
done
echo
for h in "${hexapods[@]}"; do
  read -r learner rule <<< "$h"
  grep -m1 "mean speed" "$dir/hexapod-$learner-$rule.log" || true
done
if ((kill_one)); then
  # Until every table of the dead node is served by another (its lease
  # lapses 2 s after its death; then an in-sync replica takes over).
  moved=0
  for _ in $(seq 100); do
    if $cli cluster status -o json | python3 -c 'import json, sys
sys.exit(any(t["primary"] == "node-'"$victim"'" for t in json.load(sys.stdin)["tables"]))'; then
      moved=1
      break
    fi
    sleep 0.1
  done
  if ((moved)); then
    echo "cluster-demo: every table of node-$victim is served by another node now"
  else
    echo "cluster-demo: node-$victim's tables did not fail over within 10 s" >&2
    status=1
  fi
fi
echo
$cli cluster status
((status == 0)) && echo "cluster-demo: every hexapod learned through the cluster"
exit $status
