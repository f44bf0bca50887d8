"""Bag replay: offline ``process`` (bag in, bag out) and live ``play`` (bag -> DDS).

Bags are read and written with the pure-Python ``rosbags`` library (no rosbag2_py needed).
Messages are deserialised and serialised with rclpy's own CDR code, and the outputs are built by
:mod:`sky_filter_ros.frame_outputs`, so OUT holds byte for byte what the live node publishes for
the same input. OUT is written to a hidden sibling folder and renamed into place at the end: an
interrupted run leaves no OUT that looks whole.
"""

from __future__ import annotations

import os
import shutil
import sys
import threading
import time
from collections import deque
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from . import frame_outputs, image_conversion
from .features import FeatureError
from .pipeline import SkyFilter

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


class BagError(RuntimeError):
    """A bag that cannot be processed, with topic and time where a message is at fault."""


def _rclpy_types():
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField

    return (deserialize_message, serialize_message,
            {"sensor_msgs/msg/Image": Image, "sensor_msgs/msg/CompressedImage": CompressedImage},
            frame_outputs.MessageTypes(Image, PointCloud2, PointField))


def choose_topic(connections, topic: str | None) -> Any:
    """The connection of ``topic``, or of the first image topic; BagError naming what exists."""
    images = [c for c in connections if c.msgtype in IMAGE_TYPES]
    if topic:
        for c in connections:
            if c.topic == topic:
                if c.msgtype not in IMAGE_TYPES:
                    raise BagError(f"topic {topic} is {c.msgtype}, not an image topic")
                return c
        raise BagError(f"topic {topic} is not in the bag (image topics: "
                       f"{', '.join(c.topic for c in images) or 'none'})")
    if not images:
        raise BagError("the bag has no sensor_msgs/Image or CompressedImage topic (topics: "
                       f"{', '.join(sorted({c.topic for c in connections})) or 'none'})")
    return sorted(images, key=lambda c: c.topic)[0]


@dataclass
class Summary:
    frames: int = 0
    bad: int = 0
    kept: int = 0
    removed: int = 0
    ms: list[float] = field(default_factory=list)
    wall_s: float = 0.0

    def text(self) -> str:
        times = np.asarray(self.ms) if self.ms else np.zeros(1)
        fps = self.frames / self.wall_s if self.wall_s else 0.0
        return (f"{self.frames} frames ({self.bad} bad), keypoints kept {self.kept}, removed "
                f"{self.removed}; {np.mean(times):.1f} ms mean, {np.percentile(times, 95):.1f} "
                f"ms p95 per frame; {fps:.1f} frames/s")


def _output_topics(namespace: str) -> dict[str, str]:
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return {k: f"{ns}/{k}" for k in ("keypoints", "sky_keypoints", "debug_image")}


