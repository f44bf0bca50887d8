#!/usr/bin/env bash
# Exposure: why the mono mask takes KITTI's sunlit house fronts, and whether training on
# re-exposed copies fixes it (issue 29, item 4).
#  1. which regions each camera clips (clipping.py);
#  2. the mono mask forest trained also on a `random-exposure` copy of every image
#     (`sky-filter-train mask --augment random-exposure`, judged on the originals only);
#  3. the share of each KITTI frame the mask takes, shipped forest against the augmented one
#     (benchmarks/mask_share.py at the defaults).
# Usage: research/exposure/run.sh  (from the repository root; about 5 minutes here)
# Output: research/results/exposure/ (clipping.md, kitti_share.txt, mask_report/); the model
# file goes to work/exposure/ (not committed).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/../.."
data=../shared/data
kitti=../shared/sequences/kitti_residential_grey
out=research/results/exposure
work=work/exposure
mkdir -p "$out" "$work"
.venv/bin/python research/exposure/clipping.py "$data" "$kitti" > "$out/clipping.md"
cp sky_filter_ros/models/sky_filter_mono.joblib "$work/mono_shipped.joblib"
.venv/bin/sky-filter-train mask "$data" --n-iter 8 --model-in "$work/mono_shipped.joblib" \
  --model-out "$work/mono_exposure.joblib" \
  --label-convention tree --report-dir "$out/mask_report" --quiet --jobs 2 \
  --augment random-exposure > /dev/null
: > "$out/kitti_share.txt"
for m in "$work/mono_shipped.joblib" "$work/mono_exposure.joblib"; do
  .venv/bin/python benchmarks/mask_share.py "$kitti" --set "model=$m" \
    --figure "$work/$(basename "$m" .joblib).jpg" | tail -1 >> "$out/kitti_share.txt"
done
cat "$out/clipping.md" "$out/kitti_share.txt"
