#!/usr/bin/env bash
# One GPU call, every number side by side on the same card (issue 6): ple_jax's batched inversion at U = 1024
# with both convolution lowerings (64 pairs = 128 segments per user per step, and 32 pairs = 64 segments, the
# issue's own accounting), the PyTorch per-user inversion loop, pretraining and sampling with both lowerings
# (benchmarks/conv_lowering.py), and the vectorised Hopper evaluation with both lowerings. Writes one folder
# per stage under OUT and a timestamped log (OUT/log.txt) that survives a call stopped by its time limit.
#   experiments/on_device.sh benchmarks/gpu_side_by_side.sh $OUT                 # about 8 minutes on one H100
#   STAGES="adapt torch" experiments/on_device.sh benchmarks/gpu_side_by_side.sh $OUT
#   STAGES=lowering LOWERING_ARGS="--pretrain-batch none" ...                  # sampling rows only
#   STAGES=scale SCALE_ARGS="--dataset runs/gpu/hopper-me/hopper-medium-expert.hdf5" ...   # pretraining at scale, ~9 min
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:?usage: benchmarks/gpu_side_by_side.sh OUT_DIR}
PY=${PYTHON:-python3}
STAGES=${STAGES:-adapt torch lowering adapt32 rollout}
exec > >(tee -a "$OUT/log.txt") 2>&1
nvidia-smi -L > "$OUT/gpu.txt" 2>&1 || true
for stage in $STAGES; do
  echo "=== $(date -u +%T) stage $stage"
  case $stage in
    adapt) $PY benchmarks/adapt_gpu.py --out "$OUT/adapt-b64" --variants fold-bf16-cudnn,fold-bf16 --users 1,64,1024 --vmap-users 1,64,1024 --sections table --budget-s 120 ;;
    torch) $PY benchmarks/torch_adapt_loop.py --out "$OUT/torch" --users 2 --steps 60 ;;
    lowering) $PY benchmarks/conv_lowering.py --out "$OUT/lowering" ${LOWERING_ARGS:-} ;;
    adapt32) $PY benchmarks/adapt_gpu.py --out "$OUT/adapt-b32" --batch 32 --variants fold-bf16-cudnn --users 1024 --vmap-users 1024 --sections table --budget-s 60 ;;
    scale) $PY benchmarks/pretrain_scale.py --out "$OUT/scale" ${SCALE_ARGS:-} ;;  # large-batch / bf16 pretraining and its held-out loss
    rollout) for conv in xla einsum; do
               PLE_JAX_CONV=$conv $PY benchmarks/rollout_gpu.py --out "$OUT/rollout-$conv" --ref-styles plan --ref-budget-s 10
             done ;;
    *) echo "unknown stage $stage (of adapt torch lowering adapt32 scale rollout)"; exit 2 ;;
  esac
done
echo "=== $(date -u +%T) done"
