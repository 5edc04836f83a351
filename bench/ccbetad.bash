# Sourced by the bench scripts: a ccbetad for the length of a script.
#   source bench/ccbetad.bash      # needs $build (a build tree); makes $work
#   ccbetad_start LISTEN           # waits until it serves; sets $ccbetad_port for TCP
#   ccbetad_stop                   # SIGTERM and wait (also done on exit)
work=$(mktemp -d)
ccbetad_pid=
ccbetad_port=
ccbetad_cleanup() {
  [ -n "$ccbetad_pid" ] && kill -TERM "$ccbetad_pid" 2>/dev/null && wait "$ccbetad_pid" 2>/dev/null
  rm -rf "$work"
}
trap ccbetad_cleanup EXIT

ccbetad_start() {
  : >"$work/ccbetad.log"
  "$build/server/ccbetad" --listen="$1" --db="$work/ccbeta.db" 2>"$work/ccbetad.log" &
  ccbetad_pid=$!
  for _ in $(seq 100); do
    if grep -q "serving on" "$work/ccbetad.log"; then
      ccbetad_port=$(sed -n 's/.*(port \([0-9]*\)).*/\1/p' "$work/ccbetad.log")
      return
    fi
    sleep 0.1
  done
  echo "ccbetad did not start: $(cat "$work/ccbetad.log")" >&2
  exit 1
}

ccbetad_stop() {
  kill -TERM "$ccbetad_pid"
  wait "$ccbetad_pid"
  ccbetad_pid=
}
