"""10,000 frames through the pipeline and through the node: resident memory stays flat.

Memory is sampled every 500 frames, and what grows from frame 2000 to the end beside the two
largest rises (``growth_beside_steps``) must stay under 2 MB: allocator arenas and DDS history
grow in single steps of several MB until they reach their working size (seen here as one step
of about 7 MB somewhere in the first few thousand frames, then flat), which is not a leak. A
leak of 1 kB a frame leaves 6.8 MB beside its two largest rises and fails; a total bound
catches a leak that grows in rare large steps.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from helpers import SAMPLES, growth_beside_steps, load_sample, rss_mb, sample_rows
from rclpy.qos import QoSProfile
from ros_helpers import NODE, Collector, image_msg
from sensor_msgs.msg import Image, PointCloud2

from sky_filter_ros.filter.pipeline import SkyFilter

FRAMES = 10_000
EVERY = 500  # frames between memory samples
SETTLED = 2000  # frames after which the trend is read
LEAK_MB = 2.0  # growth from SETTLED to the end beside the two largest rises: 0.25 kB a frame
TOTAL_MB = 20.0  # from SETTLED to the end: a few arena steps, not a leak in rare large steps


def _allsky_frames() -> list[np.ndarray]:
    """The committed all-sky samples (480x450): small, so that 10,000 frames take ~100 s."""
    out = [load_sample(row)[0] for row in sample_rows() if row["source"] == "wsiseg_allsky"]
    assert out, SAMPLES
    return out


def test_growth_tells_a_leak_from_steps_and_swings():
    samples = range(0, FRAMES + 1, EVERY)
    late_step = {i: 145.0 + (i >= 6000) * 7.0 for i in samples}  # the CI failure of 4231916
    swings = {i: 145.0 + (i // EVERY % 2) * 3.5 for i in samples}  # a frame buffer up and down
    leak = {i: 145.0 + i / 1024 for i in samples}  # 1 kB a frame: 16 rises of 0.49 MB
    assert growth_beside_steps(late_step, SETTLED) == 0.0
    assert growth_beside_steps(swings, SETTLED) == -7.0
    assert growth_beside_steps(leak, SETTLED) == pytest.approx(14 * EVERY / 1024)
    assert growth_beside_steps(leak, SETTLED) > LEAK_MB


def _assert_flat(trace: dict[int, float]) -> None:
    assert growth_beside_steps(trace, SETTLED) <= LEAK_MB, trace
    assert trace[max(trace)] - trace[SETTLED] <= TOTAL_MB, trace


@pytest.mark.slow
def test_pipeline_soak():
    f = SkyFilter.load(n_features=500)
    frames = _allsky_frames()
    trace = {}
    for i in range(FRAMES):
        result = f.process(frames[i % len(frames)])
        assert len(result.points) > 0
        if i % EVERY == 0:
            trace[i] = rss_mb()
    trace[FRAMES] = rss_mb()
    _assert_flat(trace)


@pytest.mark.slow
def test_node_soak(ros, start_node):
    node = start_node(["-p", "orb.n_features:=500"])
    pub = ros.create_publisher(Image, "/test/image", QoSProfile(depth=10))
    clouds = Collector(ros, PointCloud2, f"{NODE}/keypoints")
    frames = [image_msg(im, 0) for im in _allsky_frames()]
    end = time.monotonic() + 15
    while pub.get_subscription_count() == 0 and time.monotonic() < end:
        time.sleep(0.05)
    trace = {}  # resident MB every EVERY frames sent
    t0 = time.monotonic()
    for i in range(FRAMES):
        msg = frames[i % len(frames)]
        msg.header.stamp.sec = i
        pub.publish(msg)
        if i % EVERY == 0:
            trace[i] = rss_mb(node.proc.pid)
        time.sleep(max(0.0, t0 + (i + 1) / 100.0 - time.monotonic()))  # 100 Hz
    time.sleep(1.0)
    trace[FRAMES] = rss_mb(node.proc.pid)
    processed = len({m.header.stamp.sec for m in clouds.messages})
    clouds.messages.clear()
    assert processed > FRAMES // 4, processed
    _assert_flat(trace)
