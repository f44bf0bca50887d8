#!/usr/bin/env bash
# Checks that the filter gives bit-identical results with the robot's library versions
# (OpenCV 4.6 as in Ubuntu 24.04's python3-opencv, numpy 1.26, scikit-learn 1.4, and Python 3.12
# when it is on the machine) as with this project's .venv: builds .venv-robot/, runs the
# pipeline, model, conversion and mask tests in it, and compares the outputs (keypoints, sky
# probabilities, dense masks, masked images) on the sample frames.
# Usage: scripts/robot_parity.sh  (PYTHON=python3.12 to choose the interpreter)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh
python="${PYTHON:-$(command -v python3.12 || command -v python3)}"
venv="$root/.venv-robot"
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
grep -v -E "^(opencv-python-headless|colcon)" requirements.txt > "$venv/requirements-robot.txt"
echo "opencv-python-headless==4.6.0.66" >> "$venv/requirements-robot.txt"
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check \
  -r "$venv/requirements-robot.txt" 2>&1 | { grep -v "^WARNING: Location" || true; }
"$venv/bin/python" -m pip install --quiet --disable-pip-version-check --no-deps \
  --no-build-isolation -e . -e training 2>&1 | { grep -v "^WARNING: Location" || true; }
"$venv/bin/python" -m pytest -q -p no:cacheprovider test/test_pipeline.py test/test_model_file.py \
  test/test_image_conversion.py test/test_masks.py test/test_fov_consensus.py \
  test/test_patch_stats.py
code='
import hashlib, json, sys, cv2, numpy as np, sklearn
from sky_filter_ros.filter import masked_image
from sky_filter_ros.ros.sample_bag import sample_images
from sky_filter_ros.filter.pipeline import BLUR_MODEL_PATH, MONO_MODEL_PATH, SkyFilter
out = {}
for name, f in (("colour", SkyFilter.load()), ("mono", SkyFilter.load(MONO_MODEL_PATH)),
                ("blur", SkyFilter.load(BLUR_MODEL_PATH))):
    for stem, image, _ in sample_images():
        r = f.process(image, with_mask=True)
        out[f"{name}/{stem}"] = [np.concatenate([r.points.ravel(), r.sky_probability]).tolist(),
                                 hashlib.sha256(r.usable.tobytes()).hexdigest(),
                                 hashlib.sha256(masked_image.apply(image, r.usable).tobytes())
                                 .hexdigest()]
json.dump({"versions": [sys.version.split()[0], cv2.__version__, np.__version__,
                        sklearn.__version__], "out": out}, sys.stdout)'
.venv/bin/python -c "$code" > "$venv/out-project.json"
"$venv/bin/python" -c "$code" > "$venv/out-robot.json"
.venv/bin/python - "$venv/out-project.json" "$venv/out-robot.json" <<'PY'
import json, sys
a, b = (json.load(open(x)) for x in sys.argv[1:])
same = a["out"] == b["out"]
print(f"python/opencv/numpy/sklearn {a['versions']} vs {b['versions']}: "
      f"{'identical' if same else 'DIFFERENT'} keypoints, sky probabilities, masks and "
      f"masked images (colour, mono and blur models) on "
      f"{len(a['out']) // 3} sample frames")
sys.exit(0 if same else 1)
PY
