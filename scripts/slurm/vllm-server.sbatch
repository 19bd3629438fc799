#!/usr/bin/env bash
# The large model as a job of its own: a vLLM OpenAI-compatible server on a GPU node, its
# URL written to URL_FILE once it answers, so eval tasks (RLMR_URL_FILE) find it wherever
# Slurm put it. Cancel it when the evaluation is merged.
#
#   MODEL=Qwen/Qwen2-VL-72B-Instruct URL_FILE=runs/r2r-clash/llm.url \
#     sbatch --gres=gpu:4 scripts/slurm/vllm-server.sbatch
#
# Environment: MODEL (required), URL_FILE (required), PORT (default 8000), VLLM_ARGS (more
# `vllm serve` options, e.g. --tensor-parallel-size 4 --max-model-len 16384).
#SBATCH --job-name=clash-llm
#SBATCH --time=24:00:00
#SBATCH --output=clash-llm-%j.log
set -euo pipefail
: "${MODEL:?set MODEL}" "${URL_FILE:?set URL_FILE}"
port=${PORT:-8000}
rm -f "$URL_FILE"
# shellcheck disable=SC2086
vllm serve "$MODEL" --host 0.0.0.0 --port "$port" ${VLLM_ARGS:-} &
server=$!
trap 'kill $server 2>/dev/null; rm -f "$URL_FILE"' EXIT
url="http://$(hostname -f):$port/v1"
until curl -sf "$url/models" >/dev/null; do
  kill -0 $server 2>/dev/null || { echo "vllm serve exited before answering" >&2; exit 1; }
  sleep 10
done
echo "$url" >"$URL_FILE.tmp" && mv "$URL_FILE.tmp" "$URL_FILE"
echo "serving $MODEL at $url"
wait $server
