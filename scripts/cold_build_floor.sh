#!/usr/bin/env bash
# The cold build's floor (issue 30): the mission's named dependencies alone (zenoh, zenoh-ext,
# iceoryx2, nalgebra, candle-core, candle-nn, tokenizers, serde, tokio), with the workspace's
# features, profile, patch and Cargo.lock, and not one line of PoseRefer, built cold.
#
#   bash scripts/cold_build_floor.sh [WORK_DIR]
#
# Prints the build's wall time and the unit-seconds of its cargo-timing report. Compare it with
# a cold first command measured in the same sitting: what the floor takes, no cut to our own
# crates can win back.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
if [ $# -ge 1 ]; then
    work=$1
else
    # A target of about 1.2 GB: removed at the end unless a directory was given to keep it.
    work=$(mktemp -d)
    trap 'rm -rf "$work"' EXIT
fi
rm -rf "$work/floor" && mkdir -p "$work/floor/src"
sed "s#VENDOR#$root/vendor#" "$root/docs/results/cold-build-2026-12-24-floor/Cargo.toml" \
    > "$work/floor/Cargo.toml"
cp "$root/Cargo.lock" "$work/floor/"
echo 'fn main() {}' > "$work/floor/src/main.rs"
cd "$work/floor"
start=$(date +%s.%N)
cargo build --release --timings 2> build.log
end=$(date +%s.%N)
python3 - "$start" "$end" target/cargo-timings/cargo-timing.html <<'PY'
import json, re, sys
start, end, html = float(sys.argv[1]), float(sys.argv[2]), open(sys.argv[3]).read()
units = json.loads(re.search(r"const UNIT_DATA = (\[.*?\]);", html, re.S).group(1))
busy = sum(u["duration"] for u in units)
print(json.dumps({"wall_s": round(end - start, 1), "units": len(units),
                  "unit_seconds": round(busy, 1), "cores_busy": round(busy / (end - start), 2)}))
PY
