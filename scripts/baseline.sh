#!/usr/bin/env bash
# Train env1..env4 and test1..test3 from scratch with the default settings over several seeds, evaluate each
# model on 100 episodes and print a Markdown table: steps and wall time to the score
# requirement, success rate, SPL and score.
#   scripts/baseline.sh [SEEDS (default "1 2 3")] [ARENAS (default env1,env2,env3,env4,test1,test2,test3)]
set -euo pipefail
seeds=${1:-1 2 3}
arenas=${2:-env1,env2,env3,env4,test1,test2,test3}
out=${OUT:-runs/baseline}
lfrl=${LFRL:-target/release/lfrl}
[[ -x $lfrl ]] || cargo build --release
mkdir -p "$out"
for seed in $seeds; do
  "$lfrl" train --env "$arenas" --seed "$seed" --run-dir "$out/seed$seed" --out "$out/seed$seed" --quiet --json \
    > "$out/seed$seed.json"
done
python3 - "$out" $seeds <<'PY'
import json, statistics, sys
out, seeds = sys.argv[1], sys.argv[2:]
rows = {}
for seed in seeds:
    for r in json.load(open(f"{out}/seed{seed}.json")):
        rows.setdefault(r["arena"], []).append(r)
def cell(values, fmt):
    values = [v for v in values if v is not None]
    if not values:
        return "not met"
    m = statistics.mean(values)
    s = statistics.stdev(values) if len(values) > 1 else 0.0
    return f"{m:{fmt}} ± {s:{fmt}}"
print("| arena | requirement | met | steps to requirement | wall s to requirement | success | SPL | score | train wall s |")
print("|---|---|---|---|---|---|---|---|---|")
for arena, rs in rows.items():
    met = sum(r["steps_to_requirement"] is not None for r in rs)
    print(f"| {arena} | {rs[0]['requirement']:.0f} | {met}/{len(rs)} "
          f"| {cell([r['steps_to_requirement'] for r in rs], '.0f')} "
          f"| {cell([r['wall_s_to_requirement'] for r in rs], '.1f')} "
          f"| {cell([r['eval']['success_rate'] for r in rs], '.2f')} "
          f"| {cell([r['eval']['spl'] for r in rs], '.2f')} "
          f"| {cell([r['eval']['mean_score'] for r in rs], '.0f')} "
          f"| {cell([r['wall_s'] for r in rs], '.1f')} |")
PY
