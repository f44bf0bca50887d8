"""Per-stage cost of the filter on real frames of every source, one thread, beside ORB alone.

    .venv/bin/python benchmarks/bench_pipeline.py [--frames 6] [--repeats 10] [--json out.json]
        [--features 2000] [--sources fisheye_gnss_sky wsiseg_allsky camvid ade20k]

Frames: evenly spaced images of each source folder of ../shared/data (the committed samples
when it is absent), resized to 1280x966 (WoodScape's frame size), and with --own-size also at
their own size. ORB's own cost depends on the scene (about 10 ms on an all-sky frame, 25 ms on
a street), so the ratio is taken per source. For each source and ORB keypoint budget it prints
the median and p95 ms of every stage and the ratio of the whole per-frame cost (debug overlay
off) to ORB alone (cv2.ORB.detectAndCompute on the grey image, measured in the same run).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from sensor_msgs.msg import Image, PointCloud2, PointField  # noqa: E402

from sky_filter_ros import frame_outputs, image_conversion  # noqa: E402
from sky_filter_ros.features import OrbSettings  # noqa: E402
from sky_filter_ros.pipeline import SkyFilter  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TYPES = frame_outputs.MessageTypes(Image, PointCloud2, PointField)


SOURCES = ("fisheye_gnss_sky", "wsiseg_allsky", "camvid", "ade20k")


def load_frames(source: str, limit: int) -> tuple[list[np.ndarray], str]:
    """Up to ``limit`` evenly spaced frames of one source (the committed samples as fallback)."""
    shared = ROOT.parent / "shared" / "data" / source / "images"
    folder = shared if shared.is_dir() else ROOT / "samples" / source / "images"
    paths = sorted(p for p in folder.glob("*") if p.suffix.lower() in (".jpg", ".png"))
    paths = paths[:: max(1, len(paths) // limit)][:limit]
    return [cv2.imread(str(p)) for p in paths], str(folder)


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, (time.perf_counter() - t) * 1e3


def bench(frames: list[np.ndarray], n_features: int, repeats: int) -> dict[str, list[float]]:
    f = SkyFilter.load(n_features=n_features)
    orb = OrbSettings(n_features=n_features).create()
    stages: dict[str, list[float]] = {k: [] for k in (
        "image_conversion", "fov_mask", "orb_detect", "features", "classification",
        "message_building", "debug_overlay", "whole_frame", "orb_alone", "keypoints")}
    for image in frames:
        msg = image_conversion.fill_image(Image(), image, "bgr8")
        f.process(image)  # the FoV is detected once per frame size, then reused
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        for _ in range(repeats):
            _, orb_ms = timed(orb.detectAndCompute, grey, None)
            t0 = time.perf_counter()
            array, conv_ms = timed(image_conversion.image_to_array, msg)
            result = f.process(array)
            _, msg_ms = timed(frame_outputs.keypoint_clouds, TYPES, msg.header, result, False)
            whole = (time.perf_counter() - t0) * 1e3
            _, overlay_ms = timed(frame_outputs.debug_image, TYPES, msg.header, array, result,
                                  whole)
            t = result.timings_ms
            for key, value in (("image_conversion", conv_ms), ("fov_mask", t["fov"]),
                               ("orb_detect", t["orb"]), ("features", t["features"]),
                               ("classification", t["classify"]),
                               ("message_building", msg_ms), ("debug_overlay", overlay_ms),
                               ("whole_frame", whole), ("orb_alone", orb_ms),
                               ("keypoints", float(len(result.points)))):
                stages[key].append(value)
    return stages


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=6, help="frames per source")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--features", type=int, nargs="*", default=[2000])
    parser.add_argument("--sources", nargs="*", default=list(SOURCES))
    parser.add_argument("--own-size", action="store_true", help="also at the frames' own size")
    parser.add_argument("--json", help="also write the figures to this file")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print(f"one thread; OpenCV {cv2.__version__}, numpy {np.__version__}; {args.repeats} repeats "
          f"per frame; model {SkyFilter.load().model.model_id}")
    report = {}
    ratios = []
    for source in args.sources:
        frames, folder = load_frames(source, args.frames)
        if not frames:
            continue
        sizes = {"1280x966": [cv2.resize(f, (1280, 966)) for f in frames]}
        if args.own_size:
            sizes["own size"] = frames
        for size, images in sizes.items():
            for n in args.features:
                stages = bench(images, n, args.repeats)
                label = f"{source} ({len(images)} frames from {folder}), {size}, " \
                        f"orb.n_features={n}"
                print(f"\n{label}: {np.mean(stages['keypoints']):.0f} keypoints per frame")
                print(f"  {'stage':18s} {'median ms':>10s} {'p95 ms':>8s}")
                for key, values in stages.items():
                    if key == "keypoints":
                        continue
                    print(f"  {key:18s} {np.median(values):10.2f} "
                          f"{np.percentile(values, 95):8.2f}")
                ratio = np.median(stages["whole_frame"]) / np.median(stages["orb_alone"])
                extra = (np.median(stages["features"]) + np.median(stages["classification"])) \
                    / np.median(stages["orb_alone"])
                print(f"  whole frame / ORB alone: {ratio:.2f}x; features + classification: "
                      f"{extra:.0%} of ORB alone")
                ratios.append((source, size, n, ratio))
                report[label] = {k: {"median": float(np.median(v)),
                                     "p95": float(np.percentile(v, 95))}
                                 for k, v in stages.items()}
                report[label]["ratio_whole_to_orb"] = float(ratio)
                report[label]["features_classification_share_of_orb"] = float(extra)
    print("\nwhole frame / ORB alone, per source:")
    for source, size, n, ratio in ratios:
        print(f"  {source:18s} {size:9s} n_features={n}: {ratio:.2f}x")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
