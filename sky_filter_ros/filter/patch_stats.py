"""The statistics of the pixels around each keypoint, in one place, compiled and in numpy.

Part of the one feature definition: :func:`sky_filter_ros.filter.features.feature_matrix`
reads the large and the small patch's colour statistics here, and
:mod:`sky_filter_ros.filter.sharpness` the edge sums. Each function has two implementations
that give the same bytes (``test/test_patch_stats.py`` holds them equal on real frames of
every source):

- ``compiled``: ``_patch_kernel.c``, built with the package, which reads each keypoint's pixels
  in place: about 2 ms a 2000-keypoint frame less than numpy (``benchmarks/bench_features.py``);
- ``numpy``: whole-array passes (index arrays, gathers, integral images), where the extension
  is not built (a machine without a C compiler).

Sums are of integers, so exact in any order; the means and standard deviations are the same
IEEE operations in the same order and precision in both. ``IMPLEMENTATION`` is read at each
call, so a test can set it.
"""

from __future__ import annotations

import cv2
import numpy as np

try:  # the compiled statistics; absent when the package was installed without a C compiler
    from sky_filter_ros.filter import _patch_kernel
except ImportError:  # pragma: no cover - exercised where the extension is not built
    _patch_kernel = None  # type: ignore[assignment]

IMPLEMENTATIONS = ("compiled", "numpy")
IMPLEMENTATION = "compiled" if _patch_kernel is not None else "numpy"

#: half-width of the grey patch the edge sums read: the 7x7 box of the gradient statistics and
#: the one pixel around it that their 3x3 Sobel reads
EDGE_RADIUS = 4
_EDGE_SIDE = 2 * EDGE_RADIUS + 1


def _compiled(implementation: str | None) -> bool:
    chosen = IMPLEMENTATION if implementation is None else implementation
    if chosen not in IMPLEMENTATIONS:
        raise ValueError(f"patch statistics: {chosen!r} is not one of {IMPLEMENTATIONS}")
    return chosen == "compiled" and _patch_kernel is not None


def pixel_index(points: np.ndarray, scale: float, width: int,
                height: int) -> tuple[np.ndarray, np.ndarray]:
    """Column and row of each point in an image ``scale`` times smaller, clamped to it."""
    x = np.clip((points[:, 0] / scale).astype(np.intp), 0, width - 1)
    y = np.clip((points[:, 1] / scale).astype(np.intp), 0, height - 1)
    return x, y


