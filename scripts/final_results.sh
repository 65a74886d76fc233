#!/usr/bin/env bash
# What the last session ran at its end (after changing the query cloud, the EBM and the
# planner): re-teach the shipped tasks, regenerate every success cell with 20 trials, the speed
# benchmark and the full pick-and-place episodes, then docs/RESULTS.md.
# `make results` regenerates the model and success records from the shipped weights.
set -euo pipefail
cd "$(dirname "$0")/.."
R=.venv/bin/rndf
make tasks
$R eval --all --trials 20 --force
$R bench --task bowl_on_mug --trials 3 --throughput --save docs/results/bench.json
for t in bowl_on_mug bottle_in_container mug_on_rack; do
  $R demo --task $t --episodes 5 --record-dir runs/demo --save docs/results/demo_$t.json || true  # exit 1 when an episode fails
done
$R results
