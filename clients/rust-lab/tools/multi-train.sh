#!/usr/bin/env bash
# Adaptation during training: train composites in the n-D task, both arms per
# seed (off, then auto), one run at a time, under nice -n 19 (the machine is shared).
# Usage: tools/multi-train.sh POLES SIZE ROOT SEED...   e.g. ... 2 341 /work/agents-s5/2d-s341 1 3 5
# Each run writes ROOT/{off,auto}/sS/ (checkpoints, metrics.csv, evaluations.csv,
# summary.txt) and ROOT/logs/{off,auto}-sS.log with its wall time.
set -euo pipefail
poles=$1 size=$2 root=$3; shift 3
BIN=${BIN:-target/release/adaspace-lab}
WARMUP=${WARMUP:-4000} EVERY=${EVERY:-1000} STEPS=${STEPS:-12000}
mkdir -p "$root/logs"
for s in "$@"; do
  for arm in off auto; do
    out=$root/$arm/s$s
    [ -f "$out/summary.txt" ] && continue
    start=$(date +%s)
    nice -n 19 "$BIN" multi-train --poles "$poles" --size "$size" --adaptation "$arm" \
      --warmup "$WARMUP" --adapt-every "$EVERY" --steps "$STEPS" --seed "$s" --out "$out" \
      >"$root/logs/$arm-s$s.log" 2>&1
    echo "wall $(( $(date +%s) - start )) s, load at end: $(cut -d' ' -f1-3 /proc/loadavg)" >>"$root/logs/$arm-s$s.log"
  done
done
