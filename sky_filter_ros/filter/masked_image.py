"""The masked image: the input frame with sky and out-of-view pixels replaced by a smooth fill,
for SLAM stacks that take no mask (ORB-SLAM3, basalt, DSO, Kimera).

Why this fill: blanking the sky to black creates a strong new edge all along the mask, and
corner detectors then fire on the mask's outline (the warning from every "per-frame mask"
thread of those projects). Here each masked pixel takes a heavily smoothed average of the
*masked* pixels around it only (normalized convolution at 1/8 resolution, from the quarter-size
copy): the sky becomes a
smooth version of itself, its clouds and leaf gaps lose their corners, and the border between
kept ground and fill has about the contrast the true skyline had, so it adds no corners the
original image lacked. A FEATHER_PX-wide ramp on the masked side hides the mask's own shape.
The fill depends only on the current frame and varies slowly, so direct methods see stable
intensities. Works on any channel count and on 8- and 16-bit images in their own encoding.
"""

from __future__ import annotations

import cv2
import numpy as np

from sky_filter_ros.filter.features import downsample

#: the ramp from image to fill on the masked side, in pixels: wide enough that a mask edge
#: running through textured sky (the no-harm mask stops short of the skyline) adds no corners
FEATHER_PX = 12
_SCALE = 8
_SIGMA_CELLS = 2.0


def _smooth_fill(image: np.ndarray, masked8: np.ndarray) -> np.ndarray:
    """Per pixel, a Gaussian-weighted mean of nearby masked pixels, in the image's dtype.

    Computed from the quarter-size copy: a quarter pixel counts as masked only when all 16 of
    its pixels are, so no kept pixel's colour bleeds into the fill, and only one full-size
    pass (the final resize) is left. Where no masked pixel is near (deep in the kept region,
    which the fill never reaches) the plain blur stands in."""
    height, width = image.shape[:2]
    quarter = downsample(downsample(image, 2), 2)
    masked_q = downsample(masked8, 4)  # 255 where all 16 pixels are masked
    _, full_q = cv2.threshold(masked_q, 254, 255, cv2.THRESH_BINARY)
    only_masked = cv2.bitwise_and(quarter, quarter, mask=full_q)
    scale = _SCALE // 4
    small_w = downsample(full_q, scale).astype(np.float32)
    small_i = downsample(only_masked, scale).astype(np.float32)
    plain = downsample(quarter, scale).astype(np.float32)
    blur = (0, 0)
    small_w = cv2.GaussianBlur(small_w, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    small_i = cv2.GaussianBlur(small_i, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    plain = cv2.GaussianBlur(plain, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    if small_i.ndim == 3:
        small_w = small_w[:, :, None]
    fill = np.where(small_w > 0.5, small_i * (255.0 / np.maximum(small_w, 0.5)), plain)
    info = np.iinfo(image.dtype)
    fill = np.clip(np.rint(fill), info.min, info.max).astype(image.dtype)
    return cv2.resize(fill, (width, height), interpolation=cv2.INTER_LINEAR)


def _ramp_lut(feather: int) -> np.ndarray:
    """The fill's weight by depth into the masked region (1 = the pixel next to a kept one),
    a smoothstep rising over ``feather`` pixels; from ``feather`` on the fill alone."""
    t = np.minimum(np.arange(256, dtype=np.float32) / max(feather, 1), 1.0)
    return (t * t * (3.0 - 2.0 * t)).astype(np.float32)


_ALPHA = _ramp_lut(FEATHER_PX)


def apply(image: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """``image`` (HxW or HxWxC, uint8 or uint16) with pixels where ``usable`` == 0 filled.

    The fill is copied onto every masked pixel, then the masked pixels less than FEATHER_PX
    from the kept region (city-block distance, one distance transform) are blended back
    towards the image: only that thin ring is blended, the rest is a masked copy."""
    masked8 = cv2.compare(usable, 0, cv2.CMP_EQ)
    if not cv2.countNonZero(masked8):
        return image.copy()
    fill = _smooth_fill(image, masked8)
    out = image.copy()
    cv2.copyTo(fill, masked8, out)
    depth = cv2.distanceTransform(masked8, cv2.DIST_L1, 3)
    ring = cv2.findNonZero(cv2.inRange(depth, 0.5, FEATHER_PX - 0.5))  # far faster than numpy
    if ring is None:
        return out
    index = ring[:, 0, 1].astype(np.intp) * image.shape[1] + ring[:, 0, 0]
    alpha = _ALPHA[depth.ravel()[index].astype(np.intp)]
    channels = image.shape[2] if image.ndim == 3 else 1
    src = image.reshape(-1, channels)[index].astype(np.float32)
    filled = fill.reshape(-1, channels)[index].astype(np.float32)
    mixed = np.rint(src + alpha[:, None] * (filled - src))
    info = np.iinfo(image.dtype)
    out.reshape(-1, channels)[index] = np.clip(mixed, info.min, info.max)
    return out


def black_fill(image: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """The naive alternative, for the benchmark that shows why not: masked pixels set to 0."""
    out = image.copy()
    out[usable == 0] = 0
    return out
