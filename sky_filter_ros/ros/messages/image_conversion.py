"""sensor_msgs Image / CompressedImage <-> numpy, for every encoding the node accepts.

cv_bridge is not needed: messages are read by duck typing (``height``, ``width``, ``encoding``,
``is_bigendian``, ``step``, ``data``), so the same code serves rclpy messages and rosbags'
deserialised ones. Output is what the pipeline reads: uint8 HxW (mono) or HxWx3 (BGR); 16-bit
data are scaled to 8 bits by their top byte (ORB works on 8-bit images). Every malformed message
raises InputError with a reason that names the field, so a node can count and report it.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from sky_filter_ros.errors import InputError
from sky_filter_ros.ros.messages.uint8_data import uint8_array

# OpenCV names a Bayer pattern by the second row's first two pixels, ROS by the first row's:
# ROS rggb is OpenCV's BayerBG (as in cv_bridge)
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2BGR, "bayer_bggr8": cv2.COLOR_BayerRG2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGR2BGR, "bayer_grbg8": cv2.COLOR_BayerGB2BGR,
}
#: YUV as USB (UVC) and embedded cameras send it, BT.601 limited range as cv_bridge reads it.
#: 4:2:2 packed (two bytes a pixel, chroma shared by pixel pairs; yuv422 and yuv422_yuy2 are
#: the older names of uyvy and yuyv) and NV21 4:2:0 (a luma plane, then a half-height plane
#: of interleaved V and U, both with rows of ``step`` bytes).
_YUV = {
    "uyvy": cv2.COLOR_YUV2BGR_UYVY, "yuv422": cv2.COLOR_YUV2BGR_UYVY,
    "yuyv": cv2.COLOR_YUV2BGR_YUYV, "yuv422_yuy2": cv2.COLOR_YUV2BGR_YUYV,
    "nv21": cv2.COLOR_YUV2BGR_NV21,
}
#: 8-bit encoding -> the conversion to what the pipeline reads (none: already mono or BGR)
_TO_PIPELINE = {
    **_BAYER, **_YUV, "rgb8": cv2.COLOR_RGB2BGR, "bgra8": cv2.COLOR_BGRA2BGR,
    "8UC4": cv2.COLOR_BGRA2BGR, "rgba8": cv2.COLOR_RGBA2BGR,
}
#: 16-bit encoding -> the 8-bit one its top bytes are read as
_EIGHT_BIT = {
    "mono16": "mono8", "16UC1": "8UC1", "bgr16": "bgr8", "rgb16": "rgb8", "16UC3": "8UC3",
    "bgra16": "bgra8", "rgba16": "rgba8", "16UC4": "8UC4",
    **{k.replace("8", "16"): k for k in _BAYER},
}
# encoding -> (channels, bytes per channel) of its rows
_LAYOUT: dict[str, tuple[int, int]] = {
    "mono8": (1, 1), "8UC1": (1, 1), "bgr8": (3, 1), "rgb8": (3, 1), "8UC3": (3, 1),
    "bgra8": (4, 1), "rgba8": (4, 1), "8UC4": (4, 1), **{k: (1, 1) for k in _BAYER},
    "uyvy": (2, 1), "yuv422": (2, 1), "yuyv": (2, 1), "yuv422_yuy2": (2, 1), "nv21": (1, 1),
}
_LAYOUT.update({k: (_LAYOUT[v][0], 2) for k, v in _EIGHT_BIT.items()})
_SHARED_SAMPLES = frozenset({*_BAYER, *_YUV})  # neighbouring pixels share colour samples
ENCODINGS = tuple(sorted(_LAYOUT))
#: encodings of greyscale frames: ``model: auto`` runs the mono model on them
GREY_ENCODINGS = frozenset({"mono8", "mono16", "8UC1", "16UC1"})


def frame_encoding(msg: Any, compressed: bool) -> str:
    """The raw encoding a frame message declares: an Image's ``encoding``; a CompressedImage's
    format as image_transport writes it ("mono8; jpeg compressed mono8"), else ""."""
    if not compressed:
        return str(msg.encoding)
    return str(msg.format).split(";")[0].strip() if ";" in str(msg.format) else ""


def input_kind(msg: Any, compressed: bool) -> str:
    """mono for a frame of a greyscale encoding, else colour: what ``model: auto`` chooses by."""
    return "mono" if frame_encoding(msg, compressed) in GREY_ENCODINGS else "colour"


def _rows(encoding: str, height: int, width: int) -> int:
    """Rows of ``step`` bytes the data holds; InputError for a size the chroma layout cannot
    have (4:2:2 shares chroma between pixel pairs, 4:2:0 between 2x2 blocks)."""
    if encoding in _YUV and width % 2:
        raise InputError("odd_size", f"{encoding} needs an even width, got {width}")
    if encoding == "nv21":
        if height % 2:
            raise InputError("odd_size", f"nv21 needs an even height, got {height}")
        return height + height // 2
    return height


def native_pixels(msg: Any, max_pixels: int = 16_000_000) -> tuple[np.ndarray, str]:
    """The pixels of a sensor_msgs/Image in its own encoding (channel order and bit depth kept,
    padding dropped), and that encoding; InputError for anything malformed."""
    encoding = str(msg.encoding)
    if encoding not in _LAYOUT:
        raise InputError("unknown_encoding", f"unknown encoding {encoding!r} (accepted: "
                         f"{', '.join(ENCODINGS)})")
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height <= 0 or width <= 0:
        raise InputError("zero_size", f"image size {width}x{height} is empty")
    if height * width > max_pixels:
        raise InputError("too_large", f"image {width}x{height} exceeds max_image_pixels="
                         f"{max_pixels}")
    channels, depth = _LAYOUT[encoding]
    rows_needed = _rows(encoding, height, width)
    row_bytes = width * channels * depth
    if step < row_bytes:
        raise InputError("bad_step", f"step {step} is less than width x channels x bytes = "
                         f"{row_bytes}")
    try:
        raw = np.frombuffer(msg.data, np.uint8)
    except TypeError:  # a list of ints
        raw = np.frombuffer(bytes(msg.data), np.uint8)
    needed = step * (rows_needed - 1) + row_bytes
    if len(raw) < needed:
        raise InputError("short_data", f"data has {len(raw)} bytes, {width}x{height} {encoding} "
                         f"with step {step} needs {needed}")
    if len(raw) < step * rows_needed:  # the last row may come without its padding
        raw = np.concatenate([raw, np.zeros(step * rows_needed - len(raw), np.uint8)])
    raw = raw[:step * rows_needed]
    rows = raw.reshape(rows_needed, step)[:, :row_bytes]
    if depth == 2:
        dtype = ">u2" if msg.is_bigendian else "<u2"
        rows = np.ascontiguousarray(rows).view(dtype).astype(np.uint16)
    return rows.reshape((rows_needed, width, channels) if channels > 1 else
                        (rows_needed, width)), encoding


def to_pipeline_array(pixels: np.ndarray, encoding: str) -> np.ndarray:
    """Native pixels as what the pipeline reads: uint8 mono or BGR (16-bit data by its top
    byte)."""
    if pixels.dtype == np.uint16:
        pixels, encoding = (pixels >> 8).astype(np.uint8), _EIGHT_BIT[encoding]
    code = _TO_PIPELINE.get(encoding)
    if code is None:
        return np.ascontiguousarray(pixels)
    return cv2.cvtColor(np.ascontiguousarray(pixels), code)


def keeps_own_encoding(encoding: str) -> bool:
    """Whether each pixel of the encoding holds all of its own channels, so that an image
    filled pixel by pixel (the masked image) can go out in it: not a Bayer mosaic or
    chroma-subsampled YUV, whose neighbouring pixels share colour samples."""
    return encoding in _LAYOUT and _EIGHT_BIT.get(encoding, encoding) not in _SHARED_SAMPLES


def image_to_array(msg: Any, max_pixels: int = 16_000_000) -> np.ndarray:
    """A sensor_msgs/Image as uint8 HxW or HxWx3 BGR; InputError for anything malformed."""
    return to_pipeline_array(*native_pixels(msg, max_pixels))


def compressed_to_array(msg: Any, max_pixels: int = 16_000_000) -> np.ndarray:
    """A sensor_msgs/CompressedImage (JPEG / PNG) as uint8 BGR or mono."""
    try:
        data = np.frombuffer(msg.data, np.uint8)
    except TypeError:
        data = np.frombuffer(bytes(msg.data), np.uint8)
    if data.size == 0:
        raise InputError("corrupt_compressed", "compressed image has no data")
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError("corrupt_compressed", f"cannot decode {len(data)} bytes of "
                         f"{msg.format or 'compressed'} data")
    if image.shape[0] * image.shape[1] > max_pixels:
        raise InputError("too_large", f"image {image.shape[1]}x{image.shape[0]} exceeds "
                         f"max_image_pixels={max_pixels}")
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


def decode_message(msg: Any, compressed: bool,
                   max_pixels: int) -> tuple[np.ndarray, np.ndarray, str]:
    """(uint8 mono or BGR array for the pipeline, the pixels in the message's own encoding,
    that encoding) of an Image or CompressedImage; a compressed image's own pixels are the
    decoded array, its encoding ``compressed``."""
    if compressed:
        image = compressed_to_array(msg, max_pixels)
        return image, image, "compressed"
    pixels, encoding = native_pixels(msg, max_pixels)
    return to_pipeline_array(pixels, encoding), pixels, encoding


def message_to_array(msg: Any, compressed: bool, max_pixels: int) -> np.ndarray:
    """An Image or CompressedImage message as a uint8 array (mono or BGR)."""
    return decode_message(msg, compressed, max_pixels)[0]


def image_layout(image: np.ndarray, encoding: str | None = None) -> tuple[dict[str, Any],
                                                                           np.ndarray]:
    """The fields of a sensor_msgs/Image holding ``image`` but its data, and the C-contiguous
    array whose bytes are that data (``image`` itself when it is contiguous 8-bit).

    ``encoding`` defaults to mono8 / bgr8 by shape; any encoding of ENCODINGS can be asked for
    (e.g. to build test messages), the array being given in that encoding's own layout (HxWx2
    for packed 4:2:2 YUV, the luma rows then the chroma rows for nv21).
    """
    image = np.ascontiguousarray(image)
    if encoding is None:
        if image.dtype != np.uint8:
            raise InputError("bad_array", "give the encoding for non-uint8 arrays")
        encoding = "mono8" if image.ndim == 2 else {3: "bgr8", 4: "bgra8"}[image.shape[2]]
    channels, depth = _LAYOUT[encoding]
    rows, width = image.shape[:2]
    height = rows * 2 // 3 if encoding == "nv21" else rows  # its chroma plane follows the luma
    if depth == 2:
        image = image.astype("<u2")
    return {"height": height, "width": width, "encoding": encoding, "is_bigendian": 0,
            "step": width * channels * depth}, image


def array_to_image_fields(image: np.ndarray, encoding: str | None = None) -> dict[str, Any]:
    """The fields of a sensor_msgs/Image holding ``image`` (:func:`image_layout`; ``data`` an
    ``array.array('B')``, which the message keeps without a check per byte: :mod:`uint8_data`)."""
    fields, data = image_layout(image, encoding)
    return {**fields, "data": uint8_array(data)}


def fill_image(msg: Any, image: np.ndarray, encoding: str | None = None) -> Any:
    """Set the fields of an Image message from ``image``; returns ``msg``."""
    for k, v in array_to_image_fields(image, encoding).items():
        setattr(msg, k, v)
    return msg
