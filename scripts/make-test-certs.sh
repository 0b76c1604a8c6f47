#!/usr/bin/env bash
# make-test-certs.sh DIR [--san SAN]... : a TEST certificate authority and one certificate per
# process identity of dp-hil, for `--secure DIR` (Zenoh mutual TLS + access control).
#
#   DIR/ca.pem                            the test CA's certificate
#   DIR/<name>.pem, DIR/<name>-key.pem    CN=<name>, signed by the CA, for each of
#                                         controller plant bridge recorder operator
#   DIR/unauthorised.pem (+ -key)         signed by the CA, CN=unauthorised: no policy allows it
#   DIR/intruder.pem (+ -key)             CN=controller but signed by another CA: a peer that
#                                         must not get in at all
#   DIR/router/                           ca.pem, router.pem, router-key.pem (CN=router): the
#                                         router's own folder (hil router --secure DIR/router)
#   DIR/private/                          ca-key.pem (it signs: keep it off the vehicle) and
#                                         other-ca/ (the intruder's CA)
#
# So `--secure DIR` gives a service neither the CA's key nor the router's; the router identity
# is for the router only (a files-only rule: keep DIR/router and DIR/private where no service
# runs). A DIR made by an older version of this script is moved to this layout.
#
# Every leaf certificate is for both TLS roles (a Zenoh peer listens and connects), EC P-256,
# valid 825 days, with subjectAltName localhost, 127.0.0.1 and ::1 plus each --san given
# (e.g. --san IP:192.168.2.2 --san DNS:topside.local for a two-machine setup: the name a peer
# dials must be in the listener's certificate).
#
# Idempotent: files that exist and still verify against their CA are kept; anything missing or
# not matching is (re)made. Prints what it made and what it kept. Needs openssl.
set -euo pipefail

