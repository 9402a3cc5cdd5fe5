#!/usr/bin/env bash
# One lent-GPU call of behaviour-policy training (issue 3), logging into OUT as it goes; the run directory
# (index.json + snapshots, a few MB) is tarred into OUT at the end, so a call stopped early still returns its log.
#   experiments/on_device.sh experiments/behavior_device.sh $OUT hopper 420 --steps 3000000 --num-evals 31
# Arguments: OUT, task, wall-clock budget in seconds (train_behavior.py --max-wall-s), then any further
# train_behavior.py arguments. RUN (default runs/behavior/<task>) is the run directory.
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=$1 TASK=$2 WALL=$3; shift 3
RUN=${RUN:-runs/behavior/$TASK}
export PYTHONUNBUFFERED=1
nvidia-smi -L >> "$OUT/log.txt" 2>&1
echo "[$(date +%T)] train $TASK for ${WALL}s into $RUN: $*" >> "$OUT/log.txt"
timeout $((WALL + 120)) python3 experiments/train_behavior.py --task "$TASK" --out "$RUN" --max-wall-s "$WALL" --resume "$@" \
  >> "$OUT/train_$TASK.log" 2>&1
echo "[$(date +%T)] train $TASK rc=$?" >> "$OUT/log.txt"
# two files, each under the tool's 16 MiB: the snapshots + index, and the learner checkpoint (~4 MB) that lets a
# fresh machine continue the run (without the replay buffer, which stays on this machine: ~180 MB)
tar -cf "$OUT/$TASK.tar" --exclude=.resume -C "$(dirname "$RUN")" "$(basename "$RUN")" \
  && tar -cf "$OUT/$TASK-learner.tar" -C "$(dirname "$RUN")" "$(basename "$RUN")/.resume/learner" \
  && echo "[$(date +%T)] tarred $RUN" >> "$OUT/log.txt"
