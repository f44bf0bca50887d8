"""The masked image: the input frame with sky and out-of-view pixels replaced by a smooth fill,
for SLAM stacks that take no mask (ORB-SLAM3, basalt, DSO, Kimera).

Why this fill: blanking the sky to black creates a strong new edge all along the mask, and
corner detectors then fire on the mask's outline (the warning from every "per-frame mask"
thread of those projects). Here each masked pixel takes a heavily smoothed average of the
*masked* pixels around it only (normalized convolution at 1/8 resolution): the sky becomes a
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

FEATHER_PX = 3
_SCALE = 8
_SIGMA_CELLS = 2.0


def _smooth_fill(image: np.ndarray, masked: np.ndarray) -> np.ndarray:
    """Per pixel, a Gaussian-weighted mean of nearby masked pixels, in the image's dtype."""
    height, width = image.shape[:2]
    masked8 = masked.astype(np.uint8) * np.uint8(255)
    only_masked = cv2.bitwise_and(image, image, mask=masked8)
    small_w = downsample(masked8, _SCALE).astype(np.float32)
    small_i = downsample(only_masked, _SCALE).astype(np.float32)
    plain = downsample(image, _SCALE).astype(np.float32)
    blur = (0, 0)
    small_w = cv2.GaussianBlur(small_w, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    small_i = cv2.GaussianBlur(small_i, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    plain = cv2.GaussianBlur(plain, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    if small_i.ndim == 3:
        small_w = small_w[:, :, None]
    # where no masked pixel is near (deep in the kept region) the plain blur stands in; those
    # pixels are kept anyway, only the ramp can reach them
    fill = np.where(small_w > 0.5, small_i * (255.0 / np.maximum(small_w, 0.5)), plain)
    info = np.iinfo(image.dtype)
    fill = np.clip(np.rint(fill), info.min, info.max).astype(image.dtype)
    return cv2.resize(fill, (width, height), interpolation=cv2.INTER_LINEAR)


_t = np.minimum(np.arange(256, dtype=np.float32) / FEATHER_PX, 1.0)
_ALPHA = (_t * _t * (3.0 - 2.0 * _t)).astype(np.float32)  # smoothstep over the ramp
_KEEP = (1.0 - _ALPHA).astype(np.float32)


def _ramp(masked: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(fill weight, image weight) per pixel: 0 / 1 on kept pixels, the fill rising to 1 over
    FEATHER_PX pixels into the masked region (depth counted by repeated 3x3 erosion, which is
    cheaper than a distance transform for a ramp this short)."""
    level = np.zeros(masked.shape, np.uint8)
    ring = masked.astype(np.uint8)
    cross = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
    for _ in range(FEATHER_PX):
        cv2.add(level, ring, dst=level)
        ring = cv2.erode(ring, cross, borderType=cv2.BORDER_REPLICATE)
    return cv2.LUT(level, _ALPHA), cv2.LUT(level, _KEEP)


def apply(image: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """``image`` (HxW or HxWxC, uint8 or uint16) with pixels where ``usable`` == 0 filled."""
    masked = usable == 0
    if not masked.any():
        return image.copy()
    fill = _smooth_fill(image, masked)
    alpha, keep = _ramp(masked)
    if image.dtype == np.uint8:  # OpenCV blends 8-bit images in one pass
        return cv2.blendLinear(fill, image, alpha, keep)
    a = alpha[:, :, None] if image.ndim == 3 else alpha
    out = image.astype(np.float32) * (1.0 - a) + fill.astype(np.float32) * a
    info = np.iinfo(image.dtype)
    return np.clip(np.rint(out), info.min, info.max).astype(image.dtype)


def black_fill(image: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """The naive alternative, for the benchmark that shows why not: masked pixels set to 0."""
    out = image.copy()
    out[usable == 0] = 0
    return out
