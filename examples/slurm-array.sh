#!/bin/bash
# `wint3r batch` as a Slurm job array: task I of N runs sequences I, I+N, I+2N, … of the manifest
# (`--shard auto` reads SLURM_ARRAY_TASK_ID, SLURM_ARRAY_TASK_MIN/_STEP and
# SLURM_ARRAY_TASK_COUNT, so --array=1-8 works as well as 0-7). Each task writes its own
# batch.I-of-N.json under the output root; resubmitting the array redoes only the incomplete
# sequences (`--resume`). See docs/batch.md for N and the resources (2 cores; memory by model).
#
#   sbatch examples/slurm-array.sh manifest.csv out/ models/wint3r-int8
#SBATCH --job-name=wint3r-batch
#SBATCH --array=0-7
#SBATCH --cpus-per-task=2
#SBATCH --mem=3G
#SBATCH --time=04:00:00
#SBATCH --output=wint3r-batch-%A_%a.log
set -euo pipefail

manifest=${1:?usage: sbatch slurm-array.sh MANIFEST OUT_ROOT MODELS}
out_root=${2:?usage: sbatch slurm-array.sh MANIFEST OUT_ROOT MODELS}
models=${3:?usage: sbatch slurm-array.sh MANIFEST OUT_ROOT MODELS}

exec wint3r batch "$manifest" --out-root "$out_root" --models "$models" \
    --shard auto --resume --threads "${SLURM_CPUS_PER_TASK:-2}"
