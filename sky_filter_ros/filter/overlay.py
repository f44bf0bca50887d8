"""The debug drawing: sky keypoints blue, the others red, as in the source paper's figure, and
the lens circle(s) of the field of view in yellow."""

from __future__ import annotations

import cv2
import numpy as np

from sky_filter_ros.filter.features import to_bgr
from sky_filter_ros.filter.fov import FieldOfView

SKY_BGR = (255, 0, 0)
KEPT_BGR = (0, 0, 255)
FOV_BGR = (0, 255, 255)


def draw(image: np.ndarray, points: np.ndarray, is_sky: np.ndarray,
         fov: FieldOfView | None = None, legend: str | None = None) -> np.ndarray:
    """A BGR copy of ``image`` with each keypoint as a small dot coloured by its class."""
    canvas = to_bgr(image).copy()
    scale = max(canvas.shape[:2]) / 1000.0
    radius = max(2, int(round(3 * scale)))
    for circle in fov.circles if fov is not None else ():  # one lens, or both of a dual frame
        cv2.circle(canvas, (int(round(circle.center_x)), int(round(circle.center_y))),
                   int(round(circle.radius)), FOV_BGR, max(1, int(round(2 * scale))), cv2.LINE_AA)
    _stamp_discs(canvas, points[~is_sky], radius, KEPT_BGR)
    _stamp_discs(canvas, points[is_sky], radius, SKY_BGR)
    if legend:
        font_scale = max(0.4, 0.6 * scale)
        thickness = max(1, int(round(1.5 * scale)))
        (w, h), base = cv2.getTextSize(legend, cv2.FONT_HERSHEY_SIMPLEX, font_scale, thickness)
        cv2.rectangle(canvas, (0, 0), (w + 10, h + base + 10), (0, 0, 0), -1)
        cv2.putText(canvas, legend, (5, h + 5), cv2.FONT_HERSHEY_SIMPLEX, font_scale,
                    (255, 255, 255), thickness, cv2.LINE_AA)
    return canvas


def _stamp_discs(canvas: np.ndarray, points: np.ndarray, radius: int,
                 colour: tuple[int, int, int]) -> None:
    """Filled discs at all points in one numpy assignment (a cv2.circle per keypoint costs
    ~7 us each, 14 ms for 2000). Pixels are written as 3-byte items by ``np.put``: 3x faster
    than assigning a colour to fancy-indexed rows, the same pixels."""
    if len(points) == 0:
        return
    dy, dx = np.mgrid[-radius:radius + 1, -radius:radius + 1]
    inside = dx * dx + dy * dy <= radius * radius + radius
    dx, dy = dx[inside], dy[inside]
    height, width = canvas.shape[:2]
    xs = np.clip(np.round(points[:, 0]).astype(np.intp)[:, None] + dx[None, :], 0, width - 1)
    ys = np.clip(np.round(points[:, 1]).astype(np.intp)[:, None] + dy[None, :], 0, height - 1)
    if not canvas.flags.c_contiguous:  # a flat view of anything else would be a copy
        raise ValueError("the canvas must be C-contiguous")
    pixel = np.dtype((np.void, 3))  # one BGR pixel as one item
    np.put(canvas.reshape(-1).view(pixel), ys * width + xs,  # edge discs are clamped
           np.array(colour, np.uint8).view(pixel)[0])


def legend_text(n_kept: int, n_sky: int, ms: float) -> str:
    return f"kept (red) {n_kept}  removed (blue) {n_sky}  {ms:.1f} ms"
