"""Bag replay: offline ``process`` (bag in, bag out) and live ``play`` (bag -> DDS).

Bags are read and written with the pure-Python ``rosbags`` library (no rosbag2_py needed).
Messages are deserialised and serialised with rclpy's own CDR code, and the outputs are built by
:mod:`.messages.frame_outputs`, so OUT holds byte for byte what the live node publishes for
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
from collections.abc import Iterable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor, wait
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sky_filter_ros.errors import BagError, InputError, SettingsError
from sky_filter_ros.filter.pipeline import FilterResult, SkyFilter
from sky_filter_ros.ros.messages import frame_outputs, image_conversion
from sky_filter_ros.ros.stamp_gaps import StampGaps

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
OUTPUT_TOPICS = {"keypoints": "sensor_msgs/msg/PointCloud2",
                 "sky_keypoints": "sensor_msgs/msg/PointCloud2",
                 "debug_image": "sensor_msgs/msg/Image",
                 "mask": "sensor_msgs/msg/Image",
                 "ignore_mask": "sensor_msgs/msg/Image",
                 "image_masked": "sensor_msgs/msg/Image",
                 "camera_info": "sensor_msgs/msg/CameraInfo"}

__all__ = ["BagError", "ExportSummary", "ProcessOptions", "Summary", "choose_topic",
           "export_frames", "frames", "play", "process"]


def _rclpy_types() -> tuple[Any, Any, dict[str, type], frame_outputs.MessageTypes]:
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField

    return (deserialize_message, serialize_message,
            {"sensor_msgs/msg/Image": Image, "sensor_msgs/msg/CompressedImage": CompressedImage},
            frame_outputs.MessageTypes(PointCloud2, PointField))


@contextmanager
def _reader(bag: str | Path) -> Iterator[Any]:
    """A rosbags Reader of ``bag``; what rosbags cannot read (no rosbag2 folder, an unknown
    storage, a damaged file, also midway) is a BagError naming the bag."""
    from rosbags.rosbag2 import Reader, ReaderError

    try:
        with Reader(bag) as reader:
            yield reader
    except ReaderError as exc:
        raise BagError(f"cannot read the bag {bag}: {exc}") from exc


def _is_compressed(connection: Any) -> bool:
    """Whether an image connection of ``IMAGE_TYPES`` carries CompressedImage (JPEG / PNG)."""
    return bool(connection.msgtype == IMAGE_TYPES[1])


def choose_topic(connections: Iterable[Any], topic: str | None) -> Any:
    """The connection of ``topic``, or of the first image topic; BagError naming what exists."""
    connections = list(connections)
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
    #: frames the recording lacks, told by gaps in its timestamps (a recorder that frames
    #: reached through DDS without the Fast DDS profile would be short of most of them)
    missing: int = 0
    kept: int = 0
    removed: int = 0
    ms: list[float] = field(default_factory=list)
    wall_s: float = 0.0

    def text(self) -> str:
        times = np.asarray(self.ms) if self.ms else np.zeros(1)
        fps = self.frames / self.wall_s if self.wall_s else 0.0
        lacking = (f"; about {self.missing} of the camera's frames are not in the bag (gaps in "
                   "its timestamps)") if self.missing else ""
        return (f"{self.frames} frames ({self.bad} bad), keypoints kept {self.kept}, removed "
                f"{self.removed}; {np.mean(times):.1f} ms mean, {np.percentile(times, 95):.1f} "
                f"ms p95 per frame; {fps:.1f} frames/s{lacking}")


@dataclass(frozen=True)
class ProcessOptions:
    """How ``bag process`` reads, processes and writes; the defaults are the CLI's."""

    topic: str | None = None  # default: the first image topic
    namespace: str = "sky_filter"  # output topics: /<namespace>/keypoints, ...
    copy: bool = True  # copy every input topic into OUT
    skip_bad: bool = False  # count bad messages and go on, instead of stopping
    storage: str = "mcap"  # or sqlite3
    debug_image: bool = True
    publish_sky: bool = True
    masks: bool = False  # ~/mask and ~/ignore_mask (the model file needs a mask forest)
    image_masked: bool = False  # ~/image_masked, and the image's camera_info relayed beside it
    overwrite: bool = False
    progress: bool = True
    jobs: int = 2  # frames processed at once, on threads


@dataclass
class _Frame:
    """One processed frame: its serialised outputs by output key, and the result."""

    outputs: list[tuple[str, bytes]]
    result: FilterResult
    ms: float


