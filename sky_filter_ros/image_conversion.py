"""sensor_msgs Image / CompressedImage <-> numpy, for every encoding the node accepts.

cv_bridge is not needed: messages are read by duck typing (``height``, ``width``, ``encoding``,
``is_bigendian``, ``step``, ``data``), so the same code serves rclpy messages and rosbags'
deserialised ones. Output is what the pipeline reads: uint8 HxW (mono) or HxWx3 (BGR); 16-bit
mono is scaled to 8 bits by its top byte (ORB works on 8-bit images). Every malformed message
raises InputError with a reason that names the field, so a node can count and report it.
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from .errors import InputError

# encoding -> (channels, bytes per channel, conversion of the raw array to mono/BGR uint8)
# OpenCV names a Bayer pattern by the second row's first two pixels, ROS by the first row's:
# ROS rggb is OpenCV's BayerBG (as in cv_bridge)
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2BGR, "bayer_bggr8": cv2.COLOR_BayerRG2BGR,
    "bayer_gbrg8": cv2.COLOR_BayerGR2BGR, "bayer_grbg8": cv2.COLOR_BayerGB2BGR,
}
_BAYER16 = {k.replace("8", "16"): v for k, v in _BAYER.items()}
_LAYOUT: dict[str, tuple[int, int]] = {
    "mono8": (1, 1), "8UC1": (1, 1), "mono16": (1, 2), "16UC1": (1, 2),
    "bgr8": (3, 1), "rgb8": (3, 1), "8UC3": (3, 1),
    "bgra8": (4, 1), "rgba8": (4, 1), "8UC4": (4, 1),
    **{k: (1, 1) for k in _BAYER}, **{k: (1, 2) for k in _BAYER16},
}
ENCODINGS = tuple(sorted(_LAYOUT))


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
    row_bytes = width * channels * depth
    if step < row_bytes:
        raise InputError("bad_step", f"step {step} is less than width x channels x bytes = "
                         f"{row_bytes}")
    try:
        raw = np.frombuffer(msg.data, np.uint8)
    except TypeError:  # a list of ints
        raw = np.frombuffer(bytes(msg.data), np.uint8)
    needed = step * (height - 1) + row_bytes
    if len(raw) < needed:
        raise InputError("short_data", f"data has {len(raw)} bytes, {width}x{height} {encoding} "
                         f"with step {step} needs {needed}")
    if len(raw) < step * height:  # the last row may come without its padding
        raw = np.concatenate([raw, np.zeros(step * height - len(raw), np.uint8)])
    raw = raw[:step * height]
    rows = raw.reshape(height, step)[:, :row_bytes]
    if depth == 2:
        dtype = ">u2" if msg.is_bigendian else "<u2"
        values = np.ascontiguousarray(rows).view(dtype).reshape(height, width)
        return values.astype(np.uint16), encoding
    return (rows.reshape(height, width, channels) if channels > 1 else rows), encoding


def to_pipeline_array(pixels: np.ndarray, encoding: str) -> np.ndarray:
    """Native pixels as what the pipeline reads: uint8 mono or BGR."""
    if pixels.dtype == np.uint16:
        plane = (pixels >> 8).astype(np.uint8)
        if encoding in _BAYER16:
            return cv2.cvtColor(plane, _BAYER16[encoding])
        return plane
    if encoding in _BAYER:
        return cv2.cvtColor(np.ascontiguousarray(pixels), _BAYER[encoding])
    if encoding in ("rgb8",):
        return cv2.cvtColor(pixels, cv2.COLOR_RGB2BGR)
    if encoding in ("bgra8", "8UC4"):
        return cv2.cvtColor(pixels, cv2.COLOR_BGRA2BGR)
    if encoding == "rgba8":
        return cv2.cvtColor(pixels, cv2.COLOR_RGBA2BGR)
    return np.ascontiguousarray(pixels)


def is_bayer(encoding: str) -> bool:
    return encoding in _BAYER or encoding in _BAYER16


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


def array_to_image_fields(image: np.ndarray, encoding: str | None = None) -> dict[str, Any]:
    """The fields of a sensor_msgs/Image holding ``image`` (bytes, never a numpy array).

    ``encoding`` defaults to mono8 / bgr8 by shape; any encoding of ENCODINGS can be asked for
    (e.g. to build test messages), the array being given in that encoding's own channel order.
    """
    image = np.ascontiguousarray(image)
    if encoding is None:
        if image.dtype != np.uint8:
            raise InputError("bad_array", "give the encoding for non-uint8 arrays")
        encoding = "mono8" if image.ndim == 2 else {3: "bgr8", 4: "bgra8"}[image.shape[2]]
    channels, depth = _LAYOUT[encoding]
    height, width = image.shape[:2]
    if depth == 2:
        image = image.astype("<u2")
    return {"height": height, "width": width, "encoding": encoding, "is_bigendian": 0,
            "step": width * channels * depth, "data": image.tobytes()}


def fill_image(msg: Any, image: np.ndarray, encoding: str | None = None) -> Any:
    """Set the fields of an Image message from ``image``; returns ``msg``."""
    for k, v in array_to_image_fields(image, encoding).items():
        setattr(msg, k, v)
    return msg
