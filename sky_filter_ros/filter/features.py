"""Image -> ORB keypoints -> feature matrix: the one definition used by the node and by training.

Everything a model sees is computed here and nowhere else. The training package imports
:func:`extract` (never a copy of it), so a model always reads features computed exactly as they
were at training time. The schema is versioned: a model records ``FEATURE_SCHEMA`` and the names of
the columns it uses, and :mod:`.pipeline` refuses a model whose schema it cannot
reproduce.

Colour statistics are computed on area-downsampled copies of the image (half size for the small
patch, quarter size for the large one), each keypoint's pixels read in place
(:mod:`.patch_stats`, compiled): that keeps the per-frame cost to a few milliseconds on a
1280x966 frame, where full-resolution integral images alone cost more than 10 ms.
Families that cost a map or a gather of their own (the downsampled copies and the large patch,
the small patch, the structure columns) are computed only when a model asks for one of their
columns: the frame's cost is that of the model's features, not of the schema
(``benchmarks/bench_features.py`` gives each family's; ``scripts/cost_frontier.sh`` what the
cheapest sets score).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from operator import attrgetter
from typing import Any

import cv2
import numpy as np

from sky_filter_ros.errors import InputError, SettingsError
from sky_filter_ros.filter import patch_stats, sharpness, structure
from sky_filter_ros.filter.fov import FieldOfView, detect_fov
from sky_filter_ros.settings.spec import check_fields, setting

FEATURE_SCHEMA = "sky-features-3"
#: Schemas whose models this code serves: schema 2 only added columns (the structure ones), and
#: schema 3 the sharpness ones, so every column of an older model is computed exactly as it was.
READABLE_SCHEMAS = ("sky-features-1", "sky-features-2", FEATURE_SCHEMA)

#: the colour channels every colour statistic has, in order
CHANNELS = ("b", "g", "r", "h", "s", "v")

#: Every column the schema defines, in order. A model uses a subset, named in its file.
FEATURE_NAMES: tuple[str, ...] = (
    *(f"centre_{c}" for c in CHANNELS),
    *(f"small_{stat}_{c}" for stat in ("mean", "std") for c in CHANNELS),
    *(f"large_{stat}_{c}" for stat in ("mean", "std") for c in CHANNELS),
    "centre_blue_minus_red",
    "large_blue_minus_red",
    "large_v_over_image_v",
    "kp_size",
    "kp_response",
    "kp_octave",
    "radius_norm",
    *structure.NAMES,  # texture, keypoint density, regions, colour relative to the frame's sky
    *sharpness.NAMES,  # edge sharpness at full resolution
    *(f"bit_{i:03d}" for i in range(256)),
)
FEATURE_INDEX = {name: i for i, name in enumerate(FEATURE_NAMES)}
SMALL_PATCH: tuple[str, ...] = tuple(n for n in FEATURE_NAMES if n.startswith("small_"))
#: the columns read from the large patch (the quarter-size copy's box statistics)
LARGE_PATCH: tuple[str, ...] = tuple(n for n in FEATURE_NAMES if n.startswith("large_"))
CONTEXT_FEATURES: tuple[str, ...] = tuple(n for n in FEATURE_NAMES if not n.startswith("bit_"))
DESCRIPTOR_BITS: tuple[str, ...] = tuple(n for n in FEATURE_NAMES if n.startswith("bit_"))

#: Half-widths of the patches, in pixels of the downsampled images (x2 and x4 in the original):
#: the small patch covers about 6x6 original pixels, the large one about 36x36.
SMALL_PATCH_RADIUS = 1
LARGE_PATCH_RADIUS = 4

_SCORE_TYPES = {"harris": cv2.ORB_HARRIS_SCORE, "fast": cv2.ORB_FAST_SCORE}


@dataclass(frozen=True)
class OrbSettings:
    """Every cv2.ORB setting, with OpenCV's defaults except ``n_features``.

    Ranges are the ones OpenCV accepts without misbehaving; the node's ``orb.*`` parameters,
    the YAML check and the CLI options are generated from them
    (:mod:`sky_filter_ros.settings.spec`).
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
    # the model's features read the descriptor bits (patch size) and the response (score
    # type): the node takes both from the model file, they are no parameters
    score_type: str = setting("harris", "ORB: keypoint ranking score",
                              choices=tuple(_SCORE_TYPES), parameter=False)
    patch_size: int = setting(31, "ORB: descriptor patch size, pixels", low=2, high=255,
                              parameter=False)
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


