"""A sensor_msgs/Image as the bytes DDS carries it (CDR, little-endian), built from an array.

Why not a message: publishing an Image message copies its pixels three times (into the
``array.array`` of its ``data``, into rclpy's C message, into the serialized buffer), where
these bytes take one copy, and rclpy publishes bytes as they are (``Publisher.publish`` of a
``bytes`` object: ``publish_raw``). Published to another process, build included, that is
0.13-0.21 ms less CPU a 1280x966 mask and 0.18-0.35 ms less a BGR frame
(``benchmarks/bench_publish.py``), on the node's worker thread. The bag tools write the same bytes,
so a bag holds what the live node publishes; ``test/test_image_cdr.py`` holds them equal to
``rclpy.serialization.serialize_message`` of the message with the same fields.

The layout (the OMG CDR rules ROS 2's rmw implementations share): a 4-byte encapsulation
header (CDR, little-endian), then the fields in order, each primitive aligned to its own size
from the end of that header; a string is its byte count (NUL included) then its UTF-8 bytes and
a NUL; a ``uint8[]`` is its count then its bytes.
"""

from __future__ import annotations

import struct
from typing import Any

import numpy as np

from sky_filter_ros.ros.messages import image_conversion

_CDR_LE = b"\x00\x01\x00\x00"  # representation identifier CDR_LE, options 0


def _string(out: bytearray, text: str) -> None:
    raw = text.encode("utf-8") + b"\x00"
    out += struct.pack("<I", len(raw))
    out += raw


def _align4(out: bytearray) -> None:
    out += b"\x00" * (-len(out) % 4)


def serialized_image(header: Any, image: np.ndarray, encoding: str | None = None) -> bytes:
    """The CDR bytes of a sensor_msgs/Image with ``header`` (a std_msgs/Header: ``stamp.sec``,
    ``stamp.nanosec``, ``frame_id``) holding ``image``
    (:func:`~sky_filter_ros.ros.messages.image_conversion.image_layout`: mono8 / bgr8 by
    shape, or ``encoding``)."""
    fields, data = image_conversion.image_layout(image, encoding)
    body = bytearray()
    body += struct.pack("<iI", int(header.stamp.sec), int(header.stamp.nanosec))
    _string(body, str(header.frame_id))
    _align4(body)
    body += struct.pack("<II", fields["height"], fields["width"])
    _string(body, fields["encoding"])
    body += struct.pack("<B", fields["is_bigendian"])
    _align4(body)
    body += struct.pack("<II", fields["step"], data.nbytes)
    return b"".join((_CDR_LE, body, data.data.cast("B")))
