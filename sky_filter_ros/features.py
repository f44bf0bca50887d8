"""Image -> ORB keypoints -> feature matrix: the one definition used by the node and by training.

Everything a model sees is computed here and nowhere else. The training package imports
:func:`extract` (never a copy of it), so a model always reads features computed exactly as they
were at training time. The schema is versioned: a model records ``FEATURE_SCHEMA`` and the names of
the columns it uses, and :mod:`sky_filter_ros.pipeline` refuses a model whose schema it cannot
reproduce.

Colour statistics are computed on area-downsampled copies of the image (half size for the small
patch, quarter size for the large one) with integral images: that keeps the per-frame cost to a few
milliseconds on a 1280x966 frame, where full-resolution integral images alone cost more than 10 ms.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

import cv2
import numpy as np

FEATURE_SCHEMA = "sky-features-1"

_CHANNELS = ("b", "g", "r", "h", "s", "v")

#: Every column the schema defines, in order. A model uses a subset, named in its file.
FEATURE_NAMES: tuple[str, ...] = (
    *(f"centre_{c}" for c in _CHANNELS),
    *(f"small_{stat}_{c}" for stat in ("mean", "std") for c in _CHANNELS),
    *(f"large_{stat}_{c}" for stat in ("mean", "std") for c in _CHANNELS),
    "centre_blue_minus_red",
    "large_blue_minus_red",
    "large_v_over_image_v",
    "kp_size",
    "kp_response",
    "kp_octave",
    "radius_norm",
    *(f"bit_{i:03d}" for i in range(256)),
)
FEATURE_INDEX = {name: i for i, name in enumerate(FEATURE_NAMES)}
CONTEXT_FEATURES: tuple[str, ...] = tuple(n for n in FEATURE_NAMES if not n.startswith("bit_"))
DESCRIPTOR_BITS: tuple[str, ...] = tuple(n for n in FEATURE_NAMES if n.startswith("bit_"))

#: Half-widths of the patches, in pixels of the downsampled images (x2 and x4 in the original):
#: the small patch covers about 6x6 original pixels, the large one about 36x36.
SMALL_PATCH_RADIUS = 1
LARGE_PATCH_RADIUS = 4

# a corner-flood region that reaches well inside the fitted circle is dark content, not a lens
# border (CamVid frames have dark road corners): measured on shared/data, these limits find the
# circle on every upward fisheye frame and on 91% of CamVid frames correctly find none
FLAT_INSIDE_LIMIT = 0.02
INNER_DISC = 0.8
_SCORE_TYPES = {"harris": cv2.ORB_HARRIS_SCORE, "fast": cv2.ORB_FAST_SCORE}


class FeatureError(ValueError):
    """An image or a setting the feature code cannot work with."""


@dataclass(frozen=True)
class OrbSettings:
    """Every cv2.ORB setting, with OpenCV's defaults except ``n_features``."""

    n_features: int = 2000
    scale_factor: float = 1.2
    n_levels: int = 8
    edge_threshold: int = 31
    first_level: int = 0
    wta_k: int = 2
    score_type: str = "harris"
    patch_size: int = 31
    fast_threshold: int = 20

    def validate(self) -> None:
        """Raise FeatureError naming the first setting OpenCV would reject or misuse."""
        checks = [
            (1 <= self.n_features <= 100_000, "n_features must be in 1..100000"),
            (1.0 < self.scale_factor <= 4.0, "scale_factor must be in (1, 4]"),
            (1 <= self.n_levels <= 32, "n_levels must be in 1..32"),
            (0 <= self.edge_threshold <= 255, "edge_threshold must be in 0..255"),
            (0 <= self.first_level < self.n_levels, "first_level must be in 0..n_levels-1"),
            (self.wta_k == 2, "wta_k must be 2 (the descriptor bits the model reads)"),
            (self.score_type in _SCORE_TYPES, f"score_type must be one of {sorted(_SCORE_TYPES)}"),
            (2 <= self.patch_size <= 255, "patch_size must be in 2..255"),
            (0 <= self.fast_threshold <= 255, "fast_threshold must be in 0..255"),
        ]
        for ok, message in checks:
            if not ok:
                raise FeatureError(f"invalid ORB setting: {message}")

    def create(self) -> cv2.ORB:
        self.validate()
        return cv2.ORB_create(
            nfeatures=int(self.n_features),
            scaleFactor=float(self.scale_factor),
            nlevels=int(self.n_levels),
            edgeThreshold=int(self.edge_threshold),
            firstLevel=int(self.first_level),
            WTA_K=int(self.wta_k),
            scoreType=_SCORE_TYPES[self.score_type],
            patchSize=int(self.patch_size),
            fastThreshold=int(self.fast_threshold),
        )

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> OrbSettings:
        known = {f.name for f in fields(cls)}
        unknown = set(values) - known
        if unknown:
            raise FeatureError(f"unknown ORB settings {sorted(unknown)}")
        return replace(cls(), **values)


