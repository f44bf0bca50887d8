"""PointCloud2 layout of the keypoints, with rclpy's own message classes."""

from __future__ import annotations

import array
from types import SimpleNamespace

import numpy as np
from sensor_msgs.msg import PointCloud2, PointField
from std_msgs.msg import Header

from sky_filter_ros.filter.features import Keypoints
from sky_filter_ros.ros.messages import keypoint_cloud


def test_cloud_layout_and_round_trip():
    rng = np.random.default_rng(0)
    n = 37
    kp = Keypoints(rng.uniform(0, 900, (n, 2)).astype(np.float32),
                   rng.uniform(10, 60, n).astype(np.float32), rng.uniform(0, 360, n).astype(
                       np.float32), rng.uniform(0, 1e-3, n).astype(np.float32),
                   rng.integers(0, 8, n).astype(np.int32),
                   rng.integers(0, 256, (n, 32)).astype(np.uint8))
    p = rng.uniform(0, 1, n).astype(np.float32)
    header = Header(frame_id="cam")
    header.stamp.sec = 42
    msg = keypoint_cloud.fill_cloud(PointCloud2(), PointField, header, kp, p)
    # an array the message keeps as it is (no check per byte with ROS_PYTHON_CHECK_FIELDS=1)
    plain = keypoint_cloud.fill_cloud(SimpleNamespace(), PointField, header, kp, p)
    assert isinstance(plain.data, array.array) and plain.data.typecode == "B"
    assert msg.point_step == 60 and msg.row_step == 60 * n and msg.width == n
    assert msg.height == 1 and msg.is_dense and len(msg.data) == 60 * n
    assert [(f.name, f.offset, f.datatype, f.count) for f in msg.fields] == [
        ("x", 0, PointField.FLOAT32, 1), ("y", 4, PointField.FLOAT32, 1),
        ("size", 8, PointField.FLOAT32, 1), ("angle", 12, PointField.FLOAT32, 1),
        ("response", 16, PointField.FLOAT32, 1), ("octave", 20, PointField.INT32, 1),
        ("sky_probability", 24, PointField.FLOAT32, 1), ("descriptor", 28, PointField.UINT8, 32)]
    out = keypoint_cloud.decode(msg)
    np.testing.assert_array_equal(out["x"], kp.points[:, 0])
    np.testing.assert_array_equal(out["y"], kp.points[:, 1])
    np.testing.assert_array_equal(out["octave"], kp.octave)
    np.testing.assert_array_equal(out["descriptor"], kp.descriptors)
    np.testing.assert_array_equal(out["sky_probability"], p)
    # the README's numpy snippet decodes the same bytes
    data = np.frombuffer(bytes(msg.data), np.uint8).reshape(-1, msg.point_step)
    xy = data[:, 0:8].copy().view(np.float32)
    descriptors = data[:, 28:60]
    np.testing.assert_array_equal(xy, kp.points)
    np.testing.assert_array_equal(descriptors, kp.descriptors)


def test_empty_cloud():
    msg = keypoint_cloud.fill_cloud(PointCloud2(), PointField, Header(), Keypoints.empty(),
                                    np.zeros(0, np.float32))
    assert msg.width == 0 and msg.row_step == 0 and len(keypoint_cloud.decode(msg)) == 0
