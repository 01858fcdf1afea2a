#!/bin/sh
# Trains the agents and runs every experiment grid that clients/rust-lab/README.md
# quotes (results/ holds the committed copies). Run from the repository root after
# `cargo build --release -p adaspace-agent -p adaspace-lab`; on a 2-core machine it takes
# about an hour and a half (trainings of 1-2 min, grids of 6-10 min each).
set -eu
AGENT=${AGENT:-target/release/adaspace-agent}
BIN=${BIN:-target/release/adaspace-lab}
OUT=${OUT:-runs/thesis}
A=$OUT/agents
GRID="--sizes 15,31,63,127,255,511 --k-ratios 0.1,0.2,0.3 --eval-steps 10000 --adapt-every 1000 --quiet"

train() { # env name seed flags...
    env=$1 name=$2 seed=$3
    shift 3
    "$AGENT" train --env "$env" --reward precision --quiet --seed "$seed" --out "$A/$name-s$seed" "$@"
}
list() { # name file seeds...
    name=$1 file=$2
    shift 2
    for s in "$@"; do printf '%s,' "$A/$name-s$s/$file"; done | sed 's/,$//'
}

for s in 0 1 2 3 4; do
    # Well trained: the best greedy evaluation (5 episodes every 2 000 steps) of 30 000 steps.
    train cartpole cartpole-well "$s" --unbounded-track --steps 30000 --eval-every 2000 --eval-episodes 5
    train inverted-pendulum pendulum-well "$s" --steps 30000 --eval-every 2000 --eval-episodes 5
done
for s in 0 1 2; do
    # Under-trained: the networks after 2 500 steps (1 000 of them random warm-up).
    train cartpole cartpole-under "$s" --unbounded-track --steps 2500 --eval-every 0 --eval-episodes 5
    train inverted-pendulum pendulum-under "$s" --steps 2500 --eval-every 0 --eval-episodes 5
    train cartpole2d cartpole2d-well "$s" --unbounded-track --steps 40000 --eval-every 2000 --eval-episodes 5
done

# shellcheck disable=SC2086 # GRID is a list of flags
"$BIN" experiment --env cartpole --unbounded-track $GRID --out "$OUT/cartpole-well" \
    --checkpoints "$(list cartpole-well agent.safetensors 0 1 2 3 4)"
# shellcheck disable=SC2086
"$BIN" experiment --env cartpole --unbounded-track $GRID --out "$OUT/cartpole-under" \
    --checkpoints "$(list cartpole-under last.safetensors 0 1 2)"
# shellcheck disable=SC2086
"$BIN" experiment --env inverted-pendulum $GRID --out "$OUT/pendulum-well" \
    --checkpoints "$(list pendulum-well agent.safetensors 0 1 2 3 4)"
# shellcheck disable=SC2086
"$BIN" experiment --env inverted-pendulum $GRID --out "$OUT/pendulum-well-reach-coverage" \
    --adaptive-neighbours uniform-reach --coverage 0.1 \
    --checkpoints "$(list pendulum-well agent.safetensors 0 1 2 3 4)"
# shellcheck disable=SC2086
"$BIN" experiment --env inverted-pendulum $GRID --out "$OUT/pendulum-under" \
    --checkpoints "$(list pendulum-under last.safetensors 0 1 2)"
"$BIN" experiment --env cartpole2d --unbounded-track --sizes 21,85,341 --k-ratios 0.1,0.2,0.3 \
    --eval-steps 10000 --adapt-every 1000 --quiet --out "$OUT/cartpole2d-well" \
    --checkpoints "$(list cartpole2d-well agent.safetensors 0 1 2)"
