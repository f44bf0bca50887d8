"""Dual-fisheye frames (Ricoh Theta S and alike): both lens circles, nothing in the border.

The reference circles below were measured by hand, once: for each lens, grey-level profiles were
printed along rays every 45 degrees from a rough centre (2 px steps), and on each ray where the
rim is visible (not cut by the frame, not lost in glare) the rim was read as the radius where
the level falls to the black border's for good; a least-squares circle through those 3-6 rim
points is the reference (the points' residuals were within 3.6 px). Reading and fitting were
done by hand, not with the detector's code.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import ROOT

from sky_filter_ros.errors import SettingsError
from sky_filter_ros.filter import fov as fov_module
from sky_filter_ros.filter.fov import Circle, FieldOfView, FovSettings, detect_fov

DUAL = ROOT.parent / "shared" / "data_unlabelled" / "dual_fisheye"
#: file -> ((x, y, r) left lens, (x, y, r) right lens), and how close detection must come (px)
HAND_MEASURED = {
    "dualfisheye_street_cynricfu_extract.png": (((635.0, 647.0, 678.5), (1912.2, 642.8, 679.6)),
                                                5.0),
    "thetaS_indoor_kitchen_jacoblange.jpg": (((467.8, 480.0, 462.4), (1453.3, 473.5, 459.9)),
                                             6.0),
    "dualfisheye_forest_cynricfu_maxresdefault.jpg": (((479.8, 478.8, 478.1),
                                                       (1446.3, 478.2, 461.5)), 6.0),
    # a dim live-stream frame whose lens periphery fades to a few grey levels above the border,
    # with dark objects at the rim and flare outside it on one side of each lens: read on
    # 13 / 16 rays every 15 degrees from a rough centre (2 px steps), leaving out the rays cut
    # by the frame's top, lost in dark content (lower left) or running into flare (residuals
    # within 3.4 / 6.0 px); checked against the first and last lit row and column of the frame
    # (both lenses touch the frame's top edge: the top rim is within 4 px of y = 0)
    "thetaS_indoor_robinlab_img_capture_example.png": (((342.0, 334.2, 330.6),
                                                        (1018.3, 332.8, 331.9)), 6.0),
}


def _frame(name: str) -> np.ndarray:
    path = DUAL / name
    if not path.exists():
        pytest.skip(f"{path} is not here (CI has ../shared; see its README)")
    return cv2.imread(str(path))


@pytest.mark.parametrize("name", sorted(HAND_MEASURED))
def test_both_lens_circles_are_found(name):
    image = _frame(name)
    (left, right), tolerance = HAND_MEASURED[name]
    fov = detect_fov(image)
    assert fov.kind == "dual", fov.describe()
    for found, hand in zip(fov.circles, (left, right), strict=True):
        got = (found.center_x, found.center_y, found.radius)
        assert np.max(np.abs(np.subtract(got, hand))) <= tolerance, (name, got, hand)


@pytest.mark.parametrize("name", sorted(HAND_MEASURED))
def test_no_keypoint_outside_the_lens_circles(name, sky_filter):
    image = _frame(name)
    result = sky_filter.process(image, detect_fov(image))
    assert len(result.points) > 500
    (left, right), tolerance = HAND_MEASURED[name]
    inside = np.zeros(len(result.points), bool)
    for x, y, r in (left, right):
        inside |= np.hypot(result.points[:, 0] - x, result.points[:, 1] - y) <= r + tolerance
    assert inside.all()
    # and both lenses contribute: the right lens is not thrown away as it was
    half = image.shape[1] / 2
    assert (result.points[:, 0] < half).sum() > 100 and (result.points[:, 0] > half).sum() > 100


def test_single_lens_theta_frames_keep_one_circle():
    for name in ("thetaS_indoor_robinlab_ucm_front.png", "thetaS_indoor_robinlab_ucm_back.png"):
        fov = detect_fov(_frame(name))
        assert fov.kind == "circle", (name, fov.describe())
        assert 300 <= fov.radius <= 335


def test_dual_mode_takes_both_circles_from_settings(sky_filter, fisheye_frames):
    """Two circles set by hand on a side-by-side frame of two real fisheye samples."""
    a, b = fisheye_frames[0][0], fisheye_frames[1][0]  # 926x926 each
    frame = np.hstack([a, b])
    settings = FovSettings(mode="dual", center_x=463, center_y=463, radius=300,
                           center2_x=926 + 463, center2_y=463, radius2=250, margin=5)
    r = sky_filter.reconfigure(fov=settings).process(frame)
    assert r.fov.kind == "dual" and len(r.fov.circles) == 2
    d1 = np.hypot(r.points[:, 0] - 463, r.points[:, 1] - 463)
    d2 = np.hypot(r.points[:, 0] - 1389, r.points[:, 1] - 463)
    assert np.all((d1 <= 295) | (d2 <= 245))
    assert (d1 <= 295).sum() > 100 and (d2 <= 245).sum() > 100
    with pytest.raises(SettingsError, match="radius2"):
        sky_filter.reconfigure(fov=FovSettings(mode="dual", radius=10))


def _equirectangular(dual: np.ndarray, left, right, fov_deg: float = 190.0) -> np.ndarray:
    """A real equirectangular frame, 2:1 without any border, stitched from a dual-fisheye frame
    (equidistant lenses looking opposite ways)."""
    height = dual.shape[0] // 2
    lon, lat = np.meshgrid(np.linspace(-np.pi, np.pi, 2 * height, endpoint=False),
                           np.linspace(np.pi / 2, -np.pi / 2, height))
    x, y, z = np.cos(lat) * np.sin(lon), np.sin(lat), np.cos(lat) * np.cos(lon)
    front = z >= 0
    map_x = np.zeros(lon.shape, np.float32)
    map_y = np.zeros(lon.shape, np.float32)
    for lens, sign, (cx, cy, r) in ((front, 1, left), (~front, -1, right)):
        theta = np.arccos(np.clip(sign * z, -1, 1))
        rho = r * theta / np.radians(fov_deg / 2)
        phi = np.arctan2(-y, sign * x)
        map_x[lens] = (cx + rho * np.cos(phi))[lens]
        map_y[lens] = (cy + rho * np.sin(phi))[lens]
    return cv2.remap(dual, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)


def test_auto_invents_no_circle_on_an_equirectangular_frame(sky_filter):
    name = "dualfisheye_street_cynricfu_extract.png"
    (left, right), _ = HAND_MEASURED[name]
    pano = _equirectangular(_frame(name), left, right)
    assert pano.shape[1] == 2 * pano.shape[0]
    fov = detect_fov(pano)
    assert fov.kind == "whole frame", fov.describe()
    r = sky_filter.reconfigure(fov=FovSettings(mode="none")).process(pano)
    assert len(r.points) > 500 and not r.fov.is_circle


@pytest.mark.slow  # a real training / a full data scan: left out by --fast
def test_no_image_of_the_shared_data_is_taken_for_dual(shared_data):
    """The single-circle and no-circle cases stay as they were: on every labelled image the
    field of view is exactly the single-circle logic's."""
    for path in sorted(shared_data.glob("*/images/*")):
        image = cv2.imread(str(path))
        circle = fov_module._find_circle(image)
        fov = detect_fov(image)
        assert fov.circles == ((circle,) if circle else ()), path


def test_overlay_draws_both_circles():
    from sky_filter_ros.filter import overlay

    canvas = np.zeros((400, 800, 3), np.uint8)
    fov = FieldOfView(800, 400, (Circle(200, 200, 150),
                                          Circle(600, 200, 150)))
    drawn = overlay.draw(canvas, np.zeros((0, 2), np.float32), np.zeros(0, bool), fov)
    yellow = np.all(drawn == overlay.FOV_BGR, axis=2)
    assert yellow[:, :400].sum() > 500 and yellow[:, 400:].sum() > 500
