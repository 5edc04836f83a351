#!/usr/bin/env bash
# Runs a command against a fresh ccbetad on a unix socket in a temporary
# folder, @TARGET@ in its arguments replaced by the server's address; the
# command's exit status is the script's.
# Usage: with_ccbetad.sh CCBETAD COMMAND [ARGS...]
set -euo pipefail
ccbetad=$1
shift
work=$(mktemp -d)
"$ccbetad" --listen="unix:$work/sock" --db="$work/ccbeta.db" 2>"$work/log" &
pid=$!
trap 'kill "$pid" 2>/dev/null; wait "$pid" 2>/dev/null; rm -rf "$work"' EXIT
for _ in $(seq 300); do [[ -S $work/sock ]] && break; sleep 0.1; done
[[ -S $work/sock ]] || { cat "$work/log"; echo "with_ccbetad: ccbetad did not start" >&2; exit 1; }
args=()
for a in "$@"; do args+=("${a//@TARGET@/unix:$work/sock}"); done
"${args[@]}"