def box_stats(images: tuple[np.ndarray, ...], points: np.ndarray, scale: float, radius: int,
              implementation: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of every channel of ``images`` (3-channel uint8, all of one size) in a
    (2r+1)^2 box around each point, clipped at the border: (N, 3 * len(images)) float64 each.
    """
    height, width = images[0].shape[:2]
    x, y = pixel_index(points, scale, width, height)
    if _compiled(implementation):
        stride = 3 * len(images)
        mean = np.empty((len(points), stride), np.float64)
        std = np.empty_like(mean)
        xs, ys = x.astype(np.int64, copy=False), y.astype(np.int64, copy=False)
        for i, image in enumerate(images):
            _patch_kernel.box_stats(np.ascontiguousarray(image), height, width, 3, xs, ys,
                                    radius, mean, std, stride, 3 * i)
        return mean, std
    # numpy: integral images, the boxes' corners found once for all images. Sums are exact
    # integers (int32, and float64 for squares), so the statistics do not depend on summation
    # order
    x0, x1 = np.maximum(x - radius, 0), np.minimum(x + radius + 1, width)
    y0, y1 = np.maximum(y - radius, 0), np.minimum(y + radius + 1, height)
    count = ((x1 - x0) * (y1 - y0)).astype(np.float64)[:, None]
    row = width + 1  # the integral images have one more column than the image
    corners = np.stack([y1 * row + x1, y0 * row + x1, y1 * row + x0, y0 * row + x0]).ravel()

    def box_sums(integral: np.ndarray) -> np.ndarray:
        c = integral.reshape(-1, 3).take(corners, axis=0).reshape(4, len(points), 3)
        return c[0] - c[1] - c[2] + c[3]

    means, stds = [], []
    for image in images:
        sums, squares = cv2.integral2(image, sdepth=cv2.CV_32S, sqdepth=cv2.CV_64F)
        m = box_sums(sums).astype(np.float64) / count
        means.append(m)
        stds.append(np.sqrt(np.maximum(box_sums(squares) / count - m * m, 0.0)))
    return np.hstack(means), np.hstack(stds)


def gathered_stats(bgr: np.ndarray, points: np.ndarray, scale: float, radius: int,
                   implementation: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of B, G, R, H, S, V in a small box around each point, (N, 6) float32 each,
    by gathering the box pixels: for 3x3 boxes that is cheaper than any whole-image pass.

    Border boxes are clamped (edge pixels repeat), which differs from :func:`box_stats`'s
    clipping only within ``radius`` pixels of the border. HSV is OpenCV's, of the gathered
    pixels. ``radius`` at most 7: the float32 sums are exact only up to 256 pixels.
    """
    height, width = bgr.shape[:2]
    n, k = len(points), (2 * radius + 1) ** 2
    if _compiled(implementation):
        xs = (points[:, 0] / scale).astype(np.int64)
        ys = (points[:, 1] / scale).astype(np.int64)
        patch = np.empty((n, k, 3), np.uint8)
        _patch_kernel.gather(np.ascontiguousarray(bgr), height, width, xs, ys, radius, patch)
        mean = np.empty((n, 6), np.float32)
        std = np.empty_like(mean)
        for i, colours in enumerate((patch, cv2.cvtColor(patch, cv2.COLOR_BGR2HSV))):
            _patch_kernel.patch_stats(colours, k, mean, std, 6, 3 * i)
        return mean, std
    offsets = np.arange(-radius, radius + 1)
    xs = np.clip((points[:, 0] / scale).astype(np.intp)[:, None] + offsets, 0, width - 1)  # (N, k)
    ys = np.clip((points[:, 1] / scale).astype(np.intp)[:, None] + offsets, 0, height - 1)
    flat = (ys[:, :, None] * width + xs[:, None, :]).ravel()  # (N * k * k), row by row
    patch = bgr.reshape(-1, 3).take(flat, axis=0).reshape(n, -1, 3)  # (N, k*k, 3)
    sums, square_sums = [], []
    for colours in (patch, cv2.cvtColor(patch, cv2.COLOR_BGR2HSV)):
        # integer sums below 2^24 are exact in float32: OpenCV's row sums equal any other order
        v = colours.astype(np.float32)
        sums.append(cv2.reduce(v, 1, cv2.REDUCE_SUM)[:, 0, :])
        square_sums.append(cv2.reduce(cv2.multiply(v, v), 1, cv2.REDUCE_SUM)[:, 0, :])
    mean, square = np.hstack(sums) / k, np.hstack(square_sums) / k
    return mean, np.sqrt(np.maximum(square - mean * mean, 0.0))


def edge_sums(grey: np.ndarray, x: np.ndarray, y: np.ndarray,
              implementation: str | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Around each pixel (x, y) of the grey frame, at least ``EDGE_RADIUS`` inside it: the sum
    and the largest of |Sobel x| + |Sobel y| (3x3) over the 7x7 pixels around it, and the sum of
    |Laplacian| (4-neighbour) over its 3x3; int64 each. Only the 9x9 pixels around each point
    are read, so neighbouring points never mix."""
    n = len(x)
    grey = np.ascontiguousarray(grey)
    height, width = grey.shape
    if _compiled(implementation):
        sums, largest, lap_sums = (np.empty(n, np.int64) for _ in range(3))
        _patch_kernel.edge_sums(grey, height, width, x.astype(np.int64, copy=False),
                                y.astype(np.int64, copy=False), sums, largest, lap_sums)
        return sums, largest, lap_sums
    # numpy: the patches laid side by side in one 9-row image, so that OpenCV's filters run
    # along long rows (on a tall 9-column stack they cost 5x more), each patch's rows gathered
    # as 9-pixel runs of the frame
    rows = np.arange(-EDGE_RADIUS, EDGE_RADIUS + 1)[:, None] * width
    starts = (y * width + x - EDGE_RADIUS)[None, :] + rows  # (patch row, keypoint)
    runs = np.lib.stride_tricks.sliding_window_view(grey.ravel(), _EDGE_SIDE)  # no copy
    wide = runs[starts].reshape(_EDGE_SIDE, n * _EDGE_SIDE)  # patch i in columns 9i .. 9i + 8
    gx, gy = cv2.spatialGradient(wide)
    gradient = cv2.add(np.abs(gx), np.abs(gy))  # at most 2040: exact in int16
    inner, centre = slice(1, _EDGE_SIDE - 1), slice(EDGE_RADIUS - 1, EDGE_RADIUS + 2)
    # the 7x7 (3x3) box of each patch: its rows reduced, then its columns
    by_patch = gradient[inner].sum(axis=0, dtype=np.int32).reshape(n, _EDGE_SIDE)
    sums = by_patch[:, inner].sum(axis=1)
    largest = gradient[inner].max(axis=0).reshape(n, _EDGE_SIDE)[:, inner].max(axis=1)
    laplacian = np.abs(cv2.Laplacian(wide[centre.start - 1:centre.stop + 1], cv2.CV_16S)[1:-1])
    lap_sums = laplacian.sum(axis=0, dtype=np.int32).reshape(n, _EDGE_SIDE)[:, centre].sum(axis=1)
    return sums.astype(np.int64), largest.astype(np.int64), lap_sums.astype(np.int64)
