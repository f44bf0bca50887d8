"""Edge sharpness at full resolution around each keypoint: part of the one feature definition
(:func:`sky_filter_ros.filter.features.feature_matrix` calls :func:`columns`).

Why: cloud edges, haze and the glow around the sun are soft, while a facade's window frame, a
branch or a wire is sharp at the camera's own resolution. Every other map of the features is
computed on the quarter-size copy, where both look alike; on the training data's four sources
these four columns raised the mean balanced accuracy on a camera left out of training more
than any family tried since the structure ones (training report, feature-set table).

Only the 9x9 full-resolution pixels of the grey plane around each keypoint are read
(:func:`sky_filter_ros.filter.patch_stats.edge_sums`, compiled or in numpy). Each statistic
reads only pixels whose 3x3 neighbourhood lies inside its own patch, so neighbouring patches
never mix; a keypoint nearer the frame's border than 4 px (ORB's default 31 px edge threshold
allows none) reads the patch moved inside.
"""

from __future__ import annotations

import cv2
import numpy as np

from sky_filter_ros.filter import patch_stats

PATCH_RADIUS = patch_stats.EDGE_RADIUS
_SIDE = 2 * PATCH_RADIUS + 1

NAMES: tuple[str, ...] = (
    "sharp_grad_mean_7",  # mean |Sobel x| + |Sobel y| in the 7x7 pixels around the keypoint
    "sharp_grad_max_7",  # the largest of them
    "sharp_lap_mean_3",  # mean |Laplacian| (4-neighbour) in the 3x3 pixels around it
    "sharp_over_coarse_7",  # sharp_grad_mean_7 / (grad_mean_8 + 1): sharp against the quarter size
)
#: the ratio column, and the texture column it is taken against (:mod:`.structure`)
RATIO = NAMES[3]
COARSE = "grad_mean_8"


def columns(grey: np.ndarray, points: np.ndarray,
            coarse_gradient: np.ndarray | None) -> dict[str, np.ndarray]:
    """The columns of ``NAMES`` for keypoints at ``points`` (full-frame pixels) of the frame's
    grey plane (the one ORB read).

    ``coarse_gradient``: each keypoint's ``grad_mean_8``, for the ratio (None: no ratio).
    Sums and maxima are of integers, so exact.
    """
    n = len(points)
    if n == 0:
        return {name: np.zeros(0) for name in NAMES
                if name != RATIO or coarse_gradient is not None}
    if grey.shape[0] < _SIDE or grey.shape[1] < _SIDE:  # patches must fit: repeat the border
        grey = cv2.copyMakeBorder(grey, 0, max(_SIDE - grey.shape[0], 0), 0,
                                  max(_SIDE - grey.shape[1], 0), cv2.BORDER_REPLICATE)
    height, width = grey.shape
    # a keypoint nearer the border than the patch radius reads the patch moved inside
    x = np.clip(points[:, 0].astype(np.intp), PATCH_RADIUS, width - 1 - PATCH_RADIUS)
    y = np.clip(points[:, 1].astype(np.intp), PATCH_RADIUS, height - 1 - PATCH_RADIUS)
    sums, largest, lap_sums = patch_stats.edge_sums(grey, x, y)
    mean7 = sums / 49.0
    out = {"sharp_grad_mean_7": mean7, "sharp_grad_max_7": largest.astype(np.float64),
           "sharp_lap_mean_3": lap_sums / 9.0}
    if coarse_gradient is not None:
        out[RATIO] = mean7 / (coarse_gradient + 1.0)
    return out
