"""The ROS 2 node: messages in, SkyFilter, messages out. Glue only.

Threading: the subscription callback only stores the newest frame (an older unprocessed frame is
dropped and counted); a worker thread processes frames, so the executor stays free to answer
parameter services and to count arrivals however slow a frame is. A parameter change builds a
whole new SkyFilter in the set-parameters callback and swaps it in one assignment: a frame runs
with the old configuration or the new one, never half of each.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image, PointCloud2, PointField

from . import frame_outputs, image_conversion, model, parameters
from .features import FeatureError
from .pipeline import DEFAULT_MODEL_PATH, SkyFilter

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
MESSAGE_TYPES = frame_outputs.MessageTypes(Image, PointCloud2, PointField)
WARN_EVERY_S = 5.0


def _descriptor(spec: parameters.Spec) -> ParameterDescriptor:
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.type], read_only=spec.read_only,
                            description=spec.description)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.low is not None and spec.type is int:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=0)]
    elif spec.low is not None and spec.type is float:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                     to_value=float(spec.high), step=0.0)]
    return d


class SkyFilterNode(Node):
    def __init__(self, **kwargs: Any) -> None:
        super().__init__(parameters.NODE_NAME, **kwargs)
        started = time.perf_counter()
        path_spec = parameters.SPEC_BY_NAME["model_path"]
        model_path = self.declare_parameter("model_path", "", _descriptor(path_spec)).value
        self.filter = SkyFilter.load(model_path or None)  # raises ModelError: refuse to start
        load_ms = (time.perf_counter() - started) * 1e3
        default_threshold = float(self.filter.settings.sky_threshold)
        for spec in parameters.SPECS:
            if spec.name == "model_path":
                continue
            default = default_threshold if spec.default is None else spec.default
            self.declare_parameter(spec.name, default, _descriptor(spec))
        self.filter = self._build_filter(self._values(), None)
        self.publish_sky = bool(self.get_parameter("publish_sky_keypoints").value)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.pub_keypoints = self.create_publisher(PointCloud2, "~/keypoints", 10)
        self.pub_sky = self.create_publisher(PointCloud2, "~/sky_keypoints", 10)
        self.pub_debug = self.create_publisher(Image, "~/debug_image", 2)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        qos = qos_profile_sensor_data
        depth = int(self.get_parameter("qos.depth").value)
        if self.get_parameter("qos.reliable").value:
            qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        else:
            qos = QoSProfile(depth=depth, reliability=qos.reliability, durability=qos.durability,
                             history=qos.history)
        if self.get_parameter("input.compressed").value:
            self.create_subscription(CompressedImage, "image/compressed", self._on_compressed, qos)
        else:
            self.create_subscription(Image, "image", self._on_image, qos)

        self.counts: Counter[str] = Counter()
        self._last_warning: dict[str, float] = {}
        self._times_ms: deque[float] = deque(maxlen=300)
        self._stamps: deque[float] = deque(maxlen=300)
        self._last_kept = self._last_removed = 0
        self._pending: tuple[Any, bool] | None = None
        self._cv = threading.Condition()
        self._running = True
        self._worker = threading.Thread(target=self._work, name="sky_filter_worker", daemon=True)
        self._worker.start()
        self.create_timer(1.0, self._publish_diagnostics)
        self._last_log = time.monotonic()
        self.get_logger().info(
            f"model {self.filter.model.model_id} loaded from {self.filter.model_path} in "
            f"{load_ms:.0f} ms (threshold {self.filter.settings.sky_threshold:.2f}); ready in "
            f"{(time.perf_counter() - started) * 1e3:.0f} ms")

    # ---- parameters ---------------------------------------------------------------------
    def _values(self) -> dict[str, Any]:
        return {s.name: self.get_parameter(s.name).value for s in parameters.SPECS}

    def _build_filter(self, values: dict[str, Any], current: SkyFilter | None) -> SkyFilter:
        """A SkyFilter for these parameter values (loading another model file if it changed)."""
        base = current or self.filter
        settings = parameters.filter_settings(
            {k: v for k, v in values.items() if k != "model_path"},
            default_threshold=base.model.operating_threshold)
        resolved = str(values["model_path"] or DEFAULT_MODEL_PATH)
        if resolved != base.model_path:
            return base.reconfigure(settings, model_file=model.load(resolved), model_path=resolved)
        return base.reconfigure(settings)

    def _on_set_parameters(self, params: list[rclpy.parameter.Parameter]) -> SetParametersResult:
        values = self._values()
        for p in params:
            if p.name not in parameters.SPEC_BY_NAME:
                return SetParametersResult(successful=False, reason=f"unknown parameter {p.name}")
            values[p.name] = p.value
        reason = parameters.check_all(values)
        if reason is None:
            try:
                new_filter = self._build_filter(values, self.filter)
            except (FeatureError, model.ModelError) as exc:
                reason = str(exc)
        if reason is not None:
            self.get_logger().warning(f"parameter change refused: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        self.filter = new_filter  # one assignment: the next frame sees all of it
        self.publish_sky = bool(values["publish_sky_keypoints"])
        return SetParametersResult(successful=True)

    # ---- input --------------------------------------------------------------------------
    def _offer(self, msg: Any, compressed: bool) -> None:
        with self._cv:
            self.counts["received"] += 1
            if self._pending is not None:
                self.counts["dropped_backlog"] += 1
            self._pending = (msg, compressed)
            self._cv.notify()

    def _on_image(self, msg: Image) -> None:
        self._offer(msg, False)

    def _on_compressed(self, msg: CompressedImage) -> None:
        self._offer(msg, True)

    def _reject(self, kind: str, message: str) -> None:
        self.counts[f"dropped_{kind}"] += 1
        now = time.monotonic()
        if now - self._last_warning.get(kind, -1e9) >= WARN_EVERY_S:
            self._last_warning[kind] = now
            self.get_logger().warning(f"frame dropped ({kind}): {message} "
                                      f"[{self.counts[f'dropped_{kind}']} so far]")

    # ---- processing ---------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._cv:
                while self._running and self._pending is None:
                    self._cv.wait(0.5)
                if not self._running:
                    return
                msg, compressed = self._pending
                self._pending = None
            try:
                self.process(msg, compressed)
            except Exception as exc:  # never let one frame kill the worker
                self._reject("internal_error", f"{type(exc).__name__}: {exc}")

    def process(self, msg: Any, compressed: bool) -> None:
        f = self.filter  # one configuration for the whole frame
        t0 = time.perf_counter()
        try:
            image = image_conversion.message_to_array(msg, compressed,
                                                      f.settings.max_image_pixels)
            result = f.process(image)
        except image_conversion.ImageError as exc:
            self._reject(exc.kind, str(exc))
            return
        except FeatureError as exc:
            self._reject("bad_image", str(exc))
            return
        cloud, sky = frame_outputs.keypoint_clouds(MESSAGE_TYPES, msg.header, result,
                                                   self.publish_sky)
        self.pub_keypoints.publish(cloud)
        if sky is not None:
            self.pub_sky.publish(sky)
        ms = (time.perf_counter() - t0) * 1e3
        if self.pub_debug.get_subscription_count() > 0:  # drawn only when someone looks
            self.pub_debug.publish(frame_outputs.debug_image(MESSAGE_TYPES, msg.header, image,
                                                             result, ms))
            self.counts["debug_images"] += 1
        self.counts["processed"] += 1
        self._times_ms.append(ms)
        self._stamps.append(time.monotonic())
        self._last_kept, self._last_removed = result.n_kept, result.n_sky
        self.counts["kept_total"] += result.n_kept
        self.counts["removed_total"] += result.n_sky
        self._maybe_log()

    # ---- reporting ----------------------------------------------------------------------
    def _rate_hz(self) -> float:
        if len(self._stamps) < 2 or self._stamps[-1] == self._stamps[0]:
            return 0.0
        return (len(self._stamps) - 1) / (self._stamps[-1] - self._stamps[0])

    def _maybe_log(self) -> None:
        now = time.monotonic()
        if now - self._last_log < 5.0:
            return
        self._last_log = now
        times = np.asarray(self._times_ms)
        self.get_logger().info(
            f"{self.counts['processed']} frames, {self._rate_hz():.1f} Hz, "
            f"{np.median(times):.1f} ms median; last frame kept {self._last_kept}, removed "
            f"{self._last_removed}; dropped {self.dropped_total()}")

    def dropped_total(self) -> int:
        return sum(v for k, v in self.counts.items() if k.startswith("dropped_"))

    def _publish_diagnostics(self) -> None:
        times = np.asarray(self._times_ms) if self._times_ms else np.zeros(1)
        status = DiagnosticStatus(name=f"{self.get_name()}: sky filter", hardware_id="",
                                  level=DiagnosticStatus.OK, message="ok")
        if self.counts["processed"] == 0:
            status.level, status.message = DiagnosticStatus.WARN, "no frame processed yet"
        elif any(k.startswith("dropped_") and k != "dropped_backlog" for k in self.counts):
            status.level, status.message = DiagnosticStatus.WARN, "bad frames dropped"
        values = {
            "frequency_hz": f"{self._rate_hz():.2f}",
            "processing_ms_median": f"{np.median(times):.2f}",
            "processing_ms_p95": f"{np.percentile(times, 95):.2f}",
            "keypoints_kept_last": str(self._last_kept),
            "keypoints_removed_last": str(self._last_removed),
            "sky_threshold": f"{self.filter.settings.sky_threshold:.3f}",
            "model_id": self.filter.model.model_id,
            "frames_dropped": str(self.dropped_total()),
            **{k: str(v) for k, v in sorted(self.counts.items())},
        }
        status.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(msg)

    def stop(self) -> None:
        with self._cv:
            self._running = False
            self._cv.notify()
        self._worker.join(timeout=2.0)


def main(args: list[str] | None = None) -> int:
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = SkyFilterNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except model.ModelError as exc:
        rclpy.logging.get_logger(parameters.NODE_NAME).fatal(f"cannot start: {exc}")
        code = 1
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    raise SystemExit(main())
