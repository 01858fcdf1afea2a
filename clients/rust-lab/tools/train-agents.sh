#!/usr/bin/env bash
# Train 1-D precision cart-pole agents for the multi-dimensional experiment: the
# composites `adaspace-lab multi --composites` evaluates (its --agents-dir default is
# this script's AGENTS_DIR default).
# Usage (from the repository root): clients/rust-lab/tools/train-agents.sh FIRST LAST [STEPS]
# One run at a time, single-threaded; each seed's log is agents/train-sN.log and the
# accept/reject line goes to agents/accepted.txt (accepted = all 5 final greedy
# episodes last the 500-step limit).
set -euo pipefail
first=$1 last=$2 steps=${3:-12000}
bin=${BIN:-target/release/adaspace-agent}
A=${AGENTS_DIR:-clients/rust-lab/agents}
mkdir -p "$A"
for s in $(seq "$first" "$last"); do
  start=$(date +%s.%N)
  "$bin" train --env cartpole --reward precision --quiet --seed "$s" \
    --out "$A/cartpole-s$s" --unbounded-track --steps "$steps" \
    --eval-every 2000 --eval-episodes 5 --threads 1 >"$A/train-s$s.log" 2>&1 || true
  end=$(date +%s.%N)
  wall=$(echo "$end - $start" | bc)
  line=$(grep "evaluation over 5 episodes" "$A/train-s$s.log" || echo "no final evaluation")
  if echo "$line" | grep -q "lengths \[500, 500, 500, 500, 500\]"; then verdict=accept; else verdict=reject; fi
  echo "seed $s steps $steps wall ${wall} s $verdict: $line" >>"$A/accepted.txt"
done
