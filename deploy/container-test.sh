#!/usr/bin/env bash
# Builds deploy/Dockerfile with Debian's buildah and proves the image works:
# ccbetad started from it serves, on a unix socket shared with this machine,
# a client here and the image's own ccbeta; every library the programs need
# is in the image; the image runs as the ccbeta user with the documented
# entrypoint. Slow (a Debian base, the build stage's packages, a compile on
# every core: about 7 minutes on 2 cores) and needs root, so it is not part of
# deploy/test.sh; its last result is recorded in docs/DEPLOY.md.
#
#   deploy/container-test.sh [--keep]     (--keep: leave the images in buildah's storage)
#
# Where no image registry is reachable (this project's machines), the
# debian:12 base is made with debootstrap from Debian's mirror and stored as
# docker.io/library/debian:12, which the Dockerfile's FROM then finds. RUN
# steps and the server run with --isolation=chroot (no OCI runtime needed)
# and the vfs storage driver (no overlay mounts needed); set STORAGE_DRIVER
# to use another.
set -euo pipefail
cd "$(dirname "$0")/.."
keep=false
[[ ${1:-} == --keep ]] && keep=true
export STORAGE_DRIVER=${STORAGE_DRIVER:-vfs}
start=$SECONDS
log() { echo "container-test: [$((SECONDS - start)) s] $*"; }
fail() { echo "container-test: FAILED: $*" >&2; exit 1; }

missing=()
for p in buildah debootstrap python3-grpcio; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [[ ${#missing[@]} -gt 0 ]]; then
  log "installing ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
fi

work=$(mktemp -d)
ctr=
cleanup() {
  [[ -n ${server:-} ]] && kill "$server" 2>/dev/null
  [[ -n $ctr ]] && buildah rm "$ctr" >/dev/null 2>&1
  if ! $keep; then buildah rmi localhost/ccbeta:test >/dev/null 2>&1 || true; fi
  rm -rf "$work"
}
trap cleanup EXIT

base=docker.io/library/debian:12
if ! buildah inspect --type image "$base" >/dev/null 2>&1; then
  if timeout 60 buildah pull -q "$base" >/dev/null 2>&1; then
    log "pulled $base"
  else
    log "no registry answered: making $base with debootstrap"
    debootstrap --variant=minbase bookworm "$work/rootfs" http://deb.debian.org/debian >"$work/debootstrap.log" 2>&1 ||
      { tail -20 "$work/debootstrap.log"; fail "debootstrap"; }
    rm -rf "$work/rootfs/var/cache/apt/archives/"*.deb "$work/rootfs/var/lib/apt/lists/"*
    scratch=$(buildah from scratch)
    mnt=$(buildah mount "$scratch")
    cp -a "$work/rootfs/." "$mnt/"
    buildah umount "$scratch" >/dev/null
    buildah config --cmd /bin/bash --env PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin "$scratch"
    buildah commit -q "$scratch" "$base" >/dev/null
    buildah rm "$scratch" >/dev/null
    rm -rf "$work/rootfs"
  fi
fi

revision=$(git rev-parse --short=12 HEAD 2>/dev/null || echo unknown)
log "building deploy/Dockerfile at $revision"
buildah build --isolation=chroot --layers=false -f deploy/Dockerfile \
  --build-arg CCBETA_REVISION="$revision" -t localhost/ccbeta:test . >"$work/build.log" 2>&1 ||
  { tail -40 "$work/build.log"; fail "buildah build"; }
size=$(buildah images --format '{{.Size}}' localhost/ccbeta:test)
log "built localhost/ccbeta:test"

config=$(buildah inspect --type image localhost/ccbeta:test)
grep -q '"User": "ccbeta"' <<<"$config" || fail "the image does not run as ccbeta"
grep -q '"/usr/bin/ccbetad",' <<<"$config" || fail "the entrypoint is not ccbetad"

ctr=$(buildah from localhost/ccbeta:test)
run() { buildah run --isolation=chroot "$@"; }
# Every library the programs need is in the image.
for p in ccbetad ccbeta ccbeta-bridge ccbeta-fakebot; do
  if run "$ctr" -- ldd "/usr/bin/$p" | grep "not found"; then fail "$p lacks a library in the image"; fi
done
[[ $(run "$ctr" -- id -un) == ccbeta ]] || fail "commands in the image do not run as ccbeta"
version=$(run "$ctr" -- /usr/bin/ccbetad --version)
[[ $version == *"(git $revision)"* ]] || fail "ccbetad --version: $version"
# No compiler, no test framework, no browser in the image.
for absent in /usr/bin/g++ /usr/bin/cmake /usr/bin/chromium /usr/include/gtest; do
  run "$ctr" -- test ! -e "$absent" || fail "$absent is in the image"
done

# ccbetad from the image, its socket in a folder shared with this machine.
mkdir -m 0777 "$work/run"
run -v "$work/run:/run/ccbeta" "$ctr" -- /usr/bin/ccbetad --listen=unix:/run/ccbeta/sock \
  --db=/var/lib/ccbeta/ccbeta.db --backup_dir=/var/lib/ccbeta/backups >"$work/ccbetad.log" 2>&1 &
server=$!
for _ in $(seq 300); do [[ -S $work/run/sock ]] && break; sleep 0.1; done
[[ -S $work/run/sock ]] || { cat "$work/ccbetad.log"; fail "ccbetad in the image did not start"; }
log "ccbetad from the image serves on $work/run/sock"
# From this machine: the standard health service, asked in raw bytes
# (HealthCheckRequest{} and SERVING).
/usr/bin/python3 - "unix:$work/run/sock" <<'PY' || fail "a client on this machine could not use it"
import sys
import grpc
check = grpc.insecure_channel(sys.argv[1]).unary_unary("/grpc.health.v1.Health/Check")
assert check(b"", timeout=10) == b"\x08\x01"
PY
run -v "$work/run:/run/ccbeta" "$ctr" -- /usr/bin/ccbeta --server=unix:/run/ccbeta/sock \
  create q --shape 4 --rule fixed --beta 0.5 >/dev/null || fail "ccbeta create in the image"
run -v "$work/run:/run/ccbeta" "$ctr" -- /usr/bin/ccbeta --server=unix:/run/ccbeta/sock \
  observe q 2 4.0 >/dev/null || fail "ccbeta observe in the image"
out=$(run -v "$work/run:/run/ccbeta" "$ctr" -- /usr/bin/ccbeta --server=unix:/run/ccbeta/sock get q 2 -o csv)
[[ $out == *",2,"* ]] || fail "ccbeta get in the image: $out"
out=$(run -v "$work/run:/run/ccbeta" "$ctr" -- /usr/bin/ccbeta --server=unix:/run/ccbeta/sock version)
[[ $out == *"(git $revision)"* ]] || fail "ccbeta version: $out"
run -v "$work/run:/run/ccbeta" "$ctr" -- /usr/bin/ccbeta --server=unix:/run/ccbeta/sock \
  backup copy.db >/dev/null || fail "backup into the image's volume"
kill -TERM "$server"; wait "$server" || true; server=
log "PASSED: image $size; ccbetad from it served, the image's ccbeta created, updated, read and backed up a table"
