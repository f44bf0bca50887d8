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
intensities. Works on any channel count and on 8- and 16-bit images in their own encoding;
8-bit frames (nearly every camera) are blended in C (``_blend_kernel.c``, see blend_u8).
"""

from __future__ import annotations

import cv2
import numpy as np

from sky_filter_ros.filter.features import downsample, downsampled_size

try:  # the compiled blend; absent when the package was installed without a C compiler
    from sky_filter_ros.filter import _blend_kernel
except ImportError:  # pragma: no cover - exercised where the extension is not built
    _blend_kernel = None  # type: ignore[assignment]

#: how 8-bit frames are blended: "compiled" when the kernel is built, else "numpy" (the same
#: bytes, 5-20x slower)
BLEND = "compiled" if _blend_kernel is not None else "numpy"

#: the ramp from image to fill on the masked side, in pixels: wide enough that a mask edge
#: running through textured sky (the no-harm mask stops short of the skyline) adds no corners
FEATHER_PX = 12
_SCALE = 8
_SIGMA_CELLS = 2.0


def _fully_masked_quarter(masked8: np.ndarray) -> np.ndarray:
    """uint8 255 on the quarter-size grid where all 16 pixels are masked: what the fill
    averages and what the ramp's depth is measured from. Two halvings, OpenCV's fast path (a
    7x cheaper pass than one 4x average): one unmasked pixel of 16 leaves at most 239."""
    _, full_q = cv2.threshold(downsample(downsample(masked8, 2), 2), 254, 255,
                              cv2.THRESH_BINARY)
    return full_q


def _smooth_fill(image: np.ndarray, full_q: np.ndarray,
                 quarter: np.ndarray | None = None) -> np.ndarray:
    """Per pixel, a Gaussian-weighted mean of nearby masked pixels, in the image's dtype.

    Computed from the quarter-size copy: a quarter pixel counts as masked only when all 16 of
    its pixels are, so no kept pixel's colour bleeds into the fill, and only one full-size
    pass (the final resize) is left. Where no masked pixel is near (deep in the kept region,
    which the fill never reaches) the plain blur stands in. ``quarter``: that copy, when the
    caller has it."""
    height, width = image.shape[:2]
    if quarter is None:
        quarter = downsample(downsample(image, 2), 2)
    fill = small_fill(full_q, quarter)
    return cv2.resize(fill, (width, height), interpolation=cv2.INTER_LINEAR)


def small_fill(full_q: np.ndarray, quarter: np.ndarray) -> np.ndarray:
    """The fill at 1/_SCALE resolution, in the quarter copy's dtype: the normalized
    convolution of the fully masked quarter pixels, the plain blur where none is near."""
    only_masked = cv2.bitwise_and(quarter, quarter, mask=full_q)
    scale = _SCALE // 4
    small_w = downsample(full_q, scale).astype(np.float32)
    small_i = downsample(only_masked, scale).astype(np.float32)
    plain = downsample(quarter, scale).astype(np.float32)
    blur = (0, 0)
    small_w = cv2.GaussianBlur(small_w, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    small_i = cv2.GaussianBlur(small_i, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    plain = cv2.GaussianBlur(plain, blur, _SIGMA_CELLS, borderType=cv2.BORDER_REFLECT)
    scale_w = np.float32(255.0) / np.maximum(small_w, np.float32(0.5))
    near = small_w > 0.5
    if small_i.ndim == 3:  # the weight per channel as a plane of its own: numpy's broadcast
        # over a last axis of length 1 cost 0.2 ms a product on a 160x120 fill
        scale_w = cv2.merge([scale_w] * small_i.shape[2])
        near = cv2.merge([near.view(np.uint8)] * small_i.shape[2]).view(bool)
    fill = np.where(near, small_i * scale_w, plain)
    info = np.iinfo(quarter.dtype)
    return np.clip(np.rint(fill), info.min, info.max).astype(quarter.dtype)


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
    # the ramp is flat from FEATHER_PX on, so depths past 255 px read its last entry: a
    # table of 256 on uint8 depths (cv2.LUT) where an index array cost three times as much
    weight_q = cv2.LUT(np.minimum(depth_q, 255.0).astype(np.uint8), _ALPHA[:256])
    # the rows / columns past the last whole quarter take the last one's weights: one more
    # quarter row / column repeated before the 4x resize, which is then cut to the frame
    pad_y, pad_x = -(-height // 4) - full_q.shape[0], -(-width // 4) - full_q.shape[1]
    if pad_y or pad_x:
        weight_q = cv2.copyMakeBorder(weight_q, 0, pad_y, 0, pad_x, cv2.BORDER_REPLICATE)
    weight = cv2.resize(weight_q, (weight_q.shape[1] * 4, weight_q.shape[0] * 4),
                        interpolation=cv2.INTER_LINEAR)[:height, :width]
    return cv2.bitwise_and(weight, masked8)


def apply(image: np.ndarray, usable: np.ndarray,
          quarter: np.ndarray | None = None) -> np.ndarray:
    """``image`` (HxW or HxWxC, uint8 or uint16) with pixels where ``usable`` == 0 filled;
    every kept pixel is the input's own. ``quarter``: ``image``'s quarter-size copy (two area
    halvings, :func:`sky_filter_ros.filter.features.downsample`) when the caller made it
    already (the pipeline's :attr:`FilterResult.quarter`)."""
    masked8 = cv2.compare(usable, 0, cv2.CMP_EQ)
    if not cv2.countNonZero(masked8):
        return image.copy()
    full_q = _fully_masked_quarter(masked8)
    expected = (*downsampled_size(downsampled_size(image.shape, 2), 2), *image.shape[2:])
    if quarter is not None and (quarter.shape != expected or quarter.dtype != image.dtype):
        raise ValueError(f"masked_image.apply: a quarter copy of {quarter.dtype}{quarter.shape} "
                         f"for an image of {image.dtype}{image.shape}")
    fill = _smooth_fill(image, full_q, quarter)
    weight = _fill_weight(masked8, full_q)
    if image.dtype == np.uint8:
        return blend_u8(image, fill, weight)
    # 16 bits: in float, over the bounding box of the masked pixels only (a car camera's sky
    # is the top of the frame)
    x, y, w, h = cv2.boundingRect(masked8)
    out = image.copy()
    box = (slice(y, y + h), slice(x, x + w))
    a = weight[box].astype(np.float32) * np.float32(1.0 / 255.0)
    a3 = a[:, :, None] if image.ndim == 3 else a
    mixed = image[box].astype(np.float32) * (1.0 - a3) + fill[box].astype(np.float32) * a3
    info = np.iinfo(image.dtype)
    out[box] = np.clip(np.rint(mixed), info.min, info.max).astype(image.dtype)
    return out


def blend_u8(image: np.ndarray, fill: np.ndarray, weight: np.ndarray,
             blend: str = BLEND) -> np.ndarray:
    """``(image * (255 - w) + fill * w + 127) // 255`` per pixel and channel (uint8 in, uint8
    out, ``weight`` one value per pixel): exact in 16-bit integers, so the compiled kernel
    (``_blend_kernel.c``, which copies the runs of pixels whose weights are all 0 or all 255)
    and this numpy form give the same bytes. ``blend`` chooses ("compiled" or "numpy")."""
    if image.dtype != np.uint8 or fill.dtype != np.uint8 or weight.dtype != np.uint8 or \
            fill.shape != image.shape or weight.shape != image.shape[:2]:
        raise ValueError(f"blend_u8: image and fill of one shape and a weight per pixel, all "
                         f"uint8 (got {image.dtype}{image.shape}, {fill.dtype}{fill.shape}, "
                         f"{weight.dtype}{weight.shape})")
    if blend == "compiled" and _blend_kernel is not None:
        image = np.ascontiguousarray(image)
        out = np.empty_like(image)
        _blend_kernel.blend(image, np.ascontiguousarray(fill), np.ascontiguousarray(weight),
                            out, image.shape[2] if image.ndim == 3 else 1)
        return out
    out = image.copy()
    x, y, w, h = cv2.boundingRect(weight)  # the pixels whose weight is not 0
    box = (slice(y, y + h), slice(x, x + w))
    w16 = weight[box].astype(np.uint16)
    if image.ndim == 3:
        w16 = w16[:, :, None]
    mixed = image[box].astype(np.uint16) * (255 - w16)
    mixed += fill[box].astype(np.uint16) * w16
    mixed += 127
    mixed //= 255
    out[box] = mixed
    return out


def black_fill(image: np.ndarray, usable: np.ndarray) -> np.ndarray:
    """The naive alternative, for the benchmark that shows why not: masked pixels set to 0."""
    out = image.copy()
    out[usable == 0] = 0
    return out
