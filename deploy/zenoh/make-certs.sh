#!/usr/bin/env bash
# A private CA, a vehicle certificate and (for mutual TLS) station certificates for Zenoh TLS
# (deploy/zenoh/vehicle-tls.json5, station-tls.json5).
#   bash make-certs.sh OUT_DIR [HOST_NAME [IP [STATION ...]]]
#   e.g.  bash make-certs.sh /etc/bauv/zenoh bauv1.local 192.168.4.1 station1 station2
# An existing OUT_DIR/ca.key is reused, so stations can be added later with the same CA.
# Copy ca.pem (and STATION.pem + STATION.key) to each station; vehicle.key stays on the vehicle.
set -euo pipefail
out=${1:?usage: make-certs.sh OUT_DIR [HOST_NAME [IP [STATION ...]]]}
host=${2:-localhost}
ip=${3:-127.0.0.1}
shift $(( $# < 3 ? $# : 3 ))
mkdir -p "$out"
cd "$out"
if [[ ! -f ca.key ]]; then
  openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 3650 \
    -keyout ca.key -out ca.pem -subj "/CN=bauv-ca" 2>/dev/null
fi

# sign NAME EXT: NAME.key + NAME.pem signed by the CA, with the extensions in EXT
sign() {
  openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes \
    -keyout "$1.key" -out "$1.csr" -subj "/CN=$1" 2>/dev/null
  printf "%b" "$2" > "$1.ext"
  openssl x509 -req -in "$1.csr" -CA ca.pem -CAkey ca.key -CAcreateserial -days 3650 \
    -out "$1.pem" -extfile "$1.ext" 2>/dev/null
  chmod 600 "$1.key"
  rm -f "$1.csr" "$1.ext"
}

sign vehicle "subjectAltName=DNS:$host,IP:$ip\nbasicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
for station in "$@"; do
  sign "$station" "basicConstraints=CA:FALSE\nkeyUsage=digitalSignature\nextendedKeyUsage=clientAuth\n"
done
chmod 600 ca.key
rm -f ca.srl
echo "wrote $out/ca.pem, $out/vehicle.pem, $out/vehicle.key${*:+ and a certificate for: $*} (keep ca.key offline)"
