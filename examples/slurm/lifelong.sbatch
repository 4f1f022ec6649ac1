#!/bin/bash
# The paper's lifelong experiment (Fig. 6) over 5 seeds as a Slurm job array: one task per
# shard, every task on its own node, all sharing one S3 store. Submit with
#   sbatch examples/slurm/lifelong.sbatch
# and, once every task ended (or to see a partial view while some run), gather with
#   sbatch --dependency=afterany:<array job id> examples/slurm/collect.sbatch
#
# lfrl reads SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN and SLURM_ARRAY_TASK_COUNT itself: task
# ID - MIN + 1 is shard K of COUNT, and runs the seeds at positions K-1, K-1+COUNT, ..
# A task that Slurm requeues runs nothing it recorded; a seed it had half done is named.
#SBATCH --job-name=lfrl-lifelong
#SBATCH --array=1-5
#SBATCH --cpus-per-task=4
#SBATCH --time=04:00:00
#SBATCH --output=lfrl-lifelong-%A_%a.out

set -euo pipefail

# The store every shard shares (any S3-compatible service; see docs/cloud.md for the variables).
# Keep the credentials out of this file: e.g. `source ~/.lfrl-s3.env` exporting
# AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, AWS_REGION and, off AWS, AWS_ENDPOINT_URL.
source "${LFRL_S3_ENV:-$HOME/.lfrl-s3.env}"
STORE=${LFRL_STORE:-s3://lfrl-experiments/lifelong-$SLURM_ARRAY_JOB_ID}

# The same flags in every task and in the collect step: records made with other settings are
# refused by name.
FLAGS=(--seeds 5 --steps 100000 --threads "$SLURM_CPUS_PER_TASK" -q)

srun lfrl lifelong "${FLAGS[@]}" --store "$STORE" --out "runs/lifelong-$SLURM_ARRAY_JOB_ID/shard-$SLURM_ARRAY_TASK_ID"
