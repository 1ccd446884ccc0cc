#!/usr/bin/env bash
# Tabular Q-learning sweep on mountain-car-paper: learning rate x discount x initial epsilon,
# 10 seeds each, 300 episodes; prints the mean over seeds of the final 10-episode moving
# average of the greedy steps (one greedy episode from the fixed start after every episode).
# Run from the repository root after `cargo build --release`:
#   nice -n 10 bash launch/experiments/mc_tabular_sweep.sh
set -euo pipefail
out=$(mktemp -d)
for a in 0.1 0.5 1.0; do for g in 0.99 1.0; do for e in 0.0 0.01 0.1; do
  tot=""; for s in 0 1 2 3 4 5 6 7 8 9; do
    ./target/release/gprl run paper-mc-tabular-q --inprocess --out $out/run --seed $s --set algorithm.learning_rate=$a --set algorithm.discount=$g --set algorithm.epsilon=$e --set evaluation.every=1 >/dev/null 2>&1
    v=$(awk -F, 'NR>1 {a[NR]=$9} END {s=0; for(i=NR-9;i<=NR;i++) s+=a[i]; print s/10}' $out/run/metrics.csv); tot="$tot $v"
  done
  echo "a=$a g=$g e=$e: $(echo $tot | awk '{s=0; for(i=1;i<=NF;i++) s+=$i; printf "%.1f", s/NF}') [$tot]"
done; done; done
