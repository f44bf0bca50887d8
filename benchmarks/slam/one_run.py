"""One ORB-SLAM3 monocular run over prepared frames, in a process of its own.

Each run starts fresh (ORB-SLAM3 keeps global state, and a crash of one run must not end the
benchmark), reads the frames of one condition in order and writes, per frame, the tracking
state, whether the pose is valid, the tracked map points and the camera pose (TUM row).

    python benchmarks/slam/one_run.py FRAMES_DIR STAMPS.txt VOCABULARY SETTINGS OUT.json

pyorbslam3 is GPL-3.0: an optional tool of the benchmark, imported here only, never by the
package (``test/test_layers.py``).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np


def _quaternion(r: np.ndarray) -> list[float]:
    """x y z w of a rotation matrix."""
    w = np.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2
    y = np.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2
    z = np.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2
    x = np.copysign(x, r[2, 1] - r[1, 2])
    y = np.copysign(y, r[0, 2] - r[2, 0])
    z = np.copysign(z, r[1, 0] - r[0, 1])
    return [float(x), float(y), float(z), float(w)]


def main(argv: list[str]) -> int:
    import pyorbslam3  # the optional tool: installed by scripts/slam_eval.sh

    frames_dir, stamps_file, vocabulary, settings, out = map(Path, argv[:5])
    stamps = [float(s) for s in stamps_file.read_text().split()]
    frames = sorted(frames_dir.glob("*.png"))
    if len(frames) != len(stamps):
        print(f"{frames_dir}: {len(frames)} frames for {len(stamps)} stamps", file=sys.stderr)
        return 2
    slam = pyorbslam3.Slam(str(vocabulary), str(settings), pyorbslam3.Sensor.MONOCULAR)
    rows, ms = [], []
    try:
        for path, stamp in zip(frames, stamps, strict=True):
            image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            started = time.perf_counter()
            result = slam.track_monocular(image, stamp)
            ms.append((time.perf_counter() - started) * 1e3)
            # tracked: the state is OK. pyorbslam3 also flags the pose of a RECENTLY_LOST frame
            # valid, and that pose is ORB-SLAM3's identity placeholder
            tracked = bool(result.pose_valid) and result.state.name in ("OK", "OK_KLT")
            row = {"t": stamp, "state": result.state.name, "valid": tracked,
                   "points": int(result.num_tracked_points)}
            if tracked:
                pose = np.asarray(result.pose_wc, float)
                row["tum"] = [stamp, *map(float, pose[:3, 3]), *_quaternion(pose[:3, :3])]
            rows.append(row)
    finally:
        slam.shutdown()
    out.write_text(json.dumps({"frames": rows, "ms_per_frame": float(np.median(ms))}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
