#!/usr/bin/env bash
# The main job: installs what is missing, builds, and reproduces the paper's
# simulation experiments: prints Tables 1 and 2 and writes Figures 3 and 4
# (CSV, gnuplot script and PNG) to var/figures/.
set -euo pipefail
cd "$(dirname "$0")/.."

deploy/install-deps.sh
deploy/build.sh normal

paper=build/sim/ccbeta-paper
echo
"$paper" table1
echo
"$paper" table2
echo
mkdir -p var/figures
"$paper" figure3 --out var/figures
"$paper" figure4 --out var/figures
