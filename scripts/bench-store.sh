#!/usr/bin/env bash
# Whole-process time of `lfrl upload` and `lfrl download` of a 64-64 model against a local S3
# server (moto on 127.0.0.1), median of RUNS runs each. Needs moto_server on PATH
# (`python3 -m pip install "moto[server]"`) and curl.
#
#   scripts/bench-store.sh            # builds target/release/lfrl first
#   RUNS=50 scripts/bench-store.sh
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${RUNS:-20}
cargo build --release --quiet -p lfrl-cli
LFRL=$PWD/target/release/lfrl
WORK=$(mktemp -d)
PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
moto_server -H 127.0.0.1 -p "$PORT" >"$WORK/moto.log" 2>&1 &
MOTO=$!
trap 'kill $MOTO; rm -rf "$WORK"' EXIT
until curl -s --max-time 2 -o /dev/null "http://127.0.0.1:$PORT/"; do sleep 0.1; done
curl -sf --max-time 10 -X PUT "http://127.0.0.1:$PORT/bench" >/dev/null

export AWS_ACCESS_KEY_ID=bench AWS_SECRET_ACCESS_KEY=bench AWS_REGION=us-east-1
export AWS_ENDPOINT_URL=http://127.0.0.1:$PORT AWS_ALLOW_HTTP=true
STORE=s3://bench/lab
cd "$WORK"
# 64-64 privates (300 steps each; different seeds, different tensors), and 1G evolved from the
# first one.
for seed in $(seq 0 "$RUNS"); do
    "$LFRL" train --env env1 --steps 300 --seed "$seed" --eval-episodes 0 -q --out "m$seed.st" --run-dir "r$seed" >/dev/null
done
"$LFRL" upload m0.st --store "$STORE" >/dev/null
"$LFRL" cloud evolve --store "$STORE" --samples 2000 --epochs 5 >/dev/null
"$LFRL" download --store "$STORE" --out shared.st >/dev/null
echo "model files: $(stat -c %s m0.st) bytes (private), $(stat -c %s shared.st) bytes (shared); $RUNS runs each"

# Milliseconds of each run of a command, whole process (fork, exec, parse, open, requests, exit).
time_runs() {
    for i in $(seq 1 "$RUNS"); do
        command=${1//\{i\}/$i}
        start=$(date +%s%N)
        $command >/dev/null
        end=$(date +%s%N)
        echo $(((end - start) / 1000))
    done | sort -n | awk -v c="$1" '{a[NR] = $1} END {printf "%6.1f ms median (min %.1f, max %.1f)  %s\n", a[int((NR + 1) / 2)] / 1000, a[1] / 1000, a[NR] / 1000, c}'
}
time_runs "$LFRL upload m{i}.st --store $STORE"             # new private each run
time_runs "$LFRL upload m0.st --store $STORE"               # already there
time_runs "$LFRL download --store $STORE --out out.st"      # latest (1G)
