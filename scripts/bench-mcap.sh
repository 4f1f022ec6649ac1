#!/usr/bin/env bash
# Training throughput with and without recording: `lfrl train` in env4 (ROBOTIS stage 4) plain,
# with `--mcap` at its default sampling (every 50th episode step by step), with
# `--mcap-every 1` (every episode), and with `--live` and no client connected. Each figure is
# the training's own steps/s (summary.json's `steps_per_s`: the training loop with the episode
# CSV, progress and recording, not the final evaluation nor writing the file), the median of
# RUNS runs, interleaved so that a slower phase of the machine hits every variant alike.
#
#   scripts/bench-mcap.sh                 # builds target/release/lfrl first
#   STEPS=250000 RUNS=5 scripts/bench-mcap.sh
#   VARIANTS="plain mcap-every-1" LFRL=/other/lfrl scripts/bench-mcap.sh   # some variants, another binary
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-3}
STEPS=${STEPS:-100000}
ENV=${ENV:-env4}
if [ -z "${LFRL:-}" ]; then
    cargo build --release --quiet -p lfrl-cli
    LFRL=$PWD/target/release/lfrl
fi
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')

declare -A FLAGS=(
    [plain]=""
    [mcap]="--mcap"
    [mcap-every-1]="--mcap --mcap-every 1"
    [live]="--live 127.0.0.1:$PORT"
)
# shellcheck disable=SC2206
VARIANTS=(${VARIANTS:-plain mcap mcap-every-1 live})
for run in $(seq 1 "$RUNS"); do
    for variant in "${VARIANTS[@]}"; do
        dir="$WORK/$variant-$run"
        # shellcheck disable=SC2086
        "$LFRL" train --env "$ENV" --steps "$STEPS" --seed 1 --eval-episodes 0 -q --run-dir "$dir" ${FLAGS[$variant]} >/dev/null 2>>"$WORK/stderr"
        python3 -c 'import json,sys; print(json.load(open(sys.argv[1]))[0]["steps_per_s"])' "$dir/summary.json" >>"$WORK/$variant.sps"
        if [ -f "$dir/run.mcap" ]; then stat -c %s "$dir/run.mcap" >>"$WORK/$variant.bytes"; fi
    done
done

median() { sort -g "$1" | awk '{v[NR] = $1} END {print v[int((NR + 1) / 2)]}'; }
base=$(median "$WORK/plain.sps")
echo "lfrl train --env $ENV --steps $STEPS, median of $RUNS runs"
printf '%-14s %10s %8s %12s\n' variant steps/s ratio mcap_bytes
for variant in "${VARIANTS[@]}"; do
    sps=$(median "$WORK/$variant.sps")
    bytes=-
    if [ -f "$WORK/$variant.bytes" ]; then bytes=$(median "$WORK/$variant.bytes"); fi
    printf '%-14s %10.0f %7.1f%% %12s\n' "$variant" "$sps" "$(awk -v a="$sps" -v b="$base" 'BEGIN {print 100 * a / b}')" "$bytes"
done
