#!/usr/bin/env bash
# Times generating the default stand-in dataset and loading + validating it (issue 2's
# performance figures). Usage: scripts/bench_data.sh [RUNS]. Prints the median of RUNS runs.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=${1:-5}
cargo build --release -q -p poserefer-cli
bin=target/release/poserefer
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
median() { sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
now() { date +%s.%N; }
gen=(); chk=(); cold=()
for i in $(seq "$runs"); do
  rm -rf "$dir/d"
  t0=$(now); "$bin" synth --out "$dir/d" --seed 0 2>/dev/null; t1=$(now)
  gen+=("$(awk "BEGIN{print $t1 - $t0}")")
  # First check trains the gesture forests and caches the tiers; the second only loads and validates.
  t0=$(now); "$bin" data check "$dir/d" >/dev/null; t1=$(now)
  cold+=("$(awk "BEGIN{print $t1 - $t0}")")
  t0=$(now); "$bin" data check "$dir/d" >/dev/null; t1=$(now)
  chk+=("$(awk "BEGIN{print $t1 - $t0}")")
done
printf 'runs: %s, cores: %s\n' "$runs" "$(nproc)"
printf 'synth (default dataset, %s):        median %.2f s\n' "$(du -sh "$dir/d" | cut -f1)" "$(printf '%s\n' "${gen[@]}" | median)"
printf 'data check, first (trains tiers):  median %.2f s\n' "$(printf '%s\n' "${cold[@]}" | median)"
printf 'data check, load + validate:       median %.2f s\n' "$(printf '%s\n' "${chk[@]}" | median)"
