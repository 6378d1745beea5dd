#!/bin/bash
# The merge of a pipeline's shards, after every array task succeeded;
# submitted by submit.sh. Arguments: PIPELINE SHARDS [run flags].
#SBATCH --job-name=alfred-prep-merge
#SBATCH --output=alfred-prep-%j-merge.log
set -euo pipefail
pipeline=$1 shards=$2
shift 2
exec "${ALFRED_PREP:-alfred-prep}" run "$pipeline" "$@" --merge "$shards" \
    --jobs "${SLURM_CPUS_PER_TASK:-1}"
