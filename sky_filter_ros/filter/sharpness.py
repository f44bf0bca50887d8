"""Edge sharpness at full resolution around each keypoint: part of the one feature definition
(:func:`sky_filter_ros.filter.features.feature_matrix` calls :func:`columns`).

Why: cloud edges, haze and the glow around the sun are soft, while a facade's window frame, a
branch or a wire is sharp at the camera's own resolution. Every other map of the features is
computed on the quarter-size copy, where both look alike; on the training data's four sources
these four columns raised the mean balanced accuracy on a camera left out of training more
than any family tried since the structure ones (training report, feature-set table).

Only the 9x9 full-resolution pixels of the grey plane around each keypoint are read: the
patches are gathered in one indexing step into one image, so OpenCV's Sobel and Laplacian run
once over all of them (a fraction of a full-frame pass). Each statistic reads only pixels whose
3x3 neighbourhood lies inside its own patch, so neighbouring patches never mix; a keypoint
nearer the frame's border than 4 px (ORB's default 31 px edge threshold allows none) reads the
patch moved inside.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

#: half-width of the gathered patch: the 7x7 box of the gradient statistics, and the one pixel
#: around it that their 3x3 Sobel reads
PATCH_RADIUS = 4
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
    The patches are laid side by side in one 9-row image, so that OpenCV's filters run along
    long rows (on a tall 9-column stack they cost 5x more), and each patch's rows are gathered
    as 9-pixel runs of the frame. Sums and maxima are of integers, so exact.
    """
    n = len(points)
    if n == 0:
        return {name: np.zeros(0) for name in NAMES
                if name != RATIO or coarse_gradient is not None}
    if grey.shape[0] < _SIDE or grey.shape[1] < _SIDE:  # patches must fit: repeat the border
        grey = cv2.copyMakeBorder(grey, 0, max(_SIDE - grey.shape[0], 0), 0,
                                  max(_SIDE - grey.shape[1], 0), cv2.BORDER_REPLICATE)
    grey = np.ascontiguousarray(grey)
    height, width = grey.shape
    # a keypoint nearer the border than the patch radius reads the patch moved inside
    x = np.clip(points[:, 0].astype(np.intp), PATCH_RADIUS, width - 1 - PATCH_RADIUS)
    y = np.clip(points[:, 1].astype(np.intp), PATCH_RADIUS, height - 1 - PATCH_RADIUS)
    rows = np.arange(-PATCH_RADIUS, PATCH_RADIUS + 1)[:, None] * width
    starts = (y * width + x - PATCH_RADIUS)[None, :] + rows  # (patch row, keypoint)
    runs = sliding_window_view(grey.ravel(), _SIDE)  # every 9-pixel run of the frame, no copy
    wide = runs[starts].reshape(_SIDE, n * _SIDE)  # patch i in columns 9i .. 9i + 8
    gx, gy = cv2.spatialGradient(wide)
    gradient = cv2.add(np.abs(gx), np.abs(gy))  # at most 2040: exact in int16
    inner, centre = slice(1, _SIDE - 1), slice(PATCH_RADIUS - 1, PATCH_RADIUS + 2)
    # the 7x7 (3x3) box of each patch: its rows reduced, then its columns
    by_patch = gradient[inner].sum(axis=0, dtype=np.int32).reshape(n, _SIDE)
    sums = by_patch[:, inner].sum(axis=1)
    largest = gradient[inner].max(axis=0).reshape(n, _SIDE)[:, inner].max(axis=1)
    laplacian = np.abs(cv2.Laplacian(wide[centre.start - 1:centre.stop + 1], cv2.CV_16S)[1:-1])
    lap_sums = laplacian.sum(axis=0, dtype=np.int32).reshape(n, _SIDE)[:, centre].sum(axis=1)
    mean7 = sums / 49.0
    out = {"sharp_grad_mean_7": mean7, "sharp_grad_max_7": largest.astype(np.float64),
           "sharp_lap_mean_3": lap_sums / 9.0}
    if coarse_gradient is not None:
        out[RATIO] = mean7 / (coarse_gradient + 1.0)
    return out
