#!/usr/bin/env bash
# Installs one node's TLS folder (made by deploy/tls/make-certs.sh: ca.pem,
# <name>.pem, <name>.key) where the shipped secure configs read it, readable
# by the service user of the shipped systemd units and by nobody else.
#
# Usage (as root, on the node): deploy/tls/install-node.sh NODE_DIR [DEST] [--owner USER]
#   NODE_DIR  e.g. tls/robot-agent-p3at-1 (copied from the machine holding the CA;
#             it holds no CA key)
#   DEST      default /etc/stereo-follow/tls
#   --owner   the user the node's service runs as; default stereo-follow (User= of
#             deploy/systemd/*.service)
# Result: DEST mode 0750 root:<owner's group>; certificates 0644; the key 0600 owned
# by <owner>. A CA key in NODE_DIR is refused: it never belongs on a node.
set -euo pipefail
umask 077

die() { echo "install-node: $*" >&2; exit 2; }

src=""
dest=/etc/stereo-follow/tls
owner=stereo-follow
positional=()
while [[ $# -gt 0 ]]; do
  case $1 in
    --owner) [[ $# -ge 2 ]] || die "--owner needs a user"; owner=$2; shift 2 ;;
    -h | --help) sed -n '2,14p' "$0"; exit 0 ;;
    -*) die "unknown option $1" ;;
    *) positional+=("$1"); shift ;;
  esac
done
[[ ${#positional[@]} -ge 1 && ${#positional[@]} -le 2 ]] || die "usage: $0 NODE_DIR [DEST] [--owner USER]"
src=${positional[0]}
[[ ${#positional[@]} -eq 2 ]] && dest=${positional[1]}
[[ -d $src ]] || die "$src is not a folder"
[[ ! -e $src/ca.key ]] || die "$src holds the CA key: install a node folder (make-certs.sh OUT/<CN>), never OUT/ca"
[[ -f $src/ca.pem ]] || die "$src/ca.pem missing"
id "$owner" >/dev/null 2>&1 || die "no user $owner (useradd --system ... $owner, docs/deploy.md)"
group=$(id -gn "$owner")

shopt -s nullglob
keys=("$src"/*.key)
[[ ${#keys[@]} -eq 1 ]] || die "$src must hold exactly one private key, found ${#keys[@]}"
key=${keys[0]}
cert=${key%.key}.pem
[[ -f $cert ]] || die "$cert missing beside $key"

# The folder above (/etc/stereo-follow) must let the service user through too.
parent=$(dirname "$dest")
[[ -d $parent ]] || install -d -m 0750 -o root -g "$group" "$parent"
install -d -m 0750 -o root -g "$group" "$dest"
install -m 0644 -o root -g root "$src/ca.pem" "$cert" "$dest/"
install -m 0600 -o "$owner" -g "$group" "$key" "$dest/"
echo "install-node: $dest/{ca.pem,$(basename "$cert"),$(basename "$key")} (key 0600 $owner)"
