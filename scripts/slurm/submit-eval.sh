#!/usr/bin/env bash
# Submit a sharded `clash eval` to Slurm: an array of SHARDS tasks and a merge that starts
# when all of them succeeded. Prints the two job ids.
#
#   RUN=runs/r2r-clash SHARDS=8 scripts/slurm/submit-eval.sh --split val_unseen --agent rsmp
#
# Environment: RUN (required), SHARDS (default 4), CLASH (the binary; default clash),
# SBATCH_OPTS (extra sbatch options for both jobs: partition, time, account),
# RLMR_URL_FILE (see eval-array.sbatch). The arguments go to `clash eval`.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
: "${RUN:?set RUN to the run folder}"
shards=${SHARDS:-4}
mkdir -p "$RUN"
export RUN CLASH=${CLASH:-clash}
# shellcheck disable=SC2086
array=$(sbatch --parsable ${SBATCH_OPTS:-} --array=0-$((shards - 1)) \
  --output="$RUN/slurm-eval-%A_%a.log" "$here/eval-array.sbatch" "$@")
array=${array%%;*}
# shellcheck disable=SC2086
merge=$(sbatch --parsable ${SBATCH_OPTS:-} --dependency=afterok:"$array" \
  --output="$RUN/slurm-merge-%j.log" "$here/merge.sbatch")
echo "eval array: $array ($shards tasks); merge: ${merge%%;*} (after all succeed) -> $RUN/merged"
