#!/usr/bin/env bash
# One shard of a `clash eval` per Slurm array task: task K of the array runs shard K of N
# (`--shard auto` reads SLURM_ARRAY_TASK_ID and the array's range) into RUN/shard-K.
# A requeued or preempted task reruns the same command, which resumes its shard: the run
# folder's lock (released by the kernel when the old process died) and the resume make it
# exact, with no episode lost or counted twice.
#
#   RUN=runs/r2r-clash sbatch --array=0-7 scripts/slurm/eval-array.sbatch \
#       --split val_unseen --agent rsmp
#
# Everything after the script name goes to `clash eval` (not --shard or --out). Environment:
#   RUN         the run folder (required); shards go to RUN/shard-K
#   CLASH       the clash binary (default: clash on the PATH)
#   RLMR_URL_FILE  a file holding the large model's URL (written by vllm-server.sbatch);
#               read at the task's start and passed as --rlmr
#SBATCH --job-name=clash-eval
#SBATCH --requeue
#SBATCH --open-mode=append
#SBATCH --cpus-per-task=2
#SBATCH --output=clash-eval-%A_%a.log
set -euo pipefail
: "${RUN:?set RUN to the run folder (shards go to RUN/shard-K)}"
CLASH=${CLASH:-clash}
args=("$@")
# The task's CPUs, not the node's, unless the caller chose.
[[ " ${args[*]} " == *" --threads "* ]] || args+=(--threads "${SLURM_CPUS_PER_TASK:-1}")
if [[ -n ${RLMR_URL_FILE:-} ]]; then
  [[ -s $RLMR_URL_FILE ]] || { echo "RLMR_URL_FILE=$RLMR_URL_FILE is empty or missing: is the server job up?" >&2; exit 1; }
  args+=(--rlmr "$(cat "$RLMR_URL_FILE")")
fi
echo "task ${SLURM_ARRAY_TASK_ID} (restart ${SLURM_RESTART_COUNT:-0}) on $(hostname): $CLASH eval --shard auto --out $RUN/shard-${SLURM_ARRAY_TASK_ID} ${args[*]}"
exec "$CLASH" eval --shard auto --out "$RUN/shard-${SLURM_ARRAY_TASK_ID}" "${args[@]}"
