#!/usr/bin/env bash
# What this session ran at its end, after the per-category fine-tunes (runs/ndf/<category>):
# ship their weights with their figures, re-teach the shipped tasks, and regenerate the records.
# `make results` regenerates every record from the shipped weights without teaching.
set -euo pipefail
cd "$(dirname "$0")/.."
R=.venv/bin/rndf
W=services/descriptor/rndf_descriptor/weights
for c in ${FINETUNED:-rack mug bowl bottle}; do
  $R train ndf --category $c --name $c --export-only --out $W/ndf_$c.safetensors \
    --plot docs/results/ndf_training_$c.png --save docs/results/ndf_training_$c.json
done
make tasks
$R report ndf --save docs/results/ndf.json
# the report's cells, most telling first, named as `rndf eval --all` names them (it resumes from them)
for t in bowl_on_mug bottle_in_container mug_on_rack; do
  $R eval --task $t --trials 10 --in-process --save docs/results/success_${t}_upright_rndf.json
done
for t in bowl_on_mug bottle_in_container mug_on_rack; do
  $R eval --task $t --trials 10 --in-process --ablation no_ebm --save docs/results/success_${t}_upright_rndf_no_ebm.json
done
for t in bowl_on_mug bottle_in_container mug_on_rack; do
  $R eval --task $t --trials 10 --in-process --method patch_match --save docs/results/success_${t}_upright_patch_match.json
done
for t in bowl_on_mug bottle_in_container mug_on_rack; do
  $R eval --task $t --setting arbitrary --trials 10 --in-process --save docs/results/success_${t}_arbitrary_rndf.json
done
for t in bowl_on_mug bottle_in_container mug_on_rack; do
  $R eval --task $t --trials 10 --in-process --method pose_regression --save docs/results/success_${t}_upright_pose_regression.json
done
$R bench --task bowl_on_mug --trials 3 --throughput --save docs/results/bench.json
for t in bowl_on_mug bottle_in_container mug_on_rack; do
  $R demo --task $t --episodes 5 --record-dir runs/demo --save docs/results/demo_$t.json || true  # exit 1 when an episode fails
done
$R report localize --problems 3 --save docs/results/localize.json
$R results
