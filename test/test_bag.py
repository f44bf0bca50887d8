"""Bag process / play on real rosbag2 files written with rosbags."""

from __future__ import annotations

import subprocess
import time

import cv2
import numpy as np
import pytest
from helpers import DOMAIN_ID, console_script, yuv_layout
from rclpy.serialization import deserialize_message, serialize_message
from ros_helpers import Collector
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import Image, PointCloud2

from sky_filter_ros import cli
from sky_filter_ros.errors import BagError
from sky_filter_ros.filter.pipeline import SkyFilter
from sky_filter_ros.ros import bag, local_dds, sample_bag
from sky_filter_ros.ros.messages import image_conversion, keypoint_cloud
from sky_filter_training.evaluation import datasets


def read_topic(path, topic, msg_type):
    with Reader(path) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        return [(t, deserialize_message(bytes(raw), msg_type))
                for _, t, raw in reader.messages(connections=conns)]


def topic_counts(path) -> dict[str, int]:
    with Reader(path) as reader:
        return {c.topic: c.msgcount for c in reader.connections}


@pytest.mark.parametrize(("storage", "compression"), [
    ("mcap", "none"), ("sqlite3", "none"),
    # as `ros2 bag record --compression-mode file|message --compression-format zstd` writes them
    ("mcap", "file"), ("mcap", "message"), ("sqlite3", "message")])
def test_process_matches_the_pipeline_frame_by_frame(tmp_path, sky_filter, storage, compression):
    bag_in = sample_bag.write(tmp_path / "in", storage=storage, compression=compression)
    with Reader(bag_in) as reader:  # the recording is compressed as asked
        assert (reader.compression_mode or "none") == compression
    out = tmp_path / "out"
    summary = bag.process(bag_in, out, sky_filter,
                          bag.ProcessOptions(storage=storage, progress=False))
    frames = sample_bag.sample_images()
    assert summary.frames == len(frames) and summary.bad == 0
    counts = topic_counts(out)
    assert counts[sample_bag.TOPIC] == len(frames)  # input copied
    for name in ("keypoints", "sky_keypoints", "debug_image"):
        assert counts[f"/sky_filter/{name}"] == len(frames)
    inputs = read_topic(out, sample_bag.TOPIC, Image)
    clouds = read_topic(out, "/sky_filter/keypoints", PointCloud2)
    sky_clouds = read_topic(out, "/sky_filter/sky_keypoints", PointCloud2)
    for (t_in, msg_in), (t_out, cloud), (_, sky), (_, image, _) in zip(
            inputs, clouds, sky_clouds, frames, strict=True):
        assert t_in == t_out and cloud.header == msg_in.header
        np.testing.assert_array_equal(image_conversion.image_to_array(msg_in), image)
        expected = sky_filter.process(image)
        got = keypoint_cloud.decode(cloud)
        np.testing.assert_array_equal(got["x"], expected.points[~expected.is_sky, 0])
        np.testing.assert_array_equal(got["descriptor"], expected.descriptors[~expected.is_sky])
        assert len(keypoint_cloud.decode(sky)) == expected.n_sky
    assert not list(tmp_path.glob(".out.partial*"))


def test_compressed_image_bag(tmp_path, sky_filter):
    bag_in = sample_bag.write(tmp_path / "in", compressed=True)
    out = tmp_path / "out"
    summary = bag.process(bag_in, out, sky_filter, bag.ProcessOptions(copy=False, progress=False))
    assert summary.frames == len(sample_bag.sample_images())
    counts = topic_counts(out)
    assert sample_bag.TOPIC + "/compressed" not in counts  # --no-copy
    clouds = read_topic(out, "/sky_filter/keypoints", PointCloud2)
    _, first = next(iter(bag.frames(bag_in)))[0:2]
    expected = sky_filter.process(image_conversion.compressed_to_array(first))
    assert clouds[0][1].width == expected.n_kept


def write_bag_with_broken_message(path, images):
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=typestore)
        for i, image in enumerate(images):
            msg = image_conversion.fill_image(Image(), image, "bgr8")
            msg.header.stamp.sec = 100 + i
            if i == 1:
                msg.encoding = "weird16"
            writer.write(conn, (100 + i) * 10**9, serialize_message(msg))


