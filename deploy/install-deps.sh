#!/usr/bin/env bash
# Installs every Debian 12 package ccbeta needs to build, test and run, and
# nothing else, and the npm packages its browser tests and its Node client
# use. Idempotent: when everything is present it changes nothing and does not
# touch the network. Needs root (or sudo) only when something is missing.
#   deploy/install-deps.sh               everything (what deploy/test.sh needs)
#   deploy/install-deps.sh --build-only  only what building the shipped
#                                        programs and packages needs
#                                        (-DCCBETA_BUILD_TESTS=OFF
#                                        -DCCBETA_BUILD_BENCHMARKS=OFF; the
#                                        container's build stage)
set -euo pipefail
build_only=false
case "${1:-}" in
  "") ;;
  --build-only) build_only=true ;;
  *) echo "usage: deploy/install-deps.sh [--build-only]" >&2; exit 2 ;;
esac

# What compiling the programs and making the Debian packages needs.
build_packages=(
  # toolchain
  g++ cmake ninja-build pkg-config
  # libraries, found with find_package
  libabsl-dev libeigen3-dev libsqlite3-dev
  libprotobuf-dev protobuf-compiler libgrpc++-dev protobuf-compiler-grpc
  libcli11-dev nlohmann-json3-dev
  # tokens (SHA-256, constant-time compare)
  libssl-dev
  # running as a system service: sd_notify
  libsystemd-dev
  # metrics for operators (Prometheus text format; ccbetad serves it with
  # libmicrohttpd, the bridge with prometheus-cpp's civetweb exposer)
  prometheus-cpp-dev libcivetweb-dev
  # ccbetad's HTTP server for the web view and metrics (server/web/:
  # event-driven, so slow clients hold no thread)
  libmicrohttpd-dev
  # the Debian packages (cpack -G DEB runs dpkg-shlibdeps and file)
  dpkg-dev file
  # the programs' manual pages, made from their --help
  help2man
  # the Python client's stubs and where it is installed
  python3
  # cluster mode's coordinator: etcd's v3 API as Debian ships its .proto
  # files, and the gogoproto and googleapis files they import (proto/etcd/)
  golang-etcd-server-dev golang-github-gogo-protobuf-dev
  golang-github-grpc-ecosystem-grpc-gateway-dev
)
# What the tests, the sanitizer build, the benchmarks and the figures add.
test_packages=(
  clang libclang-rt-14-dev git sqlite3
  libgtest-dev libgmock-dev libbenchmark-dev
  # the TLS tests' certificates
  openssl
  # systemd-analyze, to check the unit files
  systemd
  # checking the packages against Debian policy (tests/deploy/package_test.sh)
  lintian
  # ccbeta-bench's Redis baseline (redis-server is started by the bench
  # script on loopback, never as a service)
  redis-server libhiredis-dev
  # the Python client, and installing it with pip (offline, in a virtualenv
  # that sees Debian's packages)
  python3-grpcio python3-protobuf python3-pip python3-venv python3-setuptools python3-wheel
  # its tests (pytest), and its results as numpy arrays
  python3-pytest python3-numpy
  # the HTTP/2 flood tests (tests/faults/h2_flood.py: hpack)
  python3-h2
  # the cluster's Kubernetes manifests, read by their test
  python3-yaml
  # figures
  gnuplot-nox
  # the web view's browser tests: Debian's chromium, driven by playwright-core
  # (from npm, below)
  chromium
  # cluster mode's tests run real etcd members, on unix sockets of their own
  # (where systemd runs, the package also starts an etcd service on
  # 127.0.0.1:2379; no test uses it)
  etcd-server
)
packages=("${build_packages[@]}")
if ! $build_only; then packages+=("${test_packages[@]}"); fi

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
# Node and npm for the browser tests and the Node client: Debian's, unless a
# node is already installed (one from elsewhere brings its own npm).
if ! $build_only && ! command -v npm >/dev/null; then missing+=(nodejs npm); fi
sudo=""
if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
if [ ${#missing[@]} -ne 0 ]; then
  echo "install-deps: installing ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $sudo apt-get update -qq
  $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if $build_only; then exit 0; fi

# playwright-core from the npm registry, pinned, in a folder of its own
# (tests/web sets NODE_PATH to it). It drives the installed chromium and
# downloads no browser.
node_dir=/usr/local/lib/ccbeta-node
playwright=1.66.0
if [ "$(cat "$node_dir/node_modules/playwright-core/package.json" 2>/dev/null |
        sed -n 's/.*"version": "\(.*\)".*/\1/p')" != "$playwright" ]; then
  echo "install-deps: installing playwright-core $playwright from npm into $node_dir"
  $sudo mkdir -p "$node_dir"
  $sudo npm install --prefix "$node_dir" --no-audit --no-fund --silent "playwright-core@$playwright"
fi

# The Node client's packages (client/node: @grpc/grpc-js and
# @grpc/proto-loader, and typescript and @types/node, which check its type
# declarations), exactly as its package-lock.json pins them, into
# client/node/node_modules, where `npm test` finds them.
node_client="$(cd "$(dirname "$0")/.." && pwd)/client/node"
if ! cmp -s "$node_client/package-lock.json" "$node_client/node_modules/.ccbeta-installed-lock"; then
  echo "install-deps: installing client/node's packages from npm (npm ci)"
  (cd "$node_client" && npm ci --no-audit --no-fund --silent)
  # tests/node/pack_test.sh installs the packed client offline, as a user
  # would: by its declared version ranges, not by our lock, so npm needs
  # the packages' metadata in its cache as well (npm ci fetches only the
  # tarballs). The same install, online, once, puts it there.
  warm=$(mktemp -d)
  types_node=$(node -p "require('$node_client/package.json').devDependencies['@types/node']")
  (cd "$node_client" && npm pack --silent --pack-destination "$warm" >/dev/null)
  (cd "$warm" && npm init -y >/dev/null &&
   npm install --no-audit --no-fund --silent ./ccbeta-*.tgz "@types/node@$types_node")
  rm -rf "$warm"
  cp "$node_client/package-lock.json" "$node_client/node_modules/.ccbeta-installed-lock"
fi
