"""The serialized Images the node publishes and the bag tools write (image_cdr) are the
messages rclpy would have serialized: same length, same fields on deserializing, for every
header shape, encoding and size the outputs take."""

from __future__ import annotations

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from sky_filter_ros.ros.messages import image_cdr, image_conversion

RNG = np.random.default_rng(11)


def header(frame_id: str, sec: int = 1_700_000_000, nanosec: int = 123_456_789) -> Header:
    h = Header(frame_id=frame_id)
    h.stamp.sec, h.stamp.nanosec = sec, nanosec
    return h


def typed(h: Header, image: np.ndarray, encoding: str | None) -> Image:
    msg = image_conversion.fill_image(Image(), image, encoding)
    msg.header = h
    return msg


# frame ids of every length mod 4 (the string's padding), one not ASCII; odd sizes leave the
# data's length off any alignment
@pytest.mark.parametrize("frame_id", ["", "c", "cam", "camera", "fisheye_optical", "kamera_ü"])
@pytest.mark.parametrize("shape,encoding", [
    ((966, 1280), "mono8"), ((7, 5), "mono8"), ((6, 9, 3), "bgr8"), ((5, 3, 3), "rgb8"),
    ((4, 6, 4), "bgra8"), ((3, 7), "mono16"), ((2, 3, 3), "bgr16"), ((6, 4), "nv21"),
])
def test_serialized_image_is_the_message_rclpy_serializes(frame_id, shape, encoding):
    dtype = np.uint16 if encoding.endswith("16") else np.uint8
    image = RNG.integers(0, np.iinfo(dtype).max, shape, dtype=dtype)
    h = header(frame_id)
    ours = image_cdr.serialized_image(h, image, encoding)
    theirs = serialize_message(typed(h, image, encoding))
    # padding bytes are unspecified in CDR (Fast CDR leaves whatever was in its buffer), so
    # the bytes are compared through the message they carry, and by length
    assert len(ours) == len(theirs)
    assert deserialize_message(ours, Image) == typed(h, image, encoding)
    assert ours[:4] == b"\x00\x01\x00\x00"  # CDR, little-endian


def test_serialized_image_keeps_negative_stamps_and_the_default_encoding():
    """A header's int32 seconds before 1970 (a simulator's clock), and the mono8 / bgr8 a
    uint8 array takes by its shape."""
    h = header("map", sec=-3, nanosec=999_999_999)
    for image, encoding in ((np.zeros((4, 4), np.uint8), "mono8"),
                            (np.full((4, 4, 3), 7, np.uint8), "bgr8")):
        msg = deserialize_message(image_cdr.serialized_image(h, image), Image)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (-3, 999_999_999)
        assert msg.encoding == encoding and bytes(msg.data) == image.tobytes()


def test_serialized_image_of_a_view_is_its_pixels_not_its_parent():
    """A non-contiguous view (a crop, every other column) goes out as its own pixels."""
    parent = RNG.integers(0, 255, (20, 30, 3), dtype=np.uint8)
    view = parent[2:12, 1:25:2]
    msg = deserialize_message(image_cdr.serialized_image(header("c"), view), Image)
    assert (msg.height, msg.width, msg.step) == (10, 12, 36)
    assert bytes(msg.data) == np.ascontiguousarray(view).tobytes()