def process(bag_in: str | Path, bag_out: str | Path, sky_filter: SkyFilter,
            topic: str | None = None, namespace: str = "sky_filter", copy: bool = True,
            skip_bad: bool = False, storage: str = "mcap", debug_image: bool = True,
            publish_sky: bool = True, overwrite: bool = False, progress: bool = True,
            jobs: int = 2) -> Summary:
    """Run every frame of ``topic`` through ``sky_filter`` and write the results to ``bag_out``.

    ``jobs`` frames are processed at once on threads (each with its own SkyFilter copy); the
    outputs are written in input order.
    """
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from tqdm import tqdm

    deserialize, serialize, in_types, out_types = _rclpy_types()
    bag_out = Path(bag_out)
    if bag_out.exists() and not overwrite:
        raise BagError(f"{bag_out} exists (use --overwrite)")
    partial = bag_out.parent / f".{bag_out.name}.partial-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    typestore = get_typestore(Stores.ROS2_JAZZY)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    summary = Summary()
    start = time.perf_counter()
    try:
        with Reader(bag_in) as reader:
            source = choose_topic(reader.connections, topic)
            compressed = source.msgtype.endswith("CompressedImage")
            with Writer(partial, version=9, storage_plugin=plugin) as writer:
                copied = {}
                if copy:
                    for c in reader.connections:
                        copied[c.id] = writer.add_connection(
                            c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                            serialization_format=c.ext.serialization_format,
                            offered_qos_profiles=c.ext.offered_qos_profiles)
                names = _output_topics(namespace)
                outs = {k: writer.add_connection(v, "sensor_msgs/msg/PointCloud2"
                                                 if k != "debug_image" else "sensor_msgs/msg/Image",
                                                 typestore=typestore)
                        for k, v in names.items()}
                connections = reader.connections if copy else [source]
                total = sum(c.msgcount for c in connections)
                local = threading.local()

                def work(msg: Any) -> tuple[list[tuple[str, bytes]], Any, float]:
                    """One frame, on a pool thread (OpenCV and numpy release the GIL)."""
                    if not hasattr(local, "filter"):  # cv2.ORB objects are not shared
                        local.filter = sky_filter.reconfigure()
                    t0 = time.perf_counter()
                    image = image_conversion.message_to_array(msg, compressed,
                                                             sky_filter.settings.max_image_pixels)
                    result = local.filter.process(image)
                    cloud, sky = frame_outputs.keypoint_clouds(out_types, msg.header, result,
                                                               publish_sky)
                    out = [("keypoints", serialize(cloud))]
                    if sky is not None:
                        out.append(("sky_keypoints", serialize(sky)))
                    ms = (time.perf_counter() - t0) * 1e3
                    if debug_image:
                        out.append(("debug_image", serialize(frame_outputs.debug_image(
                            out_types, msg.header, image, result, ms))))
                    return out, result, ms

                def bad(stamp: int, exc: Exception) -> None:
                    where = f"{source.topic} at t={stamp} ns"
                    if not skip_bad:
                        raise BagError(f"bad message on {where}: {exc} (--skip-bad counts "
                                       "such messages and goes on)") from exc
                    summary.bad += 1
                    print(f"skipped bad message on {where}: {exc}", file=sys.stderr)

                def finish(stamp: int, future) -> None:
                    try:
                        out, result, ms = future.result()
                    except (image_conversion.ImageError, FeatureError, ValueError,
                            TypeError) as exc:
                        bad(stamp, exc)
                        return
                    for key, data in out:
                        writer.write(outs[key], stamp, data)
                    summary.frames += 1
                    summary.kept += result.n_kept
                    summary.removed += result.n_sky
                    summary.ms.append(ms)

                sizes_seen: set = set()

                def first_of_its_size(msg: Any) -> bool:
                    """A raw frame of a new size, or the first compressed frame (whose size
                    is only known once decoded)."""
                    size = None if compressed else (int(msg.height), int(msg.width))
                    new = size not in sizes_seen
                    sizes_seen.add(size)
                    return new

                pending: deque = deque()  # (stamp, future), written in input order
                with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
                    try:
                        for conn, stamp, raw in tqdm(reader.messages(connections=connections),
                                                     total=total, unit="msg",
                                                     disable=not progress, file=sys.stderr,
                                                     mininterval=1.0):
                            if conn.id in copied:
                                writer.write(copied[conn.id], stamp, raw)
                            if conn.id == source.id:
                                try:
                                    msg = deserialize(bytes(raw), in_types[source.msgtype])
                                except Exception as exc:  # rclpy raises several kinds
                                    bad(stamp, ValueError(f"undecodable CDR data: {exc}"))
                                    continue
                                future = pool.submit(work, msg)
                                if first_of_its_size(msg):
                                    # the live node takes a camera's FoV from its first frame:
                                    # let this one finish before later frames start
                                    wait([future])
                                pending.append((stamp, future))
                            while pending and (pending[0][1].done() or len(pending) > 2 * jobs):
                                finish(*pending.popleft())
                        while pending:
                            finish(*pending.popleft())
                    except BaseException:
                        for _, future in pending:
                            future.cancel()
                        raise
        _rename_storage(partial, bag_out.name)
        if bag_out.exists():
            _replace_dir(partial, bag_out)
        else:
            os.replace(partial, bag_out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    summary.wall_s = time.perf_counter() - start
    return summary


def _replace_dir(new: Path, old: Path) -> None:
    trash = old.parent / f".{old.name}.old-{os.getpid()}"
    os.replace(old, trash)
    os.replace(new, old)
    shutil.rmtree(trash, ignore_errors=True)


def _rename_storage(bag: Path, final_name: str) -> None:
    """rosbags names the storage file after the folder it writes; give it OUT's name."""
    import yaml

    meta_path = bag / "metadata.yaml"
    meta = yaml.safe_load(meta_path.read_text())
    info = meta["rosbag2_bagfile_information"]
    renamed = []
    for rel in info.get("relative_file_paths", []):
        new = rel.replace(bag.name, final_name)
        if new != rel:
            os.replace(bag / rel, bag / new)
        renamed.append(new)
    info["relative_file_paths"] = renamed
    for f in info.get("files", []):
        f["path"] = f["path"].replace(bag.name, final_name)
    meta_path.write_text(yaml.safe_dump(meta, sort_keys=False))


def frames(bag: str | Path, topic: str | None = None) -> Iterator[tuple[int, Any, bool]]:
    """(timestamp ns, deserialised rclpy message, compressed) for each frame of a bag's topic."""
    from rosbags.rosbag2 import Reader

    deserialize, _, in_types, _ = _rclpy_types()
    with Reader(bag) as reader:
        source = choose_topic(reader.connections, topic)
        for _, stamp, raw in reader.messages(connections=[source]):
            yield stamp, deserialize(bytes(raw), in_types[source.msgtype]), \
                source.msgtype.endswith("CompressedImage")


def play(bag: str | Path, topic: str | None = None, remap: str | None = None, rate: float = 1.0,
         loop: bool = False, wait_subscribers: float = 5.0, max_loops: int = 0) -> int:
    """Publish a bag's image topic over DDS with its recorded timing; returns frames sent.

    Messages are published as their recorded CDR bytes, unchanged.
    """
    import rclpy
    from rclpy.qos import QoSProfile
    from rosbags.rosbag2 import Reader

    _, _, in_types, _ = _rclpy_types()
    if rate <= 0:
        raise BagError("--rate must be > 0")
    sent = 0
    rclpy.init()
    node = rclpy.create_node("sky_filter_bag_player")
    try:
        with Reader(bag) as reader:
            source = choose_topic(reader.connections, topic)
            out_topic = remap or source.topic
            pub = node.create_publisher(in_types[source.msgtype], out_topic, QoSProfile(depth=10))
            end = time.monotonic() + wait_subscribers
            while pub.get_subscription_count() == 0 and time.monotonic() < end:
                time.sleep(0.05)
            loops = 0
            while True:
                first_stamp, first_wall = None, time.monotonic()
                for _, stamp, raw in reader.messages(connections=[source]):
                    if first_stamp is None:
                        first_stamp = stamp
                    due = first_wall + (stamp - first_stamp) / 1e9 / rate
                    delay = due - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    pub.publish(bytes(raw))
                    sent += 1
                loops += 1
                if not loop or (max_loops and loops >= max_loops):
                    break
            time.sleep(0.2)  # let the last message leave before the participant goes
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return sent
