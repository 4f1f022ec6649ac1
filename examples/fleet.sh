#!/usr/bin/env bash
# The paper's "4 robots, cloud servers" example, asynchronous, on a real S3 server.
#
# Starts a local S3 server (moto, on 127.0.0.1 at a free port), one `lfrl cloud run` (Algorithm 1:
# it checks the store every EVERY and evolves when a private is pending) and four robots, in env1
# .. env4, started STAGGER seconds apart. Each robot is a separate process that shares nothing but
# the store: it downloads the latest shared model (if any), trains from it and uploads its private
# model, in one command:
#
#     lfrl train --env envN --init s3://fleet/lab@latest --upload s3://fleet/lab --robot robotN
#
# When every private is fused, it stops the cloud, prints `lfrl cloud status`, downloads the latest
# generation and (unless TRANSFER=0) transfers it into test1..test3, as `lfrl reproduce table1`
# does with its shared 4G model.
#
#     examples/fleet.sh [OUT]        # default OUT: fleet (overwritten)
#
# Settings (environment): STEPS (each robot's budget, default 100000, as `lfrl lifelong`),
# TEST_STEPS (the transfer runs' budget, default 250000), STAGGER (seconds between robot starts,
# default 25: about one robot's training and one fusion), EVERY (the cloud's check interval, default 2s), SAMPLES (fusion samples, default
# the paper's 50000), ADMIT_EPISODES (the cloud's admission episodes per private, default 20; 0
# fuses every private untested, for budgets too small to learn), TRANSFER (1 or 0), LFRL (the binary; default: target/release/lfrl, built if
# missing). Needs moto: `python3 -m pip install "moto[server]"`.
set -euo pipefail

ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT=${1:-fleet}
STEPS=${STEPS:-100000}
TEST_STEPS=${TEST_STEPS:-250000}
STAGGER=${STAGGER:-25}
EVERY=${EVERY:-2s}
ADMIT_EPISODES=${ADMIT_EPISODES:-20}
SAMPLES=${SAMPLES:-50000}
TRANSFER=${TRANSFER:-1}
LFRL=${LFRL:-$ROOT/target/release/lfrl}
if [[ ! -x $LFRL ]]; then
    (cd "$ROOT" && cargo build --release --quiet -p lfrl-cli)
fi
command -v moto_server > /dev/null || { echo "fleet.sh: moto_server not found: python3 -m pip install \"moto[server]\"" >&2; exit 1; }

rm -rf "$OUT"
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)

# A local S3 server on a free port, stopped when the script ends.
PORT=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
moto_server -H 127.0.0.1 -p "$PORT" > "$OUT/s3.log" 2>&1 &
S3_PID=$!
CLOUD_PID=
cleanup() {
    [[ -n $CLOUD_PID ]] && kill "$CLOUD_PID" 2> /dev/null || true
    kill "$S3_PID" 2> /dev/null || true
}
trap cleanup EXIT
python3 - "$PORT" << 'EOF'
import sys, time, urllib.request
url = f"http://127.0.0.1:{sys.argv[1]}/fleet"
for _ in range(300):
    try:
        urllib.request.urlopen(urllib.request.Request(url, method="PUT"), timeout=2)
        break
    except OSError:
        time.sleep(0.1)
else:
    sys.exit("fleet.sh: the S3 server did not start")
EOF
export AWS_ACCESS_KEY_ID=fleet AWS_SECRET_ACCESS_KEY=fleet-secret AWS_REGION=us-east-1
export AWS_ENDPOINT_URL=http://127.0.0.1:$PORT AWS_ALLOW_HTTP=true
STORE=s3://fleet/lab
echo "store $STORE on a local S3 server at 127.0.0.1:$PORT; logs in $OUT"

# The cloud: Algorithm 1's loop.
"$LFRL" cloud run --store "$STORE" --every "$EVERY" --samples "$SAMPLES" --admit-episodes "$ADMIT_EPISODES" > "$OUT/cloud.log" 2>&1 &
CLOUD_PID=$!

# Four robots at staggered times, each its own process.
ROBOTS=()
for i in 1 2 3 4; do
    (
        sleep $(((i - 1) * STAGGER))
        echo "robot$i starts in env$i"
        "$LFRL" train --env "env$i" --steps "$STEPS" --seed "$i" --robot "robot$i" \
            --init "$STORE@latest" --upload "$STORE" --run-dir "$OUT/robot$i" --quiet \
            > "$OUT/robot$i.log" 2>&1
        echo "robot$i done: $(grep -h -i 'upload' "$OUT/robot$i.log" | tail -1)"
    ) &
    ROBOTS+=($!)
done
for pid in "${ROBOTS[@]}"; do
    wait "$pid"
done

# Wait until the cloud has fused every private, then stop it (SIGTERM: it finishes its check).
for _ in $(seq 600); do
    pending=$("$LFRL" cloud status --store "$STORE" --json | python3 -c 'import json, sys; print(len(json.load(sys.stdin)["pending"]))')
    [[ $pending == 0 ]] && break
    sleep 0.5
done
kill -TERM "$CLOUD_PID"
wait "$CLOUD_PID" || true
CLOUD_PID=
echo
cat "$OUT/cloud.log"
echo
"$LFRL" cloud status --store "$STORE"
"$LFRL" download --store "$STORE" --generation latest --out "$OUT/shared-latest.st"

if [[ $TRANSFER == 1 ]]; then
    echo
    echo "the latest generation, transferred into test1..test3 (parameter transfer, seed 1):"
    "$LFRL" transfer --from "$OUT/shared-latest.st" --env test1,test2,test3 --steps "$TEST_STEPS" --seed 1 \
        --out "$OUT/transfer/" --run-dir "$OUT/transfer-run" --quiet
fi
