"""Bad input, overload, bursts of parameter changes: the node keeps going and keeps count."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import cv2
import pytest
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
    image_msg,
    set_parameters,
)
from sensor_msgs.msg import CompressedImage, Image, PointCloud2

from sky_filter_ros import image_conversion, keypoint_cloud
from sky_filter_ros.features import OrbSettings
from sky_filter_ros.node import SkyFilterNode
from sky_filter_ros.pipeline import SkyFilter

ENCODINGS = list(image_conversion.ENCODINGS) + ["yuv422", "32FC1", "", "rgb16", "bgr8 "]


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
    before = fuzz_node.counts.copy()
    fuzz_node.process(msg, False)  # must not raise
    fuzz_node.process(CompressedImage(format="jpeg", data=compressed), True)
    after = fuzz_node.counts
    handled = sum(after.values()) - sum(before.values())
    assert handled >= 2  # each message was either processed or dropped with a counted reason
    assert after["dropped_internal_error"] == 0


def test_fuzzed_node_then_processes_a_good_frame(fuzz_node, fisheye_frames):
    image = fisheye_frames[0][0]
    before = fuzz_node.counts["processed"]
    fuzz_node.process(image_msg(image, 5), False)
    assert fuzz_node.counts["processed"] == before + 1
    assert fuzz_node._last_kept == SkyFilter.load().process(image).n_kept
    kinds = [k for k in fuzz_node.counts if k.startswith("dropped_")]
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


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmRSS")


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
            memory.append(_rss_mb(node.proc.pid))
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
    # memory does not grow: the last third no higher than the first third + 10%
    third = len(memory) // 3
    assert max(memory[-third:]) <= max(memory[:third]) * 1.10, memory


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
            future = client.call_async(SetParametersAtomically.Request(parameters=[
                ParameterMsg(name="sky_threshold", value=_value(thr)),
                ParameterMsg(name="orb.n_features", value=_value(n))]))
            end = time.monotonic() + 5
            while not future.done() and time.monotonic() < end:
                time.sleep(0.002)
            assert future.done() and future.result().result.successful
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

    from sky_filter_ros import parameters

    before = fuzz_node.filter
    for spec in parameters.SPECS:
        for value in _bad_values(spec):
            result = fuzz_node.set_parameters([Parameter(spec.name, value=value)])[0]
            assert not result.successful, (spec.name, value)
            assert result.reason, (spec.name, value)
        if spec.read_only:
            value = not spec.default if spec.type is bool else spec.default
            result = fuzz_node.set_parameters([Parameter(spec.name, value=value)])[0]
            assert not result.successful and result.reason
    assert fuzz_node.filter is before  # nothing was applied
    ok = fuzz_node.set_parameters([Parameter("orb.n_features", value=1500)])[0]
    assert ok.successful and fuzz_node.filter.settings.orb.n_features == 1500
