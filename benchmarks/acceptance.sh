#!/bin/bash
# The acceptance runs of one primitive on one GPU, in phases that each fit a 10-minute slot:
#   bank     TASK's own starts: grasps (primitive_a) or the bank chained from FROM (a teacher checkpoint)
#   teacher  `apricot train --task TASK` (the default command) for MINUTES, resuming the run's latest checkpoint
#   eval     `apricot eval` of the latest teacher (model_best.pt where training kept one) from EVAL_ENVS plain-bank starts
# Usage: benchmarks/acceptance.sh PHASE OUT [RUN] [MINUTES]
# Environment: TASK (primitive_a), DEVICE (cuda), NUM_ENVS (32768), BANK_ENVS (8192), EVAL_ENVS (4096),
# FROM (bank phase of B-D: the previous primitive's teacher), GRASPS (bank phase of B-D: its grasp bank).
# OUT receives the logs, the latest checkpoint and the tensorboard events of each teacher phase.
set -euo pipefail
phase=$1; out=$2; run=${3:-runs/acceptance}; minutes=${4:-5}
task=${TASK:-primitive_a}; device=${DEVICE:-cuda}; envs=${NUM_ENVS:-32768}
mkdir -p "$out" "$run"
bank="$run/bank_$task.npz"
case $phase in
  bank)
    if [ "$task" = primitive_a ]; then
      apricot states --num-envs "${BANK_ENVS:-8192}" --device "$device" --seed 0 --out "$bank" 2>&1 | tee -a "$out/bank.log"
    else
      apricot states --from-checkpoint "$FROM" --task "$task" --device "$device" --num-envs "${BANK_ENVS:-8192}" \
        --bank "$GRASPS" --out "$bank" 2>&1 | tee -a "$out/bank.log"
    fi ;;
  teacher)
    # a resumed run writes into a fresh folder (a run folder belongs to one run); teacher_$task is the latest
    resume=(); dir="$run/${task}_1"
    if [ -f "$run/teacher_$task/model_final.pt" ]; then
      prev=$(readlink -f "$run/teacher_$task"); n=${prev##*_}; dir="$run/${task}_$((n + 1))"
      resume=(--resume "$prev/model_final.pt")
    fi
    apricot train --task "$task" --device "$device" --num-envs "$envs" --max-iterations 100000 \
      --max-minutes "$minutes" --log-dir "$dir" --bank "$bank" "${resume[@]}" 2>&1 | tee -a "$out/teacher_$task.log"
    ln -sfn "$(basename "$dir")" "$run/teacher_$task"
    cp "$dir/model_final.pt" "$out/${task}_$(basename "$dir").pt"
    [ -f "$dir/model_best.pt" ] && cp "$dir/model_best.pt" "$out/${task}_$(basename "$dir")_best.pt"
    tar czf "$out/${task}_$(basename "$dir")_events.tgz" -C "$dir" $(cd "$dir" && ls events.out.tfevents.*) ;;
  eval)
    ckpt="$run/teacher_$task/model_best.pt"; [ -f "$ckpt" ] || ckpt="$run/teacher_$task/model_final.pt"
    apricot eval --checkpoint "$ckpt" --device "$device" --num-envs "${EVAL_ENVS:-4096}" \
      --bank "$bank" --json "$out/eval_$task.json" 2>&1 | tee -a "$out/eval_$task.log" ;;
  *) echo "unknown phase '$phase' (bank, teacher, eval)" >&2; exit 2 ;;
esac
