"""Bad input, overload, bursts of parameter changes: the node keeps going and keeps count."""

from __future__ import annotations

import threading
import time

import cv2
import pytest
from helpers import growth_beside_steps, rss_mb
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.qos import qos_profile_sensor_data
from ros_helpers import (
    NODE,
    Collector,
    FrameSender,
    ParameterClient,
    _value,
    call_service,
    image_msg,
    set_parameters,
)
from sensor_msgs.msg import CompressedImage, Image, PointCloud2

from sky_filter_ros.filter.features import OrbSettings
from sky_filter_ros.filter.pipeline import SkyFilter
from sky_filter_ros.ros.messages import image_conversion, keypoint_cloud
from sky_filter_ros.ros.node import SkyFilterNode

ENCODINGS = list(image_conversion.ENCODINGS) + ["nv24", "32FC1", "", "rgb32", "bgr8 "]


@pytest.fixture(scope="module")
def fuzz_node(ros_executor):
    node = SkyFilterNode(namespace="/fuzz")
    yield node
    node.stop()
    node.destroy_node()


@st.composite
def random_image(draw):
    msg = Image()
    msg.encoding = draw(st.sampled_from(ENCODINGS))
    msg.height = draw(st.integers(0, 70))
    msg.width = draw(st.integers(0, 70))
    msg.step = draw(st.integers(0, 300))
    msg.is_bigendian = draw(st.integers(0, 1))
    msg.data = draw(st.binary(max_size=draw(st.integers(0, 15000))))
    if draw(st.booleans()):  # sometimes huge, beyond max_image_pixels
        msg.height, msg.width = 50_000, 50_000
    return msg


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(msg=random_image(), compressed=st.binary(max_size=400))
def test_random_messages_never_escape_a_callback(fuzz_node, msg, compressed):
    before = fuzz_node.stats.snapshot().counts
    fuzz_node.process(msg, False)  # must not raise
    fuzz_node.process(CompressedImage(format="jpeg", data=compressed), True)
    after = fuzz_node.stats.snapshot().counts

    def outcomes(counts):  # processed or dropped with a counted reason
        return counts.get("processed", 0) + sum(v for k, v in counts.items()
                                                if k.startswith("dropped_"))
    assert outcomes(after) - outcomes(before) == 2
    assert after.get("dropped_internal_error", 0) == 0


def test_fuzzed_node_then_processes_a_good_frame(fuzz_node, fisheye_frames):
    image = fisheye_frames[0][0]
    before = fuzz_node.stats.snapshot().counts.get("processed", 0)
    fuzz_node.process(image_msg(image, 5), False)
    snap = fuzz_node.stats.snapshot()
    assert snap.counts["processed"] == before + 1
    assert snap.last_kept == SkyFilter.load().process(image).n_kept
    kinds = [k for k in snap.counts if k.startswith("dropped_")]
    assert {"dropped_unknown_encoding", "dropped_short_data", "dropped_zero_size",
            "dropped_too_large", "dropped_corrupt_compressed"} <= set(kinds)