class _FrameProcessor:
    """Turns a deserialised image message into serialised output messages, as the node does.

    Each pool thread gets its own SkyFilter copy (cv2.ORB objects are not shared); the copies
    share the field-of-view cache, so every thread sees the camera's one field of view.
    """

    def __init__(self, sky_filter: SkyFilter, compressed: bool, options: ProcessOptions) -> None:
        _, self._serialize, _, self._types = _rclpy_types()
        self._filter, self._compressed, self._options = sky_filter, compressed, options
        self._local = threading.local()

    def must_run_alone(self, size: tuple[int, int] | None, ahead: int) -> bool:
        """Whether the next frame (of ``size``, None: compressed, not known yet) must wait for
        the ``ahead`` frames of its size in flight and run alone: it may be the one the field
        of view vote detects on, or its first frame."""
        if size is None:
            return self._filter.fov_settling()
        until = self._filter.frames_until_fov_detection(size[1], size[0])
        return until is not None and ahead >= until

    def __call__(self, msg: Any) -> _Frame:
        if not hasattr(self._local, "filter"):
            self._local.filter = self._filter.reconfigure()
        t0 = time.perf_counter()
        image, pixels, encoding = image_conversion.decode_message(
            msg, self._compressed, self._filter.settings.max_image_pixels)
        opts = self._options
        result = self._local.filter.process(image, with_mask=opts.masks or opts.image_masked)
        cloud, sky = frame_outputs.keypoint_clouds(self._types, msg.header, result,
                                                   opts.publish_sky)
        out = [("keypoints", self._serialize(cloud))]
        if sky is not None:
            out.append(("sky_keypoints", self._serialize(sky)))
        if result.usable is not None:
            # the image outputs come serialized, as the node publishes them
            mask, ignore = frame_outputs.mask_images(msg.header, result.usable, opts.masks,
                                                     opts.masks)
            out += [(k, m) for k, m in (("mask", mask), ("ignore_mask", ignore))
                    if m is not None]
            if opts.image_masked:
                out.append(("image_masked", frame_outputs.image_masked(
                    msg.header, pixels, encoding, image, result)))
        ms = (time.perf_counter() - t0) * 1e3
        if opts.debug_image:
            out.append(("debug_image", frame_outputs.debug_image(msg.header, image, result, ms)))
        return _Frame(out, result, ms)


def camera_info_of(connections: Iterable[Any], image_topic: str) -> Any | None:
    """The CameraInfo connection beside an image topic (``.../image_raw`` -> ``.../camera_info``,
    and ``.../image_raw/compressed`` too), or None."""
    parent = image_topic.rstrip("/")
    if parent.endswith("/compressed"):
        parent = parent[:-len("/compressed")]
    wanted = parent.rsplit("/", 1)[0] + "/camera_info"
    for c in connections:
        if c.topic == wanted and c.msgtype == "sensor_msgs/msg/CameraInfo":
            return c
    return None


def _read_frames(reader: Any, source: Any, copy_to: dict[int, list[Any]], writer: Any,
                 progress: bool) -> Iterator[tuple[int, Any]]:
    """(stamp, deserialised message or the exception that prevented it) for each frame of
    ``source``; messages of the connections in ``copy_to`` are copied, unchanged, to each of
    their output connections on the way."""
    from tqdm import tqdm

    deserialize, _, in_types, _ = _rclpy_types()
    connections = [c for c in reader.connections if c.id in copy_to or c.id == source.id]
    total = sum(c.msgcount for c in connections)
    for conn, stamp, raw in tqdm(reader.messages(connections=connections), total=total,
                                 unit="msg", disable=not progress, file=sys.stderr,
                                 mininterval=1.0):
        for out in copy_to.get(conn.id, ()):
            writer.write(out, stamp, raw)
        if conn.id == source.id:
            try:
                yield stamp, deserialize(bytes(raw), in_types[source.msgtype])
            except Exception as exc:  # rclpy raises several kinds for bad CDR data
                yield stamp, InputError("undecodable", f"undecodable CDR data: {exc}")


def _process_in_order(frames: Iterable[tuple[int, Any]], processor: _FrameProcessor,
                      compressed: bool, jobs: int) -> Iterator[tuple[int, Future[_Frame]]]:
    """(stamp, finished future) per frame, in input order, with ``jobs`` frames in flight.

    The live node takes a camera's field of view from its first frame of a size and settles it
    by a vote over detections on every ``VOTE_EVERY``-th frame after it
    (:mod:`sky_filter_ros.filter.fov_consensus`), counted as the pipeline sees them. Threads could
    reorder that count, so a frame due for a detection waits for the frames before it and is
    processed alone; the frames between run in parallel. A bag thus gives the same output
    every time, and as the node would in order. Compressed frames' sizes are known only once
    decoded: they run one at a time until every size's vote has settled.
    """
    in_flight: list[tuple[tuple[int, int] | None, Future[_Frame]]] = []
    pending: deque[tuple[int, Future[_Frame]]] = deque()
    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        try:
            for stamp, msg in frames:
                if isinstance(msg, Exception):
                    future: Future[_Frame] = Future()
                    future.set_exception(msg)
                else:
                    size = None if compressed else (int(msg.height), int(msg.width))
                    in_flight = [(s, f) for s, f in in_flight if not f.done()]
                    alone = processor.must_run_alone(size, sum(s == size for s, _ in in_flight))
                    if alone:
                        wait([f for _, f in in_flight])
                        in_flight = []
                    future = pool.submit(processor, msg)
                    in_flight.append((size, future))
                    if alone:
                        wait([future])
                pending.append((stamp, future))
                while pending and (pending[0][1].done() or len(pending) > 2 * jobs):
                    stamp0, done = pending.popleft()
                    wait([done])
                    yield stamp0, done
            while pending:
                stamp0, done = pending.popleft()
                wait([done])
                yield stamp0, done
        except BaseException:
            for _, f in pending:
                f.cancel()
            raise


