#!/usr/bin/env bash
# A private CA and one certificate per name, for the TLS examples:
#   deploy/zenoh/tls/make-certs.sh OUT_DIR site-router.example cell-c1 inference-w1 gateway-1
# The first name is the router's (also its DNS name); the others are
# clients, whose common names the ACL example matches subjects by.
set -euo pipefail
out=${1:?usage: make-certs.sh OUT_DIR ROUTER_NAME CLIENT_NAME...}
shift
router=${1:?the router name}
mkdir -p "$out"
cd "$out"
if [ ! -f ca.pem ]; then
  openssl req -x509 -newkey rsa:2048 -nodes -days 825 -subj "/CN=pour site CA" \
    -keyout ca.key -out ca.pem 2>/dev/null
fi
for name in "$@"; do
  openssl req -newkey rsa:2048 -nodes -subj "/CN=$name" -keyout "$name.key" -out "$name.csr" 2>/dev/null
  printf 'subjectAltName=DNS:%s\n' "$name" > "$name.ext"
  openssl x509 -req -in "$name.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days 825 \
    -extfile "$name.ext" -out "$name.pem" 2>/dev/null
  rm -f "$name.csr" "$name.ext"
  echo "$out/$name.pem"
done
[ -n "$router" ] || true
