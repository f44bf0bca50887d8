"""Edge sharpness at full resolution: exact on known edges, equal to its whole-frame definition,
and the same whatever other keypoints share the frame."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import load_sample, sample_rows

from sky_filter_ros.filter import features, sharpness
from sky_filter_ros.filter.fov import detect_fov


def _step(width: int = 100, soft: int = 0) -> np.ndarray:
    """A vertical edge from 0 to 100 at column 50, ``soft`` columns wide (0: a step)."""
    row = np.where(np.arange(width) >= 50, 100.0, 0.0)
    if soft:
        row = np.clip((np.arange(width) - 50 + soft / 2) / soft, 0, 1) * 100
    return np.tile(np.round(row).astype(np.uint8), (80, 1))


def test_a_step_edge_gives_the_sobel_and_laplacian_values_by_hand():
    grey = _step()
    got = sharpness.columns(grey, np.array([[50.0, 40.0]], np.float32), np.array([3.0]))
    # |Sobel x| is 4 x 100 in columns 49 and 50, nothing elsewhere: 2 columns x 7 rows of 400
    assert got["sharp_grad_mean_7"][0] == pytest.approx(2 * 7 * 400 / 49)
    assert got["sharp_grad_max_7"][0] == 400
    # 4-neighbour Laplacian: +100 in column 49, -100 in column 50, 0 in column 51; 3 rows
    assert got["sharp_lap_mean_3"][0] == pytest.approx(3 * 200 / 9)
    assert got["sharp_over_coarse_7"][0] == pytest.approx(2 * 7 * 400 / 49 / 4.0)
    assert "sharp_over_coarse_7" not in sharpness.columns(grey, np.array([[50.0, 40.0]]), None)


def test_a_soft_edge_of_the_same_contrast_reads_softer():
    """What the family is for: a cloud edge is a ramp, a wall's edge a step."""
    at = np.array([[50.0, 40.0]], np.float32)
    sharp = sharpness.columns(_step(), at, None)
    soft = sharpness.columns(_step(soft=24), at, None)
    assert soft["sharp_grad_max_7"][0] < sharp["sharp_grad_max_7"][0] / 5
    assert soft["sharp_lap_mean_3"][0] < sharp["sharp_lap_mean_3"][0] / 5
    assert soft["sharp_grad_mean_7"][0] < sharp["sharp_grad_mean_7"][0]


def _whole_frame_reference(grey: np.ndarray, points: np.ndarray) -> dict[str, np.ndarray]:
    """The definition on whole-frame maps, box by box in numpy."""
    gx, gy = cv2.spatialGradient(grey)
    gradient = np.abs(gx.astype(np.int32)) + np.abs(gy.astype(np.int32))
    laplacian = np.abs(cv2.Laplacian(grey, cv2.CV_16S).astype(np.int32))
    out: dict[str, list[float]] = {n: [] for n in sharpness.NAMES[:3]}
    for x, y in points.astype(int):
        box7, box3 = gradient[y - 3:y + 4, x - 3:x + 4], laplacian[y - 1:y + 2, x - 1:x + 2]
        out["sharp_grad_mean_7"].append(box7.mean())
        out["sharp_grad_max_7"].append(box7.max())
        out["sharp_lap_mean_3"].append(box3.mean())
    return {n: np.array(v) for n, v in out.items()}


def test_equals_the_whole_frame_definition_on_a_real_frame_and_ignores_its_neighbours():
    bgr = load_sample(sample_rows()[0])[0]
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    keypoints = features.detect(features.OrbSettings().create(), bgr, detect_fov(bgr), grey)
    points = keypoints.points
    assert len(points) > 1000
    got = sharpness.columns(grey, points, None)
    expected = _whole_frame_reference(grey, points)
    for name, values in expected.items():
        np.testing.assert_allclose(got[name], values, rtol=0, atol=1e-9, err_msg=name)
    # patches lie side by side in one image: a keypoint's values do not depend on the others
    some = np.array([7, 500, 999])
    alone = sharpness.columns(grey, points[some], None)
    for name in alone:
        np.testing.assert_array_equal(alone[name], got[name][some])


def test_at_the_border_and_on_a_tiny_frame_it_reads_a_patch_inside():
    grey = _step(width=100)
    corner = sharpness.columns(grey, np.array([[0.0, 0.0], [99.0, 79.0]]), None)
    inside = sharpness.columns(grey, np.array([[4.0, 4.0], [95.0, 75.0]]), None)
    for name in corner:
        np.testing.assert_array_equal(corner[name], inside[name])
    tiny = sharpness.columns(np.full((5, 6), 9, np.uint8), np.array([[2.0, 2.0]]), None)
    assert all(v.tolist() == [0.0] for v in tiny.values())
    assert all(len(v) == 0 for v in sharpness.columns(grey, np.zeros((0, 2)), None).values())


def test_in_the_feature_matrix_the_ratio_reads_the_texture_column_asked_or_not():
    bgr = load_sample(sample_rows()[1])[0]
    fov = detect_fov(bgr)
    keypoints = features.detect(features.OrbSettings().create(), bgr, fov)
    full = features.feature_matrix(bgr, keypoints, fov)
    i = features.FEATURE_INDEX
    ratio_only = features.feature_matrix(bgr, keypoints, fov,
                                         features.column_indices(["sharp_over_coarse_7"]))
    np.testing.assert_array_equal(ratio_only[:, 0], full[:, i["sharp_over_coarse_7"]])
    expected = full[:, i["sharp_grad_mean_7"]].astype(np.float64) / (
        full[:, i["grad_mean_8"]].astype(np.float64) + 1.0)
    np.testing.assert_allclose(ratio_only[:, 0], expected, rtol=1e-6)
    # the grey plane given (the pipeline passes ORB's) or made here: the same matrix
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    np.testing.assert_array_equal(features.feature_matrix(bgr, keypoints, fov, grey=grey), full)
