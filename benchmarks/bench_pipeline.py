"""Per-stage cost of the filter on real frames of every source, one thread, beside ORB alone.

    .venv/bin/python benchmarks/bench_pipeline.py [--frames 6] [--repeats 10] [--runs 1]
        [--json out.json] [--features 2000] [--sources fisheye_gnss_sky wsiseg_allsky camvid ade20k]
        [--model my_model.joblib] [--compare other.joblib ...] [--opencv-threads 1]

Frames: evenly spaced images of each source folder of ../shared/data (the committed samples
when it is absent), resized to 1280x966 (WoodScape's frame size), and with --own-size also at
their own size. ORB's own cost depends on the scene (about 10 ms on an all-sky frame, 25 ms on
a street), so the ratio is taken per source. For each source and ORB keypoint budget it prints
the median and p95 ms of every stage and the ratio of the whole per-frame cost (debug overlay
off) to ORB alone (cv2.ORB.detectAndCompute on the grey image, measured in the same run);
with --compare, the same for each further model, timed in turn with the first on every case.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

from sky_filter_ros import process_memory  # noqa: E402

# frame-sized buffers from the heap, as the node and the bag tools keep them
# (process_memory.py): without it a fresh mmap per buffer adds its page faults to every stage
process_memory.reuse_frame_buffers()

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from sensor_msgs.msg import Image, PointCloud2, PointField  # noqa: E402

from sky_filter_ros.filter.features import OrbSettings  # noqa: E402
from sky_filter_ros.filter.pipeline import SkyFilter  # noqa: E402
from sky_filter_ros.ros.messages import frame_outputs, image_conversion  # noqa: E402
from sky_filter_ros.settings import parameters  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
TYPES = frame_outputs.MessageTypes(PointCloud2, PointField)


SOURCES = ("fisheye_gnss_sky", "wsiseg_allsky", "camvid", "sea_sky", "ade20k")


def load_frames(source: str, limit: int) -> tuple[list[np.ndarray], str]:
    """Up to ``limit`` evenly spaced frames of one source (the committed samples as fallback)."""
    shared = ROOT.parent / "shared" / "data" / source / "images"
    folder = shared if shared.is_dir() else ROOT / "samples" / source / "images"
    paths = sorted(p for p in folder.glob("*") if p.suffix.lower() in (".jpg", ".png"))
    paths = paths[:: max(1, len(paths) // limit)][:limit]
    return [cv2.imread(str(p)) for p in paths], str(folder)


def add_frame_options(parser: argparse.ArgumentParser, frames: int) -> None:
    """The options every per-source benchmark of the filter takes: which frames, how often,
    which model, where the figures go."""
    parser.add_argument("--frames", type=int, default=frames, help="frames per source")
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--sources", nargs="*", default=list(SOURCES))
    parser.add_argument("--json", help="also write the figures to this file")
    parser.add_argument("--model", help="a model file other than the shipped one (a model you "
                                        "trained: what its feature set costs)")
    parser.add_argument("--opencv-threads", type=int, default=1,
                        help="OpenCV threads for ORB and the filter alike, as the node's "
                             "opencv_threads parameter (default 1, as the README's figures; "
                             "0 = OpenCV's default, one per core)")


def pin_opencv_threads(args: argparse.Namespace, conditions: str) -> None:
    """Pin OpenCV to one thread, as the figures are defined (or to ``--opencv-threads``, as the
    node's parameter sets it), and say what they were made on."""
    threads = parameters.apply_opencv_threads({"opencv_threads": args.opencv_threads})
    print(f"{'one thread' if threads == 1 else f'{threads} OpenCV threads'}; OpenCV "
          f"{cv2.__version__}, numpy {np.__version__}; {conditions}; "
          f"model {SkyFilter.load(args.model).model.model_id}")


def timed(fn, *args):
    t = time.perf_counter()
    out = fn(*args)
    return out, (time.perf_counter() - t) * 1e3


def settle_fov(f: SkyFilter, image: np.ndarray) -> None:
    """Run the auto field of view's vote to its end on this frame's size before timing: a
    node pays its few detections once at start-up, not on the frames measured here."""
    while f.fov_settling():
        f.field_of_view(image)


def bench(frames: list[np.ndarray], n_features: int, repeats: int,
          model_path: str | None = None) -> dict[str, list[float]]:
    f = SkyFilter.load(model_path, n_features=n_features)
    orb = OrbSettings(n_features=n_features).create()
    stages: dict[str, list[float]] = {k: [] for k in (
        "image_conversion", "fov_mask", "orb_detect", "features", "classification",
        "message_building", "debug_overlay", "whole_frame", "orb_alone", "keypoints")}
    for image in frames:
        msg = image_conversion.fill_image(Image(), image, "bgr8")
        settle_fov(f, image)
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        for _ in range(repeats):
            _, orb_ms = timed(orb.detectAndCompute, grey, None)
            t0 = time.perf_counter()
            array, conv_ms = timed(image_conversion.image_to_array, msg)
            result = f.process(array)
            _, msg_ms = timed(frame_outputs.keypoint_clouds, TYPES, msg.header, result, False)
            whole = (time.perf_counter() - t0) * 1e3
            _, overlay_ms = timed(frame_outputs.debug_image, msg.header, array, result, whole)
            t = result.timings_ms
            for key, value in (("image_conversion", conv_ms), ("fov_mask", t["fov"]),
                               ("orb_detect", t["orb"]), ("features", t["features"]),
                               ("classification", t["classify"]),
                               ("message_building", msg_ms), ("debug_overlay", overlay_ms),
                               ("whole_frame", whole), ("orb_alone", orb_ms),
                               ("keypoints", float(len(result.points)))):
                stages[key].append(value)
    return stages


def ratio(stages: dict[str, list[float]]) -> float:
    return float(np.median(stages["whole_frame"]) / np.median(stages["orb_alone"]))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    add_frame_options(parser, frames=6)
    parser.add_argument("--runs", type=int, default=1,
                        help="repeat the whole benchmark, every source in turn, and give the "
                             "range of the ratios: a shared machine is slower for a while")
    parser.add_argument("--features", type=int, nargs="*", default=[2000])
    parser.add_argument("--own-size", action="store_true", help="also at the frames' own size")
    parser.add_argument("--compare", nargs="+", default=[], metavar="MODEL",
                        help="more model files, each timed after --model's on every case of "
                             "every run, so that a slow phase of the machine falls on all "
                             "alike; a table of each one's ratios ends the output")
    args = parser.parse_args()
    pin_opencv_threads(args, f"{args.repeats} repeats per frame, {args.runs} run(s)")
    cases = []  # (label, source, size, n_features, images)
    for source in args.sources:
        frames, folder = load_frames(source, args.frames)
        if not frames:
            continue
        sizes = {"1280x966": [cv2.resize(f, (1280, 966)) for f in frames]}
        if args.own_size:
            sizes["own size"] = frames
        for size, images in sizes.items():
            for n in args.features:
                label = f"{source} ({len(images)} frames from {folder}), {size}, " \
                        f"orb.n_features={n}"
                cases.append((label, source, size, n, images))
    models = [args.model, *args.compare]
    # per model (in the order given), per case: one stage dict per run
    timings: list[dict[str, list[dict[str, list[float]]]]] = [
        {c[0]: [] for c in cases} for _ in models]
    for _ in range(args.runs):
        for label, _source, _size, n, images in cases:
            for path, runs_of_model in zip(models, timings, strict=True):
                runs_of_model[label].append(bench(images, n, args.repeats, path))
    runs = timings[0]
    report: dict[str, dict[str, Any]] = {}
    summary = []
    for label, source, size, n, _images in cases:
        stages = {k: [v for run in runs[label] for v in run[k]] for k in runs[label][0]}
        per_run = [ratio(run) for run in runs[label]]
        print(f"\n{label}: {np.mean(stages['keypoints']):.0f} keypoints per frame")
        print(f"  {'stage':18s} {'median ms':>10s} {'p95 ms':>8s}")
        for key, values in stages.items():
            if key != "keypoints":
                print(f"  {key:18s} {np.median(values):10.2f} {np.percentile(values, 95):8.2f}")
        whole = float(np.median(per_run))  # the typical run; stage medians pool every run
        extra = (np.median(stages["features"]) + np.median(stages["classification"])) \
            / np.median(stages["orb_alone"])
        spread = f" (runs {min(per_run):.2f}-{max(per_run):.2f}x)" if len(per_run) > 1 else ""
        print(f"  whole frame / ORB alone: {whole:.2f}x{spread}; features + classification: "
              f"{extra:.0%} of ORB alone")
        summary.append((source, size, n, whole, spread))
        report[label] = {k: {"median": float(np.median(v)), "p95": float(np.percentile(v, 95))}
                         for k, v in stages.items()}
        report[label]["ratio_whole_to_orb"] = whole
        report[label]["ratio_whole_to_orb_per_run"] = per_run
        report[label]["features_classification_share_of_orb"] = float(extra)
    print("\nwhole frame / ORB alone, per source:")
    for source, size, n, whole, spread in summary:
        print(f"  {source:18s} {size:9s} n_features={n}: {whole:.2f}x{spread}")
    if args.compare:
        print_comparison(models, timings, cases)
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=2))
    return 0


def print_comparison(models: list[str | None], timings: list[dict[str, list[dict]]],
                     cases: list[tuple]) -> None:
    """Per model: its feature set's size and, per case, the whole frame / ORB alone (median
    run, and the range over the runs) and the ms of features + classification."""
    print("\nwhole frame / ORB alone per model, timed in turn in the same runs "
          "(features + classification, median ms):")
    for path, runs_of_model in zip(models, timings, strict=True):
        loaded = SkyFilter.load(path).model
        print(f"  {Path(path).name if path else 'shipped model'} "
              f"({len(loaded.feature_names)} features, {loaded.ensemble.n_trees} trees)")
        for label, source, size, n, _images in cases:
            per_run = [ratio(run) for run in runs_of_model[label]]
            extra = np.median([np.add(run["features"], run["classification"])
                               for run in runs_of_model[label]])
            print(f"    {source:18s} {size:9s} n_features={n}: {np.median(per_run):.2f}x "
                  f"(runs {min(per_run):.2f}-{max(per_run):.2f}x), {extra:.2f} ms")


if __name__ == "__main__":
    sys.exit(main())
