#!/usr/bin/env bash
# Issue 5's comparison table on one real task: hopper-medium-replay (our MJX data), every method.
#
#   experiments/compare_hopper_mr.sh data      # 200k transitions from the committed behaviour policies
#   experiments/compare_hopper_mr.sh pretrain  # PLE planner, stops after PRETRAIN_MINUTES (rerun continues)
#   experiments/compare_hopper_mr.sh compare   # ple, diffuser, guided, dpo, lora, pt_iql -> $RUN/compare
#   SCALE=smoke experiments/compare_hopper_mr.sh all   # the same pipeline in minutes on a CPU
#
# RUN (default runs/hopper-mr) holds everything. The GPU numbers in experiments/results/compare-hopper-mr/
# came from `experiments/compare_hopper_mr.sh all` on one H100 (see the README there).
set -euo pipefail
cd "$(dirname "$0")/.."
PLE=${PLE:-ple-jax}
SCALE=${SCALE:-gpu}
RUN=${RUN:-runs/hopper-mr}
mkdir -p "$RUN"

# model: Decision Diffuser's states-only variant, Diffuser's horizon 32, U-Net dim 32 mults 1-2-4 (1.1 M params)
MODEL="--model.obs-dim 11 --model.act-dim 3 --model.horizon 32 --model.dim 32 --model.dim-mults 1 2 4 --model.d-e 16"
DIFF="--diffusion.n-steps 200"
if [ "$SCALE" = smoke ]; then
  SIZE=6000; MODEL="--model.obs-dim 11 --model.act-dim 3 --model.horizon 32 --model.dim 16 --model.dim-mults 1 2"
  PRE="--pretrain.n-steps 300 --pretrain.checkpoint-every 100 --pretrain.chunk-size 100"
  PRETRAIN_MINUTES=${PRETRAIN_MINUTES:-5}
  CMP="--teacher-queries 20 --n-query 20 --n-adapt 50 --adapt.chunk-size 50 --dpo.chunk-size 50 --lora.chunk-size 50
       --reward.n-steps 50 --reward.chunk-size 50 --pt.n-steps 50 --pt.chunk-size 50 --iql-steps 200 --iql.chunk-size 100
       --episodes 2 --n-steps 50 --sample.n-steps 5"
else
  SIZE=200000
  PRE="--pretrain.n-steps 1000000 --pretrain.chunk-size 500 --pretrain.checkpoint-every 5000 --pretrain.ema-start 2000"
  PRETRAIN_MINUTES=${PRETRAIN_MINUTES:-4}
  # N_adapt 5000 (the paper's) for ple, guided, dpo and lora; IQL 20k updates (PT's 1M does not fit a lease);
  # 10 episodes, replanning every 4 steps with 10 DDIM steps (the whole pipeline fits one 10-minute GPU call)
  CMP="--teacher-queries 100 --n-query 50 --n-adapt 5000 --iql-steps 20000
       --episodes 10 --seeds 1 --replan-every 4 --sample.n-steps 10"
fi

stage_data() {
  [ -f "$RUN/hopper-medium-replay.hdf5" ] && { echo "data: $RUN/hopper-medium-replay.hdf5 exists"; return; }
  $PLE data build hopper-medium-replay --size $SIZE --out "$RUN/hopper-medium-replay.hdf5" --no-progress
}
stage_pretrain() {
  $PLE pretrain --dataset "$RUN/hopper-medium-replay.hdf5" --run-dir "$RUN/pretrain" $MODEL ${DIFF:+$DIFF} $PRE \
    --max-minutes "$PRETRAIN_MINUTES"
}
stage_compare() {
  rm -rf "$RUN/compare"
  $PLE compare --checkpoint "$RUN/pretrain" --dataset "$RUN/hopper-medium-replay.hdf5" --task hopper \
    --out "$RUN/compare" $CMP --no-progress
}

for s in "${@:-all}"; do
  case "$s" in
    data|pretrain|compare) "stage_$s" ;;
    all) stage_data; stage_pretrain; stage_compare ;;
    *) echo "unknown stage $s (data | pretrain | compare | all)" >&2; exit 2 ;;
  esac
done
