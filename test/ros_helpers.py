"""Test-side DDS helpers: a publisher of frames, collectors of the node's outputs, parameters."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.parameter import parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image, PointCloud2

from sky_filter_ros.ros.messages import image_conversion

NODE = "/test/sky_filter"


class Collector:
    """Keeps every message of a topic; waits for one that satisfies a predicate."""

    def __init__(self, node, msg_type, topic: str) -> None:
        self.messages: list[Any] = []
        self._lock = threading.Lock()
        qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = node.create_subscription(msg_type, topic, self._on, qos)

    def _on(self, msg) -> None:
        with self._lock:
            self.messages.append(msg)

    def find(self, predicate) -> Any | None:
        with self._lock:
            for m in self.messages:
                if predicate(m):
                    return m
        return None

    def wait(self, predicate, timeout: float = 10.0) -> Any | None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.find(predicate)
            if m is not None:
                return m
            time.sleep(0.02)
        return None


def stamped(msg, sec: int, frame_id: str = "fisheye_optical"):
    msg.header.stamp.sec = sec
    msg.header.stamp.nanosec = 123
    msg.header.frame_id = frame_id
    return msg


def image_msg(image: np.ndarray, sec: int, encoding: str | None = None) -> Image:
    return stamped(image_conversion.fill_image(Image(), image, encoding), sec)


class FrameSender:
    """Publishes frames to /test/image and waits until the node's output for that stamp is seen.

    Sensor-data QoS is best effort, so a frame is sent again until its output arrives.
    """

    def __init__(self, node) -> None:
        self.pub = node.create_publisher(Image, "/test/image", QoSProfile(depth=5))
        self.keypoints = Collector(node, PointCloud2, f"{NODE}/keypoints")

    def wait_connected(self, timeout: float = 15.0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.pub.get_subscription_count() > 0:
                return True
            time.sleep(0.05)
        return False

    def send(self, msg: Image, timeout: float = 15.0, collectors: tuple = ()) -> PointCloud2:
        sec = msg.header.stamp.sec
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            self.pub.publish(msg)
            got = self.keypoints.wait(lambda m: m.header.stamp.sec == sec, timeout=1.0)
            if got is not None and all(c.wait(lambda m: m.header.stamp.sec == sec, 2.0)
                                       for c in collectors):
                return got
        raise AssertionError(f"no keypoints for the frame stamped {sec}")


def _value(v) -> ParameterValue:
    if isinstance(v, bool):
        return ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=v)
    if isinstance(v, int):
        return ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=v)
    if isinstance(v, float):
        return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=v)
    return ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=str(v))


RESEND_AFTER = 2.0
"""Seconds without an answer before a request goes again. A node just restarted under the same
name is still in the graph as the old one, so ``wait_for_service`` passes at once, and a request
sent before the new server has matched the client is lost, not queued (CI, stop 37). Getting and
setting parameters are idempotent, so sending again is safe."""


def call_service(client, request, timeout: float, service: str) -> Any:
    """A service's response, the request sent again while none comes (the test's executor spins
    in its own thread)."""
    end = time.monotonic() + timeout
    while True:
        future = client.call_async(request)
        resend = min(end, time.monotonic() + RESEND_AFTER)
        while not future.done() and time.monotonic() < resend:
            time.sleep(0.002)
        if future.done():
            return future.result()
        client.remove_pending_request(future)
        assert time.monotonic() < end, f"{service} did not answer"


def get_parameters(node, names: list[str], timeout: float = 10.0) -> dict[str, tuple[int, Any]]:
    """The node's ``names`` by its standard GetParameters service: (ParameterType, value), the
    type as the node holds the parameter."""
    client = node.create_client(GetParameters, f"{NODE}/get_parameters")
    try:
        assert client.wait_for_service(timeout_sec=timeout), "get_parameters not found"
        values = call_service(client, GetParameters.Request(names=names), timeout,
                              "get_parameters").values
        return {n: (v.type, parameter_value_to_python(v))
                for n, v in zip(names, values, strict=True)}
    finally:
        node.destroy_client(client)


class ParameterClient:
    """A SetParameters client kept for many calls, so a call's time is the node's answer time,
    not the discovery of a new client."""

    def __init__(self, node, timeout: float = 10.0) -> None:
        self.node = node
        self.client = node.create_client(SetParameters, f"{NODE}/set_parameters")
        assert self.client.wait_for_service(timeout_sec=timeout), "set_parameters not found"

    def set(self, values: dict[str, Any], timeout: float = 10.0) -> list[Any]:
        request = SetParameters.Request(parameters=[Parameter(name=k, value=_value(v))
                                                    for k, v in values.items()])
        return list(call_service(self.client, request, timeout, "set_parameters").results)

    def close(self) -> None:
        self.node.destroy_client(self.client)


def set_parameters(node, values: dict[str, Any], timeout: float = 10.0) -> list[Any]:
    """Call the node's standard SetParameters service once; returns the SetParametersResults."""
    client = ParameterClient(node, timeout)
    try:
        return client.set(values, timeout)
    finally:
        client.close()
