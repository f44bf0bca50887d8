"""How far above or below the horizon a pixel looks, from gravity and the lens calibration:
where the sky can be, for a camera at any tilt.

Why angles: pixel position does not carry over between cameras, and a pitched or rolled
camera moves its horizon across the frame, but the sky is always above the horizontal. With
``camera.orientation: gravity`` the node takes the direction of "up" from an IMU beside the
camera and the lens from its ``camera_info``; a keypoint or mask cell whose ray points more than
``camera.below_horizon_deg`` below the horizontal is never sky.

Conventions: rays and "up" are in the camera's optical frame (x right, y down, z forward, as
``camera_info`` and REP-103's ``_optical`` frames). An IMU at rest measures the reaction to
gravity, so its linear acceleration points up; an orientation estimate (REP-145: the IMU frame
in an east-north-up world) gives up as its world z axis seen in the IMU frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from sky_filter_ros.errors import SettingsError

#: distortion models of sensor_msgs/CameraInfo this module undistorts
PINHOLE_MODELS = ("plumb_bob", "rational_polynomial", "")
FISHEYE_MODELS = ("equidistant",)

#: the rotation from an IMU's frame to the camera's optical frame, by name: ``optical`` (the
#: IMU reports in the optical frame, like a RealSense ``*_imu_optical_frame``) or ``body``
#: (REP-103 axes, x forward, y left, z up, of a camera looking along x, like ``camera_link``)
NAMED_ROTATIONS = {
    "optical": np.eye(3),
    "body": np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]]),
}


def rotation_from_text(text: str) -> np.ndarray:
    """The 3x3 rotation an IMU vector is turned by into the optical frame: a name of
    NAMED_ROTATIONS, or a quaternion ``"qx qy qz qw"`` of the IMU frame in the optical frame
    (what ``tf2_echo <optical frame> <imu frame>`` prints). SettingsError when it is neither."""
    key = text.strip().lower()
    if key in NAMED_ROTATIONS:
        return NAMED_ROTATIONS[key]
    try:
        q = [float(v) for v in key.replace(",", " ").split()]
    except ValueError:
        q = []
    norm = math.sqrt(sum(v * v for v in q)) if len(q) == 4 else 0.0
    if len(q) != 4 or not 0.9 < norm < 1.1:
        raise SettingsError(f"camera.imu_to_camera must be {' or '.join(NAMED_ROTATIONS)} or a "
                            f"unit quaternion 'qx qy qz qw', got {text!r}")
    return quaternion_matrix(*(v / norm for v in q))


def quaternion_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    """The rotation matrix of a unit quaternion (x, y, z, w)."""
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@dataclass(frozen=True)
class Lens:
    """A camera_info's calibration: the image size it was made at, K's focal lengths and
    principal point, the distortion model and its coefficients."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "plumb_bob"
    d: tuple[float, ...] = ()

    def problem(self) -> str:
        """Why this calibration cannot give rays ("" when it can)."""
        if self.width <= 0 or self.height <= 0 or self.fx <= 0 or self.fy <= 0:
            return "camera_info without image size or focal length"
        if self.model not in PINHOLE_MODELS + FISHEYE_MODELS:
            return (f"distortion model {self.model!r} is not one of "
                    f"{', '.join(m for m in PINHOLE_MODELS + FISHEYE_MODELS if m)}")
        return ""

    def scaled_to(self, width: int, height: int) -> Lens:
        """The calibration of a binned or resized stream of ``width`` x ``height``."""
        if (width, height) == (self.width, self.height):
            return self
        sx, sy = width / self.width, height / self.height
        return Lens(width, height, self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy,
                    self.model, self.d)

    def rays(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) unit rays in the optical frame of (N, 2) pixel coordinates (x, y)."""
        pts = np.asarray(points, np.float64).reshape(-1, 2)
        if len(pts) == 0:
            return np.zeros((0, 3))
        if self.model in FISHEYE_MODELS:
            return self._fisheye_rays(pts)
        k = np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])
        d = np.array(self.d, np.float64) if any(self.d) else None
        xy = cv2.undistortPoints(pts.reshape(-1, 1, 2), k, d).reshape(-1, 2)
        out = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return out / np.linalg.norm(out, axis=1, keepdims=True)

    def _fisheye_rays(self, pts: np.ndarray) -> np.ndarray:
        """The equidistant model (OpenCV's fisheye, Kannala-Brandt): the distorted radius is
        theta (1 + k1 theta^2 + ... + k4 theta^8), inverted by Newton's method; valid beyond
        90 degrees from the axis, where a pinhole undistortion is not."""
        mx = (pts[:, 0] - self.cx) / self.fx
        my = (pts[:, 1] - self.cy) / self.fy
        theta_d = np.hypot(mx, my)
        k = (list(self.d) + [0.0] * 4)[:4]
        theta = theta_d.copy()
        for _ in range(12):
            t2 = theta * theta
            f = theta * (1 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3])))) - theta_d
            df = 1 + t2 * (3 * k[0] + t2 * (5 * k[1] + t2 * (7 * k[2] + t2 * 9 * k[3])))
            theta = np.clip(theta - f / np.where(np.abs(df) < 1e-9, 1e-9, df), 0.0, math.pi)
        scale = np.where(theta_d > 1e-12, np.sin(theta) / np.maximum(theta_d, 1e-12), 1.0)
        return np.stack([mx * scale, my * scale, np.cos(theta)], axis=1)


@dataclass(frozen=True)
class Gravity:
    """What a frame's horizon needs: the lens, and up as a unit vector in its optical frame."""

    lens: Lens
    up: tuple[float, float, float]


def below_horizon(lens: Lens, points: np.ndarray, up: np.ndarray | tuple[float, float, float],
                  margin_deg: float) -> np.ndarray:
    """Which (N, 2) pixels look more than ``margin_deg`` below the horizontal, for the unit
    ``up`` vector in the optical frame."""
    return rays_below_horizon(lens.rays(points), up, margin_deg)


def rays_below_horizon(rays: np.ndarray, up: np.ndarray | tuple[float, float, float],
                       margin_deg: float) -> np.ndarray:
    """:func:`below_horizon` of (N, 3) unit rays already made (a frame's fixed cell grid)."""
    return rays @ np.asarray(up, np.float64) < -math.sin(math.radians(margin_deg))


def upright(up: tuple[float, float, float] | np.ndarray) -> bool:
    """Whether a camera stands within 45 degrees of upright and level: up points more toward
    the top of its frame (optical -y) than sideways or along its axis. Then its sky reaches the
    top of the frame, as a forward camera's does."""
    x, y, z = (float(v) for v in up)
    return -y > max(abs(x), abs(z))


def up_from_orientation(x: float, y: float, z: float, w: float) -> np.ndarray | None:
    """Up in the IMU frame from its orientation in an east-north-up (z up) world; None for a
    quaternion that is no rotation (all zero: the driver gives no orientation)."""
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 0.5:
        return None
    r = quaternion_matrix(x / norm, y / norm, z / norm, w / norm)
    return r[2, :].copy()  # the world z axis in the IMU frame: R^T (0, 0, 1)


#: an IMU reading older than this gives no up (the node's frames then get no horizon rule)
IMU_TIMEOUT_S = 0.5


class GravityEstimate:
    """Up in the camera's optical frame from an IMU stream, smoothed over ``smoothing_s``
    (an accelerometer also measures the robot's own accelerations: braking, bumps), and
    stale after ``timeout_s`` without a reading. Plain numbers in, so it is tested without
    ROS; the node feeds it its IMU messages."""

    def __init__(self, rotation: np.ndarray, smoothing_s: float = 0.5,
                 timeout_s: float = IMU_TIMEOUT_S) -> None:
        self.rotation = np.asarray(rotation, np.float64)
        self.smoothing_s = smoothing_s
        self.timeout_s = timeout_s
        self._up: np.ndarray | None = None
        self._last: float | None = None

    def add(self, now_s: float, acceleration: tuple[float, float, float] | None = None,
            orientation: tuple[float, float, float, float] | None = None) -> bool:
        """One IMU reading at ``now_s`` (a monotonic clock); orientation when the driver
        estimates one, else the linear acceleration. False when it holds no direction."""
        up = up_from_orientation(*orientation) if orientation is not None else None
        if up is None and acceleration is not None:
            a = np.asarray(acceleration, np.float64)
            n = float(np.linalg.norm(a))
            up = a / n if np.isfinite(n) and n > 1.0 else None  # free fall or no reading
        if up is None:
            return False
        reading = self.rotation @ up
        previous = self._up
        if previous is None or self._last is None or now_s - self._last > self.timeout_s:
            self._up = reading
        else:
            alpha = min(1.0, max(now_s - self._last, 0.0) / max(self.smoothing_s, 1e-6))
            mixed = (1 - alpha) * previous + alpha * reading
            self._up = mixed / max(float(np.linalg.norm(mixed)), 1e-9)
        self._last = now_s
        return True

    def up(self, now_s: float) -> np.ndarray | None:
        """The current unit up vector in the optical frame, None when there is none or the
        last reading is older than ``timeout_s``."""
        if self._up is None or self._last is None or now_s - self._last > self.timeout_s:
            return None
        return self._up.copy()
