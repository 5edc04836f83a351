#!/usr/bin/env bash
# npm pack client/node, then install the tarball into a project outside the
# repository, offline (its dependencies from npm's cache, which
# install-deps.sh's `npm ci` filled), and use it there against a real ccbetad.
# Usage: pack_test.sh SOURCE_DIR CCBETAD
set -euo pipefail
src=$1
ccbetad=$2
work=$(mktemp -d)
pid=""
trap '[[ -n "$pid" ]] && kill "$pid" 2>/dev/null; rm -rf "$work"' EXIT

cp -r "$src/client/node" "$work/pkg-src"
rm -rf "$work/pkg-src/node_modules" "$work/pkg-src/proto"
mkdir -p "$work/repo/client" && mv "$work/pkg-src" "$work/repo/client/node"
cp -r "$src/proto" "$work/repo/proto" # prepack copies the .proto in from here
tarball=$(cd "$work/repo/client/node" && npm pack --silent --pack-destination "$work")
tar -tzf "$work/$tarball" | sort > "$work/files"
for f in package/index.js package/index.d.ts package/proto/ccbeta/v1/ccbeta.proto package/README.md; do
  grep -qx "$f" "$work/files" || { echo "pack_test: $f is not in $tarball"; cat "$work/files"; exit 1; }
done
if grep -q '^package/test/' "$work/files"; then echo "pack_test: the tests were packed"; exit 1; fi

mkdir "$work/app"
cd "$work/app"
npm init -y >/dev/null
# @grpc/grpc-js asks for any @types/node (>=12.12.47), which would resolve
# to the newest, not in the cache; a project on Node 20 pins the 20 one, as
# client/node does.
types_node=$(node -p "require('$src/client/node/package.json').devDependencies['@types/node']")
npm install --offline --no-audit --no-fund --loglevel=error "$work/$tarball" "@types/node@$types_node"
"$ccbetad" --listen="unix:$work/sock" --db="$work/ccbeta.db" 2>"$work/log" &
pid=$!
cat > app.js <<'JS'
const ccbeta = require('ccbeta');
(async () => {
  const client = new ccbeta.Client(process.argv[2]);
  for (let i = 0; ; i++) {
    try { await client.listTables(); break; } catch (e) { if (i > 300) throw e; await new Promise((r) => setTimeout(r, 20)); }
  }
  await client.createTable('app', [4], { rule: ccbeta.rule('fixed', { beta: 0.5 }) });
  const r = await client.table('app', { producerId: 'app' }).apply([2], [3]);
  console.log(`ccbeta ${ccbeta.VERSION}: estimate ${r.estimates[0]}, beta ${r.betas[0]}`);
  await client.close();
})().catch((e) => { console.error(e.message); process.exit(1); });
JS
out=$(node app.js "unix:$work/sock")
echo "$out"
[[ "$out" == "ccbeta 0.1.0: estimate 1.5, beta 0.5" ]] || { echo "pack_test: unexpected output"; exit 1; }
echo "packed, installed offline outside the repository and used"
