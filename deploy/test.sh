#!/usr/bin/env bash
# The test command: installs what is missing, builds the normal and the
# sanitizer build, runs every test in both, then the quick start. Exits
# non-zero on any failure.
set -euo pipefail
cd "$(dirname "$0")/.."
start=$SECONDS

# The two builds and their tests take about 5 GiB here (measured: a fresh
# clone after a whole run is 4.8 to 5.2 GiB). Say so at once rather than fail
# in a linker half an hour in.
need_kib=$((7 * 1024 * 1024))
free_kib=$(df -Pk . | awk 'NR == 2 { print $4 }')
if (( free_kib < need_kib )); then
  echo "== deploy/test.sh needs 7 GiB free here, and $(pwd) has $((free_kib / 1024)) MiB" >&2
  exit 1
fi

deploy/install-deps.sh

# The dependency rule (docs/ARCHITECTURE.md), before anything is built.
echo "== include check"
python3 .ci/check_includes.py
# No product function longer than a screen (docs/ARCHITECTURE.md).
echo "== function length check"
python3 .ci/check_function_length.py

for kind in normal sanitize; do
  echo "== build ($kind)"
  deploy/build.sh "$kind"
done

export ASAN_OPTIONS="detect_leaks=1:abort_on_error=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
status=0
for dir in build build-asan; do
  echo "== test ($dir)"
  failed=0
  (cd "$dir" && ctest --output-on-failure -j 2) || failed=1
  # A skipped test leaves ctest green: here it fails the run (GoogleTest's
  # "[  SKIPPED ]", unittest's "skipped=", pytest's "N skipped"; node's
  # test runner fails its ctest test itself).
  if grep -E '^\[  SKIPPED \]|\(skipped=[0-9]+|OK \(.*skipped|[1-9][0-9]* skipped' \
      "$dir/Testing/Temporary/LastTest.log"; then
    echo "== a test was skipped in $dir: a test that cannot run here fails CI"
    failed=1
  fi
  if [[ $failed -ne 0 ]]; then
    status=1
    # Every test's whole output, kept past the next run for reading the cause.
    mkdir -p var/ci
    cp "$dir/Testing/Temporary/LastTest.log" "var/ci/$dir-LastTest.log"
    echo "== kept $dir/Testing/Temporary/LastTest.log as var/ci/$dir-LastTest.log"
  fi
done
# The README's first command, as a user runs it (on the normal build).
echo "== quickstart"
deploy/quickstart.sh || status=1
echo "== deploy/test.sh finished in $((SECONDS - start)) s"
exit $status
