#!/usr/bin/env bash
# The live node on each real dual-fisheye frame of ../shared/data_unlabelled/dual_fisheye, one
# node per frame (each frame is its own camera), over DDS: prints the field of view it found and
# the keypoints kept and removed, and writes the overlays to out/dual/<frame>/overlay_00.png.
# The README's dual-fisheye figure and its indoor shares come from this command.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
"$root/scripts/setup.sh"
cd "$root"
frames="${1:-$root/../shared/data_unlabelled/dual_fisheye}"
for image in "$frames"/*; do
  name="$(basename "${image%.*}")"
  .venv/bin/sky-filter demo --images "$image" --out "out/dual/$name" --rate 4 | grep "^frame 0:" \
    | sed "s|^frame 0|$name|"
  .venv/bin/python -c "import sys, cv2; from sky_filter_ros.filter.fov import detect_fov; \
from sky_filter_ros.filter.dense_mask import fov_mask; image = cv2.imread(sys.argv[1]); \
fov = detect_fov(image); inside = fov_mask(fov, *image.shape[:2]); \
mask = cv2.imread(sys.argv[2], cv2.IMREAD_GRAYSCALE); \
view = (inside > 0) if inside is not None else (mask >= 0); \
print('   field of view:', fov.describe(), '| mask: %.1f%% of the view masked as sky' \
      % (100.0 * ((mask == 0) & view).sum() / view.sum()))" "$image" "out/dual/$name/mask_00.png"
done
