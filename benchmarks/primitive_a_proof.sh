#!/bin/bash
# The primitive_a pipeline on one GPU, in phases that each fit a 10-minute slot:
#   bench    apricot bench (1,024 .. 32,768 worlds) → OUT/bench.{json,png,log}
#   teacher  train (or resume) the primitive_a teacher at NUM_ENVS worlds for MINUTES
#   student  distil the student from RUN/teacher/model_final.pt for MINUTES
#   evaluate evaluate teacher and student, chain a primitive_b bank, t-SNE of ẑ
# Usage: benchmarks/primitive_a_proof.sh PHASE OUT [RUN] [MINUTES]
# Environment: DEVICE (cuda), NUM_ENVS (32768), BANK (a primitive_a bank .npz, else generated),
# BENCH_ENVS (1024,4096,16384,32768), EVAL_ENVS (4096), TSNE_ITERS (100), GRID (set: also the robustness
# grid of the teacher, PER_SHAPE (1000) states per shape), TEACHER_SET (space-separated KEY=VALUE changes
# for the teacher, each passed as --set), STUDENT_SET (the same for the student: StudentConfig fields).
set -euo pipefail
phase=$1; out=$2; run=${3:-runs/primitive_a_proof}; minutes=${4:-8}
here=$(cd "$(dirname "$0")" && pwd)
device=${DEVICE:-cuda}; envs=${NUM_ENVS:-32768}; eval_envs=${EVAL_ENVS:-4096}
bank=(); [ -n "${BANK:-}" ] && bank=(--bank "$BANK")
teacher_set=(); for kv in ${TEACHER_SET:-}; do teacher_set+=(--set "$kv"); done
student_set=(); for kv in ${STUDENT_SET:-}; do student_set+=(--set "$kv"); done
mkdir -p "$out" "$run"
case $phase in
  bench)
    python3 "$here/bench.py" --task primitive_a --device "$device" --num-envs "${BENCH_ENVS:-1024,4096,16384,32768}" \
      "${bank[@]}" --json "$out/bench.json" --plot "$out/bench.png" 2>&1 | tee "$out/bench.log" ;;
  teacher)
    # a resumed run writes into a fresh folder (a run folder belongs to one run); teacher/ is the latest
    resume=(); dir="$run/teacher_1"
    if [ -f "$run/teacher/model_final.pt" ]; then
      prev=$(readlink -f "$run/teacher"); n=${prev##*_}; dir="$run/teacher_$((n + 1))"
      resume=(--resume "$prev/model_final.pt")
    fi
    apricot train --task primitive_a --device "$device" --num-envs "$envs" --max-iterations 100000 \
      --max-minutes "$minutes" --log-dir "$dir" "${resume[@]}" "${bank[@]}" "${teacher_set[@]}" 2>&1 | tee -a "$out/teacher.log"
    ln -sfn "$(basename "$dir")" "$run/teacher"
    cp "$run/teacher/model_final.pt" "$out/teacher.pt"
    tar czf "$out/teacher_events.tgz" -C "$run/teacher/" $(cd "$run/teacher/" && ls events.out.tfevents.*) ;;
  student)
    resume=(); dir="$run/student_1"
    if [ -f "$run/student/model_final.pt" ]; then
      prev=$(readlink -f "$run/student"); n=${prev##*_}; dir="$run/student_$((n + 1))"
      resume=(--resume "$prev/model_final.pt")
    fi
    apricot train --task primitive_a --stage student --teacher "$run/teacher/model_final.pt" --device "$device" \
      --num-envs "$envs" --max-iterations 100000 --max-minutes "$minutes" --log-dir "$dir" \
      "${resume[@]}" "${bank[@]}" "${student_set[@]}" 2>&1 | tee -a "$out/student.log"
    ln -sfn "$(basename "$dir")" "$run/student"
    cp "$run/student/model_final.pt" "$out/student.pt"
    tar czf "$out/student_events.tgz" -C "$run/student/" $(cd "$run/student/" && ls events.out.tfevents.*) ;;
  evaluate)
    for who in teacher student; do
      [ -f "$run/$who/model_final.pt" ] || continue
      apricot eval --checkpoint "$run/$who/model_final.pt" --device "$device" --num-envs "$eval_envs" \
        "${bank[@]}" --json "$out/eval_$who.json" 2>&1 | tee -a "$out/evaluate.log"
    done
    apricot states --from-checkpoint "$run/teacher/model_final.pt" --task primitive_b --device "$device" \
      --num-envs "$eval_envs" "${bank[@]}" --out "$run/bank_b.npz" 2>&1 | tee -a "$out/evaluate.log" || echo "(no primitive_b bank: see above)"
    [ -f "$run/student/model_final.pt" ] && apricot tsne --checkpoint "$run/student/model_final.pt" --device "$device" \
      --iterations "${TSNE_ITERS:-100}" --out "$out/tsne_student.png" 2>&1 | tee -a "$out/evaluate.log"
    if [ -n "${GRID:-}" ]; then
      apricot eval --grid --checkpoint "$run/teacher/model_final.pt" --device "$device" --per-shape "${PER_SHAPE:-1000}" \
        --csv "$out/grid_teacher.csv" --png "$out/grid_teacher.png" 2>&1 | tee -a "$out/evaluate.log"
    fi ;;
  *) echo "unknown phase '$phase' (bench, teacher, student, evaluate)" >&2; exit 2 ;;
esac
