"""The dense mask and the masked image: their cost per frame, and what corner detectors find on
the masked image, on real frames of every source.

    .venv/bin/python benchmarks/bench_masks.py [--frames 6] [--repeats 10] [--quality-limit 0]
        [--json out.json]

Cost: frames as in bench_pipeline.py (evenly spaced per source, resized to 1280x966), one
thread: ORB alone (``detectAndCompute`` on the grey frame); the mask route (what the node runs
when only masks are read: ``process(with_mask=True, with_keypoints=False)``, no ORB); the
keypoint path, and the mask's cost on top of it (its ``mask`` timing: cell features, the cell
forest, the full-size mask), plus building the two mono8 messages; the masked image's cost is
``masked_image.apply`` given the quarter-size copy the mask made, as the node calls it.

Quality: every labelled image of ../shared/data (each at its own size; ``--quality-limit N``
per source for a quick run), with the shipped model's mask. On the original image, on the
masked image (smooth fill) and on the naive black fill, ORB (the node's settings) and
``cv2.goodFeaturesToTrack`` (2000 corners, quality 0.01, distance 5) are run over the field of
view; reported per source: the share of their keypoints in ground-truth sky more than 5 px from
the true sky boundary, and how many keypoints lie within 5 px of the mask's own edge.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections import defaultdict
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

from sky_filter_ros import process_memory  # noqa: E402

# frame-sized buffers from the heap, as the node and the bag tools keep them
# (process_memory.py): without it a fresh mmap per buffer adds its page faults to every stage
process_memory.reuse_frame_buffers()

import cv2  # noqa: E402
import numpy as np  # noqa: E402
from bench_pipeline import SOURCES, load_frames, settle_fov  # noqa: E402
from std_msgs.msg import Header  # noqa: E402

from sky_filter_ros.filter import dense_mask, masked_image  # noqa: E402
from sky_filter_ros.filter.pipeline import SkyFilter  # noqa: E402
from sky_filter_ros.ros.messages import frame_outputs  # noqa: E402
from sky_filter_training.evaluation import datasets, mask_scoring  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
HEADER = Header(frame_id="camera")


def cost(frames: list[np.ndarray], repeats: int) -> dict[str, float]:
    f = SkyFilter.load()
    orb = f.settings.orb.create()
    times: dict[str, list[float]] = defaultdict(list)
    for image in frames:
        settle_fov(f, image)
        f.process(image, with_mask=True)  # the FoV's mask is made once per field of view
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        for _ in range(repeats):
            t0 = time.perf_counter()
            orb.detectAndCompute(grey, None)
            times["orb_alone"].append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            f.process(image, with_mask=True, with_keypoints=False)
            times["mask_route"].append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            f.process(image)
            times["keypoint_path"].append((time.perf_counter() - t0) * 1e3)
            result = f.process(image, with_mask=True)
            times["mask"].append(result.timings_ms["mask"])
            t1 = time.perf_counter()
            frame_outputs.mask_images(HEADER, result.usable, True, True)
            times["mask_messages"].append((time.perf_counter() - t1) * 1e3)
            t2 = time.perf_counter()
            masked_image.apply(image, result.usable, result.quarter)  # as the node does
            times["masked_image"].append((time.perf_counter() - t2) * 1e3)
    return {k: float(np.median(v)) for k, v in times.items()}


def _detectors():
    orb = SkyFilter.load().settings.orb.create()

    def gftt(grey, mask):
        pts = cv2.goodFeaturesToTrack(grey, 2000, 0.01, 5, mask=mask)
        return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2)

    return {"orb": lambda g, m: mask_scoring.detect_points(orb, g, m), "gftt": gftt}


def quality(limit: int) -> dict[str, dict[str, float]]:
    f = SkyFilter.load()
    items = datasets.open_any(ROOT.parent / "shared" / "data").items
    if limit:
        items = [i for s in datasets.iter_sources(items)
                 for i in [j for j in items if j.source == s][:limit]]
    detectors = _detectors()
    totals: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for item in items:
        bgr, sky, void = item.load()
        result = f.process(bgr, fov=_own_fov(bgr), with_mask=True)
        usable = result.usable
        h, w = bgr.shape[:2]
        inside = dense_mask.fov_mask(result.fov, h, w)
        valid = np.ones((h, w), bool) if inside is None else inside > 0
        if void is not None:
            valid &= ~void
        far_sky = sky & ~mask_scoring.boundary_band(sky) & valid
        mask_edge = mask_scoring.boundary_band(usable == 0) & valid
        variants = {"original": bgr, "smooth_fill": masked_image.apply(bgr, usable),
                    "black_fill": masked_image.black_fill(bgr, usable)}
        for vname, frame in variants.items():
            grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            for dname, detect in detectors.items():
                pts = detect(grey, inside)
                xs = np.clip(pts[:, 0].astype(int), 0, w - 1)
                ys = np.clip(pts[:, 1].astype(int), 0, h - 1)
                t = totals[f"{item.source}|{dname}|{vname}"]
                t["keypoints"] += int(valid[ys, xs].sum())
                t["in_far_sky"] += int(far_sky[ys, xs].sum())
                t["at_mask_edge"] += int(mask_edge[ys, xs].sum())
                t["frames"] += 1
    out = {}
    for key, t in sorted(totals.items()):
        out[key] = {"frames": int(t["frames"]), "keypoints": int(t["keypoints"]),
                    "sky_share_outside_band": t["in_far_sky"] / max(t["keypoints"], 1),
                    "at_mask_edge": int(t["at_mask_edge"])}
    return out


def _own_fov(bgr: np.ndarray):
    """Each labelled image is its own camera here (the folders mix sizes): detect per image."""
    from sky_filter_ros.filter.fov import detect_fov

    return detect_fov(bgr)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--quality-limit", type=int, default=0)
    ap.add_argument("--no-quality", action="store_true")
    ap.add_argument("--no-cost", action="store_true", help="the quality part only (its figures "
                    "do not depend on the machine's load)")
    ap.add_argument("--json")
    args = ap.parse_args()
    report: dict[str, object] = {"cost_ms_1280x966": {}, "quality": {}}
    if not args.no_cost:
        print("cost at 1280x966, one thread, median ms per frame")
        print(f"{'source':18} {'ORB alone':>10} {'mask route':>11} {'keypoint path':>14} "
              f"{'+ mask':>7} {'mask msgs':>10} {'masked image':>13}")
    for source in () if args.no_cost else SOURCES:
        frames, _ = load_frames(source, args.frames)
        frames = [cv2.resize(im, (1280, 966), interpolation=cv2.INTER_AREA) for im in frames]
        c = cost(frames, args.repeats)
        report["cost_ms_1280x966"][source] = c  # type: ignore[index]
        print(f"{source:18} {c['orb_alone']:10.1f} {c['mask_route']:11.2f} "
              f"{c['keypoint_path']:14.1f} {c['mask']:7.2f} {c['mask_messages']:10.2f} "
              f"{c['masked_image']:13.1f}")
    if not args.no_quality:
        q = quality(args.quality_limit)
        report["quality"] = q
        print("\nkeypoints on the original, the masked image (smooth fill) and the black fill;"
              "\nsky share: in true sky > 5 px from its boundary; at edge: within 5 px of the "
              "mask's edge")
        print(f"{'source':18} {'detector':8} {'image':12} {'keypoints':>10} {'sky share':>10} "
              f"{'at edge':>8}")
        for key, r in q.items():
            source, det, variant = key.split("|")
            print(f"{source:18} {det:8} {variant:12} {r['keypoints']:10d} "
                  f"{100 * r['sky_share_outside_band']:9.1f}% {r['at_mask_edge']:8d}")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
