#!/bin/bash
# Gather the shards of examples/slurm/lifelong.sbatch: the tables, CSV files and pictures of
# the whole experiment from what the store holds, labelled partial (naming the missing shards)
# when some task did not record its seeds. Submit with the array job's id:
#   sbatch --dependency=afterany:<id> --export=ALL,ARRAY_JOB_ID=<id> examples/slurm/collect.sbatch
#SBATCH --job-name=lfrl-collect
#SBATCH --cpus-per-task=1
#SBATCH --time=00:20:00

set -euo pipefail
source "${LFRL_S3_ENV:-$HOME/.lfrl-s3.env}"
STORE=${LFRL_STORE:-s3://lfrl-experiments/lifelong-$ARRAY_JOB_ID}
FLAGS=(--seeds 5 --steps 100000 -q)

lfrl lifelong "${FLAGS[@]}" --collect --shards 5 --store "$STORE" --out "runs/lifelong-$ARRAY_JOB_ID/collected"
