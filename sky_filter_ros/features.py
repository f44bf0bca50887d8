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

from .errors import InputError, SettingsError
from .settings import check_fields, setting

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


@dataclass(frozen=True)
class OrbSettings:
    """Every cv2.ORB setting, with OpenCV's defaults except ``n_features``.

    Ranges are the ones OpenCV accepts without misbehaving; the node's ``orb.*`` parameters,
    the YAML check and the CLI options are generated from them (:mod:`sky_filter_ros.settings`).
    """

    n_features: int = setting(2000, "ORB: maximum number of keypoints", low=1, high=100_000)
    scale_factor: float = setting(1.2, "ORB: pyramid decimation ratio", low=1.01, high=4.0)
    n_levels: int = setting(8, "ORB: number of pyramid levels", low=1, high=32)
    edge_threshold: int = setting(31, "ORB: border where no features are detected, pixels",
                                  low=0, high=255)
    first_level: int = setting(0, "ORB: pyramid level of the source image (below n_levels)",
                               low=0, high=31)
    wta_k: int = setting(2, "ORB: points per descriptor comparison; 2 gives the descriptor bits "
                         "the model reads", low=2, high=2, parameter=False)
    score_type: str = setting("harris", "ORB: keypoint ranking score",
                              choices=tuple(_SCORE_TYPES))
    patch_size: int = setting(31, "ORB: descriptor patch size, pixels", low=2, high=255)
    fast_threshold: int = setting(20, "ORB: FAST corner threshold", low=0, high=255)

    def validate(self) -> None:
        """SettingsError naming the first setting OpenCV would reject or misuse."""
        check_fields(self)
        if self.first_level >= self.n_levels:
            raise SettingsError(f"invalid OrbSettings: first_level={self.first_level} must be "
                                f"below n_levels={self.n_levels}")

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
            raise SettingsError(f"unknown ORB settings {sorted(unknown)}")
        return replace(cls(), **values)


FOV_MODES = ("auto", "circle", "dual", "file", "none")


@dataclass(frozen=True)
class FovSettings:
    """Where the lens image is.

    ``mode``: ``auto`` finds the image circle from the flat border colour: two circles side by
    side on a dual-fisheye frame (Ricoh Theta and alike), one on a fisheye frame, none on a
    perspective or equirectangular frame (the whole frame is used); ``circle`` takes centre and
    radius in pixels, ``dual`` a second circle as well; ``file`` reads a mask image (non-zero =
    inside); ``none`` uses the whole frame. Keypoints closer than ``margin`` pixels to a rim are
    dropped, because their ORB patch reaches over the rim and describes the lens edge, not the
    scene.
    """

    mode: str = setting("auto", "field of view: auto (detect one fisheye circle or the two of a "
                        "dual-fisheye frame, once per frame size), circle (centre and radius "
                        "below), dual (two circles), file (mask image), none (whole frame)",
                        choices=FOV_MODES)
    center_x: float = setting(0.0, "fov circle centre x, pixels (modes circle, dual: the first "
                              "lens)", low=-1e5, high=1e5)
    center_y: float = setting(0.0, "fov circle centre y, pixels (modes circle, dual: the first "
                              "lens)", low=-1e5, high=1e5)
    radius: float = setting(0.0, "fov circle radius, pixels (modes circle, dual: the first lens)",
                            low=0.0, high=1e5)
    center2_x: float = setting(0.0, "second lens circle centre x, pixels (mode dual)",
                               low=-1e5, high=1e5)
    center2_y: float = setting(0.0, "second lens circle centre y, pixels (mode dual)",
                               low=-1e5, high=1e5)
    radius2: float = setting(0.0, "second lens circle radius, pixels (mode dual)",
                             low=0.0, high=1e5)
    mask_file: str = setting("", "fov mask image, non-zero = inside (mode file)")
    margin: float = setting(8.0, "keypoints closer than this to a rim are dropped, pixels",
                            low=0.0, high=1000.0)

    def validate(self) -> None:
        check_fields(self)
        if self.mode in ("circle", "dual") and self.radius <= 0:
            raise SettingsError(f"fov mode {self.mode!r} needs a radius > 0")
        if self.mode == "dual" and self.radius2 <= 0:
            raise SettingsError("fov mode 'dual' needs a radius2 > 0")
        if self.mode == "file" and not self.mask_file:
            raise SettingsError("fov mode 'file' needs a mask_file")


