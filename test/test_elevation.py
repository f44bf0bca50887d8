"""Elevation from gravity and the lens: rays, rotations and the IMU estimate, checked against
OpenCV's own projections and against geometry worked by hand."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from sky_filter_ros.errors import SettingsError
from sky_filter_ros.filter import elevation
from sky_filter_ros.filter.elevation import GravityEstimate, Lens

#: the KITTI grey camera's calibration (shared/sequences/kitti_residential_grey/calib.yaml)
KITTI = Lens(1392, 512, 984.2439, 980.8141, 690.0, 233.1966, "plumb_bob",
             (-0.3728755, 0.2037299, 0.002219027, 0.001383707, -0.07233722))


def _project(lens: Lens, rays: np.ndarray) -> np.ndarray:
    k = np.array([[lens.fx, 0, lens.cx], [0, lens.fy, lens.cy], [0, 0, 1.0]])
    obj = rays.reshape(-1, 1, 3).astype(np.float64)
    if lens.model == "equidistant":
        out, _ = cv2.fisheye.projectPoints(obj, np.zeros(3), np.zeros(3), k, np.array(lens.d))
    else:
        out, _ = cv2.projectPoints(obj, np.zeros(3), np.zeros(3), k, np.array(lens.d))
    return out.reshape(-1, 2)


def _project_equidistant(lens: Lens, rays: np.ndarray) -> np.ndarray:
    """The equidistant model by its definition, at any angle from the axis (OpenCV's
    fisheye.projectPoints folds rays behind the image plane to the front)."""
    r = np.hypot(rays[:, 0], rays[:, 1])
    theta = np.arctan2(r, rays[:, 2])
    t2 = theta * theta
    k1, k2, k3, k4 = lens.d
    theta_d = theta * (1 + k1 * t2 + k2 * t2**2 + k3 * t2**3 + k4 * t2**4)
    return np.stack([lens.fx * theta_d * rays[:, 0] / r + lens.cx,
                     lens.fy * theta_d * rays[:, 1] / r + lens.cy], 1)


def _directions(max_angle_deg: float, n: int = 200) -> np.ndarray:
    rng = np.random.default_rng(3)
    theta = np.radians(rng.uniform(0, max_angle_deg, n))
    phi = rng.uniform(0, 2 * math.pi, n)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)


def test_pinhole_rays_invert_opencv_projection():
    rays = _directions(30)
    got = KITTI.rays(_project(KITTI, rays))
    assert np.abs(got - rays).max() < 1e-3
    assert np.allclose(np.linalg.norm(got, axis=1), 1.0)


def test_fisheye_rays_invert_opencv_projection_beyond_90_degrees():
    lens = Lens(1280, 960, 330.0, 330.0, 640.0, 480.0, "equidistant", (0.05, -0.01, 0.002, 0.0))
    front = _directions(80)
    assert np.abs(lens.rays(_project(lens, front)) - front).max() < 1e-6
    rays = _directions(100)  # a 200-degree lens: rays behind the image plane too
    assert np.allclose(_project_equidistant(lens, front), _project(lens, front))
    got = lens.rays(_project_equidistant(lens, rays))
    assert np.abs(got - rays).max() < 1e-6
    assert (got[:, 2] < 0).any()


def test_pitched_camera_horizon_moves_with_gravity():
    """A level pinhole camera's horizon is the principal point's row; pitched down by 10
    degrees, the horizon rises by fy tan(10 deg) and everything below it is ground."""
    lens = Lens(640, 480, 500.0, 500.0, 320.0, 240.0, "plumb_bob", ())
    level_up = np.array([0.0, -1.0, 0.0])  # optical y points down
    column = np.array([[320.0, float(v)] for v in range(0, 480, 4)])
    below = elevation.below_horizon(lens, column, level_up, 0.0)
    assert column[below, 1].min() > 240 >= column[~below, 1].max()
    pitch = math.radians(10)  # nose down: up tilts backward, toward -z in the camera frame
    up = np.array([0.0, -math.cos(pitch), -math.sin(pitch)])
    below = elevation.below_horizon(lens, column, up, 0.0)
    horizon = 240 - 500 * math.tan(pitch)
    assert abs(column[below, 1].min() - horizon) <= 4 and column[~below, 1].max() < horizon
    # the margin: only what lies more than 5 degrees below the horizontal
    below5 = elevation.below_horizon(lens, column, up, 5.0)
    assert column[below5, 1].min() > column[below, 1].min() + 30


def test_rotation_names_and_quaternions():
    assert np.array_equal(elevation.rotation_from_text("optical"), np.eye(3))
    body = elevation.rotation_from_text(" Body ")
    # a body frame's z (up) is the optical frame's -y; its x (forward) is the optical z
    assert np.allclose(body @ [0, 0, 1], [0, -1, 0]) and np.allclose(body @ [1, 0, 0], [0, 0, 1])
    # the body -> optical rotation as `tf2_echo <optical frame> <body frame>` prints it
    q = elevation.rotation_from_text("0.5 -0.5 0.5 0.5")
    assert np.allclose(q, body)
    for bad in ("sideways", "1 0 0", "0 0 0 0", "a b c d"):
        with pytest.raises(SettingsError, match="imu_to_camera"):
            elevation.rotation_from_text(bad)


def test_gravity_from_orientation_and_accelerometer():
    est = GravityEstimate(elevation.NAMED_ROTATIONS["body"], smoothing_s=0.5, timeout_s=0.5)
    assert est.up(0.0) is None
    # level, from the accelerometer: up is the optical -y
    assert est.add(0.0, acceleration=(0.0, 0.0, 9.81))
    assert np.allclose(est.up(0.01), [0, -1, 0])
    # an orientation estimate wins over the accelerometer (a braking car's reading is off)
    pitch = math.radians(10)
    q = (0.0, math.sin(pitch / 2), 0.0, math.cos(pitch / 2))  # about body y: nose down
    est2 = GravityEstimate(elevation.NAMED_ROTATIONS["body"])
    assert est2.add(0.0, acceleration=(3.0, 0.0, 9.81), orientation=q)
    assert np.allclose(est2.up(0.0), [0, -math.cos(pitch), -math.sin(pitch)], atol=1e-9)
    # smoothing: one bump moves the estimate only partly, and it stays a unit vector
    est.add(0.05, acceleration=(0.0, 9.81, 9.81))
    up = est.up(0.05)
    assert up is not None and np.isclose(np.linalg.norm(up), 1.0)
    assert -1.0 < up[0] < -0.01 and up[1] < -0.9
    # stale: no direction after the timeout; a zero reading gives none
    assert est.up(0.7) is None
    assert not est.add(1.0, acceleration=(0.0, 0.0, 0.0))
    assert not est.add(1.0, orientation=(0.0, 0.0, 0.0, 0.0))


def test_upright_within_45_degrees():
    """The top-connected sky rule needs a camera near upright: level, pitched or rolled by
    less than 45 degrees, not one looking up or lying on its side."""
    def up(pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
        p, r = math.radians(pitch_deg), math.radians(roll_deg)
        return np.array([-math.sin(r) * math.cos(p), -math.cos(r) * math.cos(p), -math.sin(p)])

    assert elevation.upright(up()) and elevation.upright(up(30)) and elevation.upright(up(-40))
    assert elevation.upright(up(roll_deg=30))
    assert not elevation.upright(up(60)) and not elevation.upright(up(-60))
    assert not elevation.upright(up(roll_deg=70)) and not elevation.upright(up(roll_deg=180))
