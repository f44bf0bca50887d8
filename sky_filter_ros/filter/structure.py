"""Per-frame maps that tell structure from sky, gathered at the keypoints: part of the one
feature definition (:func:`sky_filter_ros.filter.features.feature_matrix` calls :func:`columns`).

Why these: a keypoint's colour alone cannot tell a white wall from a white sky, but sky is
smooth and nearly free of corners except along its edge, while a facade is textured all around
a keypoint; sky is one large connected smooth bright region of the frame, a window pane is
small; and each frame has its own sky colour, so colour is also measured relative to the
frame's largest smooth bright region.

Every map is computed once per frame with OpenCV on the quarter- and eighth-size copies the
colour statistics already use, and read at the keypoints by integral-image box sums in one
indexing step each, so the cost stays near a millisecond at 1280x966.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sky_filter_ros.filter.patch_stats import pixel_index

#: box half-widths in pixels of the quarter-size copy (x4 in the full frame: 8 to 96 px)
TEXTURE_RADII = (2, 6, 12, 24)
DENSITY_RADII = (6, 24)
#: a quarter-size pixel is smooth below this |Sobel x| + |Sobel y| (3x3, 8-bit grey)
SMOOTH_GRADIENT = 24.0
EIGHTH_SMOOTH_GRADIENT = 48.0
BRIGHT_PERCENTILE = 40.0  # a region pixel is at least as bright as this share of the frame
CANNY_LOW, CANNY_HIGH = 50, 150

NAMES: tuple[str, ...] = (
    *(f"grad_mean_{4 * r}" for r in TEXTURE_RADII),
    *(f"smooth_share_{4 * r}" for r in TEXTURE_RADII),
    *(f"edge_density_{4 * r}" for r in TEXTURE_RADII),
    *(f"kp_density_{4 * r}" for r in DENSITY_RADII),
    "region_area",
    "in_largest_region",
    "sky_delta_b",
    "sky_delta_g",
    "sky_delta_r",
    "sky_delta_v",
    "sky_distance",
)


@dataclass(frozen=True)
class _Boxes:
    """Corner indices of boxes around points in an integral image, and the boxes' areas."""

    corners: np.ndarray  # (4 * N,) flat indices: y1x1, y0x1, y1x0, y0x0
    area: np.ndarray  # (N,) float64

    def sums(self, integral: np.ndarray) -> np.ndarray:
        c = integral.ravel().take(self.corners).reshape(4, -1)
        return (c[0] - c[1] - c[2] + c[3]).astype(np.float64)


def _boxes(x: np.ndarray, y: np.ndarray, radius: int, width: int, height: int) -> _Boxes:
    x0, x1 = np.maximum(x - radius, 0), np.minimum(x + radius + 1, width)
    y0, y1 = np.maximum(y - radius, 0), np.minimum(y + radius + 1, height)
    row = width + 1
    corners = np.concatenate([y1 * row + x1, y0 * row + x1, y1 * row + x0, y0 * row + x0])
    return _Boxes(corners, ((x1 - x0) * (y1 - y0)).astype(np.float64))


def _gradient(grey: np.ndarray) -> np.ndarray:
    """|Sobel x| + |Sobel y| (3x3) as int16: at most 2040 on 8-bit grey, so exact.

    ``cv2.spatialGradient`` gives both 3x3 Sobel derivatives in one pass and numpy's ``abs``
    is 8x faster than ``cv2.absdiff`` against a scalar: a third of the earlier cost."""
    gx, gy = cv2.spatialGradient(grey)
    return np.abs(gx) + np.abs(gy)


def _at_least_percentile(values: np.ndarray, percent: float) -> np.ndarray:
    """``values >= np.percentile(values, percent)`` for uint8 values, from a histogram: the
    same pixels (the percentile lies between two neighbouring order statistics, and no value
    lies strictly between those), without sorting the frame."""
    counts = np.cumsum(np.bincount(values.ravel(), minlength=256))
    rank = percent / 100.0 * (values.size - 1)
    low = int(np.searchsorted(counts, int(np.floor(rank)), side="right"))
    high = int(np.searchsorted(counts, int(np.ceil(rank)), side="right"))
    at = low if low == high or rank == np.floor(rank) else high
    return values >= at