@dataclass(frozen=True)
class Circle:
    """One lens image circle, in pixels of the full frame."""

    center_x: float
    center_y: float
    radius: float

    def contains(self, points: np.ndarray, margin: float) -> np.ndarray:
        """Which points lie at least ``margin`` pixels inside the rim."""
        limit = max(self.radius - margin, 0.0)
        dx = points[:, 0] - self.center_x
        dy = points[:, 1] - self.center_y
        return np.asarray(dx * dx + dy * dy <= limit * limit)

    def text(self) -> str:
        return f"({self.center_x:.1f}, {self.center_y:.1f}) r {self.radius:.1f}"


@dataclass(frozen=True)
class FieldOfView:
    """The usable part of one camera's frames: no circle (the whole frame), one lens circle, or
    the two of a dual-fisheye frame; optionally refined by a mask image."""

    width: int
    height: int
    circles: tuple[Circle, ...] = ()
    margin: float = 8.0
    mask: np.ndarray | None = None

    @property
    def is_circle(self) -> bool:
        return bool(self.circles)

    @property
    def kind(self) -> str:
        """What was found or set: mask, dual, circle or whole frame (for diagnostics)."""
        if self.mask is not None:
            return "mask"
        return {0: "whole frame", 1: "circle"}.get(len(self.circles), "dual")

    def describe(self) -> str:
        """One line for logs and diagnostics, e.g. ``dual: (481.5, 540.5) r 470.0; (...)``."""
        if not self.circles:
            return f"{self.kind} {self.width}x{self.height}"
        return f"{self.kind}: " + "; ".join(c.text() for c in self.circles)

    @property
    def _reference(self) -> Circle:
        """The first circle, or for the whole frame one around it (centre, half diagonal)."""
        if self.circles:
            return self.circles[0]
        return Circle((self.width - 1) / 2, (self.height - 1) / 2,
                      float(np.hypot(self.width, self.height) / 2))

    @property
    def center_x(self) -> float:
        return self._reference.center_x

    @property
    def center_y(self) -> float:
        return self._reference.center_y

    @property
    def radius(self) -> float:
        return self._reference.radius

    def inside(self, points: np.ndarray) -> np.ndarray:
        """Which points lie inside a lens, at least ``margin`` pixels from its rim."""
        if self.mask is not None:
            xs = np.clip(points[:, 0].astype(np.intp), 0, self.width - 1)
            ys = np.clip(points[:, 1].astype(np.intp), 0, self.height - 1)
            return np.asarray(self.mask[ys, xs])
        if not self.circles:
            return np.ones(len(points), dtype=bool)
        keep = self.circles[0].contains(points, self.margin)
        for circle in self.circles[1:]:
            keep |= circle.contains(points, self.margin)
        return keep

    def radius_norm(self, points: np.ndarray) -> np.ndarray:
        """Distance to the centre of the nearest lens, in units of that lens's radius."""
        best = np.full(len(points), np.inf, np.float64)
        for c in self.circles or (self._reference,):
            d = np.hypot(points[:, 0] - c.center_x, points[:, 1] - c.center_y)
            best = np.minimum(best, d / max(c.radius, 1.0))
        return best.astype(np.float32)


def whole_frame(width: int, height: int) -> FieldOfView:
    return FieldOfView(width, height)


