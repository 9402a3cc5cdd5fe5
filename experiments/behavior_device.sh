#!/usr/bin/env bash
# One lent-GPU call of behaviour-policy training (issue 3), logging into OUT as it goes. TASKS is one task or a
# comma-separated list trained one after another (not side by side: three SAC processes sharing one GPU ran ~8x
# slower each, experiments/behavior_policies/README.md), with WALLS the matching wall-clock budgets in seconds
# (train_behavior.py --max-wall-s; one number applies to every task). Each run directory (index.json, snapshots
# and the learner checkpoint, ~10 MB; not the replay buffer, ~180 MB, which stays on the machine) is tarred into
# OUT as TASK.tar when its task ends, so a call stopped early still returns its logs and the tasks before.
#   experiments/on_device.sh experiments/behavior_device.sh $OUT hopper,halfcheetah 250,250 --steps 3000000 --num-evals 31
# Arguments: OUT, tasks, budgets, then any further train_behavior.py arguments, in which {task} stands for each
# task's name (D4RL's medium runs: --medium-of experiments/behavior_policies/{task}). RUN_ROOT (default runs/behavior)
# holds the run directories RUN_ROOT/<task>; RUN_ROOT=experiments/behavior_policies continues the committed runs.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=$1 TASKS=$2 WALLS=$3; shift 3
RUN_ROOT=${RUN_ROOT:-runs/behavior}
export PYTHONUNBUFFERED=1
IFS=, read -ra TASK_LIST <<< "$TASKS"
IFS=, read -ra WALL_LIST <<< "$WALLS"
nvidia-smi -L >> "$OUT/log.txt" 2>&1
for i in "${!TASK_LIST[@]}"; do
  TASK=${TASK_LIST[$i]} WALL=${WALL_LIST[$i]:-${WALL_LIST[0]}} RUN=$RUN_ROOT/${TASK_LIST[$i]}
  ARGS=("${@//\{task\}/$TASK}")
  echo "[$(date +%T)] train $TASK for ${WALL}s into $RUN: ${ARGS[*]}" >> "$OUT/log.txt"
  timeout $((WALL + 120)) python3 experiments/train_behavior.py --task "$TASK" --out "$RUN" --max-wall-s "$WALL" --resume "${ARGS[@]}" \
    >> "$OUT/train_$TASK.log" 2>&1
  echo "[$(date +%T)] train $TASK rc=$?" >> "$OUT/log.txt"
  tar -cf "$OUT/$TASK.tar" --exclude=.resume/replay -C "$RUN_ROOT" "$TASK" \
    && echo "[$(date +%T)] tarred $RUN ($(du -h "$OUT/$TASK.tar" | cut -f1))" >> "$OUT/log.txt"
done
