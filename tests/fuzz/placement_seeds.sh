#!/usr/bin/env bash
# Seeds for placement_fuzzer: placements as PlacementJson writes them, so
# that the fuzzer starts from accepted inputs and mutates from there.
set -euo pipefail
dir=$1
printf '%s' '{"epoch":1,"primary":"node-a","replicas":[]}' > "$dir/seed-alone"
printf '%s' '{"epoch":7,"primary":"node-a","replicas":["node-b","node-c"]}' > "$dir/seed-two"
printf '%s' '{"epoch":9223372036854775807,"primary":"a.b_c-D9","replicas":["x"]}' > "$dir/seed-max"
# With an in-sync set (session 22's field): some of the replicas, none, all.
printf '%s' '{"epoch":3,"in_sync":["node-c"],"primary":"node-a","replicas":["node-b","node-c"]}' > "$dir/seed-in-sync"
printf '%s' '{"epoch":2,"in_sync":[],"primary":"node-b","replicas":["node-a"]}' > "$dir/seed-none-in-sync"
printf '%s' '{"epoch":5,"in_sync":["node-b","node-c"],"primary":"node-a","replicas":["node-b","node-c"]}' > "$dir/seed-all-in-sync"
