#!/usr/bin/env bash
# `pip install client/python` as a user runs it on Debian 12, offline: a
# virtualenv that sees Debian's python3-grpcio and python3-protobuf, pip
# with --no-index (PyPI is never asked) and --no-build-isolation
# (Debian's setuptools). Built from a copy of the checkout's client/python
# and proto/, so the tree is left clean; then the installed package,
# outside any build tree, talks to a real ccbetad.
# Usage: pip_install_test.sh SOURCE_DIR CCBETAD
set -euo pipefail
src=$1
ccbetad=$2
work=$(mktemp -d)
daemon=
cleanup() { [[ -n $daemon ]] && kill "$daemon" 2>/dev/null; rm -rf "$work"; }
trap cleanup EXIT
fail() { echo "pip_install_test: $*" >&2; exit 1; }

mkdir -p "$work/checkout/client"
cp -r "$src/client/python" "$work/checkout/client/python"
rm -rf "$work/checkout/client/python/build" "$work/checkout/client/python/"*.egg-info
cp -r "$src/proto" "$work/checkout/proto"
/usr/bin/python3 -m venv --system-site-packages "$work/env"
"$work/env/bin/pip" install --no-index --no-build-isolation "$work/checkout/client/python" \
  >"$work/pip.log" 2>&1 || { cat "$work/pip.log"; fail "pip install failed"; }
[[ $("$work/env/bin/pip" show ccbeta) == *"Version: 0.1.0"* ]] || fail "pip does not know it"

"$ccbetad" --listen="unix:$work/sock" --db="$work/db" >"$work/ccbetad.log" 2>&1 &
daemon=$!
cd "$work"  # nowhere near a build tree: the installed package or nothing
CCBETA_TARGET="unix:$work/sock" "$work/env/bin/python" - <<'PY' || fail "the installed package failed"
import os, sys, time
import ccbeta
assert "/env/" in ccbeta.__file__, ccbeta.__file__
from ccbeta import Client, CcbetaError
deadline = time.monotonic() + 30
while True:
    try:
        with Client(os.environ["CCBETA_TARGET"], timeout=1) as c:
            c.list_tables()
        break
    except CcbetaError:
        if time.monotonic() > deadline:
            raise
        time.sleep(0.05)
with Client(os.environ["CCBETA_TARGET"]) as client:
    client.create_table("pip.q", shape=[8, 2])
    with client.update_stream("pip-test") as stream:
        r = stream.add_batch("pip.q", [3, 3], [1.0, 1.0]).result(timeout=30)
        stream.drain(durable=True)
    assert list(r.counts) == [1, 2], r
    print("installed ccbeta", client.server_info().version, "from", ccbeta.__file__)
PY
echo "pip_install_test: installed offline with Debian's Python, imported and used"
