#!/usr/bin/env bash
# A dataset of minimum-time optima solved by a Slurm job array: 16 tasks,
# each solving its shard (every 16th pair, from its task id) into one
# shared folder, then one dependent job merging the shards.
#
# From a login node, with `s3f` on the PATH of the compute nodes:
#   ROBOT=trailer COUNT=32000 SEED=201 DIR=/shared/s3f/trailer-201 bash docs/cluster/dataset-slurm.sh
# submits the array (this file, through sbatch) and the merge after it.
#
#SBATCH --job-name=s3f-dataset
#SBATCH --array=0-15
#SBATCH --cpus-per-task=4
#SBATCH --mem=2G
#SBATCH --time=12:00:00
#SBATCH --requeue
#SBATCH --output=s3f-dataset-%A_%a.log
set -euo pipefail

SHARDS=16                                 # keep equal to the --array size
ROBOT=${ROBOT:-trailer}                   # dubins | trailer | quadrotor
COUNT=${COUNT:-32000}                     # pairs in the whole dataset (all shards)
SEED=${SEED:-201}                         # one seed per dataset
DIR=${DIR:-$PWD/data/$ROBOT-$SEED}        # a folder every node sees
S3F=${S3F:-s3f}

if [[ -z "${SLURM_ARRAY_TASK_ID:-}" ]]; then
    # Not inside the array: submit it, then the merge once every task succeeded.
    export ROBOT COUNT SEED DIR S3F
    mkdir -p "$DIR"
    array=$(sbatch --parsable --export=ALL "$0")
    sbatch --dependency="afterok:${array%%;*}" --job-name=s3f-merge --cpus-per-task=1 \
        --time=01:00:00 --output=s3f-merge-%j.log --export=ALL \
        --wrap "$S3F dataset merge --out '$DIR/merged' '$DIR' && $S3F dataset stats '$DIR/merged'"
    echo "submitted array $array and its merge into $DIR/merged"
    exit 0
fi

# One task: shard i of n, i from 0. --resume makes a requeued or retried task
# continue its own shard file, $DIR/shard-<i>-of-16.s3fd (and create it on the
# first run): nothing solved is lost or solved twice.
exec "$S3F" dataset --robot "$ROBOT" --count "$COUNT" --seed "$SEED" \
    --shard "$SLURM_ARRAY_TASK_ID/$SHARDS" --out "$DIR" \
    --threads "${SLURM_CPUS_PER_TASK:-1}" --resume