def channel_means(image: np.ndarray, mask: np.ndarray | None = None,
                  count: int | None = None) -> np.ndarray:
    """Per-channel mean of an integer image (of the ``count`` pixels under ``mask``), float64,
    exactly as numpy's ``image.reshape(-1, c).mean(axis=0)`` (or ``image[mask]``) gives it, at a
    tenth of the cost of a boolean gather or a strided channel view.

    ``cv2.mean`` multiplies the exact integer sum by 1 / count; the sum is recovered from that
    by rounding (exact below 2^52), then divided as numpy divides."""
    if count is None:
        count = image.shape[0] * image.shape[1] if mask is None else cv2.countNonZero(mask)
    channels = image.shape[2] if image.ndim == 3 else 1
    scaled = np.array(cv2.mean(image, mask=mask)[:channels], np.float64)
    return np.rint(scaled * count) / count


def _regions(eighth: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(area map, largest-region map, the largest region's mean B, G, R, V) at eighth size.

    A region is a connected set of smooth pixels brighter than most of the frame; each map is
    grown by two pixels (16 in the full frame) so that a keypoint on a region's edge, where the
    gradient is high, reads the region beside it.
    """
    grey = cv2.cvtColor(eighth, cv2.COLOR_BGR2GRAY)
    blue, green, red = cv2.split(eighth)  # contiguous planes: 6x faster than channel views
    value = cv2.max(cv2.max(blue, green), red)
    smooth = _gradient(grey) < EIGHTH_SMOOTH_GRADIENT
    bright = _at_least_percentile(value, BRIGHT_PERCENTILE)
    n, labels, stats, _ = cv2.connectedComponentsWithStats((smooth & bright).astype(np.uint8),
                                                           connectivity=8)
    area_pixels = stats[:, cv2.CC_STAT_AREA]
    area = area_pixels.astype(np.float32) / float(labels.size)
    area[0] = 0.0  # background
    kernel = np.ones((5, 5), np.uint8)
    area_map = cv2.dilate(area.take(labels), kernel)
    if n <= 1:
        return area_map, np.zeros_like(area_map), np.full(4, np.nan, np.float32)
    largest = 1 + int(np.argmax(area[1:]))
    inside = (labels == largest).view(np.uint8)
    sky = channel_means(cv2.merge([eighth, value]), inside, int(area_pixels[largest]))
    sky = sky.astype(np.float32)
    return area_map, cv2.dilate(inside.astype(np.float32), kernel), sky


TEXTURE: tuple[str, ...] = tuple(n for n in NAMES if n.startswith(("grad_", "smooth_", "edge_")))
DENSITY: tuple[str, ...] = tuple(n for n in NAMES if n.startswith("kp_density_"))
#: the texture columns of the two smallest boxes (8 and 24 px): the wider ones took a textured
#: cloud cover for structure on a camera left out of training (the training report's table)
TEXTURE_NEAR: tuple[str, ...] = tuple(n for n in TEXTURE
                                      if int(n.rsplit("_", 1)[1]) <= 4 * TEXTURE_RADII[1])
REGIONS: tuple[str, ...] = tuple(n for n in NAMES if n not in TEXTURE and n not in DENSITY)


def columns(size: tuple[int, int], quarter: np.ndarray | None, points: np.ndarray,
            large_mean: np.ndarray,
            wanted: set[str] | frozenset[str] = frozenset(NAMES)) -> dict[str, np.ndarray]:
    """The structure columns of ``NAMES`` for keypoints at ``points`` (full-frame pixels), of
    the families (texture, density, regions) that ``wanted`` names: each family's maps cost.

    ``size``: (height, width) of the frame's quarter-size copy, on whose grid the keypoints are
    counted; ``quarter``: that BGR copy, which the texture and region maps read (None when
    only the density is wanted); ``large_mean``: each keypoint's large-patch mean of B, G, R,
    H, S, V (the colour statistics), compared with the frame's own sky colour.
    """
    height, width = size
    x, y = pixel_index(points, 4.0, width, height)
    out: dict[str, np.ndarray] = {}
    if wanted & set(DENSITY):
        out.update(_density(x, y, width, height))
    if wanted & (set(TEXTURE) | set(REGIONS)):
        if quarter is None:
            raise ValueError("the texture and region columns read the quarter-size copy")
        if wanted & set(TEXTURE):
            out.update(_texture(quarter, x, y, wanted))
        if wanted & set(REGIONS):
            out.update(_region_columns(quarter, x, y, large_mean))
    return out


def _texture(quarter: np.ndarray, x: np.ndarray, y: np.ndarray,
             wanted: set[str] | frozenset[str]) -> dict[str, np.ndarray]:
    """Gradient energy, share of smooth pixels and edge density in boxes of 8 to 96 px: the
    maps and box sums of the ``wanted`` columns only (a model reads a few of the twelve)."""
    height, width = quarter.shape[:2]
    asked = {(m, r) for m in ("grad_mean", "smooth_share", "edge_density")
             for r in TEXTURE_RADII if f"{m}_{4 * r}" in wanted}
    maps = {m for m, _ in asked}
    grey = cv2.cvtColor(quarter, cv2.COLOR_BGR2GRAY)
    integrals = {}
    if maps & {"grad_mean", "smooth_share"}:
        gradient = _gradient(grey)
        if "grad_mean" in maps:
            integrals["grad_mean"] = cv2.integral(gradient, sdepth=cv2.CV_64F)
        if "smooth_share" in maps:
            integrals["smooth_share"] = cv2.integral(
                (gradient < SMOOTH_GRADIENT).astype(np.uint8), sdepth=cv2.CV_32S)
    if "edge_density" in maps:
        edges = cv2.bitwise_and(cv2.Canny(grey, CANNY_LOW, CANNY_HIGH), 1)  # 255 -> 1
        integrals["edge_density"] = cv2.integral(edges, sdepth=cv2.CV_32S)
    out = {}
    for radius in TEXTURE_RADII:
        names = [m for m in integrals if (m, radius) in asked]
        if names:
            boxes = _boxes(x, y, radius, width, height)
            for name in names:
                out[f"{name}_{4 * radius}"] = boxes.sums(integrals[name]) / boxes.area
    return out


def _density(x: np.ndarray, y: np.ndarray, width: int, height: int) -> dict[str, np.ndarray]:
    """How many of the frame's keypoints lie near each one, relative to the frame's mean
    density: sky has almost none except along its edge, a facade has many."""
    counts = np.bincount(y * width + x, minlength=width * height).astype(np.float32)
    # exact: every sum is a keypoint count, far below float32's 2^24 integers
    integral = cv2.integral(counts.reshape(height, width), sdepth=cv2.CV_32F)
    mean_density = max(len(x), 1) / float(width * height)
    out = {}
    for radius in DENSITY_RADII:
        boxes = _boxes(x, y, radius, width, height)
        out[f"kp_density_{4 * radius}"] = boxes.sums(integral) / boxes.area / mean_density
    return out


def _region_columns(quarter: np.ndarray, x: np.ndarray, y: np.ndarray,
                    large_mean: np.ndarray) -> dict[str, np.ndarray]:
    """Where a keypoint sits among the frame's smooth bright regions, and its colour relative
    to the largest one's (the frame's own sky, where it has one)."""
    height, width = quarter.shape[:2]
    eighth = cv2.resize(quarter[:height // 2 * 2, :width // 2 * 2], (width // 2, height // 2),
                        interpolation=cv2.INTER_AREA)
    area_map, largest_map, sky = _regions(eighth)
    ex = np.clip(x // 2, 0, eighth.shape[1] - 1)
    ey = np.clip(y // 2, 0, eighth.shape[0] - 1)
    out = {"region_area": area_map[ey, ex], "in_largest_region": largest_map[ey, ex]}
    delta = large_mean[:, [0, 1, 2, 5]] - sky[None, :]  # B, G, R, V; NaN when no region
    delta = np.nan_to_num(delta, nan=255.0)
    for i, c in enumerate(("b", "g", "r", "v")):
        out[f"sky_delta_{c}"] = delta[:, i]
    out["sky_distance"] = np.sqrt((delta[:, :3] ** 2).sum(axis=1))
    return out
