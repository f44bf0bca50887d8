"""Keypoint decisions read from the mask's cell map: how well do they rank on a camera left out?

    python research/cell_keypoints/study.py ../shared/data [--limit-per-source N]

Why (the cost-by-route issue, item 3): the keypoint route costs ORB plus 53 keypoint features
(about 7 ms a frame); the mask route's cell map costs 3-4 ms without ORB. If each keypoint's
decision were read from the cell map (its P(sky) interpolated at the keypoint), the keypoint
route would cost ORB plus the cell map: within about 1.2x ORB alone. What it would lose is
the question: this study scores that reading on every keypoint of each source left out, the
same keypoints and labels as the keypoint model's leave-one-source-out table
(``docs/reports/model_report/report.md``: ORB at the node's settings inside the detected field
of view, the label at the keypoint's centre pixel in the tree convention, void left out).

Each fold's mask forest is the shipped one's recipe (its hyperparameters, its training cells
balanced per source) fitted without the left-out source. Two readings of the map: the
keypoint's own cell, and P bilinearly interpolated between cell centres (as the mask's edge).
Printed: per source, ROC AUC of each reading beside the keypoint model's, and non-sky kept /
sky removed at the threshold that keeps 95% of the non-sky keypoints (each source's own: an
oracle, as the no-harm study's) and at fixed thresholds.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np
from sklearn.metrics import roc_auc_score

from sky_filter_ros.filter import dense_mask, features, model
from sky_filter_ros.filter.features import OrbSettings
from sky_filter_ros.filter.fov import detect_fov
from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH, SkyFilter
from sky_filter_training import mask
from sky_filter_training.convert import to_ensemble
from sky_filter_training.evaluation import datasets
from sky_filter_training.evaluation.labels import label_keypoints, tree_convention

#: the keypoint model's leave-one-source-out ROC AUC, all keypoints
#: (docs/reports/model_report/report.md, the shipped default model's training run)
KEYPOINT_MODEL_AUC = {"ade20k": 0.862, "camvid": 0.898, "fisheye_gnss_sky": 0.953,
                      "sea_sky": 0.945, "wsiseg_allsky": 0.987}
THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9)


def interpolated(cell_p: np.ndarray, points: np.ndarray) -> np.ndarray:
    """P(sky) at ``points`` bilinearly between cell centres (the border cells held flat)."""
    if len(points) == 0:  # a hazy frame at sea can have none
        return np.zeros(0, np.float32)
    rows, cols = cell_p.shape
    gx = np.clip(points[:, 0] / dense_mask.CELL_PX - 0.5, 0, cols - 1).astype(np.float32)
    gy = np.clip(points[:, 1] / dense_mask.CELL_PX - 0.5, 0, rows - 1).astype(np.float32)
    out = cv2.remap(cell_p.astype(np.float32), gx.reshape(1, -1), gy.reshape(1, -1),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out.ravel()


def own_cell(cell_p: np.ndarray, points: np.ndarray) -> np.ndarray:
    rows, cols = cell_p.shape
    xs = np.clip((points[:, 0] / dense_mask.CELL_PX).astype(np.intp), 0, cols - 1)
    ys = np.clip((points[:, 1] / dense_mask.CELL_PX).astype(np.intp), 0, rows - 1)
    return cell_p[ys, xs]


def score(frames: list[mask.Frame], forest: model.TreeEnsemble, orb_settings: OrbSettings
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(labels, P own cell, P interpolated) over every keypoint of ``frames``."""
    orb = orb_settings.create()
    labels, p_cell, p_interp = [], [], []
    for f in frames:
        bgr, sky, void = f.item.load()
        fov = detect_fov(bgr)
        keypoints = features.detect(orb, bgr, fov)
        lab = label_keypoints(keypoints.points, tree_convention(sky), void)
        h, w = bgr.shape[:2]
        inside = dense_mask.fov_mask(fov, h, w)
        cell_p = dense_mask.sky_probability(forest, bgr, dense_mask.cells_inside(inside))
        pts = keypoints.points[lab.keep]
        labels.append(lab.is_sky[lab.keep])
        p_cell.append(own_cell(cell_p, pts))
        p_interp.append(interpolated(cell_p, pts))
    return np.concatenate(labels), np.concatenate(p_cell), np.concatenate(p_interp)


def kept_removed(y: np.ndarray, p: np.ndarray, t: float) -> str:
    sky = p >= t
    kept = float((~sky[~y]).mean()) if (~y).any() else float("nan")
    removed = float(sky[y].mean()) if y.any() else float("nan")
    return f"{kept:.3f} / {removed:.3f}"


def oracle_95(y: np.ndarray, p: np.ndarray) -> str:
    """Non-sky kept / sky removed at the lowest threshold keeping 95% of the non-sky."""
    t = float(np.quantile(p[~y], 0.95)) + 1e-6
    return f"{t:.2f}: {kept_removed(y, p, t)}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("data", type=Path)
    ap.add_argument("--limit-per-source", type=int, default=0)
    args = ap.parse_args()
    items = datasets.open_any(args.data).items
    if args.limit_per_source:
        items = [i for s in datasets.iter_sources(items)
                 for i in [j for j in items if j.source == s][:args.limit_per_source]]
    shipped = model.load(DEFAULT_MODEL_PATH)
    params = dict(shipped.mask_metadata["hyperparameters"])
    orb_settings = SkyFilter.load().settings.orb  # the node's ORB, as the keypoint model's
    frames = mask.extract(items, progress=False)
    lines = [f"Keypoint decisions from the cell map, each source left out ({len(items)} images; "
             f"mask forest {params}; {args.data}).", "",
             "| left-out source | keypoints | sky share | ROC AUC: keypoint model | own cell | "
             "interpolated | interpolated at its 95%-kept threshold: non-sky kept / sky "
             "removed | " + " | ".join(f"at {t:.1f}" for t in THRESHOLDS) + " |",
             "|---" * (6 + len(THRESHOLDS)) + "|"]
    for source in sorted({f.item.source for f in frames}):
        others = [f for f in frames if f.item.source != source]
        x, y, g = mask.training_rows(others, 6000, 0)
        fold, _ = mask.fit(x, y, g, 0, 0, 1, params)
        labels, p_cell, p_interp = score([f for f in frames if f.item.source == source],
                                         to_ensemble(fold), orb_settings)
        auc = [roc_auc_score(labels, p) if 0 < labels.sum() < len(labels) else float("nan")
               for p in (p_cell, p_interp)]
        lines.append(
            f"| {source} | {len(labels)} | {labels.mean():.3f} | "
            f"{KEYPOINT_MODEL_AUC.get(source, float('nan')):.3f} | {auc[0]:.3f} | "
            f"{auc[1]:.3f} | {oracle_95(labels, p_interp)} | "
            + " | ".join(kept_removed(labels, p_interp, t) for t in THRESHOLDS) + " |")
        print(lines[-1], file=sys.stderr)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
