#!/usr/bin/env bash
# What the last session ran at its end (after shipping the keypoint-trained mug and rack models
# and the tight frame points, tasks re-taught): every R-NDF and pose-regression success cell
# (both use the NDF; the patch-match records kept: it does not) and the keypoint-noise curve with
# 20 trials, the NDF and localisation reports, the pick-and-place episodes, the speed benchmark,
# then docs/RESULTS.md. `make results` regenerates the model and success records from scratch.
set -euo pipefail
cd "$(dirname "$0")/.."
R=.venv/bin/rndf
rm -f docs/results/success_*_rndf*.json docs/results/success_*_pose_regression.json
$R eval --all --trials 20
$R report ndf --save docs/results/ndf.json
for t in bottle_in_container bowl_on_mug mug_on_rack; do
  $R demo --task $t --episodes 5 --record-dir runs/demo --save docs/results/demo_$t.json || true  # exit 1 when an episode fails
done
$R bench --task bowl_on_mug --trials 10 --throughput --save docs/results/bench.json
$R report localize --problems 2 --save docs/results/localize.json
$R results
