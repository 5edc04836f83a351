#!/usr/bin/env bash
# Runs a command that must fail, as a user sees it: passes only if it exits
# with CODE and what it prints (stdout and stderr) matches the extended
# regular expression PATTERN. For argument errors, where any failure at all
# would otherwise pass.
#
#   expect_failure.sh CODE PATTERN COMMAND [ARG...]
set -uo pipefail
code=$1 pattern=$2
shift 2
out=$("$@" 2>&1)
got=$?
printf '%s\n' "$out"
if [[ $got -ne $code ]]; then
  echo "expect_failure: exit $got, expected $code: $*" >&2
  exit 1
fi
if ! grep -Eq -- "$pattern" <<<"$out"; then
  echo "expect_failure: the output does not match /$pattern/: $*" >&2
  exit 1
fi
echo "expect_failure: exit $code with /$pattern/, as expected"