def test_broken_message_errors_or_is_skipped(tmp_path, sky_filter):
    images = [im for _, im, _ in sample_bag.sample_images()[:3]]
    bag_in = tmp_path / "broken"
    write_bag_with_broken_message(bag_in, images)
    with pytest.raises(bag.BagError, match=r"/cam/image at t=101000000000 ns.*weird16"):
        bag.process(bag_in, tmp_path / "out", sky_filter, bag.ProcessOptions(progress=False))
    assert not (tmp_path / "out").exists()
    summary = bag.process(bag_in, tmp_path / "out", sky_filter,
                          bag.ProcessOptions(skip_bad=True, progress=False))
    assert summary.bad == 1 and summary.frames == 2
    with pytest.raises(bag.BagError, match="/nope is not in the bag"):
        bag.process(bag_in, tmp_path / "out2", sky_filter,
                    bag.ProcessOptions(topic="/nope", progress=False))


class _Interrupting(SkyFilter):
    """A filter that is interrupted (Ctrl-C) on its third frame."""

    calls = 0

    def process(self, image, fov=None, with_mask=False):
        type(self).calls += 1
        if type(self).calls == 3:
            raise KeyboardInterrupt
        return super().process(image)


def test_interrupted_run_leaves_no_output(tmp_path, sky_filter):
    bag_in = sample_bag.write(tmp_path / "in")
    interrupting = _Interrupting(sky_filter.model, sky_filter.settings, sky_filter.model_path)
    with pytest.raises(KeyboardInterrupt):
        bag.process(bag_in, tmp_path / "out", interrupting, bag.ProcessOptions(progress=False))
    assert not (tmp_path / "out").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["in"]


