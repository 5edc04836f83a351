#!/usr/bin/env bash
# Installs every Debian 12 package ccbeta needs to build, test and run, and
# nothing else. Idempotent: when everything is present it changes nothing and
# does not touch the network. Needs root (or sudo) only when something is
# missing.
set -euo pipefail

packages=(
  # toolchain
  g++ clang libclang-rt-14-dev cmake ninja-build pkg-config git
  # libraries, found with find_package
  libabsl-dev libeigen3-dev libsqlite3-dev sqlite3
  libprotobuf-dev protobuf-compiler libgrpc++-dev protobuf-compiler-grpc
  libgtest-dev libgmock-dev libbenchmark-dev libcli11-dev nlohmann-json3-dev
  # tokens (SHA-256, constant-time compare) and the TLS tests' certificates
  libssl-dev openssl
  # running as a system service: sd_notify (libsystemd), and systemd-analyze
  # to check the unit files
  libsystemd-dev systemd
  # metrics for operators (Prometheus text format; civetweb serves it)
  prometheus-cpp-dev
  # the web view's HTTP server (server/web/)
  libcivetweb-dev
  # the Debian package (cpack -G DEB runs dpkg-shlibdeps)
  dpkg-dev
  # ccbeta-bench's Redis baseline (redis-server is started by the bench
  # script on loopback, never as a service)
  redis-server libhiredis-dev
  # the Python client
  python3 python3-grpcio python3-protobuf
  # figures
  gnuplot-nox
)

missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done
if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi

echo "install-deps: installing ${missing[*]}"
sudo=""
if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$sudo apt-get update -qq
$sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
