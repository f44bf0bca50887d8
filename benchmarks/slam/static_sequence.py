"""A fixed camera's labelled frames laid out as a sequence for ``scripts/slam_eval.sh``.

The all-sky imager of ``shared/data`` (``wsiseg_allsky``) films the sky from one place: its
true motion is zero while the clouds drift. Any map ORB-SLAM3 initialises there, and any
motion it tracks, is invented by the sky. No ground truth file is written (a trajectory of
zero length cannot be aligned); the benchmark then reports whether ORB-SLAM3 initialised and
how many frames it tracked.

    python benchmarks/slam/static_sequence.py ../shared/data/wsiseg_allsky OUT \
        [--prefix P] [--count N]

Calibration: an equidistant lens whose detected circle spans 180 degrees (f = R / (pi / 2)),
as ``sky-filter pose-eval --static-camera`` assumes; ``slam_eval`` undistorts it to a pinhole
view of the lens's centre.
"""

from __future__ import annotations

import argparse
import math
import shutil
import sys
from pathlib import Path

import cv2
import yaml

from sky_filter_ros.filter.fov import detect_fov


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", help="a labelled source folder (images/)")
    p.add_argument("out")
    p.add_argument("--prefix", default="", help="only images whose name starts so")
    p.add_argument("--count", type=int, default=50)
    p.add_argument("--fps", type=float, default=1.0)
    args = p.parse_args(argv)
    images = sorted(i for i in (Path(args.source) / "images").iterdir()
                    if i.name.startswith(args.prefix))[:args.count]
    if len(images) < 3:
        print(f"{args.source}: fewer than 3 images", file=sys.stderr)
        return 2
    out = Path(args.out)
    (out / "images").mkdir(parents=True, exist_ok=True)
    first = cv2.imread(str(images[0]), cv2.IMREAD_COLOR)
    fov = detect_fov(first)
    if not fov.is_circle:
        print(f"{images[0]}: no lens circle found", file=sys.stderr)
        return 2
    f = fov.radius / (math.pi / 2)
    height, width = first.shape[:2]
    lines = []
    for i, path in enumerate(images):
        shutil.copy(path, out / "images" / f"{i:06d}{path.suffix}")
        lines.append(f"{i:06d} {i / args.fps:.6f} {path.name}")
    (out / "timestamps.txt").write_text("\n".join(lines) + "\n")
    (out / "calib.yaml").write_text(yaml.safe_dump({
        "width": width, "height": height, "fps": args.fps, "distortion_model": "equidistant",
        "camera_matrix": [f, 0.0, fov.center_x, 0.0, f, fov.center_y, 0.0, 0.0, 1.0],
        "distortion": [0.0, 0.0, 0.0, 0.0]}))
    print(f"{out}: {len(images)} frames, lens circle {fov.describe()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
