"""10,000 frames through the pipeline and through the node: resident memory stays flat.

Memory is compared between the middle and the end of each run, not from the first frames on:
allocator arenas and DDS history grow in steps until they reach their working size (seen here as
one step of about 7 MB somewhere in the first few thousand frames, then flat), which is not a
leak. A leak of even 1 kB per frame would add 5 MB over the second half and fail the 5% bound.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers import SAMPLES, load_sample, rss_mb, sample_rows
from rclpy.qos import QoSProfile
from ros_helpers import NODE, Collector, image_msg
from sensor_msgs.msg import Image, PointCloud2

from sky_filter_ros.pipeline import SkyFilter

FRAMES = 10_000
pytestmark = pytest.mark.slow


def _allsky_frames() -> list[np.ndarray]:
    """The committed all-sky samples (480x450): small, so that 10,000 frames take ~100 s."""
    out = [load_sample(row)[0] for row in sample_rows() if row["source"] == "wsiseg_allsky"]
    assert out, SAMPLES
    return out


def test_pipeline_soak():
    f = SkyFilter.load(n_features=500)
    frames = _allsky_frames()
    trace = {}
    for i in range(FRAMES):
        result = f.process(frames[i % len(frames)])
        assert len(result.points) > 0
        if i % 1000 == 0:
            trace[i] = round(rss_mb(), 1)
    end = rss_mb()
    assert end <= trace[FRAMES // 2] * 1.05, (end, trace)


def test_node_soak(ros, start_node):
    node = start_node(["-p", "orb.n_features:=500"])
    pub = ros.create_publisher(Image, "/test/image", QoSProfile(depth=10))
    clouds = Collector(ros, PointCloud2, f"{NODE}/keypoints")
    frames = [image_msg(im, 0) for im in _allsky_frames()]
    end = time.monotonic() + 15
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.05)
    trace = {}  # resident MB every 1000 frames sent
    t0 = time.monotonic()
    for i in range(FRAMES):
        msg = frames[i % len(frames)]
        msg.header.stamp.sec = i
        pub.publish(msg)
        if i % 1000 == 0:
            trace[i] = round(rss_mb(node.proc.pid), 1)
        time.sleep(max(0.0, t0 + (i + 1) / 100.0 - time.monotonic()))  # 100 Hz
    time.sleep(1.0)
    rss_end = rss_mb(node.proc.pid)
    processed = len({m.header.stamp.sec for m in clouds.messages})
    clouds.messages.clear()
    assert processed > FRAMES // 4, processed
    assert rss_end <= trace[FRAMES // 2] * 1.05, (rss_end, trace)
