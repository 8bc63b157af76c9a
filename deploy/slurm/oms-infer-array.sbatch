#!/usr/bin/env bash
# oms infer over one recorded session on a SLURM GPU cluster: one array task per shard, then
# a merge job that runs once every shard has finished.
#
# Submit it with `bash` (it submits itself twice: the array, then the dependent merge):
#
#   SESSION=/archive/2026-12-15-monkey1 MODEL=/models/cpm.onnx OUT=/results/monkey1 \
#   SHARDS=16 bash deploy/slurm/oms-infer-array.sbatch
#
# Settings (environment):
#   SESSION      session folder (an `oms archive` copy or a ring-buffer folder)      required
#   MODEL        pose model, ONNX contract (docs/model.md)                            required
#   OUT          output folder: shards/ and POSES.npz, POSES.csv land there           required
#   SHARDS       number of shards = array tasks (trigger-index ranges)                default 8
#   CALIBRATION  calibration TOML (default: the one the session manifest names)
#   OMS          the oms command (default: oms on PATH, e.g. the appliance's venv)
#   OMS_INFER_ARGS  more options for every shard, e.g. "--refine --chunk-size 512"
#   SBATCH_ARGS  more sbatch options, e.g. "--partition=gpu --account=lab"
#
# A shard that is killed (time limit, preemption) resumes from its finished chunks when
# the same task is run again: `scontrol requeue JOBID_TASK` or resubmit with --array=I.
#SBATCH --job-name=oms-infer
#SBATCH --gres=gpu:1
#SBATCH --cpus-per-task=4
#SBATCH --mem=16G
#SBATCH --time=12:00:00
#SBATCH --requeue

set -euo pipefail

OMS=${OMS:-oms}
SHARDS=${SHARDS:-8}

need() {
    if [[ -z "${!1:-}" ]]; then
        echo "oms-infer-array: set $1 (see the comment at the top of this script)" >&2
        exit 2
    fi
}

calibration_args=()
if [[ -n "${CALIBRATION:-}" ]]; then
    calibration_args=(--calibration "$CALIBRATION")
fi
read -r -a extra_args <<< "${OMS_INFER_ARGS:-}"
read -r -a sbatch_args <<< "${SBATCH_ARGS:-}"

shard_file() {
    printf '%s/shards/poses.%04d-of-%04d.npz' "$OUT" "$1" "$SHARDS"
}

case "${1:-submit}" in
submit)
    need SESSION
    need MODEL
    need OUT
    if ! [[ "$SHARDS" =~ ^[1-9][0-9]*$ ]]; then
        echo "oms-infer-array: SHARDS must be an integer >= 1, got '$SHARDS'" >&2
        exit 2
    fi
    mkdir -p "$OUT/shards" "$OUT/logs"
    export SESSION MODEL OUT SHARDS OMS CALIBRATION OMS_INFER_ARGS
    array_job=$(sbatch --parsable "${sbatch_args[@]}" --array="1-$SHARDS" \
        --output="$OUT/logs/shard-%a.log" --export=ALL "$0" shard)
    merge_job=$(sbatch --parsable "${sbatch_args[@]}" --dependency="afterok:${array_job%%;*}" \
        --gres=none --cpus-per-task=1 --time=1:00:00 --job-name=oms-infer-merge \
        --output="$OUT/logs/merge.log" --export=ALL "$0" merge)
    echo "shards: job $array_job (array 1-$SHARDS); merge: job $merge_job; logs in $OUT/logs"
    ;;
shard)
    need SLURM_ARRAY_TASK_ID
    task=$SLURM_ARRAY_TASK_ID
    output=$(shard_file "$task")
    if [[ -e "$output" ]]; then
        echo "shard $task/$SHARDS already done: $output"
        exit 0
    fi
    "$OMS" infer "$SESSION" --model "$MODEL" "${calibration_args[@]}" --shard "$task/$SHARDS" \
        -o "$output" --quiet "${extra_args[@]}"
    ;;
merge)
    shards=()
    for ((i = 1; i <= SHARDS; i++)); do
        shards+=("$(shard_file "$i")")
    done
    "$OMS" infer merge "${shards[@]}" -o "$OUT/POSES.npz" --csv "$OUT/POSES.csv"
    ;;
*)
    echo "oms-infer-array: unknown step '$1' (expected submit, shard or merge)" >&2
    exit 2
    ;;
esac
