"""Keypoint labels from a sky mask: what training learns from and evaluation scores against.

The centre-pixel label is the source method's; because sky keypoints sit on sky boundaries
(featureless sky has no corners), the share of sky in the keypoint's 31x31 patch and the
distance to the nearest boundary are kept too, so scores can leave the boundary band out.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

PATCH_RADIUS = 15  # the 31x31 patch of the patch-share label


@dataclass
class KeypointLabels:
    is_sky: np.ndarray  # centre-pixel label, bool
    sky_share: np.ndarray  # share of sky pixels in the 31x31 patch, float32
    boundary_distance: np.ndarray  # pixels to the nearest sky/non-sky boundary, float32
    keep: np.ndarray  # not void


def label_keypoints(points: np.ndarray, sky: np.ndarray, void: np.ndarray | None) -> KeypointLabels:
    """Labels for keypoints at ``points`` from a boolean sky mask (and void mask)."""
    height, width = sky.shape
    xs = np.clip(points[:, 0].astype(np.intp), 0, width - 1)
    ys = np.clip(points[:, 1].astype(np.intp), 0, height - 1)
    sky_u8 = sky.astype(np.uint8)
    integral = cv2.integral(sky_u8, sdepth=cv2.CV_32S)
    x0, x1 = np.maximum(xs - PATCH_RADIUS, 0), np.minimum(xs + PATCH_RADIUS + 1, width)
    y0, y1 = np.maximum(ys - PATCH_RADIUS, 0), np.minimum(ys + PATCH_RADIUS + 1, height)
    count = (x1 - x0) * (y1 - y0)
    total = integral[y1, x1] - integral[y0, x1] - integral[y1, x0] + integral[y0, x0]
    to_non_sky = cv2.distanceTransform(sky_u8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    to_sky = cv2.distanceTransform(1 - sky_u8, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    distance = np.where(sky, to_non_sky, to_sky)
    if not sky.any() or sky.all():
        distance = np.full(sky.shape, np.float32(max(height, width)))
    keep = np.ones(len(points), bool) if void is None else ~void[ys, xs]
    return KeypointLabels(sky[ys, xs], (total / count).astype(np.float32),
                          distance[ys, xs].astype(np.float32), keep)


LABEL_CONVENTIONS = ("as-labelled", "tree")
#: gaps of sky narrower than about twice this share of the frame's short side count as tree
TREE_GAP_SHARE = 0.01


def tree_convention(sky: np.ndarray) -> np.ndarray:
    """A sky mask relabelled the way CamVid and ADE20K label trees: the sky seen through a tree
    crown or between branches becomes non-sky.

    A morphological closing of the non-sky region with a disc of radius TREE_GAP_SHARE of the
    short side (9 px on a 926 px frame) fills sky gaps narrower than about twice that. Why it
    matters: a corner made by a branch against the sky lies on the branch, a usable point while
    the tree stands still, and the upward fisheye masks call it sky.
    """
    radius = max(2, int(round(TREE_GAP_SHARE * min(sky.shape))))
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * radius + 1, 2 * radius + 1))
    non_sky = cv2.morphologyEx((~sky).astype(np.uint8), cv2.MORPH_CLOSE, disc,
                               borderType=cv2.BORDER_REPLICATE)
    return (non_sky == 0) & sky
