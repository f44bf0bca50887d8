#!/usr/bin/env bash
# The keypoint model and the mask's cell map fused: do they rank better on a camera left out?
# Usage: research/fused_keypoints/run.sh  (from the repository root; about 9 minutes here:
# the training run that saves the left-out probabilities, then half a minute of study)
# Output: research/results/fused_keypoints/table.md
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out=research/results/fused_keypoints
mkdir -p "$out"
if [ ! -f work/fused_store/loso_probabilities.npz ]; then
    .venv/bin/sky-filter-train run ../shared/data --out work/fused_store --label-convention tree \
        --model-out work/fused_store/model.joblib --report-dir work/fused_store/report \
        --n-iter 6 --small-source-rows 1000 --loso --name sky_filter_default --quiet --jobs 2
fi
.venv/bin/python research/fused_keypoints/study.py ../shared/data --store work/fused_store \
    > "$out/table.md"
cat "$out/table.md"
