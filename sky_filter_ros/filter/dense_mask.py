"""The dense sky mask: every pixel of a frame as usable by a front end or not, for SLAM stacks
that take a mask instead of keypoints (the node's ``~/mask`` and ``~/ignore_mask``).

Why a grid and a second forest: the keypoint model only decides at ORB keypoints, and a mask
needs a decision at every pixel. Classifying every pixel costs far too much; the frame is cut
into CELL_PX x CELL_PX cells (80 x 60 at 1280x966), each cell gets features that exist anywhere
(its colour, its texture, its context, how many corners lie near it) and a
small forest stored in the same model file gives P(sky) per cell. The cleaned cell map is
interpolated to full resolution, so the mask edge runs smoothly between cell centres instead of
along cell borders. Both training and the node call :func:`cell_features`: one definition.

Polarity: ``usable`` is 255 where a front end may use a pixel and 0 on sky and outside the
field of view (OpenCV's ``detect(image, mask)``, VINS-Mono, SVO); its complement is the
"ignore" mask (Isaac ROS Visual SLAM, OpenVINS).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sky_filter_ros.errors import IncompatibleModel
from sky_filter_ros.filter.features import CHANNELS, downsample
from sky_filter_ros.filter.fov import FieldOfView
from sky_filter_ros.filter.model import ModelFile, TreeEnsemble
from sky_filter_ros.filter.patch_stats import pixel_index
from sky_filter_ros.settings.spec import check_fields, setting

try:  # the compiled full-size pass; absent when the package was installed without a compiler
    from sky_filter_ros.filter import _mask_kernel
except ImportError:  # pragma: no cover - exercised where the extension is not built
    _mask_kernel = None  # type: ignore[assignment]

#: how the mask's full-size pass runs (:func:`mask_from_cells`): "compiled" when the kernel is
#: built, else "numpy" (OpenCV's passes): the same bytes
FULL_SIZE_PASSES = ("compiled", "numpy")
FULL_SIZE_PASS = "compiled" if _mask_kernel is not None else "numpy"

CELL_PX = 16
CELL_SCHEMA = "sky-cells-2"
#: the corners the density columns count: FAST on the quarter-size grey copy, the mask's own,
#: so that a mask needs no ORB pass (a SLAM that detects its own features reads only the mask;
#: ``sky-cells-1`` counted the frame's ORB keypoints)
CORNER_THRESHOLD = 20

#: The columns of a cell, in order (the mask forest records the names it was trained on):
#: its own B, G, R, H, S, V, grey spread and gradient, the same over the 3x3 cells around it,
#: then the wide gradient, colour contrasts and the corner density.
CELL_FEATURE_NAMES: tuple[str, ...] = tuple(
    [f"{where}_{c}" for where in ("cell", "context")
     for c in (*CHANNELS, "grey_std", "grad")]
    + ["wide_grad", "cell_blue_minus_red", "context_blue_minus_red", "context_v_over_image_v",
       "corner_density_near", "corner_density_wide"])


@dataclass(frozen=True)
class MaskSettings:
    """How the cell probabilities become the published mask."""

    threshold: float = setting(0.5, "a cell with mask P(sky) >= this is sky in ~/mask; "
                               "default: the mask's operating threshold recorded in the model "
                               "file (its no-harm point)",
                               low=0.0, high=1.0)
    dilate_px: int = setting(0, "grow the sky region of ~/mask by this many pixels (excludes "
                             "keypoints whose patch reaches into sky; costs non-sky keypoints "
                             "along the skyline)", low=0, high=64)
    keypoint_votes: int = setting(0, "a cell holding at least this many keypoints, of which "
                                  "mask.keypoint_share or more were classified sky, is sky in "
                                  "~/mask; 0 (the default) = the cell forest alone, the same mask "
                                  "on every output route and no ORB pass for it", low=0,
                                  high=100)
    keypoint_share: float = setting(0.8, "share of a cell's keypoints classified sky that makes "
                                    "it sky (with mask.keypoint_votes)", low=0.5, high=1.0)

    def validate(self) -> None:
        check_fields(self)


def grid_shape(height: int, width: int) -> tuple[int, int]:
    """Rows and columns of cells for a frame: only whole cells, at least one."""
    return max(height // CELL_PX, 1), max(width // CELL_PX, 1)


def quarter_of(bgr: np.ndarray) -> np.ndarray:
    """The quarter-size copy the features read: the keypoint features' own (two area halvings,
    :func:`sky_filter_ros.filter.features.feature_matrix`), so a frame makes it once for both."""
    return downsample(downsample(bgr, 2), 2)


def corners(grey_quarter: np.ndarray) -> np.ndarray:
    """(N, 2) float32 full-frame (x, y) of the FAST corners of the quarter-size grey copy."""
    found = _FAST.detect(grey_quarter)
    if not found:
        return np.zeros((0, 2), np.float32)
    # KeyPoint_convert: one C call, where a list of k.pt costs a Python call a corner
    return cv2.KeyPoint_convert(found).reshape(-1, 2) * np.float32(4.0)


_FAST = cv2.FastFeatureDetector_create(CORNER_THRESHOLD, True)


@dataclass(frozen=True)
class CellMaps:
    """What the cell features are computed from, per cell of a frame's whole cells: the mean
    colour (uint8, the area resize's rounding), the mean of grey, of grey squared and of the
    grey gradient (|Sobel dx| + |Sobel dy|) on the quarter-size copy, and its FAST corners."""

    cell: np.ndarray  # (rows, cols, 3) uint8 BGR
    stats: np.ndarray  # (rows, cols, 3) float32: grey mean, grey squared mean, gradient mean
    corners: np.ndarray  # (rows, cols) float32 FAST corners per cell
    n_corners: int


def cell_maps(quarter: np.ndarray, rows: int, cols: int) -> CellMaps:
    """The :class:`CellMaps` of a quarter-size copy (:func:`quarter_of`) for ``rows`` x ``cols``
    cells: the OpenCV passes at the quarter's resolution, apart from the arithmetic on the cell
    grid (:func:`cell_features`). A compiled version of these passes was measured and is not
    faster (``research/cells_kernel``)."""
    qh, qw = rows * 4, cols * 4
    quarter = quarter[:qh, :qw]  # whole cells only (a cropped copy costs less than a resize)
    cell = cv2.resize(quarter, (cols, rows), interpolation=cv2.INTER_AREA)
    grey8 = cv2.cvtColor(quarter, cv2.COLOR_BGR2GRAY)
    grey = grey8.astype(np.float32)
    grad_q = np.abs(cv2.Sobel(grey, cv2.CV_32F, 1, 0)) + np.abs(cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    # one area resize for the three planes
    stats = cv2.resize(cv2.merge([grey, grey * grey, grad_q]), (cols, rows),
                       interpolation=cv2.INTER_AREA)
    pts = corners(grey8)
    xs, ys = pixel_index(pts, CELL_PX, cols, rows)
    counts = np.bincount(ys * cols + xs, minlength=rows * cols).reshape(rows, cols)
    return CellMaps(cell, stats, counts.astype(np.float32), len(pts))


def cell_features(bgr: np.ndarray, quarter: np.ndarray | None = None) -> np.ndarray:
    """The (rows * cols, len(CELL_FEATURE_NAMES)) float32 features of every cell, row-major.

    ``quarter``: :func:`quarter_of` ``bgr`` when the caller has it already. Reads nothing of
    the keypoint path, so the mask costs the same whether keypoints are wanted or not.
    """
    if quarter is None:
        quarter = quarter_of(bgr)
    rows, cols = grid_shape(*bgr.shape[:2])
    maps = cell_maps(quarter, rows, cols)
    cell_f = maps.cell.astype(np.float32)
    hsv = cv2.cvtColor(maps.cell, cv2.COLOR_BGR2HSV).astype(np.float32)
    grey_mean, grey_sq, grad = maps.stats[:, :, 0], maps.stats[:, :, 1], maps.stats[:, :, 2]
    grey_std = np.sqrt(np.maximum(grey_sq - grey_mean * grey_mean, 0.0))
    colour = cv2.merge([cell_f, hsv])
    context = cv2.blur(colour, (3, 3), borderType=cv2.BORDER_REFLECT)
    c_mean = cv2.blur(grey_mean, (3, 3), borderType=cv2.BORDER_REFLECT)
    c_sq = cv2.blur(grey_sq, (3, 3), borderType=cv2.BORDER_REFLECT)
    context_std = np.sqrt(np.maximum(c_sq - c_mean * c_mean, 0.0))
    context_grad = cv2.blur(grad, (3, 3), borderType=cv2.BORDER_REFLECT)
    wide_grad = cv2.blur(grad, (7, 7), borderType=cv2.BORDER_REFLECT)
    image_v = float(hsv[:, :, 2].mean()) + 1.0
    mean_density = max(maps.n_corners, 1) / float(rows * cols)
    near = cv2.blur(maps.corners, (3, 3), borderType=cv2.BORDER_REFLECT) / mean_density
    wide = cv2.blur(maps.corners, (5, 5), borderType=cv2.BORDER_REFLECT) / mean_density
    # feature-major, as the forest walk reads them (the transpose is then no copy): each
    # group of planes written in one assignment from its (rows, cols, channels) map
    out = np.empty((len(CELL_FEATURE_NAMES), rows, cols), np.float32)
    out[0:6] = np.moveaxis(colour, 2, 0)
    out[6], out[7] = grey_std, grad
    out[8:14] = np.moveaxis(context, 2, 0)
    out[14], out[15], out[16] = context_std, context_grad, wide_grad
    np.subtract(cell_f[:, :, 0], cell_f[:, :, 2], out=out[17])
    np.subtract(context[:, :, 0], context[:, :, 2], out=out[18])
    np.divide(context[:, :, 5], image_v, out=out[19])
    out[20], out[21] = near, wide
    return out.reshape(len(CELL_FEATURE_NAMES), rows * cols).T


def cell_centres(height: int, width: int) -> np.ndarray:
    """(rows * cols, 2) pixel coordinates of the cell centres, row-major like the features."""
    rows, cols = grid_shape(height, width)
    yy, xx = np.mgrid[0:rows, 0:cols]
    return np.stack([(xx.ravel() + 0.5) * CELL_PX, (yy.ravel() + 0.5) * CELL_PX], 1)


def cell_fraction(mask: np.ndarray) -> np.ndarray:
    """The share of each cell's pixels that are set in a boolean full-resolution mask."""
    rows, cols = grid_shape(*mask.shape[:2])
    m = mask[:rows * CELL_PX, :cols * CELL_PX].astype(np.float32)
    return cv2.resize(m, (cols, rows), interpolation=cv2.INTER_AREA).ravel()


def check_mask_model(m: ModelFile) -> TreeEnsemble:
    """The file's mask forest; IncompatibleModel when it has none or reads other features."""
    if m.mask is None:
        raise IncompatibleModel("the model file has no mask forest (train one with "
                                "`sky-filter-train mask`), so ~/mask cannot be computed")
    meta = m.mask_metadata
    if meta.get("schema") != CELL_SCHEMA or tuple(meta.get("feature_names", ())) != \
            CELL_FEATURE_NAMES or int(meta.get("cell_px", 0)) != CELL_PX:
        raise IncompatibleModel(f"the mask forest reads cell features {meta.get('schema')!r} "
                                f"of {meta.get('cell_px')} px; this sky_filter_ros computes "
                                f"{CELL_SCHEMA!r} of {CELL_PX} px: retrain the mask")
    return m.mask


MIN_REGION_CELLS = 4


def _drop_small(binary: np.ndarray, value: int) -> np.ndarray:
    """``binary`` with the regions of ``value`` smaller than MIN_REGION_CELLS cells flipped."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(
        (binary == value).astype(np.uint8), connectivity=8)
    small = stats[:, cv2.CC_STAT_AREA] < MIN_REGION_CELLS
    small[0] = False  # label 0 is the other value
    if not small.any():
        return binary
    out = binary.copy()
    out[small[labels]] = 1 - value  # a lookup per cell: cheaper than np.isin's sort
    return out


def _clean(sky: np.ndarray) -> np.ndarray:
    """No speckle: sky islands and ground pinholes of fewer than MIN_REGION_CELLS cells are
    flipped (a morphological opening would also erase real sky strips narrower than three
    cells, such as a street canyon seen from below)."""
    return _drop_small(_drop_small(sky, 1), 0)


def sky_probability(forest: TreeEnsemble, bgr: np.ndarray,
                    cells_inside: np.ndarray | None = None,
                    quarter: np.ndarray | None = None) -> np.ndarray:
    """P(sky) per cell as a (rows, cols) float32 map.

    ``cells_inside``: which cells (row-major) can be usable at all; the others are outside
    the field of view, get 1 without being classified (a fisheye frame's corners: about a
    third of its cells), and are masked anyway.
    """
    rows, cols = grid_shape(*bgr.shape[:2])
    x = cell_features(bgr, quarter)
    if cells_inside is None:
        return forest.predict_proba(x).reshape(rows, cols)
    p = np.ones(rows * cols, np.float32)
    p[cells_inside] = forest.predict_proba(x[cells_inside])
    return p.reshape(rows, cols)


def keypoint_votes(cell_p: np.ndarray, points: np.ndarray, is_sky: np.ndarray,
                   settings: MaskSettings) -> np.ndarray:
    """``cell_p`` with the cells the keypoint model has outvoted set to 1 (sky).

    Why: the keypoint model reads each keypoint's own patch and is the better judge where
    keypoints are (its decisions are made anyway); the cell forest sees 16 px averages and
    misses, for example, bright haze near a fisheye rim. A cell needs several keypoints, nearly
    all called sky, so one wrong keypoint decision does not blank a cell.
    """
    if settings.keypoint_votes <= 0 or len(points) == 0:
        return cell_p
    rows, cols = cell_p.shape
    xs, ys = pixel_index(points, CELL_PX, cols, rows)
    cell = ys * cols + xs
    total = np.bincount(cell, minlength=rows * cols)
    sky = np.bincount(cell, weights=np.asarray(is_sky, np.float64), minlength=rows * cols)
    outvoted = (total >= settings.keypoint_votes) & (sky >= settings.keypoint_share * total)
    if not outvoted.any():
        return cell_p
    out = cell_p.ravel().copy()
    out[outvoted] = 1.0
    return out.reshape(rows, cols)


def cells_inside(fov_mask: np.ndarray | None) -> np.ndarray | None:
    """Row-major flags of the cells that overlap the field of view (None: all of them)."""
    if fov_mask is None:
        return None
    rows, cols = grid_shape(*fov_mask.shape[:2])
    m = fov_mask[:rows * CELL_PX, :cols * CELL_PX]
    return cv2.resize(m, (cols, rows), interpolation=cv2.INTER_AREA).ravel() > 0


#: which sky regions of the cell map stay sky: ``anywhere`` (an upward camera: its sky is
#: in the middle), those reaching the frame's ``top`` row (an upright camera), or those
#: reaching any ``edge`` of the frame (a frame without a lens circle, its roll unknown)
SKY_REACHES = ("anywhere", "top", "edge")
#: under ``edge``, a region reaching no edge is still sky when it covers at least this share of
#: the frame's cells: sky is one or a few large regions, and a large one is plausible wherever
#: it lies (an upward camera whose lens circle was not found, a courtyard seen from below).
#: Measured: the enclosed regions the forest calls sky on the KITTI drive's walls cover at most
#: 7.7% of a frame, an all-sky imager's sky without its circle 54-63%
ENCLOSED_SKY_MIN_SHARE = 0.2


def sky_reach(orientation: str, fov: FieldOfView, upright: bool = False) -> str:
    """Where a plausible sky region reaches, for a camera of ``orientation``
    (``camera.orientation``; ``upright``: a gravity camera within 45 degrees of upright).

    Sky is one or a few large regions on the upper or outer side of the frame: a bright
    region enclosed by others (a sunlit wall between roofs and windows, a window indoors) is
    not sky. An upright camera's sky reaches the top row. A frame without a lens circle or a
    field-of-view mask, held at any roll, has its sky reach some edge of the frame; inside a
    lens circle sky may lie in the middle (an upward fisheye), so there, unless the camera is
    known upright, no rule.
    """
    if orientation == "forward" or (orientation == "gravity" and upright):
        return "top"
    if orientation != "up" and not fov.is_circle and fov.mask is None:
        return "edge"
    return "anywhere"


def edge_labels(labels: np.ndarray, reach: str = "edge") -> np.ndarray:
    """The region labels of a label map found on its top row (``top``) or on any of its edges
    (``edge``)."""
    rows = [labels[0]] if reach == "top" else [labels[0], labels[-1], labels[:, 0],
                                                labels[:, -1]]
    return np.unique(np.concatenate(rows))


def _reaching(sky: np.ndarray, reach: str) -> np.ndarray:
    """``sky`` (0/1 cells) with only the sky regions that reach the top row (``top``), or any
    edge of the frame or ENCLOSED_SKY_MIN_SHARE of its cells (``edge``)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(sky, connectivity=8)
    if n <= 1:
        return sky
    if reach == "top":
        keep = np.zeros(n, bool)
    else:
        keep = stats[:, cv2.CC_STAT_AREA] >= ENCLOSED_SKY_MIN_SHARE * sky.size
    keep[edge_labels(labels, reach)] = True
    keep[0] = False
    return keep[labels].astype(np.uint8)


@dataclass(frozen=True)
class CellDecisions:
    """The cell map as the mask takes it: ``p`` is P(sky) per cell with the cells that the
    cleaning or the reach rule flipped pinned to 0 or 1; ``unreached`` counts the sky cells the
    reach rule gave back to the ground (the frame-level check overriding the cell forest,
    which the node counts in /diagnostics)."""

    p: np.ndarray
    unreached: int


def cell_decisions(cell_p: np.ndarray, settings: MaskSettings,
                   reach: str = "anywhere") -> CellDecisions:
    """Threshold, clean and check the plausibility of one frame's cell map.

    ``reach``: which sky regions are plausible (:func:`sky_reach`); the others stay usable.
    """
    if reach not in SKY_REACHES:
        raise ValueError(f"reach {reach!r}: one of {', '.join(SKY_REACHES)}")
    raw = (cell_p >= settings.threshold).astype(np.uint8)
    cleaned = _clean(raw)
    unreached = 0
    if reach != "anywhere":
        reaching = _reaching(cleaned, reach)
        unreached = int(np.count_nonzero(cleaned)) - int(np.count_nonzero(reaching))
        cleaned = reaching
    # the probability is interpolated, not the decision, so the edge falls between cell centres
    # where P(sky) crosses the threshold; cells the cleaning flipped are pinned to their side
    return CellDecisions(np.where(cleaned == raw, cell_p, cleaned.astype(np.float32)), unreached)


def usable_mask(cell_p: np.ndarray, shape: tuple[int, int], settings: MaskSettings,
                fov_mask: np.ndarray | None, reach: str = "anywhere") -> np.ndarray:
    """The mono8 mask (255 = usable, 0 = sky or outside the field of view) at ``shape``.

    ``fov_mask``: uint8 255 inside the field of view at ``shape`` (None: the whole frame).
    ``reach``: which sky regions are plausible (:func:`sky_reach`); the others stay usable.
    """
    return mask_from_cells(cell_decisions(cell_p, settings, reach), shape, settings, fov_mask)


def mask_from_cells(decisions: CellDecisions, shape: tuple[int, int], settings: MaskSettings,
                    fov_mask: np.ndarray | None, full_size_pass: str | None = None) -> np.ndarray:
    """The mono8 mask at ``shape`` of a frame's :func:`cell_decisions`.

    ``full_size_pass``: "compiled" or "numpy" (default :data:`FULL_SIZE_PASS`, read at call
    time): the kernel writes the interpolated, thresholded, cut mask in one pass, copying the
    runs between cells all on one side of the threshold; OpenCV makes it in three. The same
    bytes (test/test_masks.py)."""
    chosen = FULL_SIZE_PASS if full_size_pass is None else full_size_pass
    if chosen not in FULL_SIZE_PASSES:
        raise ValueError(f"mask_from_cells: {chosen!r} is not one of {FULL_SIZE_PASSES}")
    height, width = shape
    # 8-bit probabilities: OpenCV's uint8 resize and threshold are several times faster
    p8 = np.clip(np.rint(decisions.p * 254.0), 0, 254).astype(np.uint8)
    level = float(np.ceil(settings.threshold * 254.0)) - 1.0  # up > level <=> p >= threshold
    # a bilinear upsample stays within its neighbours' range, so a frame whose cells all lie
    # on one side of the threshold (no sky at all: most frames of a forward camera, indoors)
    # has that side everywhere: the same bytes without the full-size pass
    if float(p8.max()) <= level:
        return (np.full((height, width), 255, np.uint8) if fov_mask is None
                else fov_mask.copy())
    if float(p8.min()) > level:
        return np.zeros((height, width), np.uint8)
    if settings.dilate_px == 0:
        return _thresholded(p8, level, height, width, fov_mask, chosen)
    # the sky grown before the field of view is cut
    sky_px = cv2.bitwise_not(_thresholded(p8, level, height, width, None, chosen))
    k = 2 * settings.dilate_px + 1
    sky_px = cv2.dilate(sky_px, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    usable = cv2.bitwise_not(sky_px)
    if fov_mask is not None:
        cv2.bitwise_and(usable, fov_mask, dst=usable)
    return usable


def _thresholded(p8: np.ndarray, level: float, height: int, width: int,
                 fov_mask: np.ndarray | None, full_size_pass: str) -> np.ndarray:
    """255 where the cell map interpolated to the frame (:func:`_upsample`) is at most
    ``level``, cut to ``fov_mask`` when one is given: one compiled pass, or three of OpenCV's."""
    if full_size_pass == "compiled" and _mask_kernel is not None:
        usable = np.empty((height, width), np.uint8)
        inside = None if fov_mask is None else np.ascontiguousarray(fov_mask)
        _mask_kernel.usable(np.ascontiguousarray(p8), p8.shape[0], p8.shape[1], CELL_PX,
                            int(level), inside, usable, height, width)
        return usable
    up = _upsample(p8, height, width)
    _, usable = cv2.threshold(up, level, 255, cv2.THRESH_BINARY_INV, dst=up)
    if fov_mask is not None:
        cv2.bitwise_and(usable, fov_mask, dst=usable)
    return usable


def _upsample(p8: np.ndarray, height: int, width: int) -> np.ndarray:
    """The cell map interpolated to ``height`` x ``width``: bilinear over the whole cells, the
    last partial cell repeating the border (rows are written in place: a frame of 966 rows has
    six past the last whole cell, and padding a copy cost 0.3 ms).

    Why INTER_LINEAR_EXACT: at an integer scale it is the exact bilinear value rounded half up,
    bit-exact on every platform and OpenCV version, where INTER_LINEAR's fixed point differs
    between its vectorised and plain code (and so between machines); it is what the compiled
    pass computes (``_mask_kernel.c``). The two differ on 6 pixels in 100,000 of real masks."""
    rows, cols = p8.shape
    grid_h, grid_w = rows * CELL_PX, cols * CELL_PX
    if grid_w != width or grid_h > height:  # columns past the last cell, or a tiny frame
        up = cv2.resize(p8, (grid_w, grid_h), interpolation=cv2.INTER_LINEAR_EXACT)
        up = up[:height, :width]
        if up.shape != (height, width):
            up = cv2.copyMakeBorder(up, 0, height - up.shape[0], 0, width - up.shape[1],
                                    cv2.BORDER_REPLICATE)
        return np.ascontiguousarray(up)
    out = np.empty((height, width), np.uint8)
    cv2.resize(p8, (grid_w, grid_h), dst=out[:grid_h], interpolation=cv2.INTER_LINEAR_EXACT)
    out[grid_h:] = out[grid_h - 1]
    return out


def fov_mask(fov: FieldOfView, height: int, width: int) -> np.ndarray | None:
    """uint8 255 where the keypoint path keeps keypoints (inside a lens, ``margin`` from its
    rim, or the FoV mask file); None when that is the whole frame."""
    if fov.mask is not None:
        return np.where(fov.mask, np.uint8(255), np.uint8(0))
    if not fov.is_circle:
        return None
    out = np.zeros((height, width), np.uint8)
    for c in fov.circles:
        radius = int(np.floor(max(c.radius - fov.margin, 0.0)))
        cv2.circle(out, (int(round(c.center_x)), int(round(c.center_y))), radius, 255, -1,
                   lineType=cv2.LINE_8)
    return out
