#!/bin/bash
# Runs a pipeline on a Slurm cluster: a job array of SHARDS shard runs and
# a merge job that starts when all of them succeeded.
#
#   pipelines/slurm/submit.sh PIPELINE SHARDS [--cpus N] [--mem SIZE] [--time T]
#       [--partition P] [--set key=value ...]
#
#   pipelines/slurm/submit.sh pipelines/stack_and_place.toml 16 --cpus 8 --mem 4G \
#       --set data=/cluster/json_2.1.0 --set layouts=/cluster/layouts --set out=/cluster/snp
#
# Defaults ask for what a small node gives: 1 CPU and 1G per shard (a
# shard of the whole json_2.1.0 needs about 300 MB with one thread). The
# output folder must be on a file system every node sees. Prints the two
# job ids ("ARRAY MERGE"). A failed or preempted shard is resubmitted with
# `sbatch --array=I ... shard.sbatch PIPELINE SHARDS ...` and resumes.
# ALFRED_PREP names the binary (default: alfred-prep on PATH); extra sbatch
# flags go in SBATCH_EXTRA.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
if [ $# -lt 2 ]; then
    sed -n '2,19p' "$0" >&2
    exit 2
fi
pipeline=$1 shards=$2
shift 2
cpus=1 mem=1G time=04:00:00 partition=()
run_flags=()
while [ $# -gt 0 ]; do
    case $1 in
        --cpus) cpus=$2; shift 2 ;;
        --mem) mem=$2; shift 2 ;;
        --time) time=$2; shift 2 ;;
        --partition) partition=(--partition "$2"); shift 2 ;;
        --set) run_flags+=(--set "$2"); shift 2 ;;
        *) echo "submit.sh: unknown flag $1" >&2; exit 2 ;;
    esac
done
case $shards in
    ''|*[!0-9]*|0) echo "submit.sh: SHARDS must be a positive number, not '$shards'" >&2; exit 2 ;;
esac
# shellcheck disable=SC2086
array=$(sbatch --parsable ${SBATCH_EXTRA:-} "${partition[@]}" --array="0-$((shards - 1))" \
    --cpus-per-task="$cpus" --mem="$mem" --time="$time" --export=ALL \
    "$here/shard.sbatch" "$pipeline" "$shards" "${run_flags[@]}")
array=${array%%;*}
# shellcheck disable=SC2086
merge=$(sbatch --parsable ${SBATCH_EXTRA:-} "${partition[@]}" --dependency="afterok:$array" \
    --kill-on-invalid-dep=yes --cpus-per-task="$cpus" --mem="$mem" --time="$time" --export=ALL \
    "$here/merge.sbatch" "$pipeline" "$shards" "${run_flags[@]}")
echo "${array} ${merge%%;*}"
