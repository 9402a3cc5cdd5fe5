#!/usr/bin/env bash
# One lent-GPU call of the QD walker experiment (issue 7), logging into OUT as it goes so a call stopped at its
# limit still returns what it did. Stages as in experiments/qd_walker.sh; the small artefacts are copied to OUT.
#   experiments/on_device.sh experiments/qd_walker_device.sh $OUT qd export prune
#   (cat qd-elites.tgz.part-* | tar xzf - -C runs/qd-walker  puts the returned elites back)
#   experiments/on_device.sh experiments/qd_walker_device.sh $OUT pretrain people    # same warm machine
set -uo pipefail
cd "$(dirname "$0")/.."
OUT=$1; shift
export PYTHONUNBUFFERED=1 RUN=${RUN:-runs/qd-walker}
log() { echo "[$(date +%T)] $*" | tee -a "$OUT/log.txt"; }
nvidia-smi -L >> "$OUT/log.txt" 2>&1
for s in "$@"; do
  log "stage $s"
  experiments/qd_walker.sh "$s" >> "$OUT/log.txt" 2>&1 || log "stage $s failed rc=$?"
  log "stage $s done"
  for f in qd/coverage.png qd/metrics.jsonl qd/summary.json data_info.txt pretrain/metrics.jsonl; do
    [ -f "$RUN/$f" ] && cp "$RUN/$f" "$OUT/$(echo "$f" | tr / _)"
  done
  [ -d "$RUN/people" ] && (cd "$RUN/people" && tar czf "$OUT/people.tgz" --exclude='*.sqlite*' . )
  # the exported elites (zeroed genotypes compress away), in pieces under the 16 MiB a returned file may have
  [ "$s" = prune ] && [ -d "$RUN/qd-elites" ] && tar czf - -C "$RUN" qd-elites | split -b 15M - "$OUT/qd-elites.tgz.part-"
  if [ "$s" = pretrain ] && [ -d "$RUN/pretrain/checkpoints" ]; then  # the latest checkpoint and the run's own files
    latest=$(ls "$RUN/pretrain/checkpoints" | grep -E '^[0-9]+$' | sort -n | tail -1)
    (cd "$RUN" && tar czf - $(find pretrain -path pretrain/checkpoints -prune -o -type f -print) "pretrain/checkpoints/$latest") \
      | split -b 15M - "$OUT/pretrain.tgz.part-"
  fi
done
log "end"
