#!/bin/bash
# One shard of a pipeline per array task; submitted by submit.sh (which
# sets --array, --cpus-per-task and --mem). Arguments: PIPELINE SHARDS
# [run flags, e.g. --set out=/cluster/snp].
#SBATCH --job-name=alfred-prep-shard
#SBATCH --output=alfred-prep-%A_%a.log
set -euo pipefail
pipeline=$1 shards=$2
shift 2
exec "${ALFRED_PREP:-alfred-prep}" run "$pipeline" "$@" \
    --shard "${SLURM_ARRAY_TASK_ID}/${shards}" --jobs "${SLURM_CPUS_PER_TASK:-1}"
