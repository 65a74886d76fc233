#!/usr/bin/env bash
# What the last session ran at its end (after the Gauss-Newton localisation and the hanging
# place options): every R-NDF success cell and the keypoint-noise curve with 20 trials (the
# baselines' records kept: they do not localise), the speed benchmark and the full
# pick-and-place episodes, then docs/RESULTS.md. The shipped tasks were not re-taught.
# `make results` regenerates the model and success records from the shipped weights.
set -euo pipefail
cd "$(dirname "$0")/.."
R=.venv/bin/rndf
rm -f docs/results/success_*_rndf*.json
$R eval --all --trials 20
$R bench --task bowl_on_mug --trials 10 --throughput --save docs/results/bench.json
for t in bottle_in_container bowl_on_mug mug_on_rack; do
  $R demo --task $t --episodes 5 --record-dir runs/demo --save docs/results/demo_$t.json || true  # exit 1 when an episode fails
done
$R results
