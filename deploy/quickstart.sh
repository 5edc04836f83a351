#!/usr/bin/env bash
# The main job: installs what is missing, builds, then
#  1. starts ccbetad in the background on var/ccbeta.db (unix socket
#     var/ccbetad.sock), streams the paper's noisy step through the client
#     library (ccbeta-demo), prints how ccBeta's estimate and step size adapt,
#     then lets the simulated hexapod learn to walk for 3,000 steps (about
#     18 simulated minutes) with first-visit C-Trace and ccBeta on a Q-table
#     in the daemon, shows that table through the `ccbeta` CLI, and stops the
#     daemon cleanly;
#  2. reproduces the paper's simulation experiments: Tables 1 and 2, and
#     Figures 3 and 4 in var/figures/, and its robot experiments on the
#     simulated hexapod (Figures 7 and 8, in process) there too.
set -euo pipefail
cd "$(dirname "$0")/.."

deploy/install-deps.sh
deploy/build.sh normal

mkdir -p var/figures var/backups
socket=var/ccbetad.sock
rm -f "$socket"
build/server/ccbetad --listen="unix:$socket" --db=var/ccbeta.db --backup_dir=var/backups &
daemon=$!
trap 'kill -TERM $daemon 2>/dev/null || true' EXIT
for _ in $(seq 100); do
  [ -S "$socket" ] && break
  kill -0 $daemon 2>/dev/null || { echo "quickstart: ccbetad did not start" >&2; exit 1; }
  sleep 0.1
done
[ -S "$socket" ] || { echo "quickstart: ccbetad did not start in 10 s" >&2; exit 1; }

echo
build/sim/ccbeta-demo --target="unix:$socket"
echo
cli="build/client/ccbeta --server=unix:$socket"
table=hexapod.ctrace-fv.ccbeta.run0
build/sim/ccbeta-hexapod run --server="unix:$socket" --learner=ctrace-fv --rule=ccbeta \
  --steps=3000 --runs=1 --out=var/hexapod
echo
echo "quickstart: the hexapod's Q-table in ccbetad, through the ccbeta CLI:"
echo "\$ ccbeta describe $table"
$cli describe "$table"
echo "\$ ccbeta top $table --by count -n 8"
$cli top "$table" --by count -n 8
echo
kill -TERM $daemon
wait $daemon
trap - EXIT
echo "quickstart: ccbetad stopped cleanly; its database is var/ccbeta.db"

paper=build/sim/ccbeta-paper
echo
"$paper" table1
echo
"$paper" table2
echo
"$paper" figure3 --out var/figures
"$paper" figure4 --out var/figures
echo
build/sim/ccbeta-hexapod figures --out var/figures
