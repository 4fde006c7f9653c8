#!/usr/bin/env bash
# The TLS race's stress test (eclipse-zenoh/zenoh#2557): builds scripts/tls-race twice, against
# the published zenoh-link-tls and against the patched copy in vendor/, and runs each for
# RUNS times for SECONDS with SIZE-byte messages both ways over one mutual-TLS link on loopback.
#
#   bash scripts/tls_race.sh [RUNS] [SECONDS] [SIZE]      # 3, 120 and 1000000 by default
#
# Each run's output is in runs/tls-race/<variant>-<run>.{out,err}; its exit status says whether
# it was clean (0), lost or corrupted messages (1), or crashed (a signal: 128 + its number).
# Needs the workspace built (`poserefer certs` makes the link's certificates).
set -u
here=$(cd "$(dirname "$0")/.." && pwd)
runs=${1:-3}
secs=${2:-120}
size=${3:-1000000}
out=$here/runs/tls-race
mkdir -p "$out"
poserefer=$here/target/release/poserefer
[ -x "$poserefer" ] || { echo "build the workspace first (cargo build --release)"; exit 2; }
"$poserefer" certs --out "$out/certs" --name p1 --name p2 > /dev/null || exit 2
cd "$here/scripts/tls-race"
for variant in published patched; do
  patch=()
  if [ "$variant" = patched ]; then
    patch=(--config "patch.crates-io.zenoh-link-tls.path=\"$here/vendor/zenoh-link-tls\"")
  fi
  cargo build --release "${patch[@]}" --target-dir "$here/target/tls-race-$variant" \
    > "$out/$variant.build" 2>&1 || { echo "$variant: build failed ($out/$variant.build)"; exit 2; }
  grep -o "zenoh-link-tls v[0-9.]*[^)]*)*" "$out/$variant.build" | head -1
  for run in $(seq "$runs"); do
    port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
    start=$(date +%s)
    "$here/target/tls-race-$variant/release/tls-race" "$out/certs" "$secs" "$size" "$port" \
      > "$out/$variant-$run.out" 2> "$out/$variant-$run.err"
    rc=$?
    echo "$variant run $run: exit $rc after $(( $(date +%s) - start )) s; $(grep -m1 -o 'memory allocation of [0-9]* bytes failed\|Segmentation fault\|panicked at [^ ]*' "$out/$variant-$run.err")"
    grep "^{" "$out/$variant-$run.out"
    echo "  Zenoh closed the transport $(grep -c "Closing transport" "$out/$variant-$run.out") times"
  done
done
