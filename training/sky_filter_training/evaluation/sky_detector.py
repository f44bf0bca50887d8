"""A classical sky detector for the evaluation baseline: Shen and Wang (2013), "Sky region
detection in a single image for autonomous ground robot navigation", written from the paper.

For every image column the sky border is the first pixel from the top whose gradient magnitude
exceeds a threshold t; t is chosen among evenly spaced candidates by maximising the energy
J = 1 / (gamma |S_s| + |S_g| + gamma |l_s| + |l_g|), where S_s, S_g are the RGB covariance
matrices of the sky and ground parts, |.| the determinant, and l_s, l_g their largest
eigenvalues (gamma = 2). For an upward fisheye the image is first unwrapped to polar coordinates
around the lens centre, so that "from the top" means "from the centre outwards" (our adaptation:
the paper assumes a forward camera with the sky at the top).
"""

from __future__ import annotations

import cv2
import numpy as np

from sky_filter_ros.filter.fov import FieldOfView

WORK_SIZE = 160  # the border search runs on a copy this many pixels wide (or in radius)


def _energy(pixels_sky: np.ndarray, pixels_ground: np.ndarray, gamma: float) -> float:
    if len(pixels_sky) < 4 or len(pixels_ground) < 4:
        return -np.inf
    cs, cg = np.cov(pixels_sky.T), np.cov(pixels_ground.T)
    ls, lg = np.linalg.eigvalsh(cs)[-1], np.linalg.eigvalsh(cg)[-1]
    denom = gamma * abs(np.linalg.det(cs)) + abs(np.linalg.det(cg)) + gamma * abs(ls) + abs(lg)
    return 1.0 / max(denom, 1e-12)


def sky_border(image: np.ndarray, n_thresholds: int = 20, t_min: float = 5.0,
               t_max: float = 600.0, gamma: float = 2.0) -> np.ndarray:
    """Per column, the row where the sky ends (0 = no sky in that column)."""
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.float32)
    gx = cv2.Sobel(grey, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(grey, cv2.CV_32F, 0, 1, ksize=3)
    gradient = np.hypot(gx, gy)
    height, width = grey.shape
    rows = np.arange(height)[:, None]
    pixels = image.reshape(-1, 3).astype(np.float64)
    best, best_border = -np.inf, np.zeros(width, np.intp)
    for t in np.linspace(t_min, t_max, n_thresholds):
        above = gradient > t
        border = np.where(above.any(axis=0), above.argmax(axis=0), height)
        sky = (rows < border[None, :]).ravel()
        j = _energy(pixels[sky], pixels[~sky], gamma)
        if j > best:
            best, best_border = j, border
    return best_border


def classify(image: np.ndarray, points: np.ndarray, fov: FieldOfView) -> np.ndarray:
    """Sky (True) or not for each point, from the detected border."""
    height, width = image.shape[:2]
    if len(points) == 0:
        return np.zeros(0, bool)
    if fov.is_circle:
        radius = int(fov.radius)
        n_angles = WORK_SIZE * 2
        # WARP_FILL_OUTLIERS: a lens circle cut by the frame edge (the all-sky imager's) has
        # samples beyond the frame, which are otherwise left as whatever memory held, and the
        # border search then differed from run to run
        polar = cv2.warpPolar(image, (WORK_SIZE, n_angles), (fov.center_x, fov.center_y),
                              radius, cv2.WARP_POLAR_LINEAR + cv2.WARP_FILL_OUTLIERS)
        border = sky_border(np.ascontiguousarray(polar.transpose(1, 0, 2)))  # per angle
        dx, dy = points[:, 0] - fov.center_x, points[:, 1] - fov.center_y
        angle = (np.arctan2(dy, dx) % (2 * np.pi)) / (2 * np.pi) * n_angles
        r = np.hypot(dx, dy) / max(radius, 1) * WORK_SIZE
        return r < border[np.clip(angle.astype(np.intp), 0, n_angles - 1)]
    scale = WORK_SIZE / width
    small = cv2.resize(image, (WORK_SIZE, max(int(round(height * scale)), 1)),
                       interpolation=cv2.INTER_AREA)
    border = sky_border(small)
    col = np.clip((points[:, 0] * scale).astype(np.intp), 0, WORK_SIZE - 1)
    return points[:, 1] * scale < border[col]
