"""Step 1: keypoints, features and labels for every image, one sample file per image.

Features come from :func:`sky_filter_ros.filter.features.extract`, the node's own code. Each
keypoint
gets two labels: the mask at its centre pixel (the source method's label) and the share of sky
in its 31x31 patch; its distance to the nearest mask boundary is kept too, so metrics can leave
out the boundary band where the centre label is a coin toss. Void keypoints are dropped here.

Sample files are written per image and atomically, so an interrupted run resumes where it
stopped, and memory does not grow with the number of images.
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

from sky_filter_ros.errors import DatasetError
from sky_filter_ros.filter import features
from sky_filter_ros.filter.features import OrbSettings
from sky_filter_training.evaluation.datasets import LabelledImage
from sky_filter_training.evaluation.degrade import Degradation
from sky_filter_training.evaluation.labels import label_keypoints, tree_convention


def sample_path(out_dir: Path, item: LabelledImage) -> Path:
    return out_dir / "samples" / (item.image_id.replace("/", "__") + ".npz")


def extract_one(item: LabelledImage, orb: OrbSettings, out_dir: Path,
                convention: str = "as-labelled", mono: bool = False,
                degradation: Degradation | None = None) -> dict:
    """Extract one image into its sample file; returns counts or the reason it was skipped.

    ``convention``: ``tree`` relabels the mask first as CamVid and ADE20K label trees (the sky
    between branches becomes tree, :func:`~sky_filter_training.evaluation.labels.tree_convention`).
    ``mono``: the image as a greyscale camera gives it (for a model of mono cameras).
    ``degradation``: a blurred copy of the image instead
    (:mod:`~sky_filter_training.evaluation.degrade`); the labels are the mask's, at the copy's own
    keypoints.
    """
    kind = "mono" if mono else "colour"
    blur = degradation.spec if degradation else "none"
    target = sample_path(out_dir, item)
    if target.exists():
        with np.load(target) as done:
            made_with = str(done["label_convention"]) if "label_convention" in done \
                else "as-labelled"
            if made_with != convention:
                raise DatasetError(f"{target} was labelled {made_with!r}, not {convention!r}: "
                                   "extract into another --out")
            made_from = str(done["input"]) if "input" in done else "colour"
            if made_from != kind:
                raise DatasetError(f"{target} was extracted from {made_from} images, not "
                                   f"{kind}: extract into another --out")
            made_blur = str(done["degradation"]) if "degradation" in done else "none"
            if made_blur != blur:
                raise DatasetError(f"{target} was extracted with degradation {made_blur!r}, "
                                   f"not {blur!r}: extract into another --out")
            return {"image_id": item.image_id, "keypoints": int(len(done["label"])),
                    "resumed": True}
    try:
        image, sky, void = item.load()
    except DatasetError as exc:
        return {"image_id": item.image_id, "skipped": str(exc)}
    if convention == "tree":
        sky = tree_convention(sky)
    if degradation is not None:  # the optics blur the scene before a mono sensor greys it
        image = degradation.apply(image, item.image_id)
    if mono:
        image = features.as_mono(image)
    keypoints, x, fov = features.extract(image, orb)
    labels = label_keypoints(keypoints.points, sky, void)
    k = labels.keep
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=target.parent, suffix=".tmp.npz")
    os.close(fd)
    np.savez_compressed(
        tmp, x=x[k], label=labels.is_sky[k], sky_share=labels.sky_share[k],
        boundary_distance=labels.boundary_distance[k], points=keypoints.points[k],
        descriptors=keypoints.descriptors[k], image_id=item.image_id, source=item.source,
        group=item.group, image_path=str(item.image_path), label_convention=convention,
        input=kind, degradation=blur,
        fov=np.array([fov.center_x, fov.center_y, fov.radius, float(fov.is_circle)]))
    os.replace(tmp, target)
    return {"image_id": item.image_id, "keypoints": int(k.sum()), "void_dropped": int((~k).sum())}


def run(items: list[LabelledImage], orb: OrbSettings, out_dir: Path, jobs: int = 1,
        progress: bool = True, convention: str = "as-labelled", mono: bool = False,
        degradation: Degradation | None = None) -> dict:
    """Extract every item (in parallel over images); print keypoints/s and peak memory."""
    from tqdm import tqdm

    out_dir.mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    results = []
    tasks = (delayed(extract_one)(item, orb, out_dir, convention, mono, degradation)
             for item in items)
    runner = Parallel(n_jobs=jobs, return_as="generator", batch_size=1)
    for r in tqdm(runner(tasks), total=len(items), desc="extract", unit="img",
                  disable=not progress, file=sys.stderr):
        results.append(r)
    seconds = time.perf_counter() - start
    skipped = [(r["image_id"], r["skipped"]) for r in results if "skipped" in r]
    n_kp = sum(r.get("keypoints", 0) for r in results if not r.get("resumed"))
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    summary = {"images": len(items), "skipped": skipped, "keypoints_new": n_kp,
               "resumed": sum(1 for r in results if r.get("resumed")),
               "void_dropped": sum(r.get("void_dropped", 0) for r in results),
               "seconds": round(seconds, 1), "keypoints_per_s": round(n_kp / max(seconds, 1e-9)),
               "peak_rss_mb": round(peak_mb)}
    for image_id, reason in skipped:
        print(f"skipped {image_id}: {reason}", file=sys.stderr)
    print(f"extracted {n_kp} keypoints from {len(items) - len(skipped) - summary['resumed']} "
          f"images ({summary['resumed']} resumed, {len(skipped)} skipped) in {seconds:.1f} s: "
          f"{summary['keypoints_per_s']} keypoints/s, peak memory {peak_mb:.0f} MB "
          "(this process)", file=sys.stderr)
    return summary
