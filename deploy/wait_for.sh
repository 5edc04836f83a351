# Sourced by scripts that start daemons in the background
# (deploy/cluster-demo.sh, bench/cluster_bench.sh):
#   wait_for FILE TEXT   waits, at most 60 s, until FILE (a log) holds TEXT;
#                        else prints the log's end and exits 1.
wait_for() {
  for _ in $(seq 600); do
    grep -q "$2" "$1" 2>/dev/null && return 0
    sleep 0.1
  done
  echo "$(basename "$0"): $1 never said \"$2\":" >&2
  tail -20 "$1" >&2
  exit 1
}
