"""The shipped forest's numpy traversal beside OpenCV's compiled forest of the same size.

    .venv/bin/python benchmarks/bench_classifier.py [--frames 3] [--repeats 50]

Why: classification is a fixed cost of every frame (about 0.5 ms for the shipped 9-tree
forest), and on an all-sky frame, where ORB itself takes about 10 ms, 1.2x leaves only 2 ms
beside ORB for everything. This
checks whether a compiled traversal already on a Jazzy robot (``cv2.ml.RTrees``, part of
opencv-python) would be cheaper: it fits an RTrees regression forest of the shipped forest's
shape (trees, depth, features) to the shipped model's own probabilities on real feature rows of
every source, and times both on the same rows, one thread. (Its accuracy is not the point; its
cost is: it has every node a depth-6 tree can have, as many as the shipped trees at most.)
"""

from __future__ import annotations

import argparse
import os
import sys
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from bench_pipeline import SOURCES, load_frames  # noqa: E402

from sky_filter_ros.filter import features  # noqa: E402
from sky_filter_ros.filter.pipeline import SkyFilter  # noqa: E402


def median_ms(fn, x: np.ndarray, repeats: int) -> float:
    fn(x)  # warm-up: the first call pays for page faults and caches
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(x)
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=3, help="frames per source")
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    cv2.setNumThreads(1)
    f = SkyFilter.load()
    forest = f.model.ensemble
    columns = features.column_indices(f.model.feature_names)
    rows = []
    for source in SOURCES:
        frames, _ = load_frames(source, args.frames)
        for image in frames:
            image = cv2.resize(image, (1280, 966))
            result = f.process(image)
            rows.append(features.feature_matrix(image, result.keypoints, result.fov, columns))
    x = np.ascontiguousarray(np.concatenate(rows), dtype=np.float32)
    target = forest.predict_proba(x).astype(np.float32)
    rtrees = cv2.ml.RTrees_create()
    rtrees.setMaxDepth(forest.depth)
    rtrees.setMinSampleCount(2)
    rtrees.setActiveVarCount(max(1, int(0.3 * forest.n_features)))
    rtrees.setRegressionAccuracy(0)
    rtrees.setTermCriteria((cv2.TERM_CRITERIA_MAX_ITER, forest.n_trees, 0))
    rtrees.train(x, cv2.ml.ROW_SAMPLE, target)
    print(f"one thread; OpenCV {cv2.__version__}, numpy {np.__version__}; model "
          f"{f.model.model_id}: {forest.n_trees} trees of depth {forest.depth}, "
          f"{forest.n_features} features; {len(x)} rows from {args.frames} frames of each of "
          f"{', '.join(SOURCES)}")
    print(f"  {'per 2000 rows':34s} {'median ms':>10s}")
    for start in range(0, len(x) - 1999, 2000 * max(1, len(x) // 2000 // 8)):
        block = x[start:start + 2000]
        numpy_ms = median_ms(forest.predict_proba, np.asfortranarray(block), args.repeats)
        opencv_ms = median_ms(rtrees.predict, block, args.repeats)
        print(f"  rows {start:6d}-{start + 1999:6d}: numpy traversal {numpy_ms:6.2f}, "
              f"cv2.ml.RTrees {opencv_ms:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
