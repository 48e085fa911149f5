#!/usr/bin/env bash
# Makes the TLS material of a stereo-follow deployment with the openssl CLI:
# one private CA and, signed by it, one certificate per node. zenoh's access
# control (deploy/zenoh/secure/router.json5, written by make-acl.sh) keys on
# the certificate's common name, so the CN *is* the role:
#
#   router, router-*   a zenohd router every node dials: the only SERVER
#                      certificates (extendedKeyUsage serverAuth, and the
#                      subjectAltNames clients verify: localhost, 127.0.0.1, --san)
#   robot-agent-<id>   robot <id> only: may publish its frames/status, receive its
#                      targets/commands (one per robot)
#   perception-server  servers: may publish targets, receive frames
#   operator           operators and taps: may send commands, see everything
#   operator-console   the browser console's node: as operator
#   anything else      a client certificate the ACL gives no rights
# Every certificate but a router's is a CLIENT certificate (clientAuth only,
# no subjectAltName): a stolen robot key cannot pose as the router.
#
# Usage: deploy/tls/make-certs.sh OUT_DIR [--san SANS] [CN ...]
#   OUT_DIR   gets the CA in OUT_DIR/ca/ (ca.pem, ca.key: keep it on this
#             machine, ideally offline) and one folder per node, OUT_DIR/<CN>/,
#             holding exactly what that node needs in /etc/stereo-follow/tls:
#               ca.pem, <name>.pem, <name>.key
#             where <name> is the CN, except robot-agent-<id>, whose pair is
#             named robot-agent.{pem,key} (deploy/zenoh/secure/robot.json5 is
#             then the same file on every robot). No node folder holds the CA
#             key; install one on its node with deploy/tls/install-node.sh.
#   --san     extra subjectAltNames of the router certificates, e.g.
#             --san 'DNS:router.lan,IP:192.168.1.2' (clients dial the router
#             by an address that must be in its certificate)
#   CN ...    the certificates to make; default: router, perception-server,
#             operator, operator-console, robot-agent-p3at-1, robot-agent-p3at-2
#             (the fleet of the shipped router.json5)
# An existing CA in OUT_DIR/ca is reused, so more nodes can be added later
# (make-certs.sh DIR robot-agent-p3at-3); an existing certificate is never
# overwritten. Keys are ECDSA P-256 in PKCS#8, created mode 0600 (umask 077:
# never readable by others, not even for a moment); certificates are valid
# for 825 days.
set -euo pipefail
umask 077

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
    *)
      [[ $1 =~ ^[A-Za-z0-9][A-Za-z0-9._-]*$ && $1 != ca ]] || die "bad common name '$1'"
      names+=("$1"); shift ;;
  esac
done
[[ ${#names[@]} -gt 0 ]] ||
  names=(router perception-server operator operator-console robot-agent-p3at-1 robot-agent-p3at-2)

days=825
ca=$out/ca
mkdir -p "$ca"
chmod 0700 "$out" "$ca"

if [[ ! -f $ca/ca.pem ]]; then
  [[ ! -f $out/ca.pem ]] || die "$out/ca.pem is an old flat layout; move ca.pem and ca.key into $ca/ first"
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$ca/ca.key" 2>/dev/null
  openssl req -x509 -new -key "$ca/ca.key" -sha256 -days "$days" \
    -subj "/O=stereo-follow/CN=stereo-follow CA" \
    -addext "basicConstraints=critical,CA:TRUE,pathlen:0" \
    -addext "keyUsage=critical,keyCertSign,cRLSign" \
    -out "$ca/ca.pem"
  echo "make-certs: new CA $ca/ca.pem (its key $ca/ca.key stays here)"
fi
chmod 0600 "$ca/ca.key"
chmod 0644 "$ca/ca.pem"

ext=$(mktemp)
csr=$(mktemp)
trap 'rm -f "$ext" "$csr"' EXIT

for cn in "${names[@]}"; do
  case $cn in
    robot-agent-*) file=robot-agent ;;
    *) file=$cn ;;
  esac
  node=$out/$cn
  if [[ -f $node/$file.pem ]]; then
    echo "make-certs: $node/$file.pem exists, kept"
    continue
  fi
  mkdir -p "$node"
  chmod 0700 "$node"
  case $cn in
    router | router-*)
      sans="DNS:localhost,IP:127.0.0.1"
      [[ -n $extra_sans ]] && sans="$sans,$extra_sans"
      printf '%s\n' \
        "basicConstraints=critical,CA:FALSE" \
        "keyUsage=critical,digitalSignature" \
        "extendedKeyUsage=serverAuth" \
        "subjectAltName=$sans" >"$ext"
      what="router (serverAuth, $sans)"
      ;;
    *)
      printf '%s\n' \
        "basicConstraints=critical,CA:FALSE" \
        "keyUsage=critical,digitalSignature" \
        "extendedKeyUsage=clientAuth" >"$ext"
      what="client (clientAuth)"
      ;;
  esac
  openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$node/$file.key" 2>/dev/null
  chmod 0600 "$node/$file.key"
  openssl req -new -key "$node/$file.key" -subj "/O=stereo-follow/CN=$cn" -out "$csr"
  openssl x509 -req -in "$csr" -CA "$ca/ca.pem" -CAkey "$ca/ca.key" \
    -CAcreateserial -days "$days" -sha256 -extfile "$ext" -out "$node/$file.pem" 2>/dev/null
  cp "$ca/ca.pem" "$node/ca.pem"
  chmod 0644 "$node/$file.pem" "$node/ca.pem"
  echo "make-certs: $node/{ca.pem,$file.pem,$file.key} (CN=$cn, $what)"
done
