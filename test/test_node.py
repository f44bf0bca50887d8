"""The node as a separate process over real DDS, fed the committed fisheye samples."""

from __future__ import annotations

import signal
import time
from dataclasses import replace

import cv2
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from helpers import (
    ROOT,
    as_learnt,
    enclosed_bright_region_frame,
    load_sample,
    sample_rows,
    yuv_layout,
)
from rcl_interfaces.msg import ParameterType
from ros_helpers import NODE, Collector, FrameSender, get_parameters, image_msg, set_parameters
from sensor_msgs.msg import Image

from sky_filter_ros.errors import SettingsError
from sky_filter_ros.filter.fov import detect_fov
from sky_filter_ros.filter.fov_consensus import VOTE_EVERY, VOTES
from sky_filter_ros.filter.pipeline import SkyFilter
from sky_filter_ros.ros.messages import image_conversion, keypoint_cloud
from sky_filter_ros.ros.node import params_files
from sky_filter_ros.settings import parameters


@pytest.fixture(scope="module")
def reference() -> SkyFilter:
    return SkyFilter.load()


def _sky_share(points: np.ndarray, sky: np.ndarray) -> float:
    xs, ys = points[:, 0].astype(int), points[:, 1].astype(int)
    return float(sky[ys, xs].mean())


def test_node_outputs_match_pipeline(ros, start_node, fisheye_frames, reference):
    node = start_node()
    sender = FrameSender(ros)
    debug = Collector(ros, Image, f"{NODE}/debug_image")
    assert sender.wait_connected(), node.output()
    shares_all, shares_kept = [], []
    for i, (image, sky) in enumerate(fisheye_frames):
        cloud = sender.send(image_msg(image, 1000 + i), collectors=(debug,))
        assert cloud.header.frame_id == "fisheye_optical"
        assert cloud.header.stamp.nanosec == 123
        assert cloud.height == 1 and cloud.is_dense and not cloud.is_bigendian
        assert cloud.point_step == 60 and cloud.row_step == 60 * cloud.width
        assert [f.name for f in cloud.fields] == ["x", "y", "size", "angle", "response", "octave",
                                                  "sky_probability", "descriptor"]
        points = keypoint_cloud.decode(cloud)
        expected = reference.process(image)
        kept = ~expected.is_sky
        np.testing.assert_array_equal(points["x"], expected.points[kept, 0])
        np.testing.assert_array_equal(points["y"], expected.points[kept, 1])
        np.testing.assert_array_equal(points["descriptor"], expected.descriptors[kept])
        np.testing.assert_array_equal(points["octave"], expected.octave[kept])
        np.testing.assert_allclose(points["sky_probability"], expected.sky_probability[kept])
        assert np.all(points["sky_probability"] < reference.settings.sky_threshold)
        learnt = as_learnt(sky, reference.model)  # the labels in the model's own convention
        shares_all.append(_sky_share(expected.points, learnt))
        shares_kept.append(_sky_share(expected.points[kept], learnt))
        overlay = debug.find(lambda m, s=1000 + i: m.header.stamp.sec == s)
        assert overlay.encoding == "bgr8" and (overlay.height, overlay.width) == image.shape[:2]
        drawn = image_conversion.image_to_array(overlay)
        assert drawn.shape == image.shape and not np.array_equal(drawn, image)
    ros.destroy_subscription(debug.sub)  # later tests check that nobody watches the overlay
    # the kept keypoints have a lower sky share than all keypoints (at the no-harm threshold
    # the filter removes the surest sky only: 5.0% against 5.6% on these frames)
    assert np.mean(shares_kept) < np.mean(shares_all), (shares_all, shares_kept)


def test_parameters_change_at_run_time(ros, start_node, fisheye_frames, reference):
    node = start_node()
    sender = FrameSender(ros)
    assert sender.wait_connected(), node.output()
    image, _ = fisheye_frames[0]
    before = keypoint_cloud.decode(sender.send(image_msg(image, 2000)))
    result = set_parameters(ros, {"sky_threshold": 0.95})
    assert result[0].successful, result[0].reason
    after = keypoint_cloud.decode(sender.send(image_msg(image, 2001)))
    expected = reference.reconfigure(sky_threshold=0.95).process(image)
    assert len(after) == expected.n_kept > len(before)

    assert set_parameters(ros, {"orb.n_features": 300})[0].successful
    fewer = keypoint_cloud.decode(sender.send(image_msg(image, 2002)))
    expected = reference.reconfigure(sky_threshold=0.95, orb=reference.settings.orb.__class__(
        n_features=300)).process(image)
    assert len(fewer) == expected.n_kept and len(expected.points) <= 300

    for bad in ({"sky_threshold": 1.5}, {"orb.n_features": 0}, {"orb.scale_factor": "big"},
                {"fov.mode": "square"}, {"qos.reliable": True}):
        r = set_parameters(ros, bad)[0]
        assert not r.successful, bad
    r = set_parameters(ros, {"sky_threshold": 1.5})[0]
    assert "sky_threshold" in r.reason and "1.5" in r.reason, r.reason
    # the refused values left the old configuration running
    same = keypoint_cloud.decode(sender.send(image_msg(image, 2003)))
    assert len(same) == len(fewer)
    # an integer for a double parameter is set as that double, as a parameter file's is read
    assert all(r.successful for r in set_parameters(ros, {"sky_threshold": 1, "fov.margin": 20,
                                                          "orb.n_features": 2000}))
    assert get_parameters(ros, ["sky_threshold", "fov.margin"]) == {
        "sky_threshold": (ParameterType.PARAMETER_DOUBLE, 1.0),
        "fov.margin": (ParameterType.PARAMETER_DOUBLE, 20.0)}
    every = keypoint_cloud.decode(sender.send(image_msg(image, 2004)))
    expected = reference.reconfigure(sky_threshold=1.0,
                                     fov=replace(reference.settings.fov, margin=20.0))
    assert len(every) == expected.process(image).n_kept > len(before)
    assert len(every) != reference.reconfigure(sky_threshold=1.0).process(image).n_kept


