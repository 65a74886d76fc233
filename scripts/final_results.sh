#!/usr/bin/env bash
# Regenerates the shipped weights' figures, the shipped tasks and the result records after a
# training run (what this session ran at its end); `make results` is the same without teaching.
set -euo pipefail
cd "$(dirname "$0")/.."
R=.venv/bin/rndf
$R train ndf --name shared --export-only --plot docs/results/ndf_training.png --save docs/results/ndf_training.json
make tasks
$R report ndf --save docs/results/ndf.json
for t in bowl_on_mug bottle_in_container mug_on_rack; do
  $R eval --task $t --trials 10 --in-process --task-dir services/solver/rndf_solver/tasks --save docs/results/success_$t.json
done
$R report localize --problems 4 --save docs/results/localize.json
$R results
