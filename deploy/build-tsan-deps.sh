#!/usr/bin/env bash
# Builds Debian's own abseil and gRPC (the source packages of the libabsl
# and libgrpc installed here: same versions, same patches) with
# ThreadSanitizer, into ${CCBETA_TSAN_PREFIX:-/opt/ccbeta-tsan}. The
# binaries of `deploy/build.sh tsan` load these in place of the system's
# (same sonames, through an RPATH), so the locks and atomics inside abseil
# and gRPC are visible to TSan. Not needed for CI: abseil takes about 4
# minutes on two cores, gRPC about an hour. Needs root (it adds Debian's
# deb-src entries to apt) and access to the Debian archive.
set -euo pipefail
prefix="${CCBETA_TSAN_PREFIX:-/opt/ccbeta-tsan}"
jobs="${CCBETA_JOBS:-2}"
work="${CCBETA_TSAN_WORK:-/var/cache/ccbeta-tsan}"

# The source packages come from the same Debian archive as the binaries.
if ! apt-get source --print-uris abseil >/dev/null 2>&1; then
  cat >/etc/apt/sources.list.d/ccbeta-debian-src.sources <<'EOF'
Types: deb-src
URIs: http://deb.debian.org/debian
Suites: bookworm bookworm-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
  apt-get update -qq
fi

# Unpacks the source of the installed binary package $1 (its exact
# version) into $work/$2 and prints the source directory.
unpack() {
  local version source
  version="$(dpkg-query -W -f='${source:Version}' "$1")"
  source="$(dpkg-query -W -f='${source:Package}' "$1")"
  rm -rf "${work:?}/$2" && mkdir -p "$work/$2"
  (cd "$work/$2" && apt-get source -qq "$source=$version" >/dev/null 2>&1)
  find "$work/$2" -maxdepth 1 -mindepth 1 -type d | head -n1
}
mkdir -p "$work"
tsan_flags=(-G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_CXX_STANDARD=17
  -DBUILD_SHARED_LIBS=ON -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++
  -DCMAKE_C_FLAGS=-fsanitize=thread -DCMAKE_CXX_FLAGS=-fsanitize=thread
  "-DCMAKE_SHARED_LINKER_FLAGS=-fsanitize=thread -Wl,-rpath,$prefix/lib -Wl,--disable-new-dtags"
  -DCMAKE_PREFIX_PATH="$prefix" -DCMAKE_INSTALL_PREFIX="$prefix")

if [[ ! -f "$prefix/lib/libabsl_synchronization.so" ]]; then
  dir="$(unpack libabsl20220623 abseil)"
  cmake -S "$dir" -B "$work/abseil-build" "${tsan_flags[@]}" >/dev/null
  cmake --build "$work/abseil-build" -j "$jobs"
  cmake --install "$work/abseil-build" >/dev/null
  echo "build-tsan-deps: abseil with ThreadSanitizer in $prefix"
fi

if [[ ! -f "$prefix/lib/libgrpc++.so" ]]; then
  dir="$(unpack libgrpc29 grpc)"
  # Debian's configuration (debian/rules), less the code generators and the
  # other languages. The protoc library is only named for a plugin target
  # that is not built.
  cmake -S "$dir" -B "$work/grpc-build" "${tsan_flags[@]}" \
    -DgRPC_ABSL_PROVIDER=package -DgRPC_CARES_PROVIDER=package \
    -DgRPC_PROTOBUF_PROVIDER=package -DgRPC_RE2_PROVIDER=package \
    -DgRPC_SSL_PROVIDER=package -DgRPC_ZLIB_PROVIDER=package \
    -DgRPC_BACKWARDS_COMPATIBILITY_MODE=OFF -DgRPC_BUILD_TESTS=OFF -DgRPC_BUILD_CODEGEN=OFF \
    -DgRPC_BUILD_CSHARP_EXT=OFF -DgRPC_BUILD_GRPC_CPP_PLUGIN=OFF \
    -DgRPC_BUILD_GRPC_CSHARP_PLUGIN=OFF -DgRPC_BUILD_GRPC_NODE_PLUGIN=OFF \
    -DgRPC_BUILD_GRPC_OBJECTIVE_C_PLUGIN=OFF -DgRPC_BUILD_GRPC_PHP_PLUGIN=OFF \
    -DgRPC_BUILD_GRPC_PYTHON_PLUGIN=OFF -DgRPC_BUILD_GRPC_RUBY_PLUGIN=OFF \
    -DProtobuf_PROTOC_LIBRARY="$(find /usr/lib -name 'libprotoc.so*' | head -n1)" >/dev/null
  cmake --build "$work/grpc-build" -j "$jobs" --target grpc++
  # Only the shared libraries: the project compiles against Debian's
  # headers (the same version) and loads these at run time.
  find "$work/grpc-build" -maxdepth 1 -name 'lib*.so*' -exec cp -a {} "$prefix/lib/" \;
  echo "build-tsan-deps: gRPC with ThreadSanitizer in $prefix"
fi
