#!/usr/bin/env bash
# What session 8 ran at its end, after the sim's collision hulls were made finer (VHACD 1 M
# voxels, concavity 0.0005): physics changed for every object, so every cell of the success
# table, the pick-and-place episodes of every task, the grasp eval and
# the bench (its success column is judged in physics) were rerun, then docs/RESULTS.md. Models and tasks
# did not change: the NDF and localisation reports involve no physics and were not rerun.
# `make results` regenerates everything.
set -euo pipefail
cd "$(dirname "$0")/.."
R=.venv/bin/rndf
rm -f docs/results/success_*.json
$R eval --all --trials 20
for t in mug_on_rack bottle_in_container bowl_on_mug; do
  $R demo --task $t --episodes 20 --record-dir runs/demo --save docs/results/demo_$t.json || true  # exit 1 when an episode fails
done
$R eval-grasp --trials 10 --save docs/results/grasp.json
$R bench --task bowl_on_mug --trials 10 --throughput --save docs/results/bench.json  # alone: it times
$R results
