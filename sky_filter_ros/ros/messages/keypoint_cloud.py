"""Keypoints <-> sensor_msgs/PointCloud2, one point per keypoint.

Layout (little-endian, point_step 60, height 1, is_dense true):

| field           | offset | type    | count |
|-----------------|--------|---------|-------|
| x, y            | 0, 4   | float32 | 1     |  pixel coordinates
| size            | 8      | float32 | 1     |
| angle           | 12     | float32 | 1     |
| response        | 16     | float32 | 1     |
| octave          | 20     | int32   | 1     |
| sky_probability | 24     | float32 | 1     |
| descriptor      | 28     | uint8   | 32    |  the ORB descriptor

Messages are built by duck typing: ``fill_cloud`` takes the message and a PointField factory,
so rclpy's and rosbags' message classes both work.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sky_filter_ros.errors import InputError
from sky_filter_ros.filter.features import Keypoints
from sky_filter_ros.ros.messages.uint8_data import uint8_array

# sensor_msgs/PointField datatype constants, by numpy base type
INT32, FLOAT32, UINT8 = 5, 7, 2
_DATATYPE = {np.dtype("<i4"): INT32, np.dtype("<f4"): FLOAT32, np.dtype("u1"): UINT8}

#: One keypoint as stored in the cloud: the single definition of the layout.
POINT_DTYPE = np.dtype([
    ("x", "<f4"), ("y", "<f4"), ("size", "<f4"), ("angle", "<f4"), ("response", "<f4"),
    ("octave", "<i4"), ("sky_probability", "<f4"), ("descriptor", "u1", (32,)),
])


def _fields(dtype: np.dtype) -> tuple[tuple[str, int, int, int], ...]:
    """(name, offset, PointField datatype, count) of each field of a structured dtype."""
    out = []
    for name in dtype.names or ():
        field_dtype, offset = dtype.fields[name][:2]  # type: ignore[index]
        base, shape = field_dtype.base, field_dtype.shape
        out.append((name, int(offset), _DATATYPE[base], int(np.prod(shape)) if shape else 1))
    return tuple(out)


FIELDS = _fields(POINT_DTYPE)
POINT_STEP = POINT_DTYPE.itemsize  # 60


def pack(keypoints: Keypoints, sky_probability: np.ndarray) -> bytes:
    """The PointCloud2 data bytes of these keypoints."""
    points = np.empty(len(keypoints), POINT_DTYPE)
    points["x"], points["y"] = keypoints.points[:, 0], keypoints.points[:, 1]
    points["size"], points["angle"] = keypoints.size, keypoints.angle
    points["response"], points["octave"] = keypoints.response, keypoints.octave
    points["sky_probability"] = sky_probability
    points["descriptor"] = keypoints.descriptors
    return points.tobytes()


def fill_cloud(msg: Any, point_field: Callable[..., Any], header: Any, keypoints: Keypoints,
               sky_probability: np.ndarray) -> Any:
    """Fill a PointCloud2 message in place; returns it."""
    msg.header = header
    msg.height = 1
    msg.width = len(keypoints)
    msg.fields = [point_field(name=n, offset=o, datatype=d, count=c) for n, o, d, c in FIELDS]
    msg.is_bigendian = False
    msg.point_step = POINT_STEP
    msg.row_step = POINT_STEP * len(keypoints)
    msg.data = uint8_array(pack(keypoints, sky_probability))
    msg.is_dense = True
    return msg


def decode(msg: Any) -> np.ndarray:
    """A keypoint PointCloud2 back into a structured array with POINT_DTYPE's fields."""
    layout = tuple((f.name, int(f.offset), int(f.datatype), int(f.count)) for f in msg.fields)
    if layout != FIELDS or int(msg.point_step) != POINT_STEP:
        raise InputError("not_keypoint_cloud",
                         "not a sky_filter_ros keypoint cloud (fields or point_step differ)")
    data = np.frombuffer(bytes(msg.data), np.uint8)
    return data.view(POINT_DTYPE)[: int(msg.width) * int(msg.height)]
