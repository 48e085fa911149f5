#!/usr/bin/env bash
# Makes the TLS material of a stereo-follow deployment with the openssl CLI:
# one private CA and, signed by it, one certificate per role. zenoh's access
# control (deploy/zenoh/secure/router.json5, written by make-acl.sh) keys on
# the certificate's common name, so the CN *is* the role:
#
#   router             the zenohd (or in-process) router every node dials
#   robot-agent-<id>   robot <id> only: may publish its frames/status, receive its
#                      targets/commands (one per robot: make-certs.sh DIR robot-agent-p3at-1)
#   perception-server  servers: may publish targets, receive frames
#   operator           operators and taps: may send commands, see everything
#
# Usage: deploy/tls/make-certs.sh OUT_DIR [--san SANS] [CN ...]
#   OUT_DIR   where ca.pem, ca.key, <cn>.pem and <cn>.key go (created, mode 0700)
#   --san     extra subjectAltNames for every certificate, e.g.
#             --san 'DNS:robot1.lan,IP:192.168.1.10' (the address a node
#             dials must be in the listening node's certificate)
#   CN ...    the certificates to make; default: router, perception-server,
#             operator and robot-agent-p3at-1, robot-agent-p3at-2 (the fleet
#             of the shipped router.json5)
# An existing CA in OUT_DIR is reused, so more certificates (another operator)
# can be added later; an existing certificate is never overwritten.
# Keys are ECDSA P-256 in PKCS#8; certificates are valid for 825 days.
set -euo pipefail

die() { echo "make-certs: $*" >&2; exit 2; }
command -v openssl >/dev/null || die "openssl not found (apt-get install openssl)"

[[ $# -ge 1 ]] || die "usage: $0 OUT_DIR [--san SANS] [CN ...]"
out=$1; shift
extra_sans=""
names=()
while [[ $# -gt 0 ]]; do
  case $1 in
    --san) [[ $# -ge 2 ]] || die "--san needs a value"; extra_sans=$2; shift 2 ;;
    -*) die "unknown option $1" ;;
    *) [[ $1 =~ ^[A-Za-z0-9._-]+$ ]] || die "bad common name '$1'"; names+=("$1"); shift ;;
  esac
done
[[ ${#names[@]} -gt 0 ]] || names=(router perception-server operator robot-agent-p3at-1 robot-agent-p3at-2)

mkdir -p "$out"
chmod 0700 "$out"
days=825

if [[ ! -f $out/ca.pem ]]; then
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$out/ca.key" 2>/dev/null
  openssl req -x509 -new -key "$out/ca.key" -sha256 -days "$days" \
    -subj "/O=stereo-follow/CN=stereo-follow CA" \
    -addext "basicConstraints=critical,CA:TRUE" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$out/ca.pem"
  echo "make-certs: new CA $out/ca.pem"
fi

for cn in "${names[@]}"; do
  if [[ -f $out/$cn.pem ]]; then
    echo "make-certs: $out/$cn.pem exists, kept"
    continue
  fi
  sans="DNS:$cn,DNS:localhost,IP:127.0.0.1"
  [[ -n $extra_sans ]] && sans="$sans,$extra_sans"
  ext=$(mktemp)
  trap 'rm -f "$ext"' EXIT
  printf '%s\n' \
    "basicConstraints=critical,CA:FALSE" \
    "keyUsage=critical,digitalSignature,keyEncipherment" \
    "extendedKeyUsage=serverAuth,clientAuth" \
    "subjectAltName=$sans" >"$ext"
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$out/$cn.key" 2>/dev/null
  openssl req -new -key "$out/$cn.key" -subj "/O=stereo-follow/CN=$cn" -out "$out/$cn.csr"
  openssl x509 -req -in "$out/$cn.csr" -CA "$out/ca.pem" -CAkey "$out/ca.key" \
    -CAcreateserial -days "$days" -sha256 -extfile "$ext" -out "$out/$cn.pem" 2>/dev/null
  rm -f "$out/$cn.csr" "$ext"
  chmod 0600 "$out/$cn.key"
  echo "make-certs: $out/$cn.pem (CN=$cn, $sans)"
done
chmod 0600 "$out/ca.key"