usage() { echo "usage: $0 DIR [--san IP:ADDR|DNS:NAME]..." >&2; exit 2; }
[[ $# -ge 1 ]] || usage
dir=$1; shift
sans="DNS:localhost,IP:127.0.0.1,IP:::1"
while [[ $# -gt 0 ]]; do
    case $1 in
        --san) [[ $# -ge 2 ]] || usage; sans="$sans,$2"; shift 2 ;;
        *) usage ;;
    esac
done
command -v openssl >/dev/null || { echo "$0: openssl not found on PATH" >&2; exit 1; }

umask 077
mkdir -p "$dir/private/other-ca" "$dir/router"
# the older layout kept every key in DIR itself: move the CA's and the router's out of it
move() {
    if [[ -e $1 ]]; then
        if [[ -e $2 ]]; then rm -f "$1"; else mv "$1" "$2"; fi
        echo "moved $1 to $2"
    fi
}
move "$dir/ca-key.pem" "$dir/private/ca-key.pem"
move "$dir/router.pem" "$dir/router/router.pem"
move "$dir/router-key.pem" "$dir/router/router-key.pem"
move "$dir/other-ca/ca.pem" "$dir/private/other-ca/ca.pem"
move "$dir/other-ca/ca-key.pem" "$dir/private/other-ca/ca-key.pem"
rmdir "$dir/other-ca" 2>/dev/null || true
days=825
ext=$(mktemp)
trap 'rm -f "$ext" "$dir"/*.csr "$dir"/router/*.csr' EXIT
cat >"$ext" <<EOF
[leaf]
basicConstraints = critical,CA:FALSE
keyUsage = critical,digitalSignature,keyEncipherment
extendedKeyUsage = serverAuth,clientAuth
subjectAltName = $sans
subjectKeyIdentifier = hash
authorityKeyIdentifier = keyid,issuer
[ca]
basicConstraints = critical,CA:TRUE,pathlen:0
keyUsage = critical,keyCertSign,cRLSign
subjectKeyIdentifier = hash
EOF

# make_ca CERT KEY CN: CERT (.pem) + KEY (.pem), unless both exist and the cert is a CA.
make_ca() {
    local p=$1 k=$2 cn=$3
    if [[ -s $p.pem && -s $k.pem ]] && openssl x509 -in "$p.pem" -noout -ext basicConstraints 2>/dev/null | grep -q "CA:TRUE"; then
        echo "kept  $p.pem (CA, CN=$cn)"
        return
    fi
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$k.pem" 2>/dev/null
    openssl req -x509 -new -key "$k.pem" -subj "/O=dp-hil test/CN=$cn" -days $days -sha256 \
        -config "$ext" -extensions ca -out "$p.pem" 2>/dev/null
    echo "made  $p.pem (CA, CN=$cn) and its key $k.pem"
    remade_ca=1
}

# make_leaf PREFIX CN CA_CERT CA_KEY: PREFIX.pem + PREFIX-key.pem signed by the CA.
make_leaf() {
    local p=$1 cn=$2 ca=$3 cakey=$4
    if [[ $remade_ca -eq 0 && -s $p.pem && -s $p-key.pem ]] \
        && openssl verify -CAfile "$ca.pem" "$p.pem" >/dev/null 2>&1 \
        && [[ "$(openssl x509 -in "$p.pem" -noout -subject -nameopt multiline | sed -n 's/^ *commonName *= *//p')" == "$cn" ]] \
        && [[ "$(openssl x509 -in "$p.pem" -noout -pubkey)" == "$(openssl pkey -in "$p-key.pem" -pubout 2>/dev/null)" ]]; then
        echo "kept  $p.pem (CN=$cn, issuer ${ca#"$dir"/}.pem)"
        return
    fi
    openssl genpkey -algorithm EC -pkeyopt ec_paramgen_curve:P-256 -out "$p-key.pem" 2>/dev/null
    openssl req -new -key "$p-key.pem" -subj "/O=dp-hil test/CN=$cn" -out "$p.csr" 2>/dev/null
    openssl x509 -req -in "$p.csr" -CA "$ca.pem" -CAkey "$cakey.pem" -set_serial "0x$(openssl rand -hex 16)" \
        -days $days -sha256 -extfile "$ext" -extensions leaf -out "$p.pem" 2>/dev/null
    rm -f "$p.csr"
    echo "made  $p.pem (CN=$cn, issuer ${ca#"$dir"/}.pem) and its key $p-key.pem"
}

remade_ca=0
make_ca "$dir/ca" "$dir/private/ca-key" "dp-hil test CA"
# The leaves are remade when the subjectAltName list changed since the last run.
if [[ "$(cat "$dir/.sans" 2>/dev/null)" != "$sans" ]]; then
    [[ -e $dir/.sans ]] && echo "subjectAltName changed to $sans: remaking the certificates"
    remade_ca=1
fi
for name in controller plant bridge recorder operator unauthorised; do
    make_leaf "$dir/$name" "$name" "$dir/ca" "$dir/private/ca-key"
done
make_leaf "$dir/router/router" "router" "$dir/ca" "$dir/private/ca-key"
cp "$dir/ca.pem" "$dir/router/ca.pem"
remade_other=$remade_ca
remade_ca=0
make_ca "$dir/private/other-ca/ca" "$dir/private/other-ca/ca-key" "some other CA"
[[ $remade_other -eq 1 ]] && remade_ca=1
make_leaf "$dir/intruder" "controller" "$dir/private/other-ca/ca" "$dir/private/other-ca/ca-key"
echo "$sans" >"$dir/.sans"
chmod 644 "$dir"/*.pem "$dir"/router/*.pem "$dir"/private/other-ca/ca.pem
chmod 600 "$dir"/*-key.pem "$dir"/router/*-key.pem "$dir"/private/*-key.pem "$dir"/private/other-ca/*-key.pem
echo "certificates in $dir: use --secure $dir (each process picks DIR/<role>.pem; --identity NAME overrides);"
echo "the router: --secure $dir/router; the CA's key is in $dir/private (keep it off the vehicle)"
