"""The ROS 2 node: messages in, SkyFilter, messages out. Glue only.

Threading: the subscription callback only stores the newest frame (an older unprocessed frame is
dropped and counted); a worker thread processes frames, so the executor stays free to answer
parameter services and to count arrivals however slow a frame is. A parameter change builds a
whole new :class:`NodeConfig` (the SkyFilter and the output switches) in the set-parameters
callback and swaps it in one assignment: a frame runs with the old configuration or the new one,
never half of each. Counters and timings live in :class:`NodeStats`, behind one lock, because the
worker writes them while the diagnostics timer reads them.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from typing import Any

import cv2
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
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, PointCloud2, PointField

from sky_filter_ros import process_memory
from sky_filter_ros.errors import InputError, ModelError, SettingsError
from sky_filter_ros.filter import dense_mask, elevation, masked_image, model, patch_stats
from sky_filter_ros.filter.pipeline import SkyFilter
from sky_filter_ros.ros import rclpy_compat
from sky_filter_ros.ros.imu_reader import ImuReader
from sky_filter_ros.ros.messages import frame_outputs, image_conversion
from sky_filter_ros.ros.node_stats import BACKLOG, MISSED, NodeStats
from sky_filter_ros.ros.opencv_threads import OpenCvThreads
from sky_filter_ros.settings import parameters
from sky_filter_ros.settings.spec import Spec, coerced

_TYPES = {bool: ParameterType.PARAMETER_BOOL, int: ParameterType.PARAMETER_INTEGER,
          float: ParameterType.PARAMETER_DOUBLE, str: ParameterType.PARAMETER_STRING}
MESSAGE_TYPES = frame_outputs.MessageTypes(PointCloud2, PointField)
WARN_EVERY_S = 5.0
#: /diagnostics warns when more of the camera's recent frames than this never arrived
MISSED_WARN_SHARE = 0.2


def _share(value: float) -> str:
    """A share for /diagnostics: three decimals, or ``none yet``."""
    return "none yet" if value != value else f"{value:.3f}"  # NaN: nothing measured yet


def _descriptor(spec: Spec) -> ParameterDescriptor:
    d = ParameterDescriptor(name=spec.name, type=_TYPES[spec.type], read_only=spec.read_only,
                            description=spec.description)
    if spec.choices:
        d.additional_constraints = "one of: " + ", ".join(spec.choices)
    if spec.low is not None and spec.high is not None and spec.type is int:
        d.integer_range = [IntegerRange(from_value=int(spec.low), to_value=int(spec.high), step=0)]
    elif spec.low is not None and spec.high is not None and spec.type is float:
        d.floating_point_range = [FloatingPointRange(from_value=float(spec.low),
                                                     to_value=float(spec.high), step=0.0)]
    return d


@dataclass(frozen=True)
class NodeConfig:
    """What one frame is processed with; replaced whole, never changed in place."""

    filter: SkyFilter
    publish_sky: bool
    publish_image_masked: bool


def params_files(argv: list[str]) -> list[str]:
    """The ``--params-file`` arguments among the ROS arguments (launch passes its files so)."""
    files, in_ros_args = [], False
    for i, arg in enumerate(argv):
        if arg == "--ros-args":
            in_ros_args = True
        elif arg == "--":
            in_ros_args = False
        elif in_ros_args and arg == "--params-file" and i + 1 < len(argv):
            files.append(argv[i + 1])
    return files


class SkyFilterNode(Node):
    def __init__(self, argv: list[str] | None = None, **kwargs: Any) -> None:
        """``argv``: the process's arguments (default ``sys.argv``), read for parameter files
        whose sections name this node but do not apply to it."""
        super().__init__(parameters.NODE_NAME, **kwargs)
        started = time.perf_counter()
        fqn = self.get_fully_qualified_name()
        for path in params_files(sys.argv if argv is None else argv):
            for key in parameters.sections_not_applied(path, fqn):
                self.get_logger().warning(
                    f"parameters file {path}: its section {key!r} is not applied to this node "
                    f"{fqn} (ROS 2 matches the full name): key it '/**' or '{fqn}'")
        overrides = self._overrides()
        for name in overrides:
            reason = parameters.fixed_reason(name)
            if reason:
                raise SettingsError(f"parameter {reason}")
        for spec in parameters.SPECS:
            self._declare(spec, spec.default)
        # a threshold nobody gave follows the model (its own operating point), also when the
        # model changes at run time; one that was given stays (parameters.MODEL_OWNED)
        self._follows_model = {n for n in parameters.MODEL_OWNED if overrides.get(n) is None}
        self._appended: set[str] = set()  # set by _pre_set: the new model's own values added
        self._fixed_appended = False  # set by _pre_set: the new model's fixed ORB settings
        self._internal_set = False  # set while the node sets its own parameters
        # what ``model: auto`` chooses for: the kind of the frames last seen (colour at start)
        self._input_kind = "colour"
        self._auto_reason = ""
        for name, close in parameters.misspelt(overrides):
            self.get_logger().warning(
                f"parameter {name!r} was given, but this node has no such parameter and ignores "
                f"it" + (f": did you mean {close!r}?" if close else ""))
        self.config = self._config(self._values(), None, self._follows_model)
        load_ms = (time.perf_counter() - started) * 1e3  # the model is read by _config
        for spec in parameters.SHOWN_FIXED:  # what the model fixes, shown, never set
            self.declare_parameter(spec.name, parameters.fixed_values(self.config.filter.model)
                                   [spec.name], _descriptor(spec))
        if self._follows_model:  # the parameters show the thresholds in use
            self._set_own(self._model_values(self.config.filter.model))
        # the worker's thread count per frame: at auto one thread, OpenCV's pool on the
        # keypoint route once one thread falls behind the camera (opencv_threads.py)
        self._threads = OpenCvThreads(int(self.get_parameter("opencv_threads").value))
        self._threads_set: int | None = None  # what the worker last gave cv2.setNumThreads
        self._opencv_threads = 0  # in effect: cv2.getNumThreads(), shown in /diagnostics
        self._threads_for_route(with_keypoints=True)  # until the first frame says its route
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.pub_keypoints = self.create_publisher(PointCloud2, "~/keypoints", 10)
        self.pub_sky = self.create_publisher(PointCloud2, "~/sky_keypoints", 10)
        self.pub_debug = self.create_publisher(Image, "~/debug_image", 2)
        self.pub_mask = self.create_publisher(Image, "~/mask", 5)
        self.pub_ignore = self.create_publisher(Image, "~/ignore_mask", 5)
        self.pub_masked = self.create_publisher(Image, "~/image_masked", 2)
        self.pub_info = self.create_publisher(CameraInfo, "~/camera_info", 5)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        qos = qos_profile_sensor_data
        depth = int(self.get_parameter("qos.depth").value)
        if self.get_parameter("qos.reliable").value:
            qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        else:
            qos = QoSProfile(depth=depth, reliability=qos.reliability, durability=qos.durability,
                             history=qos.history)
        if self.get_parameter("input.compressed").value:
            images = self.create_subscription(CompressedImage, "image/compressed",
                                              self._on_compressed, qos)
        else:
            images = self.create_subscription(Image, "image", self._on_image, qos)
        # one status per camera: with a node per camera in namespaces of their own, a status
        # named by the node's name alone would be one entry for all of them in a monitor
        self._status_name = f"{fqn}: sky filter"
        self._camera = images.topic_name  # resolved: the camera topic after remapping
        # relayed as received (its header is the camera's), so consumers of ~/image_masked find
        # the calibration beside it
        self.create_subscription(CameraInfo, "camera_info", self._on_camera_info, qos)
        #: the latest calibration's (height, cy): a forward camera's horizon row
        self._principal: tuple[int, float] | None = None
        #: the latest calibration as a lens, and why there is none (camera.orientation: gravity)
        self._lens: elevation.Lens | None = None
        self._lens_problem = "no camera_info received yet"
        # up from the imu topic, subscribed only while camera.orientation is gravity
        self._gravity_lock = threading.Lock()
        self._gravity: elevation.GravityEstimate | None = None
        self._imu_sub: ImuReader | None = None
        self._gravity_missing = ""  # why the last frame had no horizon by gravity, if it had none
        self._follow_orientation()

        self.stats = NodeStats()
        self._last_warning: dict[str, float] = {}
        self._warned_input = False
        self._fov_logged: dict[tuple[int, int], str] = {}
        self._fov_warned: set[tuple[int, int]] = set()
        self._fov_doubt = ""  # why the last frame's auto field of view is uncertain, if it is
        self._pending: tuple[Any, bool] | None = None
        self._cv = threading.Condition()
        self._running = True
        self._worker = threading.Thread(target=self._work, name="sky_filter_worker", daemon=True)
        self._worker.start()
        self.create_timer(1.0, self._publish_diagnostics)
        self._last_log = time.monotonic()
        f = self.config.filter
        self.get_logger().info(
            f"model {f.model.model_id} loaded from {f.model_path} in "
            f"{load_ms:.0f} ms (threshold {f.settings.sky_threshold:.2f}); forests walked "
            f"{'in C' if model.WALK == 'compiled' else 'in numpy (the C walk is not built)'}, "
            f"patch statistics "
            f"{'in C' if patch_stats.IMPLEMENTATION == 'compiled' else 'in numpy (not built in C)'}"
            f", mask's full-size pass "
            f"{'in C' if dense_mask.FULL_SIZE_PASS == 'compiled' else 'in OpenCV (not built in C)'}"
            f", masked image blended "
            f"{'in C' if masked_image.BLEND == 'compiled' else 'in numpy (not built in C)'}; "
            f"ready in {(time.perf_counter() - started) * 1e3:.0f} ms")

    # ---- parameters ---------------------------------------------------------------------
    def _declare(self, spec: Spec, default: Any) -> Any:
        """Declare one parameter with its value from the command line or a parameter file, by
        the rules of every other reader of the settings (``settings.coerced``, ``Spec.check``):
        ``fov.radius: 640`` is taken as 640.0, where rclpy would refuse an integer for a double
        with a traceback, and a value of the wrong type or out of range refuses the start with
        its reason (SettingsError). rclpy keeps the values given for undeclared parameters in
        ``Node._parameter_overrides`` (:meth:`_overrides`); without them, rclpy's own
        refusal is reported the same way."""
        override = self._overrides().get(spec.name)
        if override is not None and override.value is not None:
            reason = spec.check(override.value)
            if reason:
                raise SettingsError(f"parameter {reason}")
            value = coerced(spec.type, override.value)
            return self.declare_parameter(spec.name, value, _descriptor(spec),
                                          ignore_override=True).value
        if default is None:  # sky_threshold: the model's own, set once the model is read
            default = 0.5
        try:
            return self.declare_parameter(spec.name, default, _descriptor(spec)).value
        except ParameterException as exc:
            raise SettingsError(f"parameter {spec.name}: {exc}") from exc

    def _overrides(self) -> dict[str, Parameter]:
        """The values given for parameters at start (command line, parameter files), declared
        or not: read through the one adapter of private rclpy API."""
        return rclpy_compat.parameter_overrides(self)

    def _pre_set(self, params: list[Parameter]) -> list[Parameter]:
        """Before a change is checked: ``ros2 param set /sky_filter fov.radius 640`` as at start
        (an integer for a double parameter is set as that double, before rclpy checks the type
        against the descriptor), and a new ``model`` brings its own threshold along while
        nobody has set one (rclpy then reports the threshold in use)."""
        out = []
        for p in params:
            spec = parameters.SPEC_BY_NAME.get(p.name)
            value = p.value if spec is None else coerced(spec.type, p.value)
            out.append(p if value is p.value else Parameter(p.name, value=value))
        names = {p.name for p in out}
        self._appended = set()
        self._fixed_appended = False
        if "model" not in names:
            return out
        choice = str(next(p.value for p in out if p.name == "model"))
        try:
            new = parameters.load_model(parameters.model_path(choice, self._input_kind))
        except ModelError:
            return out  # refused with its reason by _on_set_parameters
        out.extend(Parameter(k, value=v) for k, v in parameters.fixed_values(new).items())
        self._fixed_appended = True
        for name, value in self._model_values(new).items():
            if name not in names:
                out.append(Parameter(name, value=value))
                self._appended.add(name)
        return out

    def _model_values(self, model_file: Any) -> dict[str, float]:
        """The model's own values of the parameters that follow it (nobody set them)."""
        return {name: own(model_file) for name, own in parameters.MODEL_OWNED.items()
                if name in self._follows_model}

    def _set_own(self, values: dict[str, Any]) -> None:
        """Set parameters of the node's own accord (the threshold that follows the model)."""
        self._internal_set = True
        try:
            self.set_parameters([Parameter(k, value=v) for k, v in values.items()])
        finally:
            self._internal_set = False

    def _values(self) -> dict[str, Any]:
        return {s.name: self.get_parameter(s.name).value for s in parameters.SPECS}

    def _config(self, values: dict[str, Any], current: SkyFilter | None,
                from_model: set[str]) -> NodeConfig:
        """The configuration for these parameter values; raises, changing nothing, if invalid."""
        return NodeConfig(parameters.build_filter(values, current, self._input_kind,
                                                  from_model),
                          bool(values["publish_sky_keypoints"]),
                          bool(values["publish_image_masked"]))

    def _on_set_parameters(self, params: list[Parameter]) -> SetParametersResult:
        values = self._values()
        for p in params:
            fixed = parameters.fixed_reason(p.name)
            if fixed and not (self._fixed_appended or self._internal_set):
                return SetParametersResult(successful=False, reason=fixed)
            if fixed:
                continue  # the new model's own value, shown
            if p.name not in parameters.SPEC_BY_NAME:
                return SetParametersResult(successful=False, reason=f"unknown parameter {p.name}")
            values[p.name] = p.value
        names = {p.name for p in params}
        user_set = set() if self._internal_set else \
            (names & set(parameters.MODEL_OWNED)) - self._appended
        from_model = self._follows_model - user_set
        try:
            config = self._config(values, self.config.filter, from_model)
        except (SettingsError, ModelError) as exc:
            self.get_logger().warning(f"parameter change refused: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        self.config = config  # one assignment: the next frame sees all of it
        self._follows_model = from_model
        if "model" in names:
            f = config.filter
            whose = "the model's own" if "sky_threshold" in from_model else "as set"
            self.get_logger().info(
                f"model {f.model.model_id} from {f.model_path} (threshold "
                f"{f.settings.sky_threshold:.2f}, {whose}; mask.threshold "
                f"{f.settings.mask.threshold:.2f})")
        if "opencv_threads" in names:
            self._threads = OpenCvThreads(int(values["opencv_threads"]))  # auto starts afresh
            self._threads_set = None
            self._threads_for_route(with_keypoints=True)  # the next frame sets its route's
        if names & {"camera.orientation", "camera.imu_to_camera"}:
            self._follow_orientation()
        return SetParametersResult(successful=True)

    def _follow_orientation(self) -> None:
        """The imu topic is read only with ``camera.orientation: gravity`` (an IMU at hundreds
        of Hz costs a Python callback each); a new ``camera.imu_to_camera`` starts afresh."""
        camera = self.config.filter.settings.camera
        with self._gravity_lock:
            if camera.orientation != "gravity":
                self._gravity = None
            else:
                self._gravity = elevation.GravityEstimate(
                    elevation.rotation_from_text(camera.imu_to_camera))
        if camera.orientation == "gravity" and self._imu_sub is None:
            self._imu_sub = ImuReader(self, "imu", self._on_imu)
            self.get_logger().info(f"camera.orientation gravity: up from "
                                   f"{self._imu_sub.topic_name}, the lens from camera_info")
        elif camera.orientation != "gravity" and self._imu_sub is not None:
            self._imu_sub.close()
            self._imu_sub = None

    def _choose_for_input(self, kind: str, what: str) -> None:
        """``model: auto`` follows the frames: the mono model for greyscale ones (mono8,
        mono16), the default for colour; said in the log and in /diagnostics. Runs on the
        executor's thread, as parameter changes do, so it never races one."""
        if kind == self._input_kind or self.get_parameter("model").value != "auto":
            return
        previous, self._input_kind = self._input_kind, kind
        try:
            self.config = self._config(self._values(), self.config.filter,
                                       self._follows_model)
        except (SettingsError, ModelError) as exc:
            self._input_kind = previous
            self._warn_now_and_then("auto_model", f"model auto: cannot switch to the {kind} "
                                    f"model for {what} frames: {exc}")
            return
        f = self.config.filter
        self._auto_reason = f"{kind} model for {what} frames"
        self.get_logger().info(
            f"model auto: {what} frames, so the {kind} model {f.model.model_id} "
            f"(threshold {f.settings.sky_threshold:.2f}); set the model parameter to choose")
        shown: dict[str, Any] = parameters.fixed_values(f.model)
        shown.update(self._model_values(f.model))
        self._set_own(shown)

    # ---- input --------------------------------------------------------------------------
    def _offer(self, msg: Any, compressed: bool) -> None:
        stamp = msg.header.stamp
        with self._cv:
            self.stats.arrived(int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec))
            if self._pending is not None:
                self.stats.dropped("backlog")
            self._pending = (msg, compressed)
            self._cv.notify()

    def _on_image(self, msg: Image) -> None:
        self._choose_for_input(image_conversion.input_kind(msg, False), msg.encoding)
        self._offer(msg, False)

    def _on_compressed(self, msg: CompressedImage) -> None:
        self._choose_for_input(image_conversion.input_kind(msg, True),
                               image_conversion.frame_encoding(msg, True) or "compressed")
        self._offer(msg, True)

    def _on_camera_info(self, msg: CameraInfo) -> None:
        """Relay the calibration, and keep its principal point row for a forward camera's
        horizon (``camera.horizon_from_camera_info``); a K without focal length is none."""
        self.pub_info.publish(msg)
        fy, cy = float(msg.k[4]), float(msg.k[5])
        self._principal = (int(msg.height), cy) if fy > 0 and msg.height > 0 else None
        lens = elevation.Lens(int(msg.width), int(msg.height), float(msg.k[0]), fy,
                              float(msg.k[2]), cy, str(msg.distortion_model),
                              tuple(float(v) for v in msg.d))
        problem = lens.problem()
        self._lens, self._lens_problem = (None, problem) if problem else (lens, "")

    def _on_imu(self, msg: Imu) -> None:
        """One IMU reading: its orientation when the driver estimates one (REP-145: a first
        covariance of -1 says it does not), else its linear acceleration."""
        a = msg.linear_acceleration
        q = msg.orientation
        orientation = None if msg.orientation_covariance[0] == -1.0 else (q.x, q.y, q.z, q.w)
        with self._gravity_lock:
            if self._gravity is not None and not self._gravity.add(
                    time.monotonic(), (a.x, a.y, a.z), orientation):
                self.stats.add("imu_messages_without_direction")

    def _gravity_for_frame(self) -> elevation.Gravity | None:
        """The lens and up for this frame (camera.orientation: gravity), or None with the
        reason kept for /diagnostics and the log: then no horizon rule applies."""
        up = self._up_now()
        lens = self._lens
        if lens is None or up is None:
            topic = self._imu_sub.topic_name if self._imu_sub is not None else "imu"
            self._gravity_missing = self._lens_problem if lens is None else \
                f"no IMU reading on {topic} in the last {elevation.IMU_TIMEOUT_S:.1f} s"
            self.stats.add("frames_without_gravity")
            self._warn_now_and_then("gravity", f"camera.orientation gravity: "
                                    f"{self._gravity_missing}; no horizon rule for now")
            return None
        self._gravity_missing = ""
        return elevation.Gravity(lens, (float(up[0]), float(up[1]), float(up[2])))

    def _up_now(self) -> np.ndarray | None:
        """Up in the optical frame from the latest IMU readings, None when there is none."""
        with self._gravity_lock:
            return None if self._gravity is None else self._gravity.up(time.monotonic())

    def _principal_row(self, height: int) -> float | None:
        """cy for frames of this height (scaled from a calibration of another size: a
        binned or resized stream), None without a calibration."""
        principal = self._principal  # one read: the executor thread replaces it
        if principal is None:
            return None
        return principal[1] * height / principal[0]

    def _warn_now_and_then(self, key: str, message: str) -> None:
        """Warn about ``key`` at most once per WARN_EVERY_S (a bad stream repeats every frame)."""
        now = time.monotonic()
        if now - self._last_warning.get(key, -1e9) >= WARN_EVERY_S:
            self._last_warning[key] = now
            self.get_logger().warning(message)

    def _reject(self, kind: str, message: str) -> None:
        """Count a dropped frame and warn about its kind now and then."""
        so_far = self.stats.dropped(kind)
        self._warn_now_and_then(kind, f"frame dropped ({kind}): {message} [{so_far} so far]")

    # ---- processing ---------------------------------------------------------------------
    def _work(self) -> None:
        while True:
            with self._cv:
                while self._running and self._pending is None:
                    self._cv.wait(0.5)
                if not self._running:
                    return
                if self._pending is None:
                    continue
                msg, compressed = self._pending
                self._pending = None
            try:
                self.process(msg, compressed)
            except Exception as exc:  # never let one frame kill the worker
                self._reject("internal_error", f"{type(exc).__name__}: {exc}")

    def process(self, msg: Any, compressed: bool) -> None:
        config = self.config  # one configuration for the whole frame
        f = config.filter
        t0 = time.perf_counter()
        want_mask = self.pub_mask.get_subscription_count() > 0
        want_ignore = self.pub_ignore.get_subscription_count() > 0
        want_masked = (config.publish_image_masked
                       and self.pub_masked.get_subscription_count() > 0)
        with_mask = (want_mask or want_ignore or want_masked) and self._mask_possible(f)
        want_debug = self.pub_debug.get_subscription_count() > 0
        want_keypoints = self.pub_keypoints.get_subscription_count() > 0
        want_sky = config.publish_sky and self.pub_sky.get_subscription_count() > 0
        # pay only for what is read: with only mask readers, no ORB pass and no keypoint
        # classified (a frame nobody reads at all still runs the keypoint route, so that
        # /diagnostics shows the filter at work)
        with_keypoints = want_keypoints or want_sky or want_debug or not with_mask
        self._threads_for_route(with_keypoints)
        try:
            image, pixels, encoding = image_conversion.decode_message(
                msg, compressed, f.settings.max_image_pixels)
            self._check_input(image, f)
            gravity = (self._gravity_for_frame()
                       if f.settings.camera.orientation == "gravity" else None)
            result = f.process(image, with_mask=with_mask, with_keypoints=with_keypoints,
                               principal_row=self._principal_row(image.shape[0]),
                               gravity=gravity)
        except InputError as exc:
            self._reject(exc.kind, str(exc))
            return
        except SettingsError as exc:  # e.g. an fov.mask_file of another size than the frames
            self._reject("bad_settings", str(exc))
            return
        if want_keypoints or want_sky:
            cloud, sky = frame_outputs.keypoint_clouds(MESSAGE_TYPES, msg.header, result,
                                                       want_sky, want_keypoints)
            if cloud is not None:
                self.pub_keypoints.publish(cloud)
            if sky is not None:
                self.pub_sky.publish(sky)
        if result.usable is not None:
            # serialized Images: published as they are (publish_raw), one copy of the pixels
            mask, ignore = frame_outputs.mask_images(msg.header, result.usable, want_mask,
                                                     want_ignore)
            for pub, out in ((self.pub_mask, mask), (self.pub_ignore, ignore)):
                if out is not None:
                    pub.publish(out)
            self.stats.add("masks")
            if result.mask_cells_unreached:  # the frame-level check overrode the cell forest
                self.stats.add("masks_enclosed_regions_usable")
            if want_masked:
                self.pub_masked.publish(frame_outputs.image_masked(
                    msg.header, pixels, encoding, image, result))
                self.stats.add("masked_images")
        ms = (time.perf_counter() - t0) * 1e3
        if want_debug:  # drawn only when someone looks
            self.pub_debug.publish(frame_outputs.debug_image(msg.header, image, result, ms))
            self.stats.add("debug_images")
        fov = result.fov.describe()
        mask_share = (None if result.usable is None
                      else 1.0 - cv2.countNonZero(result.usable) / result.usable.size)
        self.stats.frame_done(ms, result.n_kept, result.n_sky, fov, with_keypoints, mask_share)
        pool = self._threads.frame_done(with_keypoints, self.stats.count("received"),
                                        self.stats.count(BACKLOG))
        if pool:
            self.get_logger().info(f"opencv_threads auto: {pool}; OpenCV's pool "
                                   f"({cv2.getNumberOfCPUs()} threads) on that route from the "
                                   f"next frame on (set opencv_threads to choose)")
        self._log_fov(f, image.shape[1], image.shape[0], fov)
        self._maybe_log()

    def _threads_for_route(self, with_keypoints: bool) -> None:
        """The frame's OpenCV thread count (:class:`OpenCvThreads`); the pool is changed only
        when the count does."""
        count = self._threads.count(with_keypoints)
        if count != self._threads_set:
            cv2.setNumThreads(count)
            self._threads_set = count
            self._opencv_threads = cv2.getNumThreads()

    def _log_fov(self, f: SkyFilter, width: int, height: int, fov: str) -> None:
        """Say which field of view a camera's frames get, when it is first found or changes (in
        auto mode: on the first frame, then once the vote over more frames settles it), and
        warn once when those detections disagreed: a fixed camera is then best set by hand."""
        key = (width, height)
        if self._fov_logged.get(key) != fov:
            self._fov_logged[key] = fov
            self.get_logger().info(f"field of view of {width}x{height} frames: {fov}")
        uncertain = f.fov_uncertain(width, height)
        self._fov_doubt = uncertain  # one assignment: the diagnostics timer reads it
        if uncertain and key not in self._fov_warned:
            self._fov_warned.add(key)
            self.get_logger().warning(
                f"auto field of view of {width}x{height} frames is uncertain ({uncertain}); "
                f"using {fov}: set fov.mode and its circle(s) for a fixed camera")

    def _check_input(self, image: Any, f: SkyFilter) -> None:
        """Say once when greyscale frames meet a model trained on colour: it removes many more
        non-sky keypoints on them (docs/accuracy.md: the mono model)."""
        if self._warned_input or image.ndim != 2 or f.model.input_kind != "colour":
            return
        self._warned_input = True
        self.get_logger().warning(
            f"greyscale frames, and model {f.model.model_id} was trained on colour images: it "
            f"removes many more non-sky keypoints on them; for a mono camera set model to mono "
            f"(or leave it auto)")

    def _mask_possible(self, f: SkyFilter) -> bool:
        """Whether this model can make masks; if not, count it and warn now and then (the
        keypoints are still published)."""
        if f.has_mask:
            return True
        so_far = self.stats.add("masks_unavailable")
        self._warn_now_and_then("masks_unavailable", f"no mask published: {f.mask_problem} "
                                f"[{so_far} frames so far]")
        return False

    # ---- reporting ----------------------------------------------------------------------
    def _maybe_log(self) -> None:
        now = time.monotonic()
        if now - self._last_log < 5.0:
            return
        self._last_log = now
        snap = self.stats.snapshot()
        self.get_logger().info(
            f"{snap.counts.get('processed', 0)} frames, {snap.rate_hz:.1f} Hz, "
            f"{snap.time_percentile(50):.1f} ms median; last frame kept {snap.last_kept}, "
            f"removed {snap.last_removed}; dropped {snap.dropped_total}; missed upstream "
            f"{snap.counts.get(MISSED, 0)}")
        if snap.missed_share > MISSED_WARN_SHARE:
            self.get_logger().warning(
                f"{snap.missed_share:.0%} of the camera's recent frames never reached this node "
                "(gaps in their stamps): frames are lost on the way, most often to a camera "
                "driver without the Fast DDS profile for large images (docs/robot-setup.md), "
                "unless the camera's frame rate just dropped (a dark scene's exposure)")

    def _publish_diagnostics(self) -> None:
        snap = self.stats.snapshot()
        f = self.config.filter
        status = DiagnosticStatus(name=self._status_name, hardware_id=self._camera,
                                  level=DiagnosticStatus.OK, message="ok")
        if snap.counts.get("processed", 0) == 0:
            status.level, status.message = DiagnosticStatus.WARN, "no frame processed yet"
        elif snap.bad_frames:
            status.level, status.message = DiagnosticStatus.WARN, "bad frames dropped"
        elif snap.missed_share > MISSED_WARN_SHARE:
            status.level = DiagnosticStatus.WARN
            status.message = (f"{snap.missed_share:.0%} of the camera's recent frames did not "
                              "arrive (by their stamps): is the Fast DDS profile set for the "
                              "camera driver? (or did its frame rate just drop?)")
        elif self._fov_doubt:
            status.level = DiagnosticStatus.WARN
            status.message = "auto field of view uncertain: set fov.mode"
        elif f.settings.camera.orientation == "gravity" and self._gravity_missing:
            status.level = DiagnosticStatus.WARN
            status.message = f"no horizon by gravity: {self._gravity_missing}"
        gravity = "not used"
        if f.settings.camera.orientation == "gravity":
            up = self._up_now()
            gravity = ("none: " + (self._gravity_missing or "no IMU reading")) if up is None \
                else "up " + " ".join(f"{v:.3f}" for v in up) + " (optical frame)"
        values = {
            "frequency_hz": f"{snap.rate_hz:.2f}",
            "processing_ms_median": f"{snap.time_percentile(50):.2f}",
            "processing_ms_p95": f"{snap.time_percentile(95):.2f}",
            "keypoints_kept_last": str(snap.last_kept),
            "keypoints_removed_last": str(snap.last_removed),
            "keypoints_removed_share_recent": _share(snap.removed_share),
            "mask_unusable_share_last": _share(snap.last_mask_share),
            "sky_threshold": f"{f.settings.sky_threshold:.3f}",
            "opencv_threads": str(self._opencv_threads),
            "opencv_threads_choice": ("set" if self._threads.setting > 0 else
                                      f"auto: {self._threads.pool_reason or 'one thread'}"),
            "model_id": f.model.model_id,
            "model": (f"auto: {self._auto_reason or 'default model for colour frames'}"
                      if self.get_parameter("model").value == "auto"
                      else str(self.get_parameter("model").value)),
            "sky_threshold_source": "model" if "sky_threshold" in self._follows_model
                                    else "set",
            "mask_threshold": f"{f.settings.mask.threshold:.3f}",
            "mask_threshold_source": "model" if "mask.threshold" in self._follows_model
                                     else "set",
            "field_of_view": snap.last_fov or "none yet",
            "field_of_view_uncertain": self._fov_doubt or "no",
            "gravity": gravity,
            "frames_dropped": str(snap.dropped_total),
            "missed_upstream_recent_share": f"{snap.missed_share:.2f}",
            **{k: str(v) for k, v in sorted(snap.counts.items())},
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
        if self._imu_sub is not None:
            self._imu_sub.close()
            self._imu_sub = None


def main(args: list[str] | None = None) -> int:
    # this process is the node's own: its frame-sized buffers are reused, not mapped afresh
    # (process_memory; an application embedding SkyFilterNode decides for its own process)
    memory = process_memory.reuse_frame_buffers()
    rclpy.init(args=args)
    # the executor rclpy.spin runs, made before the node says it is ready: made after, a
    # SIGTERM between the two shut the context down inside the executor's constructor, whose
    # half-made guard conditions then printed tracebacks as they were collected
    rclpy.get_global_executor()
    node = None
    code = 0
    try:
        node = SkyFilterNode(argv=args)
        node.get_logger().debug(memory)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except rclpy_compat.RCLError:
        # SIGINT / SIGTERM shut the context down while spin was making its next wait set
        # (rclpy's signal handler runs apart from the executor): a clean stop, not a crash
        if rclpy.ok():
            raise
    except (ModelError, SettingsError) as exc:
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
