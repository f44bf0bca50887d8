#!/usr/bin/env bash
# Keypoint learners and frame-relative columns on sources left out of training (the
# do-no-harm issue: is the ranking's shortfall the learner's, or the columns'?).
# Usage: research/keypoint_learners/run.sh  (from the repository root, with the sample store
# of docs/training-your-own-camera.md in work/train_tree; about 65 minutes here for two seeds)
# Output: research/results/keypoint_learners/table.md and table.json
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
out=research/results/keypoint_learners
mkdir -p "$out"
.venv/bin/python research/keypoint_learners/study.py --out work/train_tree --seeds 0 1 \
    --json "$out/table.json" > "$out/table.md"
cat "$out/table.md"