def test_opencv_threads_are_set_at_start_and_at_run_time(ros, start_node, fisheye_frames,
                                                          reference):
    """One OpenCV thread leaves the other cores to a vSLAM stack, and changes no output."""
    node = start_node(["-p", "opencv_threads:=1"])
    sender = FrameSender(ros)
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    assert sender.wait_connected(), node.output()

    def in_effect(count: int):
        return diagnostics.wait(lambda m: {kv.key: kv.value for s in m.status
                                           for kv in s.values}.get("opencv_threads") == str(count),
                                timeout=5.0)

    assert in_effect(1) is not None, node.output()
    image, _ = fisheye_frames[0]
    one = keypoint_cloud.decode(sender.send(image_msg(image, 2500)))
    expected = reference.process(image)  # this process: OpenCV's default pool
    np.testing.assert_array_equal(one["x"], expected.points[~expected.is_sky, 0])
    assert set_parameters(ros, {"opencv_threads": 0})[0].successful
    assert not set_parameters(ros, {"opencv_threads": 257})[0].successful
    # auto: one thread on the keypoint route too, while it keeps up with these slow frames
    with diagnostics._lock:
        diagnostics.messages.clear()
    sender.send(image_msg(image, 2501))
    assert in_effect(1) is not None, node.output()


def test_auto_threads_turn_to_the_pool_when_one_thread_falls_behind(ros, start_node,
                                                                    fisheye_frames):
    """At auto the keypoint route starts on one OpenCV thread; frames arriving faster than it
    processes them (dropped as backlog) turn it to OpenCV's pool, said in the log and in
    /diagnostics."""
    cores = cv2.getNumberOfCPUs()
    if cores < 2:
        pytest.skip("OpenCV's pool is one thread on this machine")
    node = start_node()
    sender = FrameSender(ros)
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    assert sender.wait_connected(), node.output()
    image, _ = fisheye_frames[0]
    sender.send(image_msg(image, 2600))  # keypoints read: the keypoint route

    def values(m):
        return {kv.key: kv.value for st in m.status for kv in st.values}

    first = diagnostics.wait(lambda m: int(values(m).get("processed", 0)) >= 1, 5.0)
    assert first is not None, node.output()
    assert values(first)["opencv_threads"] == "1", values(first)
    assert values(first)["opencv_threads_choice"] == "auto: one thread"
    pub = ros.create_publisher(Image, "/test/image", 5)
    msg = image_msg(image, 2601)
    end = time.monotonic() + 20
    pooled = None
    while pooled is None and time.monotonic() < end:
        for _ in range(20):  # far faster than one thread classifies a frame
            msg.header.stamp.sec += 1
            pub.publish(msg)
        pooled = diagnostics.wait(lambda m: values(m).get("opencv_threads_choice", "")
                                  .startswith("auto: one OpenCV thread fell behind the camera")
                                  and values(m)["opencv_threads"] == str(cores), 0.05)
    assert pooled is not None, node.output()
    assert int(values(pooled)["dropped_backlog"]) >= 6
    assert "opencv_threads auto: one OpenCV thread fell behind" in node.output()


