#!/usr/bin/env bash
# Runs one libFuzzer target for a bounded time (docs/TESTING.md):
#
#   run_fuzzer.sh FUZZER SECONDS CORPUS_DIR REGRESSIONS_DIR [SEEDER]
#
# First every saved regression input (named after the bug it found) runs
# once; then SEEDER (if given) writes seeds into CORPUS_DIR, and the fuzzer
# runs for SECONDS on that corpus, which keeps growing between runs.
# Exits non-zero if any input breaks an invariant or a sanitizer fires.
set -euo pipefail
fuzzer=$1 seconds=$2 corpus=$3 regressions=$4 seeder=${5:-}
mkdir -p "$corpus"
if compgen -G "$regressions/*" >/dev/null; then
  "$fuzzer" -runs=0 "$regressions"/*
fi
if [ -n "$seeder" ]; then "$seeder" "$corpus"; fi
"$fuzzer" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
  "$corpus" 2>&1 | tail -n 25
# PIPESTATUS: the fuzzer's status, not tail's.
status=${PIPESTATUS[0]}
echo "run_fuzzer: $(basename "$fuzzer") ran ${seconds}s: exit $status"
exit "$status"
