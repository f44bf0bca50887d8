#!/usr/bin/env bash
# The cost frontier: what a cheaper model would cost and what it would score on a camera left
# out of training, for the owners' choice between the speed target (1.2x ORB alone) and the
# unseen-camera ones. Fits a model for each cheap feature set of the training package
# (keypoint-pixel, keypoint-pixel+sharpness, no-quarter) with two fixed forests (9 trees of
# depth 6, and the shipped model's 27 of depth 7), each with its leave-one-source-out figures
# over three seeds (`sky-filter-train fit --loso --loso-seeds 3`, on the store of the README's
# training command), then times them all and the shipped model through the pipeline, in turn
# in the same runs (`benchmarks/bench_pipeline.py --compare`).
# Usage: research/cost_frontier/run.sh [STORE]  (default work/train_tree; about 45 minutes here)
# Output: research/results/cost_frontier/accuracy.md (a row per model, from each fit's report.json and the
# shipped model's docs/reports/model_report/report.json) and bench_pipeline.txt; the model files and
# their full reports go to work/cost_frontier/ (not committed: the figures are the study).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
store="${1:-work/train_tree}"
models=work/cost_frontier
out=research/results/cost_frontier
mkdir -p "$models" "$out"
compare=()
reports=()
for set in keypoint-pixel keypoint-pixel+sharpness no-quarter; do
  for forest in 9:6:17 27:7:17; do
    name="${set}_${forest%%:*}trees"
    if [ ! -f "$models/$name.joblib" ]; then
      .venv/bin/sky-filter-train fit --out "$store" --features "$set" --forest "$forest" \
        --loso --loso-seeds 3 --name "$name" --model-out "$models/$name.joblib" \
        --report-dir "$models/report_$name" --quiet
    fi
    reports+=("$models/report_$name/report.json")
    compare+=("$models/$name.joblib")
  done
done
.venv/bin/python research/cost_frontier/table.py "${reports[@]}" docs/reports/model_report/report.json \
  > "$out/accuracy.md"
.venv/bin/python benchmarks/bench_pipeline.py --runs 3 --compare "${compare[@]}" \
  | tee "$out/bench_pipeline.txt"