def test_cli_process_reads_the_node_yaml(tmp_path):
    bag_in = sample_bag.write(tmp_path / "in")
    params = tmp_path / "p.yaml"
    params.write_text("sky_filter:\n  ros__parameters:\n    sky_threshold: 0.99\n"
                      "    orb:\n      n_features: 200\n")
    run = subprocess.run([console_script("sky-filter"), "bag", "process", str(bag_in),
                          str(tmp_path / "out"), "--params", str(params), "--quiet"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    clouds = read_topic(tmp_path / "out", "/sky_filter/keypoints", PointCloud2)
    sky = read_topic(tmp_path / "out", "/sky_filter/sky_keypoints", PointCloud2)
    assert all(c.width + s.width <= 200 for (_, c), (_, s) in zip(clouds, sky, strict=True))
    assert max(c.width + s.width for (_, c), (_, s) in zip(clouds, sky, strict=True)) > 150
    # every filter parameter is an option too, generated from the same table; it beats the YAML
    run = subprocess.run([console_script("sky-filter"), "bag", "process", str(bag_in),
                          str(tmp_path / "out2"), "--params", str(params), "--orb.n_features",
                          "120", "--quiet"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    clouds = read_topic(tmp_path / "out2", "/sky_filter/keypoints", PointCloud2)
    sky = read_topic(tmp_path / "out2", "/sky_filter/sky_keypoints", PointCloud2)
    assert all(c.width + s.width <= 120 for (_, c), (_, s) in zip(clouds, sky, strict=True))
    run = subprocess.run([console_script("sky-filter"), "bag", "process", str(bag_in),
                          str(tmp_path / "out4"), "--orb.first_level", "9"],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "first_level=9 must be below n_levels=8" in run.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("sky_filter:\n  ros__parameters:\n    sky_threshold: 3.0\n")
    run = subprocess.run([console_script("sky-filter"), "bag", "process", str(bag_in),
                          str(tmp_path / "out3"), "--params", str(bad)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "sky_threshold" in run.stderr


def test_play_into_the_live_node(tmp_path, ros, start_node):
    bag_in = sample_bag.write(tmp_path / "in", rate_hz=2.0)
    node = start_node()
    clouds = Collector(ros, PointCloud2, "/test/sky_filter/keypoints")
    # the first cloud is published as soon as the first frame arrives: the node's publisher
    # must have discovered this subscription by then (a fixed 1 s once was not enough)
    end = time.monotonic() + 15
    while ros.count_publishers("/test/sky_filter/keypoints") == 0 and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(1.0)
    play = subprocess.run([console_script("sky-filter"), "bag", "play", str(bag_in), "--remap",
                           "/test/image"], capture_output=True, text=True, timeout=60,
                          env=local_dds.environment(DOMAIN_ID))
    assert play.returncode == 0, play.stderr
    frames = len(sample_bag.sample_images())
    assert f"published {frames} frames" in play.stdout
    end = time.monotonic() + 10
    while len({m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in clouds.messages}) \
            < frames and time.monotonic() < end:
        time.sleep(0.1)
    stamps = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in clouds.messages}
    assert len(stamps) == frames, node.output()


def test_sample_bag_frames_are_the_committed_samples(tmp_path):
    bag_in = sample_bag.write(tmp_path / "in")
    for (_, msg, compressed), (_, image, _) in zip(bag.frames(bag_in),
                                                       sample_bag.sample_images(), strict=True):
        assert not compressed and msg.header.frame_id == sample_bag.FRAME_ID
        np.testing.assert_array_equal(image_conversion.image_to_array(msg), image)


def test_undecodable_message_bytes(tmp_path, sky_filter):
    typestore = get_typestore(Stores.ROS2_JAZZY)
    bag_in = tmp_path / "garbage"
    good = image_conversion.fill_image(Image(), sample_bag.sample_images()[0][1], "bgr8")
    with Writer(bag_in, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=typestore)
        writer.write(conn, 1, b"\x00\x01\x00\x00garbage")
        writer.write(conn, 2, serialize_message(good))
    with pytest.raises(bag.BagError, match="t=1 ns"):
        bag.process(bag_in, tmp_path / "out", sky_filter, bag.ProcessOptions(progress=False))
    summary = bag.process(bag_in, tmp_path / "out", sky_filter,
                          bag.ProcessOptions(skip_bad=True, progress=False))
    assert summary.bad == 1 and summary.frames == 1


def test_process_writes_masks_masked_image_and_camera_info(tmp_path, sky_filter):
    from sensor_msgs.msg import CameraInfo

    from sky_filter_ros.filter import masked_image

    bag_in = sample_bag.write(tmp_path / "in", camera_info=True)
    out = tmp_path / "out"
    bag.process(bag_in, out, sky_filter, bag.ProcessOptions(progress=False, masks=True,
                                                            image_masked=True, jobs=2))
    frames = sample_bag.sample_images()
    counts = topic_counts(out)
    for name in ("mask", "ignore_mask", "image_masked", "camera_info"):
        assert counts[f"/sky_filter/{name}"] == len(frames), counts
    inputs = read_topic(out, sample_bag.TOPIC, Image)
    masks = read_topic(out, "/sky_filter/mask", Image)
    ignores = read_topic(out, "/sky_filter/ignore_mask", Image)
    filled = read_topic(out, "/sky_filter/image_masked", Image)
    infos = read_topic(out, "/sky_filter/camera_info", CameraInfo)
    for (_, msg_in), (_, mask), (_, ignore), (_, image_out), (_, info), (_, image, _) in zip(
            inputs, masks, ignores, filled, infos, frames, strict=True):
        assert mask.header == msg_in.header == info.header == image_out.header
        usable = sky_filter.process(image, with_mask=True).usable
        np.testing.assert_array_equal(image_conversion.image_to_array(mask), usable)
        np.testing.assert_array_equal(image_conversion.image_to_array(ignore), 255 - usable)
        np.testing.assert_array_equal(image_conversion.image_to_array(image_out),
                                      masked_image.apply(image, usable))
        assert info.distortion_model == "equidistant" and info.width == image.shape[1]
    # without the flags, none of them
    plain = tmp_path / "plain"
    bag.process(bag_in, plain, sky_filter, bag.ProcessOptions(progress=False))
    assert not {"/sky_filter/mask", "/sky_filter/image_masked"} & set(topic_counts(plain))


def test_yuv_bag_of_a_usb_camera(tmp_path, sky_filter):
    """yuyv frames (usb_cam's pixel_format yuyv): read as the filter reads them, and the masked
    image comes out as the bgr8 it saw (filling shared chroma samples would mix colours)."""
    from sky_filter_ros.filter import masked_image

    frames = [yuv_layout(im, "yuyv") for _, im, _ in sample_bag.sample_images()[:2]]
    bag_in = sample_bag.write(tmp_path / "in", images=frames, encoding="yuyv")
    out = tmp_path / "out"
    summary = bag.process(bag_in, out, sky_filter, bag.ProcessOptions(progress=False,
                                                                      image_masked=True))
    assert summary.frames == 2 and summary.bad == 0
    inputs = read_topic(out, sample_bag.TOPIC, Image)
    clouds = read_topic(out, "/sky_filter/keypoints", PointCloud2)
    filled = read_topic(out, "/sky_filter/image_masked", Image)
    for (_, msg_in), (_, cloud), (_, image_out) in zip(inputs, clouds, filled, strict=True):
        assert msg_in.encoding == "yuyv" and image_out.encoding == "bgr8"
        seen = image_conversion.image_to_array(msg_in)
        expected = sky_filter.process(seen, with_mask=True)
        assert cloud.width == expected.n_kept
        np.testing.assert_array_equal(image_conversion.image_to_array(image_out),
                                      masked_image.apply(seen, expected.usable))


def test_frames_missing_from_a_recording_are_told(tmp_path, sky_filter):
    """A recorder that lost frames (one without the Fast DDS profile gets a fifth of them): the
    gaps in the bag's timestamps say how many."""
    typestore = get_typestore(Stores.ROS2_JAZZY)
    small = cv2.resize(sample_bag.sample_images()[0][1], (160, 120))
    bag_in = tmp_path / "lossy"
    period = 100_000_000  # a 10 Hz camera
    with Writer(bag_in, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection("/cam/image", "sensor_msgs/msg/Image", typestore=typestore)
        for k in (k for k in range(24) if k not in (12, 15, 16, 20)):
            msg = image_conversion.fill_image(Image(), small, "bgr8")
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(k * period, 10**9)
            writer.write(conn, 10**12 + k * period, serialize_message(msg))
    summary = bag.process(bag_in, tmp_path / "out", sky_filter,
                          bag.ProcessOptions(progress=False))
    assert summary.frames == 20 and summary.missing == 4
    assert "about 4 of the camera's frames are not in the bag" in summary.text()
    whole = tmp_path / "whole"
    sample_bag.write(whole, images=[small] * 24)
    assert bag.process(whole, tmp_path / "out2", sky_filter,
                       bag.ProcessOptions(progress=False)).missing == 0


class _Jittery(SkyFilter):
    """Starts each frame after a random pause, as a busy machine does: two threads then reach
    the field of view out of order unless frames are held in order."""

    rng = np.random.default_rng(0)
    spans: list[tuple[float, float]] = []  # when each frame ran

    def process(self, image, fov=None, with_mask=False):
        start = time.monotonic()
        time.sleep(float(self.rng.uniform(0, 0.01)))
        try:
            return super().process(image, fov, with_mask)
        finally:
            self.spans.append((start, time.monotonic()))


@pytest.mark.slow  # a real training / a full data scan: left out by --fast
def test_field_of_view_vote_is_the_same_with_threads(tmp_path):
    """The vote over a camera's first frames (fov_consensus) decides what later frames keep, so
    frames are processed in order until it settles: two threads detect on the same frames as
    one, and give the same keypoints as the pipeline frame by frame."""
    from sky_filter_ros.filter.fov import detect_fov
    from sky_filter_ros.filter.fov_consensus import VOTE_EVERY, VOTES

    clear = cv2.resize(sample_bag.sample_images(("wsiseg_allsky",))[0][1], (240, 225),
                       interpolation=cv2.INTER_AREA)
    assert sample_bag.sample_images(("wsiseg_allsky",))[0][0].endswith("051")
    # each frame's lens a pixel further right than the last's (mod 7): a detection on any
    # other frame than the vote's own gives another circle
    images = [np.roll(clear, i % 7, axis=1) for i in range(VOTE_EVERY * VOTES)]
    bag_in = sample_bag.write(tmp_path / "in", images=images)
    voted = [detect_fov(images[i]) for i in range(0, VOTE_EVERY * VOTES, VOTE_EVERY)]
    assert len({f.circles for f in voted}) == 7
    outputs = []
    for jobs in (1, 2):
        sky_filter = _Jittery.load(n_features=300)
        _Jittery.spans.clear()
        out = tmp_path / f"out{jobs}"
        bag.process(bag_in, out, sky_filter, bag.ProcessOptions(progress=False, jobs=jobs))
        assert sky_filter._fov_cache[(225, 240)].detections == voted, jobs
        # only the nine frames detected on run alone: with two threads most frames still
        # start before the one before them has ended
        spans = sorted(_Jittery.spans)
        overlapping = sum(later[0] < earlier[1]
                          for earlier, later in zip(spans[:-1], spans[1:], strict=True))
        if jobs == 1:
            assert overlapping == 0
        else:
            assert overlapping > len(images) // 2, overlapping
        outputs.append([(t, bytes(m.data)) for t, m in
                        read_topic(out, "/sky_filter/keypoints", PointCloud2)])
    assert outputs[0] == outputs[1]
    reference = SkyFilter.load(n_features=300)
    clouds = read_topic(tmp_path / "out2", "/sky_filter/keypoints", PointCloud2)
    for i, (image, (_, cloud)) in enumerate(zip(images, clouds, strict=True)):
        result = reference.process(image)
        points = keypoint_cloud.decode(cloud)
        np.testing.assert_array_equal(points["x"], result.points[~result.is_sky, 0],
                                      err_msg=f"frame {i}")


def test_export_frames_spreads_them_and_decodes_them_as_the_node_does(tmp_path):
    """Frames of a robot's bag to label: evenly spread, named for training's layout (the
    recording is the group), and decoded by the node's conversion (here yuyv), so the pixels
    labelled are the ones the filter sees."""
    samples = sample_bag.sample_images()
    bag_in = sample_bag.write(tmp_path / "run1", encoding="yuyv",
                              images=[yuv_layout(im, "yuyv") for _, im, _ in samples])
    out = tmp_path / "my_camera"
    summary = bag.export_frames(bag_in, out, count=3)
    assert len(samples) == 6 and summary.frames_in_bag == 6 and not summary.bad
    assert [p.name for p in summary.written] == ["run1_000000.png", "run1_000002.png",
                                                "run1_000005.png"]
    recorded = read_topic(bag_in, sample_bag.TOPIC, Image)
    for path, index in zip(summary.written, (0, 2, 5), strict=True):
        seen = image_conversion.image_to_array(recorded[index][1])
        np.testing.assert_array_equal(cv2.imread(str(path)), seen)
    listing = (out / "frames.tsv").read_text().splitlines()
    assert listing[0] == "file\tindex\tbag_stamp_ns"
    assert listing[2] == f"run1_000002.png\t2\t{recorded[2][0]}"

    # a frame someone has started to label is kept; the others are added
    marker = np.full((4, 4, 3), 7, np.uint8)
    cv2.imwrite(str(summary.written[1]), marker)
    again = bag.export_frames(bag_in, out, count=10)
    assert [p.name for p in again.already_there] == ["run1_000000.png", "run1_000002.png",
                                                    "run1_000005.png"]
    assert len(again.written) == 3 and again.text().startswith("3 of the bag's 6 frames written")
    np.testing.assert_array_equal(cv2.imread(str(summary.written[1])), marker)
    assert len((out / "frames.tsv").read_text().splitlines()) == 1 + 6

    # labelled, the folder is a training source named by the folder, grouped by recording
    # (ros2 bag record's default names end in digits too: the whole name is the group)
    ros2_name = "rosbag2_2024_05_01-12_00_00"
    assert len(bag.export_frames(bag_in, out, count=1, name=ros2_name).written) == 1
    (out / "sky_masks").mkdir()
    for path in sorted((out / "images").glob("*.png")):
        cv2.imwrite(str(out / "sky_masks" / path.name), np.zeros((4, 4), np.uint8))
    items = datasets.mask_folder(out).items
    assert len(items) == 7
    assert {(i.source, i.group) for i in items} == {("my_camera", "run1"), ("my_camera", ros2_name)}


def test_export_frames_counts_a_frame_it_cannot_decode(tmp_path, capsys):
    images = [im for _, im, _ in sample_bag.sample_images()[:3]]
    write_bag_with_broken_message(tmp_path / "broken", images)
    summary = bag.export_frames(tmp_path / "broken", tmp_path / "out", count=3, name="b")
    assert [p.name for p in summary.written] == ["b_000000.png", "b_000002.png"]
    [(index, why)] = summary.bad
    assert index == 1 and why.startswith("unknown_encoding: unknown encoding 'weird16'")
    assert "frame 1 not written (unknown_encoding" in summary.text()
    with pytest.raises(BagError, match="at least 1"):
        bag.export_frames(tmp_path / "broken", tmp_path / "out", count=0)
    assert cli.main(["bag", "export-frames", str(tmp_path / "broken"), str(tmp_path / "c"),
                     "--count", "2", "--topic", "/cam/image"]) == 0
    printed = capsys.readouterr().out
    assert "2 of the bag's 3 frames written" in printed and "sky_masks" in printed
    assert cli.main(["bag", "export-frames", str(tmp_path / "broken"), str(tmp_path / "c"),
                     "--topic", "/nope"]) == 1
    assert "topic /nope is not in the bag" in capsys.readouterr().err


def test_make_sample_bag_refuses_an_existing_folder(tmp_path, capsys):
    assert cli.main(["make-sample-bag", str(tmp_path)]) == 1
    assert "exists already" in capsys.readouterr().err


@pytest.mark.parametrize("what", ["a file", "broken metadata", "a damaged recording"])
def test_what_rosbags_cannot_read_is_one_line_from_every_bag_command(tmp_path, capsys, what):
    if what == "a file":
        target = tmp_path / "notes.txt"
        target.write_text("not a bag")
    elif what == "broken metadata":
        target = tmp_path / "bag"
        target.mkdir()
        (target / "metadata.yaml").write_text("rosbag2_bagfile_information: [\n")
    else:  # the recording's file cut short, as a robot losing power leaves it
        target = sample_bag.write(tmp_path / "bag")
        (recording,) = target.glob("*.mcap")
        recording.write_bytes(recording.read_bytes()[:len(recording.read_bytes()) // 2])
    for command in (["bag", "process", str(target), str(tmp_path / "out")],
                    ["bag", "export-frames", str(target), str(tmp_path / "frames")]):
        assert cli.main(command) == 1, command
        err = capsys.readouterr().err
        assert err.startswith(f"sky-filter: error: cannot read the bag {target}"), err
    assert not (tmp_path / "out").exists() and not (tmp_path / "frames").exists()


def test_a_bag_of_greyscale_frames_is_processed_with_the_mono_model(tmp_path):
    """``model: auto`` offline as on the node: mono8 frames get the mono model (and its
    threshold), colour frames the default one."""
    from sky_filter_ros.filter.pipeline import MONO_MODEL_PATH

    greys = [cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for _, im, _ in sample_bag.sample_images()]
    bag_in = sample_bag.write(tmp_path / "in", images=greys, encoding="mono8")
    assert bag.input_kind(bag_in) == "mono"
    assert bag.input_kind(sample_bag.write(tmp_path / "colour")) == "colour"
    run = subprocess.run([console_script("sky-filter"), "bag", "process", str(bag_in),
                          str(tmp_path / "out"), "--quiet", "--jobs", "1"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    clouds = read_topic(tmp_path / "out", "/sky_filter/keypoints", PointCloud2)
    mono = SkyFilter.load(MONO_MODEL_PATH)
    assert [c.width for _, c in clouds] == [mono.process(g).n_kept for g in greys]
