"""The route a robot uses: the sequence's frames as a rosbag2 bag, played into the live
``sky_filter_node`` over DDS, and its ``~/image_masked`` received by a subscriber of the
benchmark's own, stamps kept. The masked frames then go to ORB-SLAM3 as the offline ones do.

Played slowly enough that the node keeps every frame (it keeps only the newest while busy);
a frame that never came back is counted and reported, never silently replaced.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.ros import local_dds, sample_bag
from sky_filter_ros.ros.messages import image_conversion

from .sequence import Sequence


def masked_frames(seq: Sequence, out: Path, domain_id: int, rate_hz: float = 4.0,
                  timeout_s: float = 600.0) -> list[int]:
    """Write the undistorted ``~/image_masked`` of every frame the node returned to ``out``;
    returns the indices of those frames (a frame that never came back is left out, and the
    caller counts it)."""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    local_dds.apply(domain_id)
    env = local_dds.environment(domain_id, dict(os.environ))
    images = [seq.read(i) for i in range(len(seq.images))]
    encoding = "mono8" if images[0].ndim == 2 else "bgr8"
    work = Path(tempfile.mkdtemp(prefix="slam_live_"))
    bag = sample_bag.write(work / "bag", rate_hz=rate_hz, images=images, encoding=encoding)
    exe = Path(sys.executable).parent
    node = subprocess.Popen([str(exe / "sky_filter_node"), "--ros-args", "-r",
                             "image:=/slam/image", "-p", "publish_image_masked:=true"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    received: dict[int, np.ndarray] = {}
    lock = threading.Lock()
    rclpy.init()
    try:
        sub_node = rclpy.create_node("slam_eval_masked_listener")
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)

        def on_masked(msg: Image) -> None:
            stamp = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
            with lock:
                received[stamp] = image_conversion.image_to_array(msg).copy()
        sub_node.create_subscription(Image, "/sky_filter/image_masked", on_masked, qos)
        spin = threading.Thread(target=rclpy.spin, args=(sub_node,), daemon=True)
        spin.start()
        deadline = time.monotonic() + 60
        while sub_node.count_publishers("/sky_filter/image_masked") == 0:
            if time.monotonic() > deadline or node.poll() is not None:
                raise RuntimeError("the node did not start")
            time.sleep(0.2)
        play = subprocess.run([str(exe / "sky-filter"), "bag", "play", str(bag), "--remap",
                               "/slam/image", "--rate", "1.0", "--delay", "2.0"],
                              env=env, capture_output=True, text=True, timeout=timeout_s)
        if play.returncode != 0:
            raise RuntimeError(f"bag play failed: {play.stderr}")
        time.sleep(2.0)  # the last frames' outputs
    finally:
        node.terminate()
        node.wait(20)
        rclpy.try_shutdown()
    out.mkdir(parents=True, exist_ok=True)
    returned = []
    for i in range(len(images)):
        frame = received.get(sample_bag.stamp_ns(i, rate_hz))
        if frame is not None:
            cv2.imwrite(str(out / f"{i:06d}.png"), seq.undistort(frame))
            returned.append(i)
    return returned
