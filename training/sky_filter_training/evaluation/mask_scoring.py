"""How good a dense mask is for a SLAM front end, measured the way a front end uses it.

A mask is judged by what ``cv2.ORB.detectAndCompute(image, mask)`` then finds: the share of the
keypoints it detects that lie in ground-truth sky, and the share of the non-sky keypoints found
without a mask that it still finds, each overall, outside a band of BAND_PX around the true sky
boundary and inside it (the band is where labels and any mask edge disagree by a pixel or two,
and where growing the mask trades sky keypoints for skyline keypoints). Plus the sky IoU of
the mask against the ground truth inside the field of view.

Counts are returned per frame and summed per source, so a source's figures weigh every
keypoint and pixel once, not every frame.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable

import cv2
import numpy as np

BAND_PX = 5
#: targets of the mask outside the band, on every source
SKY_SHARE_TARGET = 0.03
NON_SKY_FOUND_TARGET = 0.90
MATCH_PX = 1.5  # a baseline keypoint is "still found" when one of the masked run lies this close


def boundary_band(sky: np.ndarray, width: int = BAND_PX) -> np.ndarray:
    """Pixels within ``width`` px of the border between sky and non-sky."""
    s = sky.astype(np.uint8)
    to_sky = cv2.distanceTransform(1 - s, cv2.DIST_L2, 3)
    to_ground = cv2.distanceTransform(s, cv2.DIST_L2, 3)
    return (np.where(s > 0, to_ground, to_sky) <= width) & (to_sky.max() > 0) & \
        (to_ground.max() > 0)


def detect_points(orb: cv2.ORB, grey: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """(N, 2) keypoint positions ORB finds with this mask (255 = may detect)."""
    kps = orb.detect(grey, mask)
    if not kps:
        return np.zeros((0, 2), np.float32)
    return cv2.KeyPoint_convert(kps).astype(np.float32)


def _at(points: np.ndarray, image: np.ndarray) -> np.ndarray:
    h, w = image.shape[:2]
    xs = np.clip(np.round(points[:, 0]).astype(np.intp), 0, w - 1)
    ys = np.clip(np.round(points[:, 1]).astype(np.intp), 0, h - 1)
    return image[ys, xs]


def _found(baseline: np.ndarray, masked: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """Which baseline points have a masked-run point within MATCH_PX."""
    if len(baseline) == 0 or len(masked) == 0:
        return np.zeros(len(baseline), bool)
    hit = np.zeros(shape, np.uint8)
    xs = np.clip(np.round(masked[:, 0]).astype(np.intp), 0, shape[1] - 1)
    ys = np.clip(np.round(masked[:, 1]).astype(np.intp), 0, shape[0] - 1)
    hit[ys, xs] = 1
    r = int(np.ceil(MATCH_PX))
    hit = cv2.dilate(hit, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return _at(baseline, hit) > 0


def frame_counts(sky: np.ndarray, valid: np.ndarray, usable: np.ndarray,
                 baseline: np.ndarray, masked: np.ndarray) -> dict[str, float]:
    """Summable counts for one frame.

    ``sky``: ground-truth sky (bool); ``valid``: labelled pixels inside the field of view;
    ``usable``: the mask (255 = usable); ``baseline`` / ``masked``: ORB positions without and
    with the mask.
    """
    band = boundary_band(sky)
    pred_sky = (usable == 0) & valid
    true_sky = sky & valid
    out: dict[str, float] = {
        "iou_intersection": float(np.count_nonzero(pred_sky & true_sky)),
        "iou_union": float(np.count_nonzero(pred_sky | true_sky)),
        "frames": 1.0,
    }
    m_valid = _at(masked, valid)
    m_sky, m_band = _at(masked, sky)[m_valid], _at(masked, band)[m_valid]
    b_valid = _at(baseline, valid)
    b = baseline[b_valid]
    b_sky, b_band = _at(b, sky), _at(b, band)
    found = _found(b, masked, (sky.shape[0], sky.shape[1]))
    for name, sel_m, sel_b in (("all", np.ones_like(m_sky), np.ones_like(b_sky)),
                               ("outside_band", ~m_band, ~b_band), ("in_band", m_band, b_band)):
        out[f"detected_{name}"] = float(np.count_nonzero(sel_m))
        out[f"detected_sky_{name}"] = float(np.count_nonzero(sel_m & m_sky))
        out[f"baseline_non_sky_{name}"] = float(np.count_nonzero(sel_b & ~b_sky))
        out[f"found_non_sky_{name}"] = float(np.count_nonzero(sel_b & ~b_sky & found))
    return out


def score_masks(orb: cv2.ORB, bgr: np.ndarray, sky: np.ndarray, void: np.ndarray | None,
                fov_mask: np.ndarray | None, masks: Iterable[np.ndarray]) -> list[dict[str, float]]:
    """:func:`frame_counts` of each mask of one frame: ORB detects once without a mask (inside
    the field of view) and once with each mask; labelled pixels inside the field of view count."""
    h, w = bgr.shape[:2]
    valid = np.ones((h, w), bool) if fov_mask is None else fov_mask > 0
    if void is not None:
        valid &= ~void
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    baseline = detect_points(orb, grey, fov_mask)
    return [frame_counts(sky, valid, m, baseline, detect_points(orb, grey, m)) for m in masks]


def summarise(counts: Iterable[tuple[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per source (and ``pooled``): sky IoU, sky share and non-sky found, per region."""
    totals: dict[str, dict[str, float]] = defaultdict(lambda: defaultdict(float))
    for source, c in counts:
        for key in (source, "pooled"):
            for k, v in c.items():
                totals[key][k] += v
    out = {}
    for key, t in totals.items():
        row = {"frames": int(t["frames"]),
               "sky_iou": t["iou_intersection"] / t["iou_union"] if t["iou_union"] else 1.0}
        for name in ("all", "outside_band", "in_band"):
            d, b = t[f"detected_{name}"], t[f"baseline_non_sky_{name}"]
            row[f"sky_share_{name}"] = t[f"detected_sky_{name}"] / d if d else 0.0
            row[f"non_sky_found_{name}"] = t[f"found_non_sky_{name}"] / b if b else 1.0
        row["meets_targets"] = bool(row["sky_share_outside_band"] <= SKY_SHARE_TARGET and
                                    row["non_sky_found_outside_band"] >= NON_SKY_FOUND_TARGET)
        out[key] = row
    return dict(sorted(out.items(), key=lambda kv: (kv[0] == "pooled", kv[0])))
