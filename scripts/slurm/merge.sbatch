#!/usr/bin/env bash
# Join the shards of an eval array into RUN/merged (`clash merge`); submit it with
# --dependency=afterok:ARRAY_JOB (submit-eval.sh does). The merge refuses a shard that is
# missing, incomplete, or holds an episode twice, naming it.
#
#   RUN=runs/r2r-clash sbatch --dependency=afterok:1234 scripts/slurm/merge.sbatch
#SBATCH --job-name=clash-merge
#SBATCH --cpus-per-task=1
#SBATCH --output=clash-merge-%j.log
set -euo pipefail
: "${RUN:?set RUN to the run folder of the shards}"
CLASH=${CLASH:-clash}
shopt -s nullglob
shards=("$RUN"/shard-*)
((${#shards[@]})) || { echo "no shards under $RUN" >&2; exit 1; }
exec "$CLASH" merge --out "$RUN/merged" "${shards[@]}"
