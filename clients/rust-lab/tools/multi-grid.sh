#!/usr/bin/env bash
# The multi-dimensional cart-pole runs, stage by stage (from the repository root):
#   clients/rust-lab/tools/multi-grid.sh STAGE
# Every stage writes results/multi-comp-<stage>[-h500]/{episodes.csv,table.md,command.txt,log.txt}.
# BIN defaults to target/release/adaspace-lab; agents are clients/rust-lab/agents/
# cartpole-sN (tools/train-agents.sh 4 33 12000). Composites: 2-D = 15 disjoint pairs of
# seeds 4..33, 3-D = 10 disjoint triples of seeds 4..33 (no agent in two composites of
# one dimension). 3 episodes of 1 000 steps per (arm, composite), adaptation every 500
# proto-actions, K = 34 in 2-D and 58 in 3-D at every size.
set -euo pipefail
stage=$1; shift || true
BIN=${BIN:-target/release/adaspace-lab}
R=clients/rust-lab/results
P2=4+5,6+7,8+9,10+11,12+13,14+15,16+17,18+19,20+21,22+23,24+25,26+27,28+29,30+31,32+33
P3=4+5+6,7+8+9,10+11+12,13+14+15,16+17+18,19+20+21,22+23+24,25+26+27,28+29+30,31+32+33
# EPISODE=500 runs 6 episodes of 500 steps (the horizon the agents were trained and
# selected on) instead of 3 of 1 000, and appends -h500 to every output directory.
if [ "${EPISODE:-1000}" = 500 ]; then
  COMMON="--episodes 6 --max-steps 500 --adapt-every 500"; SUFFIX=-h500
else
  COMMON="--episodes 3 --max-steps 1000 --adapt-every 500"; SUFFIX=
fi
run() { # out poles composites k arms [extra options]
  local out=$R/multi-comp-$1$SUFFIX poles=$2 comp=$3 k=$4 arms=$5; shift 5
  mkdir -p "$out"
  local cmd="$BIN multi --poles $poles --composites $comp --k $k --arms $arms $COMMON $* --out $out"
  echo "$cmd" >"$out/command.txt"
  echo "agent+server commit: ${RUN_COMMIT:-$(git rev-parse HEAD)} (binary $BIN)" >"$out/commit.txt"
  local start=$(date +%s)
  $cmd >/dev/null 2>"$out/log.txt"
  echo "wall $(( $(date +%s) - start )) s, load at end: $(cut -d' ' -f1-3 /proc/loadavg)" >>"$out/log.txt"
}
case $stage in
  2d-primary) run 2d-primary 2 $P2 34 uniform:341,adaptive:341:1,grid:52 "$@" ;;
  3d-primary) run 3d-primary 3 $P3 58 uniform:585,adaptive:585:1,uniform:4681 "$@" ;;
  2d-floor) run 2d-floor 2 $P2 34 grid:64 "$@" ;;
  3d-floor) run 3d-floor 3 $P3 58 grid:64 "$@" ;;
  # Exploratory cells, the arms without the server's coverage floor.
  2d-s21) run 2d-s21 2 $P2 34 uniform:21,adaptive:21:1,adaptive:21:10,adaptive:21:1:reach,grid:13 "$@" ;;
  2d-s85) run 2d-s85 2 $P2 34 uniform:85,adaptive:85:1,adaptive:85:10,adaptive:85:1:reach,grid:26 "$@" ;;
  2d-s341) run 2d-s341 2 $P2 34 adaptive:341:10,adaptive:341:1:reach "$@" ;;
  2d-s1365) run 2d-s1365 2 $P2 34 uniform:1365,adaptive:1365:1,adaptive:1365:10,adaptive:1365:1:reach,grid:104,uniform:5461 "$@" ;;
  3d-s73) run 3d-s73 3 $P3 58 uniform:73,adaptive:73:1,adaptive:73:10,adaptive:73:1:reach "$@" ;;
  3d-s585) run 3d-s585 3 $P3 58 adaptive:585:10,adaptive:585:1:reach "$@" ;;
  3d-s4681) run 3d-s4681 3 $P3 58 adaptive:4681:1,adaptive:4681:10,adaptive:4681:1:reach,uniform:37449 "$@" ;;
  # The server's coverage floor (min_level: the tree one level coarser than the initial
  # one, 1/2^n of its points) with held-out validation pinned off, as on the server the
  # other stages ran on; adaptive:S:1 again as the same-server reference.
  2d-s341-floor) run 2d-s341-floor 2 $P2 34 adaptive:341:1,adaptive:341:1:floor3,adaptive:341:1:reach:floor3 --holdout-fraction 0 "$@" ;;
  3d-s585-floor) run 3d-s585-floor 3 $P3 58 adaptive:585:1,adaptive:585:1:floor2,adaptive:585:1:reach:floor2 --holdout-fraction 0 "$@" ;;
  2d-s85-floor) run 2d-s85-floor 2 $P2 34 adaptive:85:1:floor2,adaptive:85:1:reach:floor2 --holdout-fraction 0 "$@" ;;
  2d-s1365-floor) run 2d-s1365-floor 2 $P2 34 adaptive:1365:1:floor4,adaptive:1365:1:reach:floor4 --holdout-fraction 0 "$@" ;;
  2d-s21-floor) run 2d-s21-floor 2 $P2 34 adaptive:21:1:floor1,adaptive:21:1:reach:floor1 --holdout-fraction 0 "$@" ;;
  3d-s73-floor) run 3d-s73-floor 3 $P3 58 adaptive:73:1:floor1,adaptive:73:1:reach:floor1 --holdout-fraction 0 "$@" ;;
  3d-s4681-floor) run 3d-s4681-floor 3 $P3 58 adaptive:4681:1:floor3,adaptive:4681:1:reach:floor3 --holdout-fraction 0 "$@" ;;
  # The floor under the 10-update schedule, where the falls are.
  2d-s85-floor10) run 2d-s85-floor10 2 $P2 34 adaptive:85:10,adaptive:85:10:floor2 --holdout-fraction 0 "$@" ;;
  3d-s585-floor10) run 3d-s585-floor10 3 $P3 58 adaptive:585:10,adaptive:585:10:floor2 --holdout-fraction 0 "$@" ;;
  # The server's default held-out validation (holdout_fraction unset = 0.2).
  2d-s341-holdout) run 2d-s341-holdout 2 $P2 34 adaptive:341:1 "$@" ;;
  3d-s585-holdout) run 3d-s585-holdout 3 $P3 58 adaptive:585:1 "$@" ;;
  *) echo "unknown stage $stage" >&2; exit 2 ;;
esac
