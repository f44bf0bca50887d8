"""Where the lens image is: one fisheye circle, the two of a dual-fisheye frame, a mask, or the
whole frame; found once per camera (frame size) or set by hand.

Keypoints outside the field of view are never classified: outside a lens circle the frame is a
flat border whose only corners are the rim itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from sky_filter_ros.errors import SettingsError
from sky_filter_ros.settings.spec import check_fields, setting

# a corner-flood region that reaches well inside the fitted circle is dark content, not a lens
# border (CamVid frames have dark road corners): measured on shared/data, these limits find the
# circle on every upward fisheye frame and on 91% of CamVid frames correctly find none
FLAT_INSIDE_LIMIT = 0.02
INNER_DISC = 0.8
# a lens circle leaves a border: the frame's corners beyond it. Dark or flat corners of a
# perspective frame (a car camera's bonnet and shadowed kerb, a bright sky in both top corners)
# flood too, and the circle enclosing the rest is then nearly as wide as the frame, with almost
# nothing of the frame outside it. Measured on shared/data and the KITTI drive of
# shared/sequences: every lens circle leaves 11-30% of the frame outside; the false circles of
# perspective frames leave at most 6%. And a lens border is what floods: at least half of the
# flooded corners lie outside a lens circle (53-100% there).
MIN_BORDER_SHARE = 0.08
MIN_FLOOD_OUTSIDE = 0.5

FOV_MODES = ("auto", "circle", "dual", "file", "none")


@dataclass(frozen=True)
class FovSettings:
    """Where the lens image is.

    ``mode``: ``auto`` finds the image circle from the flat border colour: two circles side by
    side on a dual-fisheye frame (Ricoh Theta and alike), one on a fisheye frame, none on a
    perspective or equirectangular frame (the whole frame is used), on the first frame of a
    size and then by a vote over more (:mod:`sky_filter_ros.filter.fov_consensus`); ``circle`` takes
    centre and radius in pixels, ``dual`` a second circle as well; ``file`` reads a mask image
    (non-zero = inside); ``none`` uses the whole frame. Keypoints closer than ``margin`` pixels to
    a rim are dropped, because their ORB patch reaches over the rim and describes the lens edge,
    not the scene.
    """

    mode: str = setting("auto", "field of view: auto (detect one fisheye circle or the two of a "
                        "dual-fisheye frame per frame size: on its first frame, then settled by "
                        "a vote over 9 frames, one in 30), circle (centre and radius below), "
                        "dual (two circles), file (mask image), none (whole frame)",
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
        if self.mode == "file" and not Path(self.mask_file).is_file():
            # refused when set, not on every frame after (its size is checked on the first)
            raise SettingsError(f"fov mode 'file': no mask file {self.mask_file!r}")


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
    yy, xx = np.mgrid[:sh, :sw]
    beyond = np.hypot(xx - cx, yy - cy) > r - 1.5
    if (beyond.mean() < MIN_BORDER_SHARE  # no border left: a perspective frame's dark corners
            or (outside & beyond).sum() < MIN_FLOOD_OUTSIDE * outside.sum()):
        return None
    return Circle((cx + 0.5) * scale - 0.5, (cy + 0.5) * scale - 0.5, (r - 0.5) * scale)


#: a dual-fisheye frame is two lens images side by side: 2:1 (1280x640, 1360x680, 2560x1280)
#: or 16:9 (1280x720, 1920x1080) as the cameras stream them
DUAL_ASPECT = (1.6, 2.2)
DUAL_RADIUS_RATIO = 0.9  # the two lenses are the same optics: radii within 10%
DUAL_MIN_RADIUS = 0.35  # of the frame height: smaller "circles" are content, not a lens
RIM_RAYS = 360
#: grey levels above the border's own that count as lens content, tried in turn: a dim lens
#: periphery (the Theta S live stream fades to 3-6 grey levels above its black border) needs a
#: low one, glare on the lens barrel or flare a high one; the level whose rim the most rays
#: agree on wins. Below 3 the border's own compression noise starts to count as content.
RIM_LEVELS = (3, 4, 6, 10, 15, 20, 30)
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
    # WARP_FILL_OUTLIERS: without it the samples beyond the frame are left as whatever memory
    # held (masked off below, but never read uninitialised memory)
    polar = cv2.warpPolar(level, (n_r, RIM_RAYS), (cx, cy), reach,
                          cv2.WARP_POLAR_LINEAR + cv2.INTER_LINEAR + cv2.WARP_FILL_OUTLIERS)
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
