"""The keypoints' patch statistics: the compiled kernel gives numpy's bytes, and refuses what
would read past an array."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest
from helpers import load_sample, sample_rows

from sky_filter_ros.filter import features, patch_stats
from sky_filter_ros.filter.features import OrbSettings
from sky_filter_ros.filter.fov import detect_fov

compiled_only = pytest.mark.skipif(patch_stats.IMPLEMENTATION != "compiled",
                                   reason="the kernel is not built here: numpy serves")


def test_the_kernel_is_built_where_a_compiler_is():
    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler here: the numpy statistics serve")
    assert patch_stats.IMPLEMENTATION == "compiled"


def _frames() -> list[np.ndarray]:
    """Every committed sample at its own size and at 1280x966, and a noise frame."""
    out = []
    for row in sample_rows():
        image = load_sample(row)[0]
        out += [image, cv2.resize(image, (1280, 966))]
    out.append(np.random.default_rng(3).integers(0, 256, (300, 420, 3), dtype=np.uint8))
    return out


@compiled_only
def test_the_feature_matrix_is_the_same_bytes_compiled_and_in_numpy(monkeypatch):
    """Every column of the schema, on real frames of three sources and on noise: the model's
    features do not depend on whether the package was built with a compiler."""
    orb = OrbSettings().create()
    checked = 0
    for bgr in _frames():
        fov = detect_fov(bgr)
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
        keypoints = features.detect(orb, bgr, fov, grey)
        got = {}
        for implementation in patch_stats.IMPLEMENTATIONS:
            monkeypatch.setattr(patch_stats, "IMPLEMENTATION", implementation)
            got[implementation] = features.feature_matrix(bgr, keypoints, fov, grey=grey)
        assert got["compiled"].tobytes() == got["numpy"].tobytes()
        checked += len(keypoints)
    assert checked > 10_000


@compiled_only
@pytest.mark.parametrize("size", [(1, 1), (3, 7), (40, 2), (61, 83)])
def test_each_statistic_agrees_at_the_borders_of_small_images(size):
    """Points on every border and corner, boxes wider than the image: clipped, clamped and
    moved inside alike."""
    rng = np.random.default_rng(size[0] * 100 + size[1])
    height, width = size
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    hsv = cv2.cvtColor(image, cv2.COLOR_BGR2HSV)
    xs = np.array([0, width - 1, 0, width - 1, width // 2, width * 0.99], np.float32)
    ys = np.array([0, 0, height - 1, height - 1, height // 2, height * 0.5], np.float32)
    points = np.stack([xs, ys], axis=1) * 4.0
    for radius in (0, 1, 4, 50):
        a = patch_stats.box_stats((image, hsv), points, 4.0, radius, "compiled")
        b = patch_stats.box_stats((image, hsv), points, 4.0, radius, "numpy")
        assert all(x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True)), radius
    for radius in (0, 1, 4, 7):
        a = patch_stats.gathered_stats(image, points / 2, 2.0, radius, "compiled")
        b = patch_stats.gathered_stats(image, points / 2, 2.0, radius, "numpy")
        assert all(x.tobytes() == y.tobytes() for x, y in zip(a, b, strict=True)), radius
    grey = rng.integers(0, 256, (max(height, 9), max(width, 9)), dtype=np.uint8)
    x = np.clip(xs.astype(np.intp), 4, grey.shape[1] - 5)
    y = np.clip(ys.astype(np.intp), 4, grey.shape[0] - 5)
    a = patch_stats.edge_sums(grey, x, y, "compiled")
    b = patch_stats.edge_sums(grey, x, y, "numpy")
    assert all(np.array_equal(p, q) for p, q in zip(a, b, strict=True))


def test_the_edge_sums_of_a_known_step():
    """A vertical step of 100 grey levels: Sobel x is 400 on the two columns beside it, so the
    7x7 box centred on the step holds 2 x 7 x 400; the Laplacian is 100 on each side."""
    grey = np.zeros((20, 20), np.uint8)
    grey[:, 10:] = 100
    for implementation in (["numpy", "compiled"] if patch_stats.IMPLEMENTATION == "compiled"
                           else ["numpy"]):
        sums, largest, lap = patch_stats.edge_sums(grey, np.array([10]), np.array([10]),
                                                   implementation)
        assert (sums[0], largest[0], lap[0]) == (2 * 7 * 400, 400, 2 * 3 * 100), implementation


@compiled_only
def test_the_kernel_refuses_arrays_it_would_read_past():
    from sky_filter_ros.filter import _patch_kernel

    image = np.zeros((5, 6, 3), np.uint8)
    xs = ys = np.zeros(2, np.int64)
    mean, std = np.zeros((2, 6)), np.zeros((2, 6))
    with pytest.raises(ValueError, match="do not match"):
        _patch_kernel.box_stats(image, 6, 6, 3, xs, ys, 1, mean, std, 6, 0)  # 6 rows claimed
    with pytest.raises(ValueError, match="do not match"):
        _patch_kernel.box_stats(image, 5, 6, 3, xs, ys, 1, mean, std, 6, 4)  # columns past 6
    with pytest.raises(TypeError, match="xs must be a contiguous int64"):
        _patch_kernel.box_stats(image, 5, 6, 3, xs.astype(np.int32), ys, 1, mean, std, 6, 0)
    with pytest.raises(TypeError, match="mean must be a contiguous float64"):
        _patch_kernel.box_stats(image, 5, 6, 3, xs, ys, 1, mean.astype(np.float32), std, 6, 0)
    with pytest.raises(ValueError, match="do not match"):
        _patch_kernel.gather(image, 5, 6, xs, ys, 1, np.zeros((2, 8, 3), np.uint8))
    with pytest.raises(ValueError, match="do not match"):
        _patch_kernel.patch_stats(np.zeros((2, 9, 3), np.uint8), 9, np.zeros((2, 2), np.float32),
                                  np.zeros((2, 2), np.float32), 2, 0)
    with pytest.raises(ValueError, match="do not match"):  # 289 pixels: float32 sums inexact
        _patch_kernel.patch_stats(np.zeros((1, 289, 3), np.uint8), 289,
                                  np.zeros((1, 3), np.float32), np.zeros((1, 3), np.float32), 3, 0)
    grey = np.zeros((20, 20), np.uint8)
    out = [np.zeros(1, np.int64) for _ in range(3)]
    with pytest.raises(ValueError, match="nearer the border"):
        _patch_kernel.edge_sums(grey, 20, 20, np.array([3]), np.array([10]), *out)
    with pytest.raises(ValueError, match="nearer the border"):
        _patch_kernel.edge_sums(grey, 20, 20, np.array([10]), np.array([16]), *out)
    with pytest.raises(ValueError, match="patch statistics: 'fortran'"):
        patch_stats.edge_sums(grey, np.array([10]), np.array([10]), "fortran")