def process(bag_in: str | Path, bag_out: str | Path, sky_filter: SkyFilter,
            options: ProcessOptions | None = None) -> Summary:
    """Run every frame of the image topic through ``sky_filter`` and write the outputs to
    ``bag_out``, in input order; BagError for a bad message unless ``options.skip_bad``."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    options = options or ProcessOptions()
    plugin = StoragePlugin.MCAP if options.storage == "mcap" else StoragePlugin.SQLITE3
    typestore = get_typestore(Stores.ROS2_JAZZY)
    summary = Summary()
    start = time.perf_counter()
    with _atomic_output(Path(bag_out), options.overwrite) as partial, _reader(bag_in) as reader:
        source = choose_topic(reader.connections, options.topic)
        compressed = _is_compressed(source)
        with Writer(partial, version=9, storage_plugin=plugin) as writer:
            copies = {c.id: [writer.add_connection(
                c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest,
                serialization_format=c.ext.serialization_format,
                offered_qos_profiles=c.ext.offered_qos_profiles)]
                for c in (reader.connections if options.copy else [])}
            ns = "/" + options.namespace.strip("/") if options.namespace.strip("/") else ""
            wanted = {"keypoints", "sky_keypoints", "debug_image"}
            wanted |= {"mask", "ignore_mask"} if options.masks else set()
            info = camera_info_of(reader.connections, source.topic)
            if options.image_masked:
                wanted.add("image_masked")
                if info is not None:
                    wanted.add("camera_info")
            outs = {key: writer.add_connection(f"{ns}/{key}", msgtype, typestore=typestore)
                    for key, msgtype in OUTPUT_TOPICS.items() if key in wanted}
            if info is not None and "camera_info" in outs:
                copies.setdefault(info.id, []).append(outs["camera_info"])
            frames_in = _read_frames(reader, source, copies, writer, options.progress)
            processor = _FrameProcessor(sky_filter, compressed, options)
            gaps = StampGaps()
            for stamp, future in _process_in_order(frames_in, processor, compressed,
                                                    options.jobs):
                summary.missing += gaps.add(stamp)
                try:
                    frame = future.result()
                except (InputError, SettingsError) as exc:
                    where = f"{source.topic} at t={stamp} ns"
                    if not options.skip_bad:
                        raise BagError(f"bad message on {where}: {exc} (--skip-bad counts "
                                       "such messages and goes on)") from exc
                    summary.bad += 1
                    print(f"skipped bad message on {where}: {exc}", file=sys.stderr)
                    continue
                for key, data in frame.outputs:
                    writer.write(outs[key], stamp, data)
                summary.frames += 1
                summary.kept += frame.result.n_kept
                summary.removed += frame.result.n_sky
                summary.ms.append(frame.ms)
    summary.wall_s = time.perf_counter() - start
    return summary


@contextmanager
def _atomic_output(bag_out: Path, overwrite: bool) -> Iterator[Path]:
    """A hidden sibling folder to write into, renamed to ``bag_out`` only when all went well."""
    if bag_out.exists() and not overwrite:
        raise BagError(f"{bag_out} exists (use --overwrite)")
    partial = bag_out.parent / f".{bag_out.name}.partial-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    try:
        yield partial
        _rename_storage(partial, bag_out.name)
        if bag_out.exists():
            _replace_dir(partial, bag_out)
        else:
            os.replace(partial, bag_out)
    finally:
        shutil.rmtree(partial, ignore_errors=True)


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
    deserialize, _, in_types, _ = _rclpy_types()
    with _reader(bag) as reader:
        source = choose_topic(reader.connections, topic)
        for _, stamp, raw in reader.messages(connections=[source]):
            yield stamp, deserialize(bytes(raw), in_types[source.msgtype]), \
                _is_compressed(source)


def input_kind(bag: str | Path, topic: str | None = None) -> str:
    """What ``model: auto`` chooses by for this bag, as the live node would on its first
    frame: mono for a greyscale encoding, else colour (also for an empty topic)."""
    for _, msg, compressed in frames(bag, topic):
        return image_conversion.input_kind(msg, compressed)
    return "colour"


@dataclass
class ExportSummary:
    written: list[Path] = field(default_factory=list)
    already_there: list[Path] = field(default_factory=list)
    #: (index, reason) of the chosen frames that could not be decoded
    bad: list[tuple[int, str]] = field(default_factory=list)
    frames_in_bag: int = 0

    def text(self) -> str:
        bad = "".join(f"; frame {i} not written ({why})" for i, why in self.bad)
        there = f", {len(self.already_there)} already there (kept)" if self.already_there else ""
        return (f"{len(self.written)} of the bag's {self.frames_in_bag} frames written{there}"
                f"{bad}")


def export_frames(bag: str | Path, out: str | Path, count: int = 10, topic: str | None = None,
                  name: str | None = None, max_pixels: int = 100_000_000) -> ExportSummary:
    """``count`` frames spread evenly over a bag's image topic, as PNG files to label.

    Why: a camera unlike the training data is best served by labelling a few of its own frames
    (docs/training-your-own-camera.md), and a robot's frames are in bags. They go to
    ``out/images/<name>_<index>.png`` (``name``: the bag's folder name; index: the frame's place
    in the topic, six digits), the layout training and ``sky-filter evaluate`` read, with the
    recording as the group. Each is decoded by the node's own conversion (Bayer, YUV, 16-bit,
    JPEG), so the pixels labelled are the ones the filter sees. A file already there is kept:
    it may be a frame someone has started to label. ``frames.tsv`` beside ``images/`` gives
    each file's index and stamp.
    """
    import cv2

    if count < 1:
        raise BagError("--count must be at least 1")
    bag, out = Path(bag), Path(out)
    name = name or bag.resolve().name
    deserialize, _, in_types, _ = _rclpy_types()
    summary = ExportSummary()
    images = out / "images"
    rows = []
    with _reader(bag) as reader:
        source = choose_topic(reader.connections, topic)
        images.mkdir(parents=True, exist_ok=True)
        total = summary.frames_in_bag = source.msgcount
        chosen = set(np.unique(np.linspace(0, total - 1, min(count, total)).round().astype(int))
                     .tolist()) if total else set()
        for index, (_, stamp, raw) in enumerate(reader.messages(connections=[source])):
            if index not in chosen:
                continue
            path = images / f"{name}_{index:06d}.png"
            if path.exists():
                summary.already_there.append(path)
                continue
            msg = deserialize(bytes(raw), in_types[source.msgtype])
            try:
                image = image_conversion.message_to_array(msg, _is_compressed(source),
                                                          max_pixels)
            except InputError as exc:
                summary.bad.append((index, f"{exc.kind}: {exc}"))
                continue
            if not cv2.imwrite(str(path), image):
                raise BagError(f"could not write {path}")
            summary.written.append(path)
            rows.append(f"{path.name}\t{index}\t{stamp}\n")
    if rows:
        listing = out / "frames.tsv"
        new = not listing.exists()
        with listing.open("a") as f:
            f.write("file\tindex\tbag_stamp_ns\n" if new else "")
            f.writelines(rows)
    return summary


def play(bag: str | Path, topic: str | None = None, remap: str | None = None, rate: float = 1.0,
         loop: bool = False, wait_subscribers: float = 5.0, max_loops: int = 0,
         delay: float = 1.0) -> int:
    """Publish a bag's image topic over DDS with its recorded timing; returns frames sent.

    Messages are published as their recorded CDR bytes, unchanged. Publishing starts ``delay``
    seconds after a subscriber is seen: the publisher sees the subscriber before the
    subscriber has matched the publisher, and a sensor-data (best effort) subscriber drops
    what arrives before that, so without the delay the first frames of a bag can be lost.
    """
    import rclpy
    from rclpy.qos import QoSProfile

    _, _, in_types, _ = _rclpy_types()
    if rate <= 0:
        raise BagError("--rate must be > 0")
    if delay < 0:
        raise BagError("--delay must be >= 0")
    sent = 0
    rclpy.init()
    node = rclpy.create_node("sky_filter_bag_player")
    try:
        with _reader(bag) as reader:
            source = choose_topic(reader.connections, topic)
            out_topic = remap or source.topic
            pub = node.create_publisher(in_types[source.msgtype], out_topic, QoSProfile(depth=10))
            end = time.monotonic() + wait_subscribers
            while pub.get_subscription_count() == 0 and time.monotonic() < end:
                time.sleep(0.05)
            time.sleep(delay)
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
