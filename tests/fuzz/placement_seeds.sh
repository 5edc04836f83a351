#!/usr/bin/env bash
# Seeds for placement_fuzzer: placements as PlacementJson writes them, so
# that the fuzzer starts from accepted inputs and mutates from there.
set -euo pipefail
dir=$1
printf '%s' '{"epoch":1,"primary":"node-a","replicas":[]}' > "$dir/seed-alone"
printf '%s' '{"epoch":7,"primary":"node-a","replicas":["node-b","node-c"]}' > "$dir/seed-two"
printf '%s' '{"epoch":9223372036854775807,"primary":"a.b_c-D9","replicas":["x"]}' > "$dir/seed-max"
