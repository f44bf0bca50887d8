"""What each feature family costs a frame, beside ORB alone, on real frames of every source.

    .venv/bin/python benchmarks/bench_features.py [--frames 4] [--repeats 10] [--json out.json]
        [--model my_model.joblib]

The feature stage computes only the families a model asks for, so a family's cost is the time
of the matrix with it minus the time of the matrix without it, through the public
``features.feature_matrix`` on the same frames and keypoints (1280x966, ORB 2000, one thread),
each variant run in turn on every repeat, after ORB as in the pipeline, so that a slow phase of
the machine and what ORB leaves in the caches fall on all of them alike. ``base`` is what every
model of this package that reads the large patch pays (the half- and quarter-size copies, the
centre pixel, the large patch's statistics, the keypoint attributes; a model of the keypoint's
own pixel pays none of the copies: ``scripts/cost_frontier.sh``); the whole matrix of the model
(the shipped one, or ``--model``'s) and its classification are timed too, and, in a run of its
own, the part of that matrix spent inside OpenCV's calls (resizes, colour conversions, integral
images, Canny, connected components): what a compiled glue around them (numba, C) could not
save; and the same matrix with the patch statistics in numpy (``patch_stats``), what their
compiled kernel saves. It answers where the filter's cost beside ORB goes, and what a feature
set would save.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import re
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from bench_pipeline import add_frame_options, load_frames, pin_opencv_threads  # noqa: E402

from sky_filter_ros.filter import features, patch_stats, sharpness, structure  # noqa: E402
from sky_filter_ros.filter.pipeline import SkyFilter  # noqa: E402

#: the columns every shipped model reads, whatever else it asks for
BASE = tuple(n for n in features.CONTEXT_FEATURES
             if n.startswith(("centre_", "large_", "kp_")) and n not in structure.NAMES)
FAMILIES = {
    "small patch (3x3 at half size)": features.SMALL_PATCH,
    "texture, 8 and 24 px boxes (gradient, smooth share)": tuple(
        n for n in structure.TEXTURE_NEAR if not n.startswith("edge_density_")),
    "Canny edge density, 8 and 24 px boxes": tuple(
        n for n in structure.TEXTURE_NEAR if n.startswith("edge_density_")),
    "texture, 48 and 96 px boxes": tuple(n for n in structure.TEXTURE
                                         if n not in structure.TEXTURE_NEAR),
    "keypoint density": structure.DENSITY,
    "regions and colour relative to the frame's sky": structure.REGIONS,
    "sharpness at full resolution (9x9 patches)": sharpness.NAMES,
}


WHOLE = "the model's whole matrix"
#: the row of the model's matrix spent inside OpenCV's own calls
IN_OPENCV = "of which inside OpenCV calls"
#: the model's matrix with the patch statistics in numpy (where the kernel is not built)
IN_NUMPY = "the same, patch statistics in numpy"


def _opencv_functions() -> list[str]:
    """The cv2 functions that the feature stage calls, read from its source."""
    text = "".join(inspect.getsource(m) for m in (features, structure, sharpness))
    return sorted(set(re.findall(r"\bcv2\.([A-Za-z_]\w*)\(", text)))


@contextmanager
def time_in_opencv(spent: list[float]) -> Iterator[None]:
    """Add to ``spent[0]`` the seconds spent inside the feature stage's cv2 calls while in the
    block: what a compiled glue around them could not save. The stage reads ``cv2.<name>`` at
    each call, so timed wrappers in the module stand in for them (a microsecond a call)."""
    originals = {name: getattr(cv2, name) for name in _opencv_functions()}

    def timed(function: Callable[..., Any]) -> Callable[..., Any]:
        def call(*args: Any, **kwargs: Any) -> Any:
            t = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                spent[0] += time.perf_counter() - t
        return call

    for name, function in originals.items():
        setattr(cv2, name, timed(function))
    try:
        yield
    finally:
        for name, function in originals.items():
            setattr(cv2, name, function)


def bench(sky_filter: SkyFilter, frames: list[np.ndarray],
          repeats: int) -> dict[str, list[float]]:
    orb = sky_filter.settings.orb.create()
    variants = {"base": features.column_indices(BASE)}
    variants.update({name: features.column_indices(BASE + cols) for name, cols in FAMILIES.items()})
    variants[WHOLE] = features.column_indices(sky_filter.model.feature_names)
    compiled = patch_stats.IMPLEMENTATION == "compiled"
    times: dict[str, list[float]] = {k: [] for k in ("orb alone", *variants, IN_OPENCV,
                                                     *([IN_NUMPY] if compiled else []),
                                                     "classification")}
    for image in frames:
        fov = sky_filter.field_of_view(image)
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        keypoints = features.detect(orb, image, fov, grey)
        for _ in range(repeats):
            for name, cols in variants.items():
                # ORB before each variant, as in the pipeline: what it leaves in the caches
                # falls on every variant alike
                t = time.perf_counter()
                orb.detectAndCompute(grey, None)
                times["orb alone"].append((time.perf_counter() - t) * 1e3)
                t = time.perf_counter()
                x = features.feature_matrix(image, keypoints, fov, cols, grey=grey)
                times[name].append((time.perf_counter() - t) * 1e3)
            # the model's matrix once more, in a run of its own: its OpenCV calls timed
            orb.detectAndCompute(grey, None)
            spent = [0.0]
            with time_in_opencv(spent):
                features.feature_matrix(image, keypoints, fov, variants[WHOLE], grey=grey)
            times[IN_OPENCV].append(spent[0] * 1e3)
            if compiled:  # what the compiled patch statistics save
                orb.detectAndCompute(grey, None)
                patch_stats.IMPLEMENTATION = "numpy"
                t = time.perf_counter()
                features.feature_matrix(image, keypoints, fov, variants[WHOLE], grey=grey)
                times[IN_NUMPY].append((time.perf_counter() - t) * 1e3)
                patch_stats.IMPLEMENTATION = "compiled"
            t = time.perf_counter()
            sky_filter.model.ensemble.predict_proba(x)  # x: the model's matrix, timed last
            times["classification"].append((time.perf_counter() - t) * 1e3)
    return times


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_frame_options(parser, frames=4)
    args = parser.parse_args()
    pin_opencv_threads(args, f"1280x966, ORB 2000; {args.repeats} repeats per frame")
    sky_filter = SkyFilter.load(args.model)
    report = {}
    for source in args.sources:
        frames, folder = load_frames(source, args.frames)
        if not frames:
            continue
        times = bench(sky_filter, [cv2.resize(f, (1280, 966)) for f in frames], args.repeats)
        median = {k: float(np.median(v)) for k, v in times.items()}
        orb, base = median["orb alone"], median["base"]
        print(f"\n{source} ({len(frames)} frames from {folder}): median ms per frame")
        print(f"  {'':48s} {'ms':>6s} {'of ORB alone':>13s}")
        for name, ms in median.items():
            cost = ms - base if name in FAMILIES else ms
            label = f"+ {name}" if name in FAMILIES else f"  {name}" if name in (
                IN_OPENCV, IN_NUMPY) else name
            print(f"  {label:48s} {cost:6.2f} {cost / orb:12.1%}")
        report[source] = {"median_ms": median,
                          "family_ms": {n: median[n] - base for n in FAMILIES}}
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
