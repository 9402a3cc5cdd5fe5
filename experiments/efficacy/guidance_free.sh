#!/usr/bin/env bash
# The PLE files of a real task's control and oracle stages, evaluated again without classifier-free extrapolation
# (u = 0, v = 0: ε̂ = ε(z_w), the conditional model alone), beside the unadapted planner from the same start states.
# Written after plan tracking showed v = 1 driving the oracle's hopper past the expert's pace into a fall
# (experiments/results/efficacy/README.md); v cannot be chosen on held-out labels (it only scales the implied preference).
#   RUN=runs/gpu/hopper-me RES=experiments/results/efficacy/hopper-medium-expert-gpu TASK=hopper experiments/efficacy/guidance_free.sh
# U, V (default 0, 0), SEED (the evaluation's first seed), FILES_SEED (the teacher seed of the PLE files; default
# SEED), EPISODES (10; the folder gets -e<N> otherwise), REPLAN, NOISE as in real_task.sh.
set -euo pipefail
cd "$(dirname "$0")/../.."
PLE=${PLE:-ple-jax}
TASK=${TASK:-hopper}
RUN=${RUN:?set RUN, the run folder of a real task}
RES=${RES:?set RES, its results folder}
SEED=${SEED:-0}            # the evaluation's first seed (start states, noise)
FILES_SEED=${FILES_SEED:-$SEED}  # whose control / oracle PLE files (teacher seed)
EPISODES=${EPISODES:-10}
OUTD=$RES/guidance-u${U:-0}-v${V:-0}-seed$SEED$([ "$FILES_SEED" = "$SEED" ] || echo "-files$FILES_SEED")$([ "$EPISODES" = 10 ] || echo "-e$EPISODES")
mkdir -p "$OUTD"
EVAL="--checkpoint $RUN/pretrain --task $TASK --episodes $EPISODES --seeds 1 --first-seed $SEED --replan-every ${REPLAN:-4}
      --sample.n-steps 10 --sample.noise-scale ${NOISE:-1.0} --no-progress"
[ -f "$OUTD/diffuser.json" ] || $PLE evaluate $EVAL --method diffuser --out "$OUTD/diffuser.json"
for f in "control-contrastive-seed$FILES_SEED/adapted-ple.json:contrastive" "control-paper-seed$FILES_SEED/adapted-ple.json:paper" \
         "oracle-seed$FILES_SEED/oracle.json:oracle" "oracle-seed$FILES_SEED/label-mean.json:label-mean"; do
  src=$RES/${f%%:*}; name=${f##*:}
  [ -f "$src" ] || { echo "skip $name: no $src"; continue; }
  [ -f "$OUTD/$name.json" ] || $PLE evaluate $EVAL --method ple --ple "$src" --sample.u "${U:-0}" --sample.v "${V:-0}" --out "$OUTD/$name.json"
done
