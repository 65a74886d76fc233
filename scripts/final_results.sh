#!/usr/bin/env bash
# What session 6 ran at its end, after the hanging check in the judge (every mug_on_rack cell
# rerun, patch match too) and the new rack and mug models (rack_kp4, mug_kp2; both tasks that
# use them re-taught): the cells they moved, the NDF and localisation reports, 20 pick-and-place
# episodes per task (the bottle's ran earlier on this code), the speed benchmark (its task uses
# the mug), then docs/RESULTS.md. `make results` regenerates everything from scratch.
set -euo pipefail
cd "$(dirname "$0")/.."
R=.venv/bin/rndf
rm -f docs/results/success_mug_on_rack_*.json
rm -f docs/results/success_bowl_on_mug_*_rndf*.json docs/results/success_bowl_on_mug_*_pose_regression.json
$R eval --all --trials 20
$R report ndf --save docs/results/ndf.json
for t in bowl_on_mug mug_on_rack; do  # bottle_in_container: rerun at 22:09 with this code
  $R demo --task $t --episodes 20 --record-dir runs/demo --save docs/results/demo_$t.json || true  # exit 1 when an episode fails
done
$R bench --task bowl_on_mug --trials 10 --throughput --save docs/results/bench.json
$R report localize --problems 2 --save docs/results/localize.json
$R results
