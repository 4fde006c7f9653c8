#!/usr/bin/env bash
# The pipeline as processes (issue 6's performance targets):
#  1. the whole stand-in through `poserefer launch launch/local.toml` at --speed 0, timed
#     (target: under 60 s on 2 cores);
#  2. real time (--speed 1) over RECORDINGS recordings, with `poserefer observe` beside it:
#     each decision's delay after the last frame its windows need (target: p99 at most 20 ms).
# Every stage prints its own latency percentiles and throughput on exit (in the logs' dir).
# usage: scripts/bench_pipeline.sh BUNDLE [DATA] [RECORDINGS] [OUT]
set -euo pipefail
BUNDLE=${1:?usage: scripts/bench_pipeline.sh BUNDLE [DATA] [RECORDINGS] [OUT]}
DATA=${2:-data/standin}
RECS=${3:-2}
OUT=${4:-target/bench-pipeline}
BIN=${POSEREFER_BIN_DIR:-target/release}
mkdir -p "$OUT"
ns="bench$$"
start=$(date +%s.%N)
"$BIN/poserefer" launch launch/local.toml --pipeline "${ns}a" --data "$DATA" --bundle "$BUNDLE" \
  --speed 0 --until-done --decisions-out "$OUT/speed0.jsonl" --log-dir "$OUT/speed0.logs" \
  > "$OUT/speed0.out" 2> "$OUT/speed0.err"
end=$(date +%s.%N)
echo "speed 0, whole dataset: $(wc -l < "$OUT/speed0.jsonl") decisions in $(echo "$end - $start" | bc) s (launch to last decision, stages' start-up included)"
grep '"stage"' "$OUT/speed0.out" || true
"$BIN/poserefer" launch launch/local.toml --pipeline "${ns}b" --data "$DATA" --bundle "$BUNDLE" \
  --speed 1 --until-done --set pose-replay.recordings="$RECS" --set speech-replay.recordings="$RECS" \
  --decisions-out "$OUT/speed1.jsonl" --log-dir "$OUT/speed1.logs" > "$OUT/speed1.out" 2> "$OUT/speed1.err" &
launch=$!
POSEREFER_PIPELINE="${ns}b" "$BIN/poserefer" observe --duration 3600 --out "$OUT/observe.json" > /dev/null 2>&1 &
observe=$!
wait "$launch"
kill -INT "$observe" 2> /dev/null || true
wait "$observe" || true
echo "speed 1, $RECS recordings: $(cat "$OUT/observe.json")"
grep '"stage"' "$OUT/speed1.out" || true
