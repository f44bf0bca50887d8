"""Offline bag processing speed on 1280x966 fisheye frames with 2000 keypoints.

    .venv/bin/python benchmarks/bench_bag.py [--frames 60] [--no-debug-image]

Writes a bag of the committed fisheye samples resized to 1280x966 (WoodScape's frame size),
runs ``sky-filter bag process`` on it (same code, its default of 2 frames at once on this
2-core machine, each with one OpenCV thread) and prints frames/s next to the 30 Hz a camera
delivers. Debug overlays are written unless --no-debug-image.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402
from rosbags.rosbag2 import StoragePlugin, Writer  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402
from sensor_msgs.msg import Image  # noqa: E402

from sky_filter_ros.filter.pipeline import SkyFilter  # noqa: E402
from sky_filter_ros.ros import bag, sample_bag  # noqa: E402
from sky_filter_ros.ros.messages import image_conversion  # noqa: E402


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--no-debug-image", action="store_true")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    images = [cv2.resize(im, (1280, 966)) for _, im, _ in sample_bag.sample_images()]
    with tempfile.TemporaryDirectory() as tmp:
        bag_in = Path(tmp) / "in"
        with Writer(bag_in, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            conn = writer.add_connection("/camera/image_raw", "sensor_msgs/msg/Image",
                                         typestore=get_typestore(Stores.ROS2_JAZZY))
            for i in range(args.frames):
                msg = image_conversion.fill_image(Image(), images[i % len(images)], "bgr8")
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i * 33_333_333, 10**9)
                writer.write(conn, i * 33_333_333, serialize_message(msg))
        summary = bag.process(bag_in, Path(tmp) / "out", SkyFilter.load(n_features=2000),
                              bag.ProcessOptions(debug_image=not args.no_debug_image,
                                                 progress=False))
    fps = summary.frames / summary.wall_s
    print(f"bag process, 1280x966, orb.n_features=2000, debug_image="
          f"{not args.no_debug_image}: {summary.text()}")
    print(f"{fps:.1f} frames/s = {fps / 30:.2f}x real time for a 30 Hz camera")
    return 0


if __name__ == "__main__":
    sys.exit(main())