def _find_circle(image: np.ndarray) -> Circle | None:
    """The image circle enclosed by a flat border colour, or None where there is none.

    The border of a fisheye frame is flat black, grey or white. Flood-filling from the four
    corners of a small copy with a small colour tolerance finds it; the circle enclosing the rest
    is the lens. Where the fill takes less than 3% of the frame there is no visible circle.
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
        return None
    inside = (~outside).astype(np.uint8)
    contours, _ = cv2.findContours(inside, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    if not contours:
        return None
    (cx, cy), r = cv2.minEnclosingCircle(max(contours, key=cv2.contourArea))
    disc = np.zeros_like(inside)
    cv2.circle(disc, (int(round(cx)), int(round(cy))), max(int(INNER_DISC * r), 1), 1, -1)
    if outside[disc > 0].mean() > FLAT_INSIDE_LIMIT:  # flat areas well inside: not a lens rim
        return None
    return Circle((cx + 0.5) * scale - 0.5, (cy + 0.5) * scale - 0.5, (r - 0.5) * scale)


#: a dual-fisheye frame is two lens images side by side: 2:1 (1280x640, 1360x680, 2560x1280)
#: or 16:9 (1280x720, 1920x1080) as the cameras stream them
DUAL_ASPECT = (1.6, 2.2)
DUAL_RADIUS_RATIO = 0.9  # the two lenses are the same optics: radii within 10%
DUAL_MIN_RADIUS = 0.35  # of the frame height: smaller "circles" are content, not a lens
RIM_RAYS = 360
#: grey levels above the border's own that count as lens content, tried in turn: a dim lens
#: periphery (Theta S) needs a low one, glare on the lens barrel or flare a high one; the level
#: whose rim the most rays agree on wins
RIM_LEVELS = (6, 10, 15, 20, 30)
RIM_MIN_SUPPORT = 0.2  # share of the rays that must agree with the fitted rim
RIM_TOLERANCE = 3.0  # pixels: a ray agrees with a circle when its rim point is this close
RIM_DRAWS = 300  # random three-point circles tried


def _border_level(level: np.ndarray) -> float:
    """The level of the flat border: the darkest of the four corner patches."""
    k = max(min(level.shape) // 100, 3)
    return float(min(np.median(level[:k, :k]), np.median(level[:k, -k:]),
                     np.median(level[-k:, :k]), np.median(level[-k:, -k:])))


def _rim_points(level: np.ndarray, above_border: float) -> np.ndarray:
    """Per ray from the image centre, the last pixel ``above_border`` brighter than the border:
    where the lens image ends. Rays that reach the frame edge first (a circle cut by the frame)
    give none."""
    height, width = level.shape
    cx, cy = (width - 1) / 2, (height - 1) / 2
    reach = 0.62 * max(width, height)
    n_r = int(reach)
    polar = cv2.warpPolar(level, (n_r, RIM_RAYS), (cx, cy), reach,
                          cv2.WARP_POLAR_LINEAR + cv2.INTER_LINEAR)
    angle = np.arange(RIM_RAYS) * 2 * np.pi / RIM_RAYS
    cos, sin = np.cos(angle), np.sin(angle)
    with np.errstate(divide="ignore"):  # rays start at the centre: the edge is as far both ways
        to_edge = np.minimum(cx / np.abs(cos), cy / np.abs(sin))
    radii = np.arange(n_r) * reach / n_r
    content = polar > _border_level(level) + above_border
    content &= radii[None, :] < to_edge[:, None] - 1
    last = n_r - 1 - np.argmax(content[:, ::-1], axis=1)
    r = radii[last]
    found = content.any(axis=1) & (r < to_edge - 4)
    return np.column_stack([cx + r * cos, cy + r * sin])[found]


def _circle_lsq(points: np.ndarray) -> Circle:
    """The least-squares (Kasa) circle through points."""
    a = np.column_stack([2 * points[:, 0], 2 * points[:, 1], np.ones(len(points))])
    (x, y, c), *_ = np.linalg.lstsq(a, (points ** 2).sum(axis=1), rcond=None)
    return Circle(float(x), float(y), float(np.sqrt(max(c + x * x + y * y, 0.0))))


def _fit_rim(points: np.ndarray) -> tuple[Circle, int] | None:
    """The circle that most rim points agree with (within RIM_TOLERANCE), refitted on them,
    and how many agree.

    A consensus, not a plain fit: some rays stop early on dark content near the rim (points
    inside), others run on into glare on the lens barrel or flare (points outside), often on a
    whole side of the lens; the rays that meet the true rim still agree on one circle. The
    random draws are seeded, so a frame always gives the same circle.
    """
    if len(points) < RIM_MIN_SUPPORT * RIM_RAYS:
        return None
    rng = np.random.default_rng(0)
    best: np.ndarray | None = None
    for _ in range(RIM_DRAWS):
        trial = _circle_lsq(points[rng.choice(len(points), 3, replace=False)])
        miss = np.abs(np.hypot(points[:, 0] - trial.center_x,
                               points[:, 1] - trial.center_y) - trial.radius)
        agree = miss < RIM_TOLERANCE
        if best is None or agree.sum() > best.sum():
            best = agree
    if best is None or best.sum() < RIM_MIN_SUPPORT * RIM_RAYS:
        return None
    circle = _circle_lsq(points[best])
    for _ in range(2):  # settle on the points that agree with the refitted circle
        agree = np.abs(np.hypot(points[:, 0] - circle.center_x,
                                points[:, 1] - circle.center_y) - circle.radius) < RIM_TOLERANCE
        circle = _circle_lsq(points[agree])
    return circle, int(agree.sum())


def _lens_circle(level: np.ndarray) -> Circle | None:
    """The lens circle of one half of a dual-fisheye frame: the rim most rays agree on, over
    the content levels of RIM_LEVELS."""
    fits = [_fit_rim(_rim_points(level, above)) for above in RIM_LEVELS]
    found = [f for f in fits if f is not None]
    return max(found, key=lambda f: f[1])[0] if found else None


def _find_dual(image: np.ndarray) -> tuple[Circle, Circle] | None:
    """The two circles of a dual-fisheye frame, one fitted to the rim in each half; None unless
    both are lens-sized, alike and side by side."""
    height, width = image.shape[:2]
    if not DUAL_ASPECT[0] <= width / height <= DUAL_ASPECT[1]:
        return None
    level = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    half = width // 2
    left, right = _lens_circle(level[:, :half]), _lens_circle(level[:, half:])
    if left is None or right is None:
        return None
    right = Circle(right.center_x + half, right.center_y, right.radius)
    small, large = sorted((left.radius, right.radius))
    if (small < DUAL_MIN_RADIUS * height or small < DUAL_RADIUS_RATIO * large
            or abs(left.center_y - right.center_y) > 0.1 * height
            or not 0 <= left.center_x < half <= right.center_x < width):
        return None
    return left, right


def detect_fov(image: np.ndarray, margin: float = 8.0) -> FieldOfView:
    """The field of view of a frame: two lens circles on a dual-fisheye frame, else one circle
    on a fisheye frame, else the whole frame (perspective and equirectangular cameras)."""
    height, width = image.shape[:2]
    dual = _find_dual(image)
    if dual is not None:
        return FieldOfView(width, height, dual, margin)
    circle = _find_circle(image)
    return FieldOfView(width, height, (circle,) if circle else (), margin)


def fov_from_settings(settings: FovSettings, image: np.ndarray) -> FieldOfView:
    """The field of view of ``image``'s camera under ``settings`` (detects it in auto mode)."""
    settings.validate()
    height, width = image.shape[:2]
    if settings.mode == "none":
        return whole_frame(width, height)
    if settings.mode == "auto":
        return detect_fov(image, settings.margin)
    first = Circle(settings.center_x, settings.center_y, settings.radius)
    if settings.mode == "circle":
        return FieldOfView(width, height, (first,), settings.margin)
    if settings.mode == "dual":
        second = Circle(settings.center2_x, settings.center2_y, settings.radius2)
        return FieldOfView(width, height, (first, second), settings.margin)
    mask = cv2.imread(settings.mask_file, cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise SettingsError(f"cannot read fov mask file {settings.mask_file!r}")
    if mask.shape != (height, width):
        raise SettingsError(f"fov mask {settings.mask_file!r} is {mask.shape[1]}x{mask.shape[0]}, "
                            f"the image {width}x{height}")
    inside = mask > 0
    if settings.margin > 0:
        k = int(2 * settings.margin + 1)
        inside = cv2.erode(inside.astype(np.uint8), np.ones((k, k), np.uint8)) > 0
    ys, xs = np.nonzero(inside)
    if len(xs) == 0:
        raise SettingsError(f"fov mask {settings.mask_file!r} is empty")
    (cx, cy), r = cv2.minEnclosingCircle(np.column_stack([xs, ys]).astype(np.float32))
    return FieldOfView(width, height, (Circle(cx, cy, r),), settings.margin, mask=inside)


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
        raise InputError("bad_image", "image must be a numpy uint8 array")
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim == 3 and image.shape[2] == 3:
        return image
    raise InputError("bad_image", f"image must be HxW or HxWx3, got shape {image.shape}")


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


def _named(prefix: str, block: np.ndarray) -> dict[str, np.ndarray]:
    """The six B, G, R, H, S, V columns of ``block`` under their schema names."""
    return {f"{prefix}_{c}": block[:, i] for i, c in enumerate(_CHANNELS)}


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
        columns_by_name: dict[str, np.ndarray] = {
            **_named("centre", centre),
            **_named("small_mean", small_mean), **_named("small_std", small_std),
            **_named("large_mean", large_mean), **_named("large_std", large_std),
            "centre_blue_minus_red": centre[:, 0] - centre[:, 2],
            "large_blue_minus_red": large_mean[:, 0] - large_mean[:, 2],
            "large_v_over_image_v": large_mean[:, 5] / image_v,
            "kp_size": keypoints.size,
            "kp_response": keypoints.response,
            "kp_octave": keypoints.octave,
            "radius_norm": fov.radius_norm(pts),
        }
        for name, values in columns_by_name.items():
            out[:, FEATURE_INDEX[name]] = values
        if with_bits:
            first = FEATURE_INDEX[DESCRIPTOR_BITS[0]]
            out[:, first:first + len(DESCRIPTOR_BITS)] = np.unpackbits(
                keypoints.descriptors, axis=1, bitorder="little")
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
    """Indices of named features; SettingsError for a name this schema does not define."""
    unknown = [n for n in names if n not in FEATURE_INDEX]
    if unknown:
        raise SettingsError(f"feature schema {FEATURE_SCHEMA} has no features {unknown[:5]}")
    return np.array([FEATURE_INDEX[n] for n in names], np.intp)
