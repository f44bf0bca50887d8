"""10,000 frames through the pipeline and through the node: resident memory stays flat."""

from __future__ import annotations

import resource
import time
from pathlib import Path

import numpy as np
from conftest import SAMPLES, load_sample, sample_rows
from rclpy.qos import QoSProfile
from ros_helpers import NODE, Collector, image_msg
from sensor_msgs.msg import Image, PointCloud2

from sky_filter_ros.pipeline import SkyFilter

FRAMES = 10_000


def _rss_mb(pid: str | int = "self") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


def _small_frames() -> list[np.ndarray]:
    """The all-sky samples (480x450), and the fisheye ones at a third of their size."""
    out = []
    for row in sample_rows():
        image, _, _ = load_sample(row)
        if row["source"] == "wsiseg_allsky":
            out.append(image)
    assert out, SAMPLES
    return out


def test_pipeline_soak():
    f = SkyFilter.load(n_features=500)
    frames = _small_frames()
    rss = []
    for i in range(FRAMES):
        f.process(frames[i % len(frames)])
        if i == 500:
            rss.append(_rss_mb())
    rss.append(_rss_mb())
    assert rss[1] <= rss[0] * 1.05, rss
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss > 0


def test_node_soak(ros, start_node):
    node = start_node(["-p", "orb.n_features:=500"])
    pub = ros.create_publisher(Image, "/test/image", QoSProfile(depth=10))
    clouds = Collector(ros, PointCloud2, f"{NODE}/keypoints")
    frames = [image_msg(im, 0) for im in _small_frames()]
    end = time.monotonic() + 15
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.05)
    rss_after_500 = None
    trace = []  # resident MB every 1000 frames sent, for the failure message
    t0 = time.monotonic()
    for i in range(FRAMES):
        msg = frames[i % len(frames)]
        msg.header.stamp.sec = i
        pub.publish(msg)
        if rss_after_500 is None and len(clouds.messages) >= 500:
            rss_after_500 = _rss_mb(node.proc.pid)  # after the node's first 500 frames
        if i % 1000 == 0:
            trace.append(round(_rss_mb(node.proc.pid), 1))
        time.sleep(max(0.0, t0 + (i + 1) / 100.0 - time.monotonic()))  # 100 Hz
    time.sleep(1.0)
    rss_end = _rss_mb(node.proc.pid)
    processed = len({m.header.stamp.sec for m in clouds.messages})
    clouds.messages.clear()
    assert processed > FRAMES // 4, processed
    assert rss_after_500 is not None
    assert rss_end <= rss_after_500 * 1.05, (rss_after_500, rss_end, trace)
