#!/usr/bin/env bash
# What session 7 ran at its end, after shipping rack_kp5 (mug_on_rack re-taught) and changing
# the sim's fingers (geared) and the planner (level carry, carry speed): every mug_on_rack cell,
# the NDF and localisation reports (the rack changed), 20 pick-and-place episodes per task and
# the grasp eval (the fingers and the planner changed), then docs/RESULTS.md. The bench's task
# (bowl_on_mug) uses no changed model and was not rerun. `make results` regenerates everything.
set -euo pipefail
cd "$(dirname "$0")/.."
R=.venv/bin/rndf
rm -f docs/results/success_mug_on_rack_*_rndf*.json docs/results/success_mug_on_rack_*_pose_regression.json
$R eval --all --trials 20
for t in bottle_in_container bowl_on_mug mug_on_rack; do
  $R demo --task $t --episodes 20 --record-dir runs/demo --save docs/results/demo_$t.json || true  # exit 1 when an episode fails
done
$R eval-grasp --trials 10 --save docs/results/grasp.json
$R report ndf --save docs/results/ndf.json
$R report localize --problems 2 --save docs/results/localize.json
$R results
