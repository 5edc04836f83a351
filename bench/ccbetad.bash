# Sourced by the bench scripts: servers for the length of a script.
#   source bench/ccbetad.bash        # needs $build (a build tree); makes $work
#   ccbetad_start LISTEN [FLAGS...]  # waits until it serves; sets $ccbetad_port for TCP
#   ccbetad_stop                     # SIGTERM the last one started, and wait
#   bench_started PID                # anything else to stop on exit
# Every process started is stopped, and $work removed, on exit.
work=$(mktemp -d)
ccbetad_pid=
ccbetad_port=
bench_pids=()
bench_cleanup() {
  for pid in "${bench_pids[@]}"; do kill -TERM "$pid" 2>/dev/null && wait "$pid" 2>/dev/null; done
  rm -rf "$work"
}
trap bench_cleanup EXIT
bench_started() { bench_pids+=("$1"); }

ccbetad_start() {
  local listen=$1
  shift
  local n=${#bench_pids[@]}
  "$build/server/ccbetad" --listen="$listen" --db="$work/ccbeta$n.db" "$@" 2>"$work/ccbetad$n.log" &
  ccbetad_pid=$!
  bench_started "$ccbetad_pid"
  for _ in $(seq 100); do
    if grep -q "serving on" "$work/ccbetad$n.log"; then
      ccbetad_port=$(sed -n 's/.*(port \([0-9]*\)).*/\1/p' "$work/ccbetad$n.log")
      return
    fi
    sleep 0.1
  done
  echo "ccbetad did not start: $(cat "$work/ccbetad$n.log")" >&2
  exit 1
}

ccbetad_stop() {
  kill -TERM "$ccbetad_pid"
  wait "$ccbetad_pid"
  ccbetad_pid=
}