def as_mono(image: np.ndarray) -> np.ndarray:
    """A colour frame as a greyscale camera gives it, in the 3-channel layout the features read
    (B = G = R): what a model for mono cameras is trained on and fed."""
    return mono_planes(image)[1]


def mono_planes(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(grey, :func:`as_mono` of it): the grey plane too, which is what ORB reads (:func:`detect`
    need not convert it again)."""
    grey = cv2.cvtColor(to_bgr(image), cv2.COLOR_BGR2GRAY)
    return grey, cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)


def detect(orb: cv2.ORB, bgr: np.ndarray, fov: FieldOfView,
           grey: np.ndarray | None = None) -> Keypoints:
    """ORB keypoints and descriptors, with those outside the field of view dropped.

    ``grey``: the frame as ORB reads it, when the caller has it (a mono camera's own frame:
    ``BGR2GRAY`` of its ``GRAY2BGR`` copy gives it back exactly, at 0.3 ms a 1280x966 frame).
    """
    if grey is None:
        grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    kps, desc = orb.detectAndCompute(grey, None)
    if not kps:
        return Keypoints.empty()
    # one attribute at a time, straight into an array: 2x faster than a list per attribute and
    # 5x faster than a tuple per keypoint (0.2 ms of a 2000-keypoint frame)
    def attribute(name: str, dtype: type) -> np.ndarray:
        return np.fromiter(map(attrgetter(name), kps), dtype, count=len(kps))

    found = Keypoints(cv2.KeyPoint_convert(kps).astype(np.float32, copy=False),
                      attribute("size", np.float32), attribute("angle", np.float32),
                      attribute("response", np.float32), attribute("octave", np.int32), desc)
    return found.subset(fov.inside(found.points))


def downsample(bgr: np.ndarray, factor: int) -> np.ndarray:
    """Area-average by an integer factor; the last rows / columns that do not fill a block are
    dropped, which keeps OpenCV on its fast integer-ratio path (a 966-row frame's quarter would
    otherwise take 10x longer)."""
    h, w = downsampled_size(bgr.shape[:2], factor)
    return cv2.resize(bgr[:h * factor, :w * factor], (w, h), interpolation=cv2.INTER_AREA)


def downsampled_size(size: tuple[int, ...], factor: int) -> tuple[int, int]:
    """(height, width) of :func:`downsample`'s copy of an image of ``size`` (height, width)."""
    return max(size[0] // factor, 1), max(size[1] // factor, 1)


def _named(prefix: str, block: np.ndarray) -> dict[str, np.ndarray]:
    """The six B, G, R, H, S, V columns of ``block`` under their schema names."""
    return {f"{prefix}_{c}": block[:, i] for i, c in enumerate(CHANNELS)}


def feature_matrix(bgr: np.ndarray, keypoints: Keypoints, fov: FieldOfView,
                   columns: np.ndarray | None = None,
                   keep: dict[str, np.ndarray] | None = None,
                   grey: np.ndarray | None = None) -> np.ndarray:
    """The (N, len(columns)) float32 feature matrix of ``keypoints`` in ``bgr``.

    ``columns`` are indices into FEATURE_NAMES (all of them when None). Descriptor bits are
    only unpacked when a requested column needs them. ``keep``: receives the ``quarter``-size
    copy made on the way (when the columns read one), so the dense mask of the same frame need
    not make it again.
    ``grey``: the grey plane ORB read (``BGR2GRAY`` of ``bgr``), which the sharpness columns
    read; made here when not given.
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
        xs, ys = patch_stats.pixel_index(pts, 1.0, width, height)
        centre_bgr = bgr.reshape(-1, 3).take(ys * width + xs, axis=0)[:, None, :]
        centre_hsv = cv2.cvtColor(centre_bgr, cv2.COLOR_BGR2HSV)
        centre = np.hstack([centre_bgr[:, 0, :], centre_hsv[:, 0, :]]).astype(np.float32)
        asked = {FEATURE_NAMES[i] for i in wanted}
        sharp = asked & set(sharpness.NAMES)
        # the sharpness ratio is taken against a texture column, asked for or not
        for_structure = asked | ({sharpness.COARSE} if sharpness.RATIO in sharp else set())
        needs_structure = bool(for_structure & set(structure.NAMES))
        needs_small = bool(asked & set(SMALL_PATCH))
        # the region columns compare the large patch's colour with the frame's sky
        needs_large = bool(asked & set(LARGE_PATCH) or for_structure & set(structure.REGIONS))
        # the texture and region maps read the quarter-size copy; the keypoint density only
        # counts keypoints on its grid
        needs_quarter = needs_large or bool(for_structure
                                            & set(structure.TEXTURE + structure.REGIONS))
        columns_by_name: dict[str, np.ndarray] = {
            **_named("centre", centre),
            "centre_blue_minus_red": centre[:, 0] - centre[:, 2],
            "kp_size": keypoints.size,
            "kp_response": keypoints.response,
            "kp_octave": keypoints.octave,
            "radius_norm": fov.radius_norm(pts),
        }
        # the half- and quarter-size copies only for a model whose columns read them: a model
        # of the keypoint's own pixels and full-resolution edges pays none of their cost
        half = downsample(bgr, 2) if needs_quarter or needs_small else None
        quarter = downsample(half, 2) if half is not None and needs_quarter else None
        if keep is not None and quarter is not None:
            keep["quarter"] = quarter
        large_mean = np.zeros((n, len(CHANNELS)))  # read only by the region columns
        if quarter is not None and needs_large:
            quarter_hsv = cv2.cvtColor(quarter, cv2.COLOR_BGR2HSV)
            large_mean, large_std = patch_stats.box_stats((quarter, quarter_hsv), pts, 4.0,
                                                          LARGE_PATCH_RADIUS)
            image_v = float(structure.channel_means(quarter_hsv)[2]) + 1.0
            columns_by_name.update({
                **_named("large_mean", large_mean), **_named("large_std", large_std),
                "large_blue_minus_red": large_mean[:, 0] - large_mean[:, 2],
                "large_v_over_image_v": large_mean[:, 5] / image_v})
        if half is not None and needs_small:  # 0.5-0.7 ms a frame
            small_mean, small_std = patch_stats.gathered_stats(half, pts, 2.0,
                                                                SMALL_PATCH_RADIUS)
            columns_by_name.update(_named("small_mean", small_mean))
            columns_by_name.update(_named("small_std", small_std))
        if needs_structure:  # maps that cost: only the families asked for
            size = downsampled_size(downsampled_size((height, width), 2), 2)
            columns_by_name.update(structure.columns(size, quarter, pts, large_mean,
                                                     for_structure))
        if sharp:
            if grey is None:
                grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
            columns_by_name.update(sharpness.columns(grey, pts,
                                                     columns_by_name.get(sharpness.COARSE)))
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
    grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    keypoints = detect(detector, bgr, fov, grey)
    return keypoints, feature_matrix(bgr, keypoints, fov, columns, grey=grey), fov


def column_indices(names: list[str] | tuple[str, ...]) -> np.ndarray:
    """Indices of named features; SettingsError for a name this schema does not define."""
    unknown = [n for n in names if n not in FEATURE_INDEX]
    if unknown:
        raise SettingsError(f"feature schema {FEATURE_SCHEMA} has no features {unknown[:5]}")
    return np.array([FEATURE_INDEX[n] for n in names], np.intp)