def test_frames_lost_before_the_node_are_told_by_their_stamps(ros, start_node, fisheye_frames):
    """A frame lost on the way (a camera driver without the Fast DDS profile) reaches no
    callback; the stamps of those that arrive tell it, and /diagnostics warns."""
    node = start_node()
    sender = FrameSender(ros)
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    assert sender.wait_connected(), node.output()
    small = cv2.resize(fisheye_frames[0][0], (160, 120))
    # a 30 Hz camera: frames 0-14 arrive, then one in three (two lost before each)
    for k in [*range(15), *range(15, 61, 3)]:
        msg = image_msg(small, 8000 + k // 30)
        msg.header.stamp.nanosec = (k % 30) * 33_333_333
        for _ in range(3):  # best effort: sent again (a repeated stamp counts as one frame)
            sender.pub.publish(msg)
            time.sleep(0.02)

    # 31 frames, 30 steps between them, 30 frames missing: share 0.50. On a loaded machine all
    # copies of a frame can be lost too (dropped from the subscription's queue before the
    # node's callback: a loss before the node as well), which adds to the count
    def warned(m) -> bool:
        values = {kv.key: kv.value for s in m.status for kv in s.values}
        return int(values.get("missed_upstream", 0)) >= 30 and \
            "did not arrive" in m.status[0].message
    report = diagnostics.wait(warned, timeout=10.0)
    assert report is not None, (diagnostics.messages[-1:], node.output())
    values = {kv.key: kv.value for s in report.status for kv in s.values}
    assert int(values["received"]) >= 31 - 2 and \
        0.49 <= float(values["missed_upstream_recent_share"]) <= 0.6
    assert report.status[0].level == DiagnosticStatus.WARN


def test_malformed_frames_are_counted_and_survived(ros, start_node, fisheye_frames, reference):
    node = start_node()
    sender = FrameSender(ros)
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    assert sender.wait_connected(), node.output()
    image, _ = fisheye_frames[1]
    bad = image_msg(image, 3000)
    bad.encoding = "yuv_weird"
    short = image_msg(image, 3001)
    short.data = bytes(100)
    empty = image_msg(np.zeros((1, 1, 3), np.uint8), 3002)
    empty.height = 0
    padded_wrong = image_msg(image, 3003)
    padded_wrong.step = 10
    # one at a time: the node keeps only the newest unprocessed frame (older ones are counted
    # as dropped_backlog), so each bad frame is sent until its warning shows
    for m, kind in ((bad, "unknown_encoding"), (short, "short_data"), (empty, "zero_size"),
                    (padded_wrong, "bad_step")):
        for _ in range(20):
            sender.pub.publish(m)
            if node.wait_for_line(f"frame dropped ({kind})", timeout=0.5):
                break
    good = keypoint_cloud.decode(sender.send(image_msg(image, 3010)))
    assert len(good) == reference.process(image).n_kept

    def counted(msg) -> bool:
        values = {kv.key: kv.value for s in msg.status for kv in s.values}
        # the cloud is published before the frame is counted, so a report can fall in between
        return int(values["processed"]) >= 1 and all(
            int(values.get(f"dropped_{k}", 0)) >= 1
            for k in ("unknown_encoding", "short_data", "zero_size", "bad_step"))
    report = diagnostics.wait(counted, timeout=5.0)
    assert report is not None, node.output()
    # one status per camera: named by the node's full name, with the camera topic it reads
    assert [(s.name, s.hardware_id) for s in report.status] == [
        (f"{NODE}: sky filter", "/test/image")]
    # nobody subscribed to ~/debug_image here, so no overlay was drawn
    values = {kv.key: kv.value for s in report.status for kv in s.values}
    assert "debug_images" not in values
    # the field of view the node found on this upward fisheye frame: one lens circle
    assert values["field_of_view"] == detect_fov(image).describe()
    assert values["field_of_view"].startswith("circle: (")
    assert node.wait_for_line("frame dropped (unknown_encoding)")
    assert sum("frame dropped (unknown_encoding)" in line for line in node.lines) == 1


def test_dual_fisheye_frames_over_dds(ros, start_node, reference):
    """The Ricoh Theta S live-stream frame (both lenses side by side, 1360x680, from
    ../shared/data_unlabelled): the node finds both circles and says so in /diagnostics, keeps
    no keypoint outside them, and takes two circles set by hand at run time."""
    from helpers import ROOT

    from sky_filter_ros.filter.fov import FovSettings

    path = (ROOT.parent / "shared" / "data_unlabelled" / "dual_fisheye"
            / "thetaS_indoor_robinlab_img_capture_example.png")
    if not path.exists():
        pytest.skip(f"{path} is not here (CI has ../shared; see its README)")
    frame = cv2.imread(str(path))
    node = start_node()
    sender = FrameSender(ros)
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    assert sender.wait_connected(), node.output()
    found = detect_fov(frame)
    assert found.kind == "dual"

    def reported(fov_text: str):
        def check(msg) -> bool:
            values = {kv.key: kv.value for s in msg.status for kv in s.values}
            return values.get("field_of_view") == fov_text
        return diagnostics.wait(check, timeout=5.0)

    points = keypoint_cloud.decode(sender.send(image_msg(frame, 4000)))
    expected = reference.process(frame, found)
    np.testing.assert_array_equal(points["x"], expected.points[~expected.is_sky, 0])
    assert found.inside(np.column_stack([points["x"], points["y"]])).all()
    assert (points["x"] < 680).sum() > 100 and (points["x"] >= 680).sum() > 100
    assert reported(found.describe()) is not None, node.output()

    # the circles first (taken while auto ignores them), then the mode that uses them: one by
    # one, as `ros2 param set` does (SetParameters applies several one after another)
    by_hand = {"fov.center_x": 342.0, "fov.center_y": 334.0, "fov.radius": 250.0,
               "fov.center2_x": 1018.0, "fov.center2_y": 333.0, "fov.radius2": 200.0}
    assert all(r.successful for r in set_parameters(ros, by_hand))
    assert set_parameters(ros, {"fov.mode": "dual"})[0].successful
    points = keypoint_cloud.decode(sender.send(image_msg(frame, 4001)))
    settings = FovSettings(mode="dual", center_x=342, center_y=334, radius=250, center2_x=1018,
                           center2_y=333, radius2=200)
    expected = reference.reconfigure(fov=settings).process(frame)
    np.testing.assert_array_equal(points["x"], expected.points[~expected.is_sky, 0])
    assert reported(expected.fov.describe()) is not None, node.output()
    assert expected.fov.describe() == "dual: (342.0, 334.0) r 250.0; (1018.0, 333.0) r 200.0"
    bad = set_parameters(ros, {"fov.radius2": -1.0})[0]
    assert not bad.successful and "radius2" in bad.reason, bad.reason


def test_sigterm_shuts_down_cleanly(start_node):
    node = start_node()
    assert node.stop(signal.SIGTERM) == 0, node.output()
    assert "Traceback" not in node.output()


def test_broken_model_file_refuses_to_start(start_node, tmp_path):
    broken = tmp_path / "broken.joblib"
    broken.write_bytes(b"not a model")
    node = start_node(["-p", f"model:={broken}"], ready=False)
    assert node.proc.wait(20) == 1
    assert "cannot start" in node.output() and "broken.joblib" in node.output()


def test_start_values_are_read_by_the_rules_of_every_settings_reader(ros, start_node,
                                                                      tmp_path):
    """An integer for a double parameter (``fov.margin: 12``) is that double, as the bag tools
    read the same file; rclpy alone would refuse it with a traceback. A value of the wrong type
    or out of range refuses the start with its reason."""
    given = tmp_path / "integers.yaml"
    given.write_text("/**:\n  ros__parameters:\n    sky_threshold: 1\n    fov:\n"
                     "      margin: 12\n")
    node = start_node(["--params-file", str(given)])
    assert "(threshold 1.00)" in node.output(), node.output()
    assert get_parameters(ros, ["sky_threshold", "fov.margin"]) == {
        "sky_threshold": (ParameterType.PARAMETER_DOUBLE, 1.0),
        "fov.margin": (ParameterType.PARAMETER_DOUBLE, 12.0)}
    node.stop()
    assert parameters.build_filter(parameters.read_yaml(given)).settings.fov.margin == 12.0
    # a misspelt name would leave the default running without a word from ROS 2: named, with
    # the parameter meant; a parameter of another node in a file for every node is not
    typos = tmp_path / "typos.yaml"
    typos.write_text("/**:\n  ros__parameters:\n    sky_treshold: 0.9\n    frame_rate: 30\n"
                     "    orb:\n      nfeatures: 100\n")
    node = start_node(["--params-file", str(typos)])
    for name, meant in (("sky_treshold", "sky_threshold"), ("orb.nfeatures", "orb.n_features")):
        assert f"parameter {name!r} was given, but this node has no such parameter and ignores " \
               f"it: did you mean {meant!r}?" in node.output(), node.output()
    own = SkyFilter.load().settings.sky_threshold  # the model's own: the misspelt one is ignored
    assert "frame_rate" not in node.output() and f"(threshold {own:.2f})" in node.output()
    node.stop()
    with pytest.raises(SettingsError, match="'sky_treshold' \\(did you mean 'sky_threshold'"):
        parameters.read_yaml(typos)
    for args, reason in ((["-p", "sky_threshold:=1.5"], "sky_threshold=1.5 is outside [0, 1]"),
                         (["-p", "orb.n_features:=abc"], "orb.n_features must be int, got str "
                          "'abc'"),
                         (["-p", "orb.n_features:=2.5"], "orb.n_features must be int, got float"),
                         (["-p", "qos.reliable:=1"], "qos.reliable must be bool, got int 1")):
        node = start_node(args, ready=False)
        assert node.proc.wait(20) == 1, node.output()
        assert f"cannot start: parameter {reason}" in node.output(), node.output()
        assert "Traceback" not in node.output()


def test_model_file_change_at_run_time(ros, start_node, fisheye_frames, tmp_path):
    import shutil

    from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH

    start_node()
    sender = FrameSender(ros)
    assert sender.wait_connected()
    image, _ = fisheye_frames[0]
    before = keypoint_cloud.decode(sender.send(image_msg(image, 4000)))
    broken = tmp_path / "truncated.joblib"
    broken.write_bytes(DEFAULT_MODEL_PATH.read_bytes()[:5000])
    tampered = tmp_path / "tampered.joblib"
    raw = bytearray(DEFAULT_MODEL_PATH.read_bytes())
    raw[len(raw) // 2] ^= 0x01
    tampered.write_bytes(bytes(raw))
    for bad, why in ((broken, "truncated or corrupted"), (tampered, ""),
                     (tmp_path / "missing.joblib", "cannot read")):
        r = set_parameters(ros, {"model": str(bad)})[0]
        assert not r.successful and str(bad) in r.reason and why in r.reason, r.reason
    # the old model kept running
    same = keypoint_cloud.decode(sender.send(image_msg(image, 4001)))
    np.testing.assert_array_equal(same["x"], before["x"])
    good = tmp_path / "copy.joblib"
    shutil.copy(DEFAULT_MODEL_PATH, good)
    assert set_parameters(ros, {"model": str(good)})[0].successful
    again = keypoint_cloud.decode(sender.send(image_msg(image, 4002)))
    np.testing.assert_array_equal(again["x"], before["x"])


def test_compressed_input(ros, start_node, fisheye_frames, reference):
    import cv2
    from sensor_msgs.msg import CompressedImage

    node = start_node(["-p", "input.compressed:=true"])
    pub = ros.create_publisher(CompressedImage, "/test/image/compressed", 5)
    clouds = Collector(ros, keypoint_cloud_type(), f"{NODE}/keypoints")
    image, _ = fisheye_frames[2]
    msg = CompressedImage(format="jpeg", data=cv2.imencode(".jpg", image)[1].tobytes())
    msg.header.stamp.sec = 6000
    got = None
    for _ in range(50):
        pub.publish(msg)
        got = clouds.wait(lambda m: m.header.stamp.sec == 6000, timeout=0.5)
        if got is not None:
            break
    assert got is not None, node.output()
    decoded = image_conversion.compressed_to_array(msg)
    assert got.width == reference.process(decoded).n_kept


def keypoint_cloud_type():
    from sensor_msgs.msg import PointCloud2

    return PointCloud2


def _minor_faults(pid: int) -> int:
    """Minor page faults of a process so far (every thread), from /proc."""
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[7])


def test_node_reuses_frame_sized_buffers(ros, start_node, fisheye_frames):
    """The node's process keeps frame-sized buffers between frames (process_memory): every
    output route at once (keypoints, mask, masked image) on 1280x966 frames takes a few page
    faults a frame, where buffers mapped afresh took about 3,500 (one 1280x966 BGR buffer
    alone is 906 pages)."""
    node = start_node(["-p", "publish_image_masked:=true", "-p", "opencv_threads:=1"])
    sender = FrameSender(ros)
    filled = Collector(ros, Image, f"{NODE}/image_masked")
    masks = Collector(ros, Image, f"{NODE}/mask")
    assert sender.wait_connected(), node.output()
    frames = [cv2.resize(im, (1280, 966)) for im, _ in fisheye_frames]
    for sec in range(5100, 5106):  # warm-up: the field-of-view vote, the first allocations
        sender.send(image_msg(frames[sec % len(frames)], sec), collectors=(filled, masks))
    before = _minor_faults(node.proc.pid)
    for sec in range(5106, 5118):
        sender.send(image_msg(frames[sec % len(frames)], sec), collectors=(filled, masks))
    per_frame = (_minor_faults(node.proc.pid) - before) / 12
    assert per_frame < 300, f"{per_frame:.0f} minor page faults a frame"


def test_gravity_horizon_over_dds(ros, start_node, reference):
    """camera.orientation gravity: up from the imu topic, the lens from camera_info; until
    both arrive no rule (counted, and said in /diagnostics), then the pipeline's mask for that
    tilt; the imu topic is read only while the orientation is gravity."""
    import math

    from sensor_msgs.msg import CameraInfo, Imu

    from sky_filter_ros.filter.elevation import Gravity, Lens
    from sky_filter_ros.filter.pipeline import CameraSettings

    node = start_node(["-p", "model:=default", "-p", "camera.orientation:=gravity"])
    pub = ros.create_publisher(Image, "/test/image", 5)
    info_pub = ros.create_publisher(CameraInfo, "/test/camera_info", 5)
    imu_pub = ros.create_publisher(Imu, "/test/imu", 10)
    masks = Collector(ros, Image, f"{NODE}/mask")
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    image = next(load_sample(r)[0] for r in sample_rows() if r["stem"] == "0001TP_006690")
    height, width = image.shape[:2]
    info = CameraInfo(width=width, height=height, distortion_model="plumb_bob")
    info.k = [0.8 * width, 0.0, width / 2, 0.0, 0.8 * width, height / 2, 0.0, 0.0, 1.0]
    info.d = [0.0] * 5
    pitch = math.radians(10)  # nose down: the horizon above the frame's middle
    up = (0.0, -math.cos(pitch), -math.sin(pitch))
    imu = Imu()
    imu.orientation_covariance[0] = -1.0  # no orientation: the accelerometer's reading
    imu.linear_acceleration.x, imu.linear_acceleration.y, imu.linear_acceleration.z = \
        (9.81 * v for v in up)

    def mask_for(sec: int, with_imu: bool):
        for _ in range(100):
            if with_imu:
                info_pub.publish(info)
                imu_pub.publish(imu)
                time.sleep(0.02)
            pub.publish(image_msg(image, sec))
            got = masks.wait(lambda m: m.header.stamp.sec == sec, timeout=0.3)
            if got is not None:
                return image_conversion.image_to_array(got)
        raise AssertionError(f"no mask for {sec}:\n{node.output()}")

    def values(m):
        return {kv.key: kv.value for st in m.status for kv in st.values}

    np.testing.assert_array_equal(mask_for(6000, False),
                                  reference.process(image, with_mask=True).usable)
    diag = diagnostics.wait(lambda m: values(m).get("gravity", "").startswith("none")
                            and int(values(m).get("frames_without_gravity", 0)) >= 1, 10.0)
    assert diag is not None, node.output()
    tilted = reference.reconfigure(camera=CameraSettings(orientation="gravity"))
    expected = tilted.process(image, with_mask=True, gravity=Gravity(
        Lens(width, height, 0.8 * width, 0.8 * width, width / 2, height / 2, "plumb_bob",
             (0.0,) * 5), up)).usable
    assert (expected == 0).sum() < (reference.process(image, with_mask=True).usable == 0).sum()
    for sec in range(6001, 6040):
        got = mask_for(sec, True)
        if np.array_equal(got, expected):
            break
    np.testing.assert_array_equal(got, expected)
    diag = None
    for _ in range(200):  # up is fresh only while readings come
        imu_pub.publish(imu)
        diag = diagnostics.wait(lambda m: values(m).get("gravity", "").startswith("up"), 0.05)
        if diag is not None:
            break
    assert diag is not None, node.output()
    assert np.allclose([float(v) for v in values(diag)["gravity"].split()[1:4]], up, atol=1e-3)
    assert imu_pub.get_subscription_count() == 1
    assert set_parameters(ros, {"camera.orientation": "unknown"})[0].successful
    end = time.monotonic() + 10
    while imu_pub.get_subscription_count() and time.monotonic() < end:
        time.sleep(0.05)
    assert imu_pub.get_subscription_count() == 0  # no IMU callbacks without the rule
    assert not set_parameters(ros, {"camera.imu_to_camera": "sideways"})[0].successful


def test_masks_masked_image_and_camera_info_over_dds(ros, start_node, fisheye_frames, reference):
    from sensor_msgs.msg import CameraInfo

    from sky_filter_ros.filter import masked_image

    # one model for every encoding below (auto would run the mono model on the grey ones)
    node = start_node(["-p", "model:=default"])
    sender = FrameSender(ros)
    masks = Collector(ros, Image, f"{NODE}/mask")
    ignores = Collector(ros, Image, f"{NODE}/ignore_mask")
    filled = Collector(ros, Image, f"{NODE}/image_masked")
    infos = Collector(ros, CameraInfo, f"{NODE}/camera_info")
    info_pub = ros.create_publisher(CameraInfo, "/test/camera_info", 5)
    assert sender.wait_connected(), node.output()
    image, _ = fisheye_frames[0]
    sender.send(image_msg(image, 4000), collectors=(masks, ignores))
    expected = reference.process(image, with_mask=True).usable
    got = image_conversion.image_to_array(masks.find(lambda m: m.header.stamp.sec == 4000))
    np.testing.assert_array_equal(got, expected)
    ignore = ignores.find(lambda m: m.header.stamp.sec == 4000)
    assert ignore.encoding == "mono8" and ignore.header.frame_id == "fisheye_optical"
    np.testing.assert_array_equal(image_conversion.image_to_array(ignore), 255 - expected)
    assert filled.find(lambda m: True) is None  # publish_image_masked is off by default
    # mask.* parameters are live: a grown sky from the next frame on, and ranges are enforced
    assert set_parameters(ros, {"mask.dilate_px": 8})[0].successful
    assert not set_parameters(ros, {"mask.dilate_px": 65})[0].successful
    sender.send(image_msg(image, 4005), collectors=(masks,))
    grown = reference.reconfigure(mask=replace(reference.settings.mask, dilate_px=8)).process(
        image, with_mask=True).usable
    got = image_conversion.image_to_array(masks.find(lambda m: m.header.stamp.sec == 4005))
    np.testing.assert_array_equal(got, grown)
    assert (got == 0).sum() > (expected == 0).sum()
    assert set_parameters(ros, {"mask.dilate_px": 0})[0].successful
    assert set_parameters(ros, {"publish_image_masked": True})[0].successful
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    # in the input's own encoding, or as the bgr8 the filter saw where pixels share colour
    # samples (a USB camera's yuyv)
    for sec, frame, encoding in ((4001, image, "bgr8"), (4002, grey, "mono8"),
                                 (4003, image[:, :, ::-1].copy(), "rgb8"),
                                 (4004, grey.astype(np.uint16) * 257, "mono16"),
                                 (4006, image[:, :, ::-1].astype(np.uint16) * 257, "rgb16"),
                                 (4007, yuv_layout(image, "yuyv"), "yuyv")):
        msg = image_msg(frame, sec, encoding)
        sender.send(msg, collectors=(filled,))
        out = filled.find(lambda m, s=sec: m.header.stamp.sec == s)
        seen = image_conversion.image_to_array(msg)
        own = image_conversion.keeps_own_encoding(encoding)
        assert out.encoding == (encoding if own else "bgr8")
        assert (out.height, out.width) == frame.shape[:2]
        usable = reference.process(seen, with_mask=True).usable
        pixels, _ = image_conversion.native_pixels(out)
        np.testing.assert_array_equal(pixels, masked_image.apply(frame if own else seen, usable))
    # camera_info is relayed unchanged, header included
    info = CameraInfo(width=image.shape[1], height=image.shape[0], distortion_model="equidistant")
    info.header.frame_id, info.header.stamp.sec = "fisheye_optical", 4100
    for _ in range(50):
        info_pub.publish(info)
        relayed = infos.wait(lambda m: m.header.stamp.sec == 4100, timeout=0.2)
        if relayed is not None:
            break
    assert relayed is not None and relayed.distortion_model == "equidistant"
    assert relayed.header.frame_id == "fisheye_optical" and relayed.width == image.shape[1]


def test_only_mask_readers_get_the_mask_route_and_the_camera_info_horizon(ros, start_node,
                                                                         reference):
    """Pay only for what is read: with ~/mask its only reader, the node classifies no keypoint
    (/diagnostics counts mask_only_frames, publishes no cloud) and the mask is the pipeline's;
    a forward camera's horizon follows the camera_info's principal point."""
    from sensor_msgs.msg import CameraInfo, PointCloud2

    from sky_filter_ros.filter.pipeline import CameraSettings

    node = start_node(["-p", "model:=default", "-p", "camera.orientation:=forward"])
    pub = ros.create_publisher(Image, "/test/image", 5)
    info_pub = ros.create_publisher(CameraInfo, "/test/camera_info", 5)
    masks = Collector(ros, Image, f"{NODE}/mask")
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    # a forward car camera's frame (CamVid), where the horizon decides part of the mask
    image = next(load_sample(r)[0] for r in sample_rows() if r["stem"] == "0001TP_006690")
    height = image.shape[0]
    forward = reference.reconfigure(camera=CameraSettings(orientation="forward"))

    def mask_for(sec: int):
        for _ in range(100):
            pub.publish(image_msg(image, sec))
            got = masks.wait(lambda m: m.header.stamp.sec == sec, timeout=0.3)
            if got is not None:
                return image_conversion.image_to_array(got)
        raise AssertionError(f"no mask for {sec}:\n{node.output()}")

    np.testing.assert_array_equal(mask_for(5000), forward.process(image, with_mask=True).usable)
    info = CameraInfo(width=image.shape[1], height=height)
    info.k = [300.0, 0.0, image.shape[1] / 2, 0.0, 300.0, 0.25 * height, 0.0, 0.0, 1.0]
    expected = forward.process(image, with_mask=True, principal_row=0.25 * height).usable
    for sec in range(5001, 5040):
        info_pub.publish(info)
        got = mask_for(sec)
        if np.array_equal(got, expected):
            break
    np.testing.assert_array_equal(got, expected)
    assert (expected == 0).sum() < (forward.process(image, with_mask=True).usable == 0).sum()

    def values(m):
        return {kv.key: kv.value for st in m.status for kv in st.values}

    diag = diagnostics.wait(lambda m: int(values(m).get("mask_only_frames", 0)) >= 2, 10.0)
    assert diag is not None, node.output()
    assert values(diag)["mask_unusable_share_last"] != "none yet"
    assert values(diag)["keypoints_removed_share_recent"] == "none yet"  # none classified
    assert values(diag)["opencv_threads"] == "1"  # auto: one thread on the mask route
    clouds = Collector(ros, PointCloud2, f"{NODE}/keypoints")  # a keypoint reader arrives
    for sec in range(5100, 5200):
        pub.publish(image_msg(image, sec))
        if clouds.wait(lambda m: True, timeout=0.3) is not None:
            break
    assert clouds.find(lambda m: True) is not None, node.output()
    with diagnostics._lock:  # only reports sent after ORB ran again
        diagnostics.messages.clear()
    # auto: one thread where ORB runs too, while it keeps up (these frames come slowly)
    ran = diagnostics.wait(lambda m: values(m).get("keypoints_removed_share_recent")
                           != "none yet", 5.0)
    assert ran is not None, node.output()
    assert values(ran)["opencv_threads"] == "1"


def test_enclosed_sky_given_back_to_the_ground_is_counted_in_diagnostics(ros, start_node):
    """At the defaults a frame without a lens circle keeps a bright region enclosed by the
    ground usable (the frame-level check overriding the cell forest), and /diagnostics counts
    the masks where it did (masks_enclosed_regions_usable)."""
    node = start_node(["-p", "model:=default"])
    pub = ros.create_publisher(Image, "/test/image", 5)
    masks = Collector(ros, Image, f"{NODE}/mask")
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    image = enclosed_bright_region_frame()
    got = None
    for sec in range(6000, 6100):
        pub.publish(image_msg(image, sec))
        got = masks.wait(lambda m: m.header.stamp.sec >= 6000, timeout=0.3)
        if got is not None:
            break
    assert got is not None, node.output()
    usable = image_conversion.image_to_array(got)
    assert (usable[216:284, 266:384] == 255).all() and (usable[:80] == 0).mean() > 0.9

    def enclosed(m) -> int:
        return int({kv.key: kv.value for st in m.status for kv in st.values}.get(
            "masks_enclosed_regions_usable", 0))

    assert diagnostics.wait(lambda m: enclosed(m) >= 1, 10.0) is not None, node.output()


def test_mask_asked_of_a_model_without_mask_forest_is_counted(ros, start_node, fisheye_frames,
                                                              reference, tmp_path):
    from sky_filter_ros.filter import model

    m = reference.model
    path = tmp_path / "keypoints_only.joblib"
    model.save(path, m.ensemble, m.metadata, m.checks["check_x"], m.checks["check_p"])
    node = start_node(["-p", f"model:={path}"])
    sender = FrameSender(ros)
    Collector(ros, Image, f"{NODE}/mask")
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    assert sender.wait_connected(), node.output()
    image, _ = fisheye_frames[0]
    cloud = sender.send(image_msg(image, 5000))  # the keypoints still come
    assert len(keypoint_cloud.decode(cloud)) == reference.process(image).n_kept
    assert node.wait_for_line("no mask published: the model file has no mask forest")

    def counted(msg) -> bool:
        values = {kv.key: kv.value for s in msg.status for kv in s.values}
        return int(values.get("masks_unavailable", 0)) >= 1
    assert diagnostics.wait(counted, timeout=5.0) is not None, node.output()


def test_greyscale_frames_with_a_colour_model_are_warned_about_once(ros, start_node,
                                                                     fisheye_frames, reference):
    """A colour model chosen by name for a mono camera runs as chosen, with one warning."""
    node = start_node(["-p", "model:=default"])
    sender = FrameSender(ros)
    assert sender.wait_connected(), node.output()
    grey = cv2.cvtColor(fisheye_frames[0][0], cv2.COLOR_BGR2GRAY)
    for sec in (6000, 6001):
        cloud = sender.send(image_msg(grey, sec, "mono8"))
        assert len(keypoint_cloud.decode(cloud)) == reference.process(grey).n_kept
    assert node.wait_for_line("greyscale frames, and model")
    assert "set model to mono" in node.output()
    assert sum("greyscale frames, and model" in line for line in node.lines) == 1


def test_auto_model_runs_the_mono_model_on_mono8_frames_and_says_so(ros, start_node,
                                                                     fisheye_frames):
    """``model: auto`` (the default) picks the mono model for mono8 input, with its threshold,
    in the log, the parameter and /diagnostics; colour frames bring the default model back."""
    from sky_filter_ros.filter.pipeline import MONO_MODEL_PATH, SkyFilter

    mono = SkyFilter.load(MONO_MODEL_PATH)
    node = start_node()
    sender = FrameSender(ros)
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    assert sender.wait_connected(), node.output()
    grey = cv2.cvtColor(fisheye_frames[0][0], cv2.COLOR_BGR2GRAY)
    cloud = keypoint_cloud.decode(sender.send(image_msg(grey, 6100, "mono8")))
    assert len(cloud) == mono.process(grey).n_kept
    assert node.wait_for_line("model auto: mono8 frames, so the mono model"), node.output()
    assert "greyscale frames, and model" not in node.output()
    threshold = get_parameters(ros, ["sky_threshold"])["sky_threshold"][1]
    assert threshold == pytest.approx(mono.settings.sky_threshold)

    def says_mono(msg) -> bool:
        values = {kv.key: kv.value for s in msg.status for kv in s.values}
        return values.get("model") == "auto: mono model for mono8 frames" and \
            values.get("model_id") == mono.model.model_id
    assert diagnostics.wait(says_mono, timeout=5.0) is not None, node.output()
    colour = fisheye_frames[0][0]
    sender.send(image_msg(colour, 6101))
    assert node.wait_for_line("model auto: bgr8 frames, so the colour model"), node.output()


def test_a_model_changed_at_run_time_brings_its_own_threshold(ros, start_node):
    """The bug: started on the default model, set to the mono model, the node kept the
    default's threshold. An unset threshold is the model's own and follows it; a set one
    stays."""
    from sky_filter_ros.filter import model
    from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH, MONO_MODEL_PATH

    default_t = model.load(DEFAULT_MODEL_PATH).operating_threshold
    mono_t = model.load(MONO_MODEL_PATH).operating_threshold
    # the real models differ (by 0.01 at least), or this proves nothing
    assert round(abs(default_t - mono_t), 2) >= 0.01
    node = start_node()
    assert get_parameters(ros, ["sky_threshold"])["sky_threshold"][1] == pytest.approx(default_t)
    assert set_parameters(ros, {"model": "mono"})[0].successful
    assert get_parameters(ros, ["sky_threshold"])["sky_threshold"][1] == pytest.approx(mono_t)
    assert node.wait_for_line(f"(threshold {mono_t:.2f}, the model's own;"), node.output()
    assert set_parameters(ros, {"model": "default"})[0].successful
    assert get_parameters(ros, ["sky_threshold"])["sky_threshold"][1] == pytest.approx(default_t)
    # a value the user set stays through a model change
    assert set_parameters(ros, {"sky_threshold": 0.7})[0].successful
    assert set_parameters(ros, {"model": "mono"})[0].successful
    assert get_parameters(ros, ["sky_threshold"])["sky_threshold"][1] == pytest.approx(0.7)
    assert node.wait_for_line("(threshold 0.70, as set;"), node.output()
    node.stop()
    node = start_node(["-p", "sky_threshold:=0.6"])  # given at start: stays too
    assert set_parameters(ros, {"model": "mono"})[0].successful
    assert get_parameters(ros, ["sky_threshold"])["sky_threshold"][1] == pytest.approx(0.6)


def test_the_mask_threshold_is_the_models_own_until_set(ros, start_node):
    """mask.threshold, like sky_threshold, is the model file's no-harm point while nobody set
    it, and follows a model change; a value set stays."""
    from sky_filter_ros.filter import model
    from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH, MONO_MODEL_PATH

    default_t = model.load(DEFAULT_MODEL_PATH).mask_operating_threshold
    mono_t = model.load(MONO_MODEL_PATH).mask_operating_threshold
    assert abs(default_t - mono_t) > 0.01  # the shipped masks differ, or this proves nothing
    start_node()

    def mask_threshold() -> float:
        return get_parameters(ros, ["mask.threshold"])["mask.threshold"][1]

    assert mask_threshold() == pytest.approx(default_t)
    assert set_parameters(ros, {"model": "mono"})[0].successful
    assert mask_threshold() == pytest.approx(mono_t)
    assert set_parameters(ros, {"mask.threshold": 0.6})[0].successful
    assert set_parameters(ros, {"model": "default"})[0].successful
    assert mask_threshold() == pytest.approx(0.6)


def test_settings_the_model_fixes_are_refused_with_the_reason(ros, start_node):
    node = start_node()
    r = set_parameters(ros, {"orb.patch_size": 15})[0]
    assert not r.successful and "fixed by the model" in r.reason, r.reason
    node.stop()
    for args, reason in ((["-p", "orb.score_type:=fast"], "orb.score_type is fixed by the model"),
                         (["-p", "model_path:=x.joblib"], "model_path is now 'model'")):
        node = start_node(args, ready=False)
        assert node.proc.wait(20) == 1, node.output()
        assert reason in node.output(), node.output()


def test_auto_field_of_view_is_voted_on_logged_and_doubted(ros, start_node):
    """A glare first frame gives the all-sky imager a circle 20 px too large; the vote over
    the next frames replaces it, the node says so, and warns that auto is uncertain here."""
    frames = {row["stem"][-3:]: load_sample(row)[0] for row in sample_rows()
              if row["source"] == "wsiseg_allsky"}
    node = start_node(["-p", "orb.n_features:=300"])
    sender = FrameSender(ros)
    diagnostics = Collector(ros, DiagnosticArray, "/diagnostics")
    assert sender.wait_connected(), node.output()
    sender.send(image_msg(frames["001"], 7000))
    first = f"field of view of 480x450 frames: {detect_fov(frames['001']).describe()}"
    assert node.wait_for_line(first), node.output()
    for i in range(VOTE_EVERY * (VOTES - 1)):  # resent frames only count more
        sender.send(image_msg(frames["051"], 7001 + i))
    voted = f"field of view of 480x450 frames: {detect_fov(frames['051']).describe()}"
    assert node.wait_for_line(voted), node.output()
    assert node.wait_for_line("auto field of view of 480x450 frames is uncertain (circles up to")
    assert sum("is uncertain" in line for line in node.lines) == 1

    def doubted(msg) -> bool:
        values = {kv.key: kv.value for s in msg.status for kv in s.values}
        return values.get("field_of_view_uncertain", "").startswith("circles up to") and \
            msg.status[0].message == "auto field of view uncertain: set fov.mode"
    assert diagnostics.wait(doubted, timeout=5.0) is not None, node.output()


# (section key, node's full name, whether rcl applies it): each checked against the real node
# (a section setting sky_threshold, the node's log of its threshold) when this table was written
RCL_MATCHES = [("sky_filter", "/sky_filter", True), ("sky_filter", "/test/sky_filter", False),
               ("/**", "/test/sky_filter", True), ("**", "/a/b/sky_filter", True),
               ("/**/sky_filter", "/test/sky_filter", True),
               ("/**/sky_filter", "/sky_filter", True),
               ("/*/sky_filter", "/test/sky_filter", True),
               ("/*/sky_filter", "/sky_filter", False),
               ("/*/sky_filter", "/a/b/sky_filter", False),
               ("/test/*", "/test/sky_filter", True),
               ("/other/sky_filter", "/test/sky_filter", False),
               ("/test/sky_filter", "/test/sky_filter", True)]


@pytest.mark.parametrize(("key", "name", "applied"), RCL_MATCHES)
def test_parameter_file_sections_match_as_rcl_matches(key, name, applied):
    assert parameters.applies_to(key, name) is applied


@pytest.mark.parametrize(("names", "reported"), [
    (["sky_treshold", "sky_threshold", "use_sim_time"], [("sky_treshold", "sky_threshold")]),
    (["fov.radious", "mask.keypoint_vote"], [("fov.radious", "fov.radius"),
                                             ("mask.keypoint_vote", "mask.keypoint_votes")]),
    (["orb.foo", "qos.durability"], [("orb.foo", None), ("qos.durability", None)]),
    # other nodes' parameters in a file keyed /**, and rclpy's own
    (["frame_rate", "camera_name", "qos_overrides./parameter_events.publisher.depth",
      "start_type_description_service"], []),
])
def test_misspelt_parameter_names_are_found_with_the_one_meant(names, reported):
    assert parameters.misspelt(names) == reported


def test_sections_that_name_the_node_but_do_not_apply_are_found(tmp_path):
    path = tmp_path / "p.yaml"
    path.write_text("sky_filter:\n  ros__parameters:\n    sky_threshold: 0.7\n"
                    "/**:\n  ros__parameters:\n    orb:\n      n_features: 900\n"
                    "camera_driver:\n  ros__parameters:\n    fps: 30\n")
    assert parameters.sections_not_applied(path, "/test/sky_filter") == ["sky_filter"]
    assert parameters.sections_not_applied(path, "/sky_filter") == []
    assert parameters.sections_not_applied(tmp_path / "missing.yaml", "/sky_filter") == []
    # the bag tools (one node, no namespace) read the section for the node at the root, else
    # the first for a node of its name in a namespace
    assert parameters.read_yaml(path)["sky_threshold"] == 0.7
    namespaced = tmp_path / "front.yaml"
    namespaced.write_text("/front/sky_filter:\n  ros__parameters:\n    sky_threshold: 0.6\n"
                          "camera_driver:\n  ros__parameters:\n    fps: 30\n")
    assert parameters.read_yaml(namespaced) == {"sky_threshold": 0.6}
    with pytest.raises(SettingsError, match="no ros__parameters for node 'other'"):
        parameters.read_yaml(namespaced, node_name="other")
    assert params_files(["node", "--ros-args", "-r", "__ns:=/a", "--params-file", "x.yaml",
                         "--", "--params-file", "not_ros.yaml"]) == ["x.yaml"]


def test_shipped_yaml_applies_in_a_namespace_and_a_section_that_does_not_is_named(
        start_node, tmp_path):
    shipped = (ROOT / "config" / "sky_filter.yaml").read_text()
    assert "\n  ros__parameters:\n" in shipped
    edited = tmp_path / "shipped_edited.yaml"
    edited.write_text(shipped.replace("\n  ros__parameters:\n",
                                      "\n  ros__parameters:\n    sky_threshold: 0.73\n", 1))
    node = start_node(["--params-file", str(edited)])  # in /test, as every test node
    assert "(threshold 0.73)" in node.output(), node.output()
    root_keyed = tmp_path / "root_keyed.yaml"
    root_keyed.write_text("sky_filter:\n  ros__parameters:\n    sky_threshold: 0.73\n")
    node = start_node(["--params-file", str(root_keyed)])
    assert f"parameters file {root_keyed}: its section 'sky_filter' is not applied to this " \
           "node /test/sky_filter" in node.output(), node.output()
    assert f"(threshold {SkyFilter.load().settings.sky_threshold:.2f})" in node.output()