@dataclass(frozen=True)
class FovSettings:
    """Where the lens image is.

    ``mode``: ``auto`` finds the image circle from the flat border colour (and uses the whole
    frame when there is none, e.g. a perspective camera); ``circle`` takes centre and radius in
    pixels; ``file`` reads a mask image (non-zero = inside); ``none`` uses the whole frame.
    Keypoints closer than ``margin`` pixels to the rim are dropped, because their ORB patch
    reaches over the rim and describes the lens edge, not the scene.
    """

    mode: str = "auto"
    center_x: float = 0.0
    center_y: float = 0.0
    radius: float = 0.0
    mask_file: str = ""
    margin: float = 8.0

    def validate(self) -> None:
        if self.mode not in ("auto", "circle", "file", "none"):
            raise FeatureError(f"fov mode must be auto, circle, file or none, not {self.mode!r}")
        if self.mode == "circle" and self.radius <= 0:
            raise FeatureError("fov mode 'circle' needs a radius > 0")
        if self.mode == "file" and not self.mask_file:
            raise FeatureError("fov mode 'file' needs a mask_file")
        if not 0 <= self.margin <= 1000:
            raise FeatureError("fov margin must be in 0..1000 pixels")


@dataclass(frozen=True)
class FieldOfView:
    """The usable part of one camera's frames: a circle, optionally refined by a mask image."""

    width: int
    height: int
    center_x: float
    center_y: float
    radius: float
    is_circle: bool
    margin: float = 8.0
    mask: np.ndarray | None = None

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Which points lie inside the lens, at least ``margin`` pixels from its rim."""
        if self.mask is not None:
            xs = np.clip(points[:, 0].astype(np.intp), 0, self.width - 1)
            ys = np.clip(points[:, 1].astype(np.intp), 0, self.height - 1)
            return self.mask[ys, xs]
        if not self.is_circle:
            return np.ones(len(points), dtype=bool)
        limit = max(self.radius - self.margin, 0.0)
        dx = points[:, 0] - self.center_x
        dy = points[:, 1] - self.center_y
        return dx * dx + dy * dy <= limit * limit

    def radius_norm(self, points: np.ndarray) -> np.ndarray:
        dx = points[:, 0] - self.center_x
        dy = points[:, 1] - self.center_y
        return (np.sqrt(dx * dx + dy * dy) / max(self.radius, 1.0)).astype(np.float32)


def whole_frame(width: int, height: int) -> FieldOfView:
    return FieldOfView(width, height, (width - 1) / 2, (height - 1) / 2,
                       float(np.hypot(width, height) / 2), is_circle=False)


def detect_fov(image: np.ndarray, margin: float = 8.0) -> FieldOfView:
    """Find a fisheye image circle from the flat colour around it.

    The border of a fisheye frame is flat black, grey or white. Flood-filling from the four
    corners of a small copy with a small colour tolerance finds it; the circle enclosing the rest
    is the lens. Where the fill takes less than 3% of the frame there is no visible circle and
    the whole frame is used.
    """
    height, width = image.shape[:2]
    scale = 4 if min(height, width) >= 200 else 1
    small = cv2.resize(image, (max(width // scale, 1), max(height // scale, 1)),
                       interpolation=cv2.INTER_AREA)
    sh, sw = small.shape[:2]
    flood = np.zeros((sh + 2, sw + 2), np.uint8)
    tolerance = (12,) * 3 if small.ndim == 3 else 12
    flags = 4 | cv2.FLOODFILL_MASK_ONLY | cv2.FLOODFILL_FIXED_RANGE | (255 << 8)
    for corner in ((0, 0), (sw - 1, 0), (0, sh - 1), (sw - 1, sh - 1)):
        if flood[corner[1] + 1, corner[0] + 1] == 0:
            cv2.floodFill(small, flood, corner, 0, tolerance, tolerance, flags)
    outside = flood[1:-1, 1:-1] > 0
    if outside.mean() < 0.03:
        return whole_frame(width, height)
    inside = (~outside).astype(np.uint8)
    contours, _ = cv2.findContours(inside, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return whole_frame(width, height)
    (cx, cy), r = cv2.minEnclosingCircle(max(contours, key=cv2.contourArea))
    disc = np.zeros_like(inside)
    cv2.circle(disc, (int(round(cx)), int(round(cy))), max(int(INNER_DISC * r), 1), 1, -1)
    if outside[disc > 0].mean() > FLAT_INSIDE_LIMIT:  # flat areas well inside: not a lens rim
        return whole_frame(width, height)
    return FieldOfView(width, height, (cx + 0.5) * scale - 0.5, (cy + 0.5) * scale - 0.5,
                       (r - 0.5) * scale, is_circle=True, margin=margin)


def fov_from_settings(settings: FovSettings, image: np.ndarray) -> FieldOfView:
    """The field of view of ``image``'s camera under ``settings`` (detects it in auto mode)."""
    settings.validate()
    height, width = image.shape[:2]
    if settings.mode == "none":
        return whole_frame(width, height)
    if settings.mode == "auto":
        return detect_fov(image, settings.margin)
    if settings.mode == "circle":
        return FieldOfView(width, height, settings.center_x, settings.center_y, settings.radius,
                           is_circle=True, margin=settings.margin)
    mask = cv2.imread(settings.mask_file, cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise FeatureError(f"cannot read fov mask file {settings.mask_file!r}")
    if mask.shape != (height, width):
        raise FeatureError(f"fov mask {settings.mask_file!r} is {mask.shape[1]}x{mask.shape[0]}, "
                           f"the image {width}x{height}")
    inside = mask > 0
    if settings.margin > 0:
        k = int(2 * settings.margin + 1)
        inside = cv2.erode(inside.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    ys, xs = np.nonzero(inside)
    if len(xs) == 0:
        raise FeatureError(f"fov mask {settings.mask_file!r} is empty")
    (cx, cy), r = cv2.minEnclosingCircle(np.column_stack([xs, ys]).astype(np.float32))
    return FieldOfView(width, height, cx, cy, r, is_circle=True, margin=settings.margin,
                       mask=inside)


@dataclass
class Keypoints:
    """ORB keypoints as arrays, the form every later stage uses."""

    points: np.ndarray  # (N, 2) float32 x, y
    size: np.ndarray  # (N,) float32
    angle: np.ndarray  # (N,) float32
    response: np.ndarray  # (N,) float32
    octave: np.ndarray  # (N,) int32
    descriptors: np.ndarray  # (N, 32) uint8

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, keep: np.ndarray) -> Keypoints:
        return Keypoints(self.points[keep], self.size[keep], self.angle[keep],
                         self.response[keep], self.octave[keep], self.descriptors[keep])

    @staticmethod
    def empty() -> Keypoints:
        f = np.zeros(0, np.float32)
        return Keypoints(np.zeros((0, 2), np.float32), f, f.copy(), f.copy(),
                         np.zeros(0, np.int32), np.zeros((0, 32), np.uint8))


def to_bgr(image: np.ndarray) -> np.ndarray:
    """Check the image type and give a 3-channel uint8 view of it."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise FeatureError("image must be a numpy uint8 array")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise FeatureError(f"image must be HxW or HxWx3, got shape {image.shape}")


def detect(orb: cv2.ORB, bgr: np.ndarray, fov: FieldOfView) -> Keypoints:
    """ORB keypoints and descriptors, with those outside the field of view dropped."""
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    kps, desc = orb.detectAndCompute(grey, None)
    if not kps:
        return Keypoints.empty()
    # one attribute at a time is 3x faster than a tuple per keypoint
    found = Keypoints(cv2.KeyPoint_convert(kps).astype(np.float32, copy=False),
                      np.array([k.size for k in kps], np.float32),
                      np.array([k.angle for k in kps], np.float32),
                      np.array([k.response for k in kps], np.float32),
                      np.array([k.octave for k in kps], np.int32), desc)
    return found.subset(fov.inside(found.points))


def _pixel_index(points: np.ndarray, scale: float, width: int,
                 height: int) -> tuple[np.ndarray, np.ndarray]:
    """Column and row of each point in an image ``scale`` times smaller, clamped to it."""
    x = np.clip((points[:, 0] / scale).astype(np.intp), 0, width - 1)
    y = np.clip((points[:, 1] / scale).astype(np.intp), 0, height - 1)
    return x, y


def _box_stats(image: np.ndarray, points: np.ndarray, scale: float,
               radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of each of the 3 channels in a (2r+1)^2 box around each point, clipped at
    the border, (N, 3) float64 each.

    Sums are exact integers (int32, and float64 for squares), so the statistics do not depend
    on summation order.
    """
    height, width = image.shape[:2]
    sums, squares = cv2.integral2(image, sdepth=cv2.CV_32S, sqdepth=cv2.CV_64F)
    x, y = _pixel_index(points, scale, width, height)
    x0, x1 = np.maximum(x - radius, 0), np.minimum(x + radius + 1, width)
    y0, y1 = np.maximum(y - radius, 0), np.minimum(y + radius + 1, height)
    count = ((x1 - x0) * (y1 - y0)).astype(np.float64)[:, None]
    row = width + 1  # the integral images have one more column than the image
    corners = np.stack([y1 * row + x1, y0 * row + x1, y1 * row + x0, y0 * row + x0]).ravel()

    def box_sums(integral: np.ndarray) -> np.ndarray:
        c = integral.reshape(-1, 3).take(corners, axis=0).reshape(4, len(points), 3)
        return c[0] - c[1] - c[2] + c[3]

    mean = box_sums(sums).astype(np.float64) / count
    std = np.sqrt(np.maximum(box_sums(squares) / count - mean * mean, 0.0))
    return mean, std


def _gathered_stats(bgr: np.ndarray, points: np.ndarray, scale: float,
                    radius: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and std of B, G, R, H, S, V in a small box around each point, (N, 6) float32 each,
    by gathering the box pixels: for 3x3 boxes that is cheaper than any whole-image pass.

    Border boxes are clamped (edge pixels repeat), which differs from the integral version's
    clipping only within ``radius`` pixels of the border.
    """
    height, width = bgr.shape[:2]
    offsets = np.arange(-radius, radius + 1)
    xs = np.clip((points[:, 0] / scale).astype(np.intp)[:, None] + offsets, 0, width - 1)  # (N, k)
    ys = np.clip((points[:, 1] / scale).astype(np.intp)[:, None] + offsets, 0, height - 1)
    flat = (ys[:, :, None] * width + xs[:, None, :]).ravel()  # (N * k * k), row by row
    patch = bgr.reshape(-1, 3).take(flat, axis=0).reshape(len(points), -1, 3)  # (N, k*k, 3)
    k = patch.shape[1]
    means, stds = [], []
    for values in (patch, cv2.cvtColor(patch, cv2.COLOR_BGR2HSV)):
        v = values.astype(np.float32)  # integer sums below 2^24: exact in float32
        mean = np.einsum("nkc->nc", v) / k
        square = np.einsum("nkc,nkc->nc", v, v) / k
        means.append(mean)
        stds.append(np.sqrt(np.maximum(square - mean * mean, 0.0)))
    return np.hstack(means), np.hstack(stds)


def _downsample(bgr: np.ndarray, factor: int) -> np.ndarray:
    """Area-average by an integer factor; the last rows / columns that do not fill a block are
    dropped, which keeps OpenCV on its fast integer-ratio path (a 966-row frame's quarter would
    otherwise take 10x longer)."""
    height, width = bgr.shape[:2]
    h, w = max(height // factor, 1), max(width // factor, 1)
    return cv2.resize(bgr[:h * factor, :w * factor], (w, h), interpolation=cv2.INTER_AREA)


def feature_matrix(bgr: np.ndarray, keypoints: Keypoints, fov: FieldOfView,
                   columns: np.ndarray | None = None) -> np.ndarray:
    """The (N, len(columns)) float32 feature matrix of ``keypoints`` in ``bgr``.

    ``columns`` are indices into FEATURE_NAMES (all of them when None). Descriptor bits are
    only unpacked when a requested column needs them.
    """
    n = len(keypoints)
    wanted = np.arange(len(FEATURE_NAMES)) if columns is None else np.asarray(columns, np.intp)
    with_bits = wanted.max(initial=-1) >= FEATURE_INDEX["bit_000"]
    # column-major: every feature is written as one contiguous column, and the classifier
    # reads the features one column at a time
    out = np.zeros((n, len(FEATURE_NAMES) if with_bits else len(CONTEXT_FEATURES)), np.float32,
                   order="F")
    if n:
        height, width = bgr.shape[:2]
        pts = keypoints.points
        xs, ys = _pixel_index(pts, 1.0, width, height)
        centre_bgr = bgr.reshape(-1, 3).take(ys * width + xs, axis=0)[:, None, :]
        centre_hsv = cv2.cvtColor(centre_bgr, cv2.COLOR_BGR2HSV)
        centre = np.hstack([centre_bgr[:, 0, :], centre_hsv[:, 0, :]]).astype(np.float32)
        half = _downsample(bgr, 2)
        quarter = _downsample(half, 2)
        small_mean, small_std = _gathered_stats(half, pts, 2.0, SMALL_PATCH_RADIUS)
        quarter_hsv = cv2.cvtColor(quarter, cv2.COLOR_BGR2HSV)
        large = [_box_stats(im, pts, 4.0, LARGE_PATCH_RADIUS) for im in (quarter, quarter_hsv)]
        large_mean = np.hstack([large[0][0], large[1][0]])
        large_std = np.hstack([large[0][1], large[1][1]])
        image_v = float(quarter_hsv[:, :, 2].mean()) + 1.0
        out[:, 0:6] = centre
        out[:, 6:12], out[:, 12:18] = small_mean, small_std
        out[:, 18:24], out[:, 24:30] = large_mean, large_std
        out[:, 30] = centre[:, 0] - centre[:, 2]
        out[:, 31] = large_mean[:, 0] - large_mean[:, 2]
        out[:, 32] = large_mean[:, 5] / image_v
        out[:, 33] = keypoints.size
        out[:, 34] = keypoints.response
        out[:, 35] = keypoints.octave
        out[:, 36] = fov.radius_norm(pts)
        if with_bits:
            out[:, 37:] = np.unpackbits(keypoints.descriptors, axis=1, bitorder="little")
    return out[:, wanted]


def extract(image: np.ndarray, orb: OrbSettings | cv2.ORB, fov: FieldOfView | None = None,
            columns: np.ndarray | None = None) -> tuple[Keypoints, np.ndarray, FieldOfView]:
    """Keypoints and their features for one image: what both the node and training call.

    ``fov`` is detected from the image when not given (training meets a new camera with every
    source; the node caches it per camera).
    """
    bgr = to_bgr(image)
    if fov is None:
        fov = detect_fov(bgr)
    detector = orb.create() if isinstance(orb, OrbSettings) else orb
    keypoints = detect(detector, bgr, fov)
    return keypoints, feature_matrix(bgr, keypoints, fov, columns), fov


def column_indices(names: list[str] | tuple[str, ...]) -> np.ndarray:
    """Indices of named features; FeatureError for a name this schema does not define."""
    unknown = [n for n in names if n not in FEATURE_INDEX]
    if unknown:
        raise FeatureError(f"feature schema {FEATURE_SCHEMA} has no features {unknown[:5]}")
    return np.array([FEATURE_INDEX[n] for n in names], np.intp)
