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


def _fully_masked_quarter(masked8: np.ndarray) -> np.ndarray:
    """uint8 255 on the quarter-size grid where all 16 pixels are masked: what the fill
    averages and what the ramp's depth is measured from."""
    _, full_q = cv2.threshold(downsample(masked8, 4), 254, 255, cv2.THRESH_BINARY)
    return full_q


def _smooth_fill(image: np.ndarray, full_q: np.ndarray) -> np.ndarray:
    """Per pixel, a Gaussian-weighted mean of nearby masked pixels, in the image's dtype.

    Computed from the quarter-size copy: a quarter pixel counts as masked only when all 16 of
    its pixels are, so no kept pixel's colour bleeds into the fill, and only one full-size
    pass (the final resize) is left. Where no masked pixel is near (deep in the kept region,
    which the fill never reaches) the plain blur stands in."""
    height, width = image.shape[:2]
    quarter = downsample(downsample(image, 2), 2)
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
    """The fill's weight (0-255) by depth into the masked region in pixels, a smoothstep
    rising over ``feather`` pixels; from ``feather`` on the fill alone."""
    t = np.minimum(np.arange(1024, dtype=np.float32) / max(feather, 1), 1.0)
    return np.rint(255.0 * t * t * (3.0 - 2.0 * t)).astype(np.uint8)


_ALPHA = _ramp_lut(FEATHER_PX)


def _fill_weight(masked8: np.ndarray, full_q: np.ndarray) -> np.ndarray:
    """uint8 0-255 per pixel: the fill's weight, 0 on every kept pixel and rising over
    FEATHER_PX pixels into the masked region. The depth is measured on the quarter-size grid
    (a quarter pixel is masked when all 16 of its pixels are), which costs a sixteenth of a
    full-size distance transform, and the ramp is interpolated up."""
    height, width = masked8.shape
    # full-size pixels from the kept region: a quarter pixel's centre lies 2 px inside it
    # (a frame masked whole has no kept pixel: its distances are huge, the weight full)
    depth_q = np.minimum(cv2.distanceTransform(full_q, cv2.DIST_L2, 3), 256.0) * 4.0 + 2.0
    weight_q = _ALPHA[np.minimum(depth_q, len(_ALPHA) - 1).astype(np.intp)]
    weight = cv2.resize(weight_q, (full_q.shape[1] * 4, full_q.shape[0] * 4),
                        interpolation=cv2.INTER_LINEAR)[:height, :width]
    if weight.shape != (height, width):  # the rows / columns past the last whole quarter
        weight = cv2.copyMakeBorder(weight, 0, height - weight.shape[0], 0,
                                    width - weight.shape[1], cv2.BORDER_REPLICATE)
    return cv2.bitwise_and(weight, masked8)


def apply(image: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """``image`` (HxW or HxWxC, uint8 or uint16) with pixels where ``usable`` == 0 filled.

    Only the bounding box of the masked pixels is blended (a car camera's sky is the top of
    the frame); every kept pixel is the input's own."""
    masked8 = cv2.compare(usable, 0, cv2.CMP_EQ)
    if not cv2.countNonZero(masked8):
        return image.copy()
    full_q = _fully_masked_quarter(masked8)
    fill = _smooth_fill(image, full_q)
    weight = _fill_weight(masked8, full_q)
    x, y, w, h = cv2.boundingRect(masked8)
    out = image.copy()
    box = (slice(y, y + h), slice(x, x + w))
    a = weight[box].astype(np.float32) * np.float32(1.0 / 255.0)
    if image.dtype == np.uint8:  # OpenCV blends 8-bit images in one pass
        out[box] = cv2.blendLinear(fill[box], image[box], a, 1.0 - a)
        return out
    a3 = a[:, :, None] if image.ndim == 3 else a
    mixed = image[box].astype(np.float32) * (1.0 - a3) + fill[box].astype(np.float32) * a3
    info = np.iinfo(image.dtype)
    out[box] = np.clip(np.rint(mixed), info.min, info.max).astype(image.dtype)
    return out


def black_fill(image: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """The naive alternative, for the benchmark that shows why not: masked pixels set to 0."""
    out = image.copy()
    out[usable == 0] = 0
    return out
