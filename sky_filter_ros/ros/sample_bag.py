"""A small rosbag2 of the committed fisheye sample frames, for the demo and the tests.

The frames are real photographs from shared/data (see samples/README.md for their sources and
research-only terms); nothing is synthetic.
"""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros import package_files
from sky_filter_ros.errors import BagError
from sky_filter_ros.ros.messages import image_conversion

TOPIC = "/camera/fisheye/image_raw"
FRAME_ID = "fisheye_optical"
START_NS = 1_700_000_000 * 10**9


def stamp_ns(index: int, rate_hz: float) -> int:
    """The header stamp (and bag time) of the bag's ``index``-th frame: how a reader of the
    node's output tells which frame a message belongs to."""
    return START_NS + int(index * 1e9 / rate_hz)


def sample_images(sources: tuple[str, ...] = ("fisheye_gnss_sky", "wsiseg_allsky")) -> list:
    """(stem, BGR image, sky mask path) of the committed fisheye samples."""
    samples = package_files.require("samples")
    out = []
    with (samples / "manifest.tsv").open(newline="") as f:
        for row in csv.DictReader(f, delimiter="\t"):
            if row["source"] in sources:
                out.append((row["stem"], cv2.imread(str(samples / row["image"])),
                            samples / row["sky_mask"]))
    return out


def write(path: Path, storage: str = "mcap", rate_hz: float = 5.0, repeat: int = 1,
          compressed: bool = False, topic: str = TOPIC,
          images: list[np.ndarray] | None = None, camera_info: bool = False,
          encoding: str = "bgr8", compression: str = "none") -> Path:
    """Write the sample frames (or ``images``, in ``encoding``'s own layout) as
    sensor_msgs/Image (or CompressedImage JPEG) at ``rate_hz``; ``camera_info``: with a
    CameraInfo of the same stamp beside each frame (an equidistant model with a 180-degree field
    over the frame's shorter side); ``compression``: rosbag2's zstd compression, "file" or
    "message" (``ros2 bag record --compression-mode``)."""
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from sensor_msgs.msg import CameraInfo, CompressedImage, Image

    typestore = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    msgtype = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    if path.exists():
        raise BagError(f"{path} exists already: give a new folder")
    writer = Writer(path, version=9, storage_plugin=plugin)
    if compression != "none":
        writer.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with writer:
        conn = writer.add_connection(topic + ("/compressed" if compressed else ""), msgtype,
                                     typestore=typestore)
        info_conn = None
        if camera_info:
            info_conn = writer.add_connection(topic.rsplit("/", 1)[0] + "/camera_info",
                                              "sensor_msgs/msg/CameraInfo", typestore=typestore)
        i = 0
        for _ in range(repeat):
            for image in images if images is not None else [im for _, im, _ in sample_images()]:
                stamp = stamp_ns(i, rate_hz)
                if compressed:
                    msg = CompressedImage(format="jpeg",
                                          data=cv2.imencode(".jpg", image)[1].tobytes())
                else:
                    msg = image_conversion.fill_image(Image(), image, encoding)
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 10**9)
                msg.header.frame_id = FRAME_ID
                writer.write(conn, stamp, serialize_message(msg))
                if info_conn is not None:
                    info = _camera_info(msg.width, msg.height, CameraInfo())
                    info.header = msg.header
                    writer.write(info_conn, stamp, serialize_message(info))
                i += 1
    return path


def _camera_info(width: int, height: int, msg):
    """An equidistant fisheye model whose 180-degree circle fills the shorter side."""
    f = min(width, height) / np.pi  # r = f * theta, r = min/2 at theta = pi/2
    cx, cy = (width - 1) / 2, (height - 1) / 2
    msg.width, msg.height = width, height
    msg.distortion_model = "equidistant"
    msg.d = [0.0, 0.0, 0.0, 0.0]
    msg.k = [f, 0.0, cx, 0.0, f, cy, 0.0, 0.0, 1.0]
    msg.r = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    msg.p = [f, 0.0, cx, 0.0, 0.0, f, cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    return msg
