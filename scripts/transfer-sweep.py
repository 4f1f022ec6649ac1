#!/usr/bin/env python3
"""Transfer sweep: steps to the requirement from a lifelong run's shared models (MODELS, default ll5/models,
from `lfrl lifelong --seeds 5 --recipe paper --out ll5`): env2 from 1G, env3 from 2G, env4 from 3G, test1-3
from 4G, 100,000 steps each, a miss counted as the budget.
usage: scripts/transfer-sweep.py NAME SEEDS [lfrl transfer flags..] [-- TOML with \\n for newlines]
example: scripts/transfer-sweep.py e0 1,2,3 --start-e 0
environment: LFRL (the binary), MODELS (the shared models' folder), RECIPE (paper, the default, or lfrl), PAR (runs at once),
BUDGET (steps per run, default 100000), ONLY (comma-separated arenas to run, e.g. test1,test2,test3 with BUDGET=250000
for Table 1's shared-model row)"""
import json, os, subprocess, sys, concurrent.futures as cf
BIN = os.environ.get("LFRL", "target/release/lfrl")
MODELS = os.environ.get("MODELS", "ll5/models")
BUDGET = int(os.environ.get("BUDGET", "100000"))
name, seeds = sys.argv[1], [int(s) for s in sys.argv[2].split(",")]
rest = sys.argv[3:]
toml = None
if "--" in rest:
    i = rest.index("--"); toml = rest[i+1]; rest = rest[:i]
out = f"sweep/{name}"; os.makedirs(out, exist_ok=True)
cfg = []
if toml:
    open(f"{out}/config.toml", "w").write(toml.replace("\\n", "\n")); cfg = ["--config", f"{out}/config.toml"]
pairs = [("env2", 1), ("env3", 2), ("env4", 3), ("test1", 4), ("test2", 4), ("test3", 4)]
if os.environ.get("ONLY"):
    pairs = [p for p in pairs if p[0] in os.environ["ONLY"].split(",")]
def one(job):
    env, g, s = job
    tag = f"{env}-s{s}"
    cmd = [BIN, "transfer", "--from", f"{MODELS}/shared-{g}G-s{s}.st", "--env", env, "--steps", str(BUDGET), "--seed", str(s),
           "--stop-at-requirement", "--json", "--threads", "1", "--eval-episodes", "0", "--out", f"{out}/{tag}.st",
           "--run-dir", f"{out}/run-{tag}", "--force", "-q", "--recipe", os.environ.get("RECIPE", "paper")] + rest + cfg
    r = subprocess.run(["nice", "-n", "5"] + cmd, capture_output=True, text=True)
    if r.returncode != 0:
        return (env, s, None, r.stderr[-500:])
    row = json.loads(r.stdout)[0]
    return (env, s, row["steps_to_requirement"], row["last20_return"])
jobs = [(e, g, s) for (e, g) in pairs for s in seeds]
with cf.ThreadPoolExecutor(int(os.environ.get("PAR", "2"))) as ex:
    res = list(ex.map(one, jobs))
table = {}
for env, s, steps, extra in res:
    if steps is None and isinstance(extra, str):
        print("ERROR", env, s, extra); continue
    table.setdefault(env, []).append(steps if steps is not None else BUDGET)
line = [name]
tot = 0
for env, _ in pairs:
    v = table.get(env, [])
    m = sum(v) / max(1, len(v)); tot += m
    miss = sum(1 for x in res if x[0] == env and x[2] is None)
    line.append(f"{env} {m:8.0f}" + (f" ({miss} miss)" if miss else ""))
line.append(f"sum {tot:8.0f}")
print(" | ".join(line))
json.dump(res, open(f"{out}/results.json", "w"))
open("sweep/summary.txt", "a").write(" | ".join(line) + f"  seeds={seeds} flags={rest} toml={toml!r}\n")
