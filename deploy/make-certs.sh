#!/usr/bin/env bash
# Makes a small private CA and certificates signed by it, with openssl:
#
#   deploy/make-certs.sh DIR [--name NAME]... [--client NAME]... [--days N]
#
# writes into DIR (created; existing files are never overwritten, so a second
# run with only --client adds clients to the same CA):
#   ca.pem, ca.key          the CA (keep ca.key offline once done)
#   server.pem, server.key  ccbetad's certificate, for every --name (DNS name
#                           or IP address; default: localhost and 127.0.0.1);
#                           a client certificate too, which a cluster node
#                           shows the other nodes (--peer_tls_ca)
#   NAME.pem, NAME.key      a client certificate per --client, for mutual TLS
# Keys are P-256 EC keys without a passphrase, mode 600.
#
#   ccbetad --tls_cert=DIR/server.pem --tls_key=DIR/server.key [--tls_client_ca=DIR/ca.pem]
#   ccbeta --tls_ca=DIR/ca.pem [--tls_cert=DIR/NAME.pem --tls_key=DIR/NAME.key] tables
set -euo pipefail

usage() { echo "usage: $0 DIR [--name NAME]... [--client NAME]... [--days N]" >&2; exit 2; }
[ $# -ge 1 ] || usage
dir=$1; shift
names=(); clients=(); days=825
while [ $# -gt 0 ]; do
  case $1 in
    --name) [ $# -ge 2 ] || usage; names+=("$2"); shift 2 ;;
    --client) [ $# -ge 2 ] || usage; clients+=("$2"); shift 2 ;;
    --days) [ $# -ge 2 ] || usage; days=$2; shift 2 ;;
    *) usage ;;
  esac
done
[ ${#names[@]} -gt 0 ] || names=(localhost 127.0.0.1)

mkdir -p "$dir"
cd "$dir"
umask 077
key() { openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$1" 2>/dev/null; }
fresh() { for f in "$@"; do if [ -e "$f" ]; then echo "$0: $dir/$f exists" >&2; exit 1; fi; done; }

# Signs NAME.key's request as NAME.pem with the extensions in $2.
sign() {
  local name=$1 ext=$2 cn=$3
  openssl req -new -key "$name.key" -subj "/CN=$cn" -out "$name.csr"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days "$days" \
    -sha256 -extfile <(printf '%s\n' "$ext") -out "$name.pem" 2>/dev/null
  rm -f "$name.csr"
}

if [ ! -e ca.pem ]; then
  fresh ca.key
  key ca.key
  openssl req -x509 -new -key ca.key -subj "/CN=ccbeta test CA" -days "$days" -sha256 \
    -addext "basicConstraints=critical,CA:TRUE" -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out ca.pem
fi

if [ ! -e server.pem ]; then  # run again with only --client to add clients
  fresh server.key
  san=""
  for n in "${names[@]}"; do
    if [[ $n =~ ^[0-9.]+$ || $n == *:* ]]; then san+="IP:$n,"; else san+="DNS:$n,"; fi
  done
  key server.key
  sign server "$(printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\nsubjectAltName=%s' "${san%,}")" "${names[0]}"
fi

for c in "${clients[@]+"${clients[@]}"}"; do
  fresh "$c.pem" "$c.key"
  key "$c.key"
  sign "$c" "$(printf 'basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\nextendedKeyUsage=clientAuth')" "$c"
done
chmod 644 ./*.pem
echo "make-certs: CA, server (${names[*]})${clients[*]+ and clients ${clients[*]}} in $dir"