def test_one_throttled_warning_per_kind(ros, start_node, fisheye_frames):
    node = start_node()
    sender = FrameSender(ros)
    assert sender.wait_connected()
    bad = image_msg(fisheye_frames[0][0], 1)
    bad.encoding = "nv12_unknown"
    short = image_msg(fisheye_frames[0][0], 2)
    short.data = b"\x01\x02"
    t0 = time.monotonic()
    for _ in range(40):
        sender.pub.publish(bad)
        time.sleep(0.01)
        sender.pub.publish(short)
        time.sleep(0.01)
    sender.send(image_msg(fisheye_frames[0][0], 3))
    allowed = 1 + int((time.monotonic() - t0) // 5.0)  # one warning per kind per 5 s
    text = node.output()
    for kind in ("unknown_encoding", "short_data"):
        assert 1 <= text.count(f"frame dropped ({kind})") <= allowed, text


@pytest.mark.slow
def test_overload_keeps_the_node_responsive(ros, start_node, fisheye_frames):
    """1280x966 frames at 60 Hz for 30 s into a node that processes slower than that."""
    node = start_node()
    pub = ros.create_publisher(Image, "/test/image", qos_profile_sensor_data)
    clouds = Collector(ros, PointCloud2, f"{NODE}/keypoints")
    frames = [image_msg(cv2.resize(im, (1280, 966)), 0) for im, _ in fisheye_frames]
    deadline = time.monotonic() + 15
    while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    stop = threading.Event()
    sent_at: dict[int, float] = {}

    def publish() -> None:
        i, t0 = 0, time.monotonic()
        while not stop.is_set():
            msg = frames[i % len(frames)]
            msg.header.stamp.sec, msg.header.stamp.nanosec = i, 0
            sent_at[i] = time.monotonic()
            pub.publish(msg)
            i += 1
            time.sleep(max(0.0, t0 + i / 60.0 - time.monotonic()))

    params = ParameterClient(ros)
    assert params.set({"sky_threshold": 0.5})[0].successful  # discovered before the flood
    thread = threading.Thread(target=publish, daemon=True)
    thread.start()
    latencies, memory = [], []
    try:
        t_end = time.monotonic() + 30
        while time.monotonic() < t_end:
            t = time.monotonic()
            assert params.set({"sky_threshold": 0.5})[0].successful
            latencies.append(time.monotonic() - t)
            memory.append(rss_mb(node.proc.pid))
            time.sleep(1.0)
    finally:
        stop.set()
        thread.join(2)
        params.close()
    received = list(clouds.messages)
    sent = len(sent_at)
    assert sent > 1500
    assert 0 < len(received) < sent  # it could not keep up, so it dropped
    # it works on the newest frame: outputs arrive in order and never lag far behind
    stamps = [m.header.stamp.sec for m in received]
    assert stamps == sorted(stamps)
    assert max(stamps) > sent - 60
    assert max(latencies) < 0.2, latencies
    # memory stays bounded: frames it cannot take are dropped, not queued. Its level swings by
    # a frame buffer from second to second, while the machine is busy the subscription's queue
    # (qos.depth 5) fills with frames waiting for the worker (seen in CI: +19 MB for a few
    # seconds), and the allocator grows in single steps of several MB at no fixed second (seen
    # in CI: one step of 7.7 MB, 2.2 frames, at 20 s, then flat). So after the first third the
    # growth beside its two largest steps is held within two frames (a queue that kept the
    # dropped frames would grow by 60 a second), and its peak within the queue and two frames
    # of the first third's peak
    frame_mb = frames[0].step * frames[0].height / 2**20
    third = len(memory) // 3
    before = max(memory[:third])
    assert growth_beside_steps(dict(enumerate(memory)), after=third) <= 2 * frame_mb, memory
    assert max(memory[-third:]) <= before + (5 + 2) * frame_mb, memory


def test_burst_of_atomic_parameter_changes_never_half_applies(ros, start_node, fisheye_frames):
    start_node()
    sender = FrameSender(ros)
    assert sender.wait_connected()
    image = fisheye_frames[0][0]
    reference = SkyFilter.load()
    configs = [(0.3, 600), (0.8, 1500)]
    outcome = {}
    for thr in (0.3, 0.8):
        for n in (600, 1500):
            outcome[(thr, n)] = reference.reconfigure(
                sky_threshold=thr, orb=OrbSettings(n_features=n)).process(image).n_kept
    assert len(set(outcome.values())) == 4  # every mix would be visible
    client = ros.create_client(SetParametersAtomically, f"{NODE}/set_parameters_atomically")
    assert client.wait_for_service(timeout_sec=10)
    stop = threading.Event()

    def flood() -> None:
        i = 0
        while not stop.is_set():
            msg = image_msg(image, 9000 + i)
            sender.pub.publish(msg)
            i += 1
            time.sleep(0.03)

    thread = threading.Thread(target=flood, daemon=True)
    thread.start()
    try:
        for k in range(100):
            thr, n = configs[k % 2]
            answer = call_service(client, SetParametersAtomically.Request(parameters=[
                ParameterMsg(name="sky_threshold", value=_value(thr)),
                ParameterMsg(name="orb.n_features", value=_value(n))]), 5.0,
                "set_parameters_atomically")
            assert answer.result.successful
            time.sleep(0.01)
    finally:
        stop.set()
        thread.join(2)
        ros.destroy_client(client)
    time.sleep(1.0)
    counts = [len(keypoint_cloud.decode(m)) for m in sender.keypoints.messages]
    assert len(counts) > 20
    allowed = {outcome[c] for c in configs} | {reference.process(image).n_kept}
    assert set(counts) <= allowed, (set(counts), outcome)
    assert set_parameters(ros, {"sky_threshold": 0.3})[0].successful


def _bad_values(spec):
    wrong_type = "text" if spec.type is not str else 3
    if spec.type is bool:
        wrong_type = "yes"
    out = [wrong_type]
    if spec.low is not None:
        below = spec.low - (1 if spec.type is int else 0.5)
        above = spec.high + (1 if spec.type is int else 0.5)
        out += [spec.type(below), spec.type(above)]
    if spec.choices:
        out.append("not_a_choice")
    return out


def test_every_parameter_refuses_out_of_range_and_wrong_type(fuzz_node):
    from rclpy.parameter import Parameter

    from sky_filter_ros.settings import parameters

    before = fuzz_node.config
    for spec in parameters.SPECS:
        for value in _bad_values(spec):
            result = fuzz_node.set_parameters([Parameter(spec.name, value=value)])[0]
            assert not result.successful, (spec.name, value)
            assert result.reason, (spec.name, value)
        if spec.read_only:
            value = not spec.default if spec.type is bool else spec.default
            result = fuzz_node.set_parameters([Parameter(spec.name, value=value)])[0]
            assert not result.successful and result.reason
    assert fuzz_node.config is before  # nothing was applied
    ok = fuzz_node.set_parameters([Parameter("orb.n_features", value=1500)])[0]
    assert ok.successful and fuzz_node.config.filter.settings.orb.n_features == 1500


def test_diagnostics_survive_new_drop_kinds_racing_them(fuzz_node, fisheye_frames):
    """The worker adds a counter the first time a frame of a new kind is dropped, while the
    diagnostics timer reports every counter: before the counters took one lock, this raised
    "dictionary changed size during iteration" within a few hundred drops (which ends
    rclpy.spin, and the node). The switch interval is shortened so that the two threads
    interleave at every few bytecodes."""
    import sys

    from rclpy.logging import LoggingSeverity

    small = image_msg(cv2.resize(fisheye_frames[0][0], (200, 200)), 7)
    fuzz_node.get_logger().set_level(LoggingSeverity.ERROR)  # 3000 first-of-a-kind warnings
    errors: list[BaseException] = []
    stop = threading.Event()

    def diagnostics_timer() -> None:
        while not stop.is_set():
            try:
                fuzz_node._publish_diagnostics()
            except Exception as exc:  # noqa: BLE001 - the failure under test
                errors.append(exc)
                return

    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    timer = threading.Thread(target=diagnostics_timer)
    timer.start()
    processed_before = fuzz_node.stats.snapshot().counts.get("processed", 0)
    try:
        for i in range(3000):
            fuzz_node._reject(f"race_kind_{i}", "a kind of its own")
            if i % 100 == 0:
                fuzz_node.process(small, False)
            if errors:
                break
    finally:
        stop.set()
        timer.join()
        sys.setswitchinterval(interval)
        fuzz_node.get_logger().set_level(LoggingSeverity.INFO)
    assert not errors, errors
    counts = fuzz_node.stats.snapshot().counts
    assert all(counts[f"dropped_race_kind_{i}"] == 1 for i in range(3000))
    assert counts["processed"] == processed_before + 30
