#!/usr/bin/env bash
# One cell of the comparison (issues 5 and 8): every method on one task, dataset kind, N_query and seed.
#
#   experiments/compare_cell.sh data      # the dataset from the committed behaviour policies
#   experiments/compare_cell.sh pretrain  # PLE planner, stops after PRETRAIN_MINUTES (rerun continues)
#   experiments/compare_cell.sh compare   # ple, diffuser, guided, dpo, lora, pt_iql -> $RUN/compare-nq<N>-seed<S>
#   experiments/compare_cell.sh all       # the three in order
#   TASK=walker2d KIND=medium-expert NQ=25 SEED=3 experiments/compare_cell.sh all
#   SCALE=smoke experiments/compare_cell.sh all   # the same pipeline in minutes on a CPU
#
# TASK (hopper | walker2d | halfcheetah, default hopper), KIND (medium-replay | medium-expert | ..., default
# medium-replay), NQ (N_query, default 50: the first NQ of 100 teacher pairs, nested), SEED (teacher and
# method seed, default 0). RUN (default runs/<task>-<kind>) holds the dataset, the pretraining run and one
# compare folder per (NQ, SEED). docs/RESULTS.md lists the runs made with it and their exact overrides.
set -euo pipefail
cd "$(dirname "$0")/.."
PLE=${PLE:-ple-jax}
SCALE=${SCALE:-gpu}
TASK=${TASK:-hopper}
KIND=${KIND:-medium-replay}
NQ=${NQ:-50}
SEED=${SEED:-0}
NAME=$TASK-$KIND
RUN=${RUN:-runs/$NAME}
DATA=${DATA:-$RUN/$NAME.hdf5}  # a dataset built elsewhere (same command) can be passed in
mkdir -p "$RUN"
case "$TASK" in
  hopper) DIMS="--model.obs-dim 11 --model.act-dim 3" ;;
  walker2d|halfcheetah) DIMS="--model.obs-dim 17 --model.act-dim 6" ;;
  *) echo "unknown TASK $TASK (hopper | walker2d | halfcheetah)" >&2; exit 2 ;;
esac

# model: Decision Diffuser's states-only variant, Diffuser's horizon 32, U-Net dim 32 mults 1-2-4 (1.1 M params)
MODEL="$DIMS --model.horizon 32 --model.dim 32 --model.dim-mults 1 2 4 --model.d-e 16"
DIFF="--diffusion.n-steps 200"
if [ "$SCALE" = smoke ]; then
  SIZE=6000; MODEL="$DIMS --model.horizon 32 --model.dim 16 --model.dim-mults 1 2"
  PRE="--pretrain.n-steps 300 --pretrain.checkpoint-every 100 --pretrain.chunk-size 100"
  PRETRAIN_MINUTES=${PRETRAIN_MINUTES:-5}
  CMP="--teacher-queries 20 --n-query $(( NQ < 20 ? NQ : 20 )) --n-adapt 50 --adapt.chunk-size 50 --dpo.chunk-size 50 --lora.chunk-size 50
       --reward.n-steps 50 --reward.chunk-size 50 --pt.n-steps 50 --pt.chunk-size 50 --iql-steps 200 --iql.chunk-size 100
       --episodes 2 --n-steps 50 --sample.n-steps 5"
else
  SIZE=${SIZE:-200000}
  PRE="--pretrain.n-steps 1000000 --pretrain.chunk-size 500 --pretrain.checkpoint-every 5000 --pretrain.ema-start 2000"
  PRETRAIN_MINUTES=${PRETRAIN_MINUTES:-4}
  # N_adapt 5000 (the paper's; N_ADAPT=) for ple, guided, dpo and lora; PT 10k, IQL 20k updates (PT_STEPS=,
  # IQL_STEPS=; PT's 1M does not fit a lease);
  # 10 episodes, replanning every 4 steps with 10 DDIM steps (the whole pipeline fits one 10-minute GPU call)
  CMP="--teacher-queries 100 --n-query $NQ --n-adapt ${N_ADAPT:-5000} --iql-steps ${IQL_STEPS:-20000} --pt.n-steps ${PT_STEPS:-10000}
       --episodes ${EPISODES:-10} --seeds 1 --replan-every 4 --sample.n-steps 10"
fi

stage_data() {
  [ -f "$DATA" ] && { echo "data: $DATA exists"; return; }
  $PLE data build "$NAME" ${SIZE:+--size $SIZE} --out "$DATA" --no-progress
}
stage_pretrain() {
  $PLE pretrain --dataset "$DATA" --run-dir "$RUN/pretrain" $MODEL ${DIFF:+$DIFF} $PRE \
    --max-minutes "$PRETRAIN_MINUTES"
}
stage_compare() {
  local out="$RUN/compare-nq$NQ-seed$SEED"
  rm -rf "$out"
  $PLE compare --checkpoint "$RUN/pretrain" --dataset "$DATA" --task "$TASK" \
    --out "$out" $CMP --teacher-seed "$SEED" --seed "$SEED" --no-progress
}

for s in "${@:-all}"; do
  case "$s" in
    data|pretrain|compare) "stage_$s" ;;
    all) stage_data; stage_pretrain; stage_compare ;;
    *) echo "unknown stage $s (data | pretrain | compare | all)" >&2; exit 2 ;;
  esac
done
