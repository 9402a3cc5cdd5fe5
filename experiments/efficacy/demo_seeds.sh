#!/usr/bin/env bash
# The demo as the efficacy issue's first proof: `ple-jax demo` on fresh run folders for several seeds (dataset,
# pretraining, labels, held-out selection, adaptation and the five paired arms all redrawn per seed), each run's
# results.json, labels and plot copied to experiments/results/efficacy/demo-seed<S>/, then the summary rebuilt.
#
#   experiments/efficacy/demo_seeds.sh            # SEEDS="0 1 2"
#   SEEDS="3" experiments/efficacy/demo_seeds.sh
#   TAG=-paper-u0.5 EXTRA="--config.sample.u 0.5" experiments/efficacy/demo_seeds.sh   # a variant: demo-paper-u0.5-seed<S>/
# (--config.sample.u is the paper arm's u; the label-mean and adapted arms use the held-out selected u either way.)
set -euo pipefail
cd "$(dirname "$0")/../.."
PLE=${PLE:-ple-jax}
OUT=experiments/results/efficacy
TAG=${TAG:-}
for s in ${SEEDS:-0 1 2}; do
  name=demo$TAG-seed$s
  run=runs/efficacy/$name
  rm -rf "$run"
  /usr/bin/time -v $PLE demo --config.seed "$s" --config.out-dir "$run" --config.no-progress ${EXTRA:-} > "$run.log" 2> "$run.time" || { cat "$run.log" "$run.time"; exit 1; }
  mkdir -p "$OUT/$name"
  cp "$run/results.json" "$run/labels.json" "$run/demo.png" "$OUT/$name/"
  { echo "command: $PLE demo --config.seed $s --config.out-dir $run --config.no-progress ${EXTRA:-}"; echo "machine: $(nproc) CPU cores, $(python3 -c 'import platform; print(platform.processor() or platform.machine())')";
    grep -E "Elapsed|Maximum resident" "$run.time"; tail -9 "$run.log"; } > "$OUT/$name/run.txt"
done
python experiments/efficacy/summarize.py
