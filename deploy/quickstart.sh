#!/usr/bin/env bash
# The main job: installs what is missing, builds, then
#  1. starts ccbetad in the background on var/ccbeta.db (unix socket
#     var/ccbetad.sock), streams the paper's noisy step through the client
#     library (ccbeta-demo), prints how ccBeta's estimate and step size adapt,
#     and stops the daemon cleanly;
#  2. reproduces the paper's simulation experiments: Tables 1 and 2, and
#     Figures 3 and 4 in var/figures/.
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
