#!/usr/bin/env bash
# Cell-map keypoints: how well keypoint decisions read from the mask's cell map rank on a
# camera left out of training, beside the keypoint model (the cost-by-route issue, item 3).
# Usage: research/cell_keypoints/run.sh  (from the repository root; about 10 minutes here)
# Output: research/results/cell_keypoints/table.md
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out=research/results/cell_keypoints
mkdir -p "$out"
.venv/bin/python research/cell_keypoints/study.py ../shared/data > "$out/table.md"
cat "$out/table.md"
