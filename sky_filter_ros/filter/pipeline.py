"""SkyFilter: ORB features plus the model plus a threshold, as plain Python (no ROS).

The node, the bag tools, the benchmark and the evaluation all call :meth:`SkyFilter.process`;
none of them classifies keypoints any other way. A SkyFilter is immutable: changing a setting
makes a new one (:meth:`SkyFilter.reconfigure`), so a node can swap its whole configuration
between two frames and never run half of one.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sky_filter_ros.errors import IncompatibleModel, InputError, SettingsError
from sky_filter_ros.filter import dense_mask, elevation, features, model
from sky_filter_ros.filter.dense_mask import MaskSettings
from sky_filter_ros.filter.features import Keypoints, OrbSettings
from sky_filter_ros.filter.fov import FieldOfView, FovSettings, detect_fov, fov_from_settings
from sky_filter_ros.filter.fov_consensus import VOTES, FovVote
from sky_filter_ros.settings.spec import check_fields, setting

#: the models shipped with the package (package data beside the code: installed by colcon)
MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
DEFAULT_MODEL_PATH = MODELS_DIR / "sky_filter_default.joblib"
#: the shipped model for greyscale cameras (trained on the same images, greyed)
MONO_MODEL_PATH = MODELS_DIR / "sky_filter_mono.joblib"
#: trained also on blurred copies of the images (docs/accuracy.md, blurred frames): for a
#: camera whose frames are often motion-blurred or soft
BLUR_MODEL_PATH = MODELS_DIR / "sky_filter_blur.joblib"
#: the shipped models by the names the ``model`` parameter takes
SHIPPED_MODELS = {"default": DEFAULT_MODEL_PATH, "mono": MONO_MODEL_PATH,
                  "blur": BLUR_MODEL_PATH}


def model_path_for(choice: str) -> Path:
    """The model file a ``model`` choice names: a shipped model's name, else a path as given.

    A robot picks a model by what its camera is (colour, greyscale, often blurred), not by
    where pip or colcon put the files; a path still selects a model of one's own."""
    return SHIPPED_MODELS.get(choice, Path(choice).expanduser())


DEFAULT_MAX_IMAGE_PIXELS = 16_000_000


def check_compatible(m: model.ModelFile, orb: OrbSettings) -> np.ndarray:
    """Column indices of the model's features; IncompatibleModel when it cannot be reproduced.

    ORB settings that change what a feature means must match the training run: WTA_K and the
    patch size define the descriptor bits, the score type the response. The others (number of
    keypoints, pyramid, FAST threshold) only change which keypoints are found and stay free to tune.
    """
    schema = m.metadata.get("feature_schema")
    if schema not in features.READABLE_SCHEMAS:
        raise IncompatibleModel(f"model uses feature schema {schema!r}; this sky_filter_ros "
                                f"computes {features.FEATURE_SCHEMA!r}: retrain it or update")
    try:
        columns = features.column_indices(m.feature_names)
    except (SettingsError, KeyError) as exc:
        raise IncompatibleModel(f"model features cannot be computed: {exc}") from exc
    if len(columns) != m.ensemble.n_features:
        raise IncompatibleModel("model feature list does not match its trees")
    trained = m.metadata.get("orb", {})
    names = set(m.feature_names)
    must_match = ["wta_k"]
    if any(n.startswith("bit_") for n in names):
        must_match.append("patch_size")
    if "kp_response" in names:
        must_match.append("score_type")
    for key in must_match:
        if key in trained and trained[key] != getattr(orb, key):
            raise IncompatibleModel(f"orb.{key}={getattr(orb, key)!r} differs from the model's "
                                    f"training value {trained[key]!r}, which its features need")
    return columns


@dataclass
class FilterResult:
    """Every ORB keypoint of one frame with its sky probability and decision."""

    keypoints: Keypoints
    sky_probability: np.ndarray  # (N,) float32
    is_sky: np.ndarray  # (N,) bool
    fov: FieldOfView
    timings_ms: dict[str, float] = field(default_factory=dict)
    #: mono8 dense mask, 255 = usable, 0 = sky or outside the FoV (when it was asked for)
    usable: np.ndarray | None = None
    #: the quarter-size copy (two area halvings) of the input array itself, when the frame
    #: made one and the pipeline read the input unconverted (a BGR frame): the masked image
    #: reuses it instead of making its own (about 1 ms a frame)
    quarter: np.ndarray | None = None
    #: sky cells of the mask that the reach rule gave back to the ground (a bright region
    #: enclosed by others: ``dense_mask.sky_reach``); 0 without a mask
    mask_cells_unreached: int = 0

    @property
    def points(self) -> np.ndarray:
        return self.keypoints.points

    @property
    def descriptors(self) -> np.ndarray:
        return self.keypoints.descriptors

    @property
    def size(self) -> np.ndarray:
        return self.keypoints.size

    @property
    def angle(self) -> np.ndarray:
        return self.keypoints.angle

    @property
    def response(self) -> np.ndarray:
        return self.keypoints.response

    @property
    def octave(self) -> np.ndarray:
        return self.keypoints.octave

    @property
    def n_sky(self) -> int:
        return int(self.is_sky.sum())

    @property
    def n_kept(self) -> int:
        return len(self.is_sky) - self.n_sky


CAMERA_ORIENTATIONS = ("unknown", "forward", "up", "gravity")


@dataclass(frozen=True)
class CameraSettings:
    """What a robot knows of where its camera looks: the sky is above the horizon.

    A forward camera (a car's, a ground robot's) sees the ground below the horizon; bright
    asphalt and sunlit walls there are as bright and smooth as a grey sky, and the model alone
    takes some of them for sky. With ``orientation: forward`` no keypoint or mask cell further
    than ``below_horizon`` of the frame height below the horizon row is ever sky. ``up`` and
    ``unknown`` apply no such rule (an upward fisheye sees sky everywhere inside its circle);
    the mask's sky regions must reach the frame's top (forward) or, in a frame without a lens
    circle, any edge of it (unknown): :func:`dense_mask.sky_reach`.
    ``gravity``: a camera at any tilt, with an IMU beside it and its calibration; the rule is
    by elevation angle (:mod:`sky_filter_ros.filter.elevation`), and until both are there, none.
    """

    orientation: str = setting("unknown", "where the camera looks: forward (the ground is below "
                               "camera.horizon_row: never sky there), gravity (a camera at any "
                               "tilt: never sky more than camera.below_horizon_deg below the "
                               "horizontal, from the imu topic and camera_info), up (no rule) "
                               "or unknown (no horizon rule; in a frame without a lens circle "
                               "only sky regions reaching the frame's edge or covering a fifth "
                               "of it are masked)",
                               choices=CAMERA_ORIENTATIONS)
    horizon_row: float = setting(0.5, "forward: the horizon's row as a share of the frame height "
                                 "from the top (0.5: optical axis level, principal point at the "
                                 "centre)", low=0.0, high=1.0)
    below_horizon: float = setting(0.05, "forward: keypoints and mask cells more than this share "
                                   "of the frame height below the horizon row are never sky",
                                   low=0.0, high=1.0)
    horizon_from_camera_info: bool = setting(
        True, "forward: take the horizon row from the principal point (cy) of the camera_info "
        "beside the images when one arrives (a level camera's horizon passes through it), "
        "instead of camera.horizon_row")

    below_horizon_deg: float = setting(5.0, "gravity: keypoints and mask cells whose ray points "
                                       "more than this many degrees below the horizontal are "
                                       "never sky", low=0.0, high=90.0)
    imu_to_camera: str = setting("optical", "gravity: how the imu topic's frame turns into the "
                                 "camera's optical frame: optical (the IMU reports in it), body "
                                 "(x forward, y left, z up, of a camera looking along x) or a "
                                 "quaternion 'qx qy qz qw' (tf2_echo <optical frame> <imu frame>)")

    def validate(self) -> None:
        check_fields(self)
        elevation.rotation_from_text(self.imu_to_camera)

    def ground_from(self, height: int, principal_row: float | None = None) -> float | None:
        """The first image row that is ground, never sky; None: no rule. ``principal_row``:
        the calibration's cy in pixels of frames of this height, used as the horizon when
        ``horizon_from_camera_info``."""
        if self.orientation != "forward":
            return None
        horizon = self.horizon_row * height
        if self.horizon_from_camera_info and principal_row is not None \
                and 0.0 < principal_row < height:
            horizon = principal_row
        return horizon + self.below_horizon * height


@dataclass(frozen=True)
class FilterSettings:
    """Everything a SkyFilter needs besides its model: one immutable value, swapped whole."""

    orb: OrbSettings = OrbSettings()
    fov: FovSettings = FovSettings()
    sky_threshold: float = setting(0.5, "keypoints with sky probability >= this are removed; "
                                   "default: the operating threshold recorded in the model file",
                                   low=0.0, high=1.0)
    max_image_pixels: int = setting(DEFAULT_MAX_IMAGE_PIXELS, "larger images are refused and "
                                    "counted", low=1, high=200_000_000)
    mask: MaskSettings = MaskSettings()
    camera: CameraSettings = CameraSettings()

    def validate(self) -> None:
        self.orb.validate()
        self.fov.validate()
        self.mask.validate()
        self.camera.validate()
        check_fields(self)


class SkyFilter:
    """Classifies the ORB keypoints of an image as sky or not."""

    def __init__(self, model_file: model.ModelFile, settings: FilterSettings,
                 model_path: str = "") -> None:
        settings.validate()
        self.model = model_file
        self.settings = settings
        self.model_path = model_path
        self._columns = check_compatible(model_file, settings.orb)
        self._orb = settings.orb.create()
        # shared with copies of the same FoV settings (reconfigure), so threads that each hold
        # a copy see one field of view per frame size
        self._fov_cache: dict[tuple[int, int], FovVote] = {}
        self._fov_lock = threading.Lock()
        self._mask_forest: model.TreeEnsemble | None = None
        self._mask_problem = ""
        try:
            self._mask_forest = dense_mask.check_mask_model(model_file)
        except IncompatibleModel as exc:  # keypoints still work; a mask request says why not
            self._mask_problem = str(exc)
        self._fov_masks: dict[tuple[int, int, str, float, int],
                              tuple[np.ndarray | None, np.ndarray | None]] = {}
        self._centres: dict[tuple[int, int], np.ndarray] = {}  # cell centres per frame size
        self._cell_rays: dict[elevation.Lens, np.ndarray] = {}  # their rays, per lens

    @classmethod
    def load(cls, path: str | Path | None = None, sky_threshold: float | None = None,
             fov: FovSettings | None = None, max_image_pixels: int = DEFAULT_MAX_IMAGE_PIXELS,
             **orb_settings: Any) -> SkyFilter:
        """Load a model file (the shipped one when ``path`` is empty) with these settings.

        ``sky_threshold`` and ``mask.threshold`` are the operating thresholds recorded in the
        model file (``sky_threshold`` unless given).
        """
        path = Path(path) if path else DEFAULT_MODEL_PATH
        m = model.load(path)
        threshold = m.operating_threshold if sky_threshold is None else sky_threshold
        settings = FilterSettings(OrbSettings(**orb_settings), fov or FovSettings(),
                                  float(threshold), max_image_pixels,
                                  MaskSettings(threshold=m.mask_operating_threshold))
        return cls(m, settings, str(path))

    def reconfigure(self, settings: FilterSettings | None = None,
                    model_file: model.ModelFile | None = None, model_path: str | None = None,
                    **changes: Any) -> SkyFilter:
        """A new SkyFilter with other settings (and optionally another model); raises, and
        changes nothing, if they are invalid. The FoV cache carries over unless FoV settings
        change."""
        settings = replace(settings or self.settings, **changes)
        new = type(self)(model_file or self.model, settings,
                        self.model_path if model_path is None else model_path)
        if settings.fov == self.settings.fov:
            new._fov_cache, new._fov_lock = self._fov_cache, self._fov_lock
            new._fov_masks = self._fov_masks
        return new

    @property
    def has_mask(self) -> bool:
        """Whether the model file holds a usable mask forest (:attr:`mask_problem`: why not)."""
        return self._mask_forest is not None

    @property
    def mask_problem(self) -> str:
        return self._mask_problem

    def usable_mask(self, bgr: np.ndarray, keypoints: Keypoints, fov: FieldOfView,
                    is_sky: np.ndarray, quarter: np.ndarray | None = None,
                    principal_row: float | None = None,
                    gravity: elevation.Gravity | None = None
                    ) -> tuple[np.ndarray, dense_mask.CellDecisions]:
        """The dense mask of one frame (255 = usable, 0 = sky or outside the field of view)
        and the cell decisions it was made from.

        ``is_sky``: the keypoint decisions (they vote on their cells); ``quarter``: the
        frame's quarter-size copy, when the keypoint features made it."""
        if self._mask_forest is None:
            raise IncompatibleModel(self._mask_problem)
        height, width = bgr.shape[:2]
        # per field of view, not only per size: training and evaluation pass each image's own
        key = (height, width, fov.describe(), fov.margin, id(fov.mask))
        with self._fov_lock:
            if key not in self._fov_masks:
                if len(self._fov_masks) >= 8:  # a node has one camera; a folder has many
                    self._fov_masks.pop(next(iter(self._fov_masks)))
                inside = dense_mask.fov_mask(fov, height, width)
                self._fov_masks[key] = (inside, dense_mask.cells_inside(inside))
            inside, cells = self._fov_masks[key]
        cell_p = dense_mask.sky_probability(self._mask_forest, bgr, cells, quarter)
        cell_p = dense_mask.keypoint_votes(cell_p, keypoints.points, is_sky, self.settings.mask)
        ground = self.ground(self._cell_centres(height, width), height, width, principal_row,
                             gravity, cells=True)
        if ground is not None:  # cells whose centre lies below the horizon: never sky
            cell_p = np.where(ground.reshape(cell_p.shape), np.float32(0), cell_p)
        # sky reaches the top of an upright camera's frame, an edge of a frame without a lens
        # circle: a bright wall enclosed below the skyline is not sky
        reach = dense_mask.sky_reach(self.settings.camera.orientation, fov,
                                     gravity is not None and elevation.upright(gravity.up))
        decisions = dense_mask.cell_decisions(cell_p, self.settings.mask, reach)
        return dense_mask.mask_from_cells(decisions, (height, width), self.settings.mask,
                                          inside), decisions

    def ground(self, points: np.ndarray, height: int, width: int,
               principal_row: float | None = None,
               gravity: elevation.Gravity | None = None, cells: bool = False) -> np.ndarray | None:
        """Which (N, 2) pixels are below the horizon and never sky (``camera.*``); None: no
        rule for this frame (``unknown``, ``up``, or ``gravity`` without a gravity).
        ``cells``: ``points`` are the frame's cell centres, whose rays are kept per lens (they
        cost about 1 ms a frame to make, the dot product with up nothing)."""
        camera = self.settings.camera
        if camera.orientation == "forward":
            row = camera.ground_from(height, principal_row)
            assert row is not None
            return points[:, 1] >= row
        if camera.orientation == "gravity" and gravity is not None:
            lens = gravity.lens.scaled_to(width, height)
            if not cells:
                return elevation.below_horizon(lens, points, gravity.up,
                                               camera.below_horizon_deg)
            rays = self._cell_rays.get(lens)
            if rays is None:
                if len(self._cell_rays) >= 4:  # one camera, or a few calibrations in a row
                    self._cell_rays.pop(next(iter(self._cell_rays)))
                rays = self._cell_rays[lens] = lens.rays(points)
            return elevation.rays_below_horizon(rays, gravity.up, camera.below_horizon_deg)
        return None

    def _cell_centres(self, height: int, width: int) -> np.ndarray:
        key = (height, width)
        centres = self._centres.get(key)
        if centres is None:
            centres = self._centres[key] = dense_mask.cell_centres(height, width)
        return centres

    def field_of_view(self, bgr: np.ndarray) -> FieldOfView:
        """The field of view for frames of this size (one camera): set by the settings, or in
        auto mode detected on its first frame and settled by a vote over a few more
        (:mod:`sky_filter_ros.filter.fov_consensus`)."""
        key = (int(bgr.shape[0]), int(bgr.shape[1]))
        with self._fov_lock:
            vote = self._fov_cache.get(key)
            if vote is None:
                auto = self.settings.fov.mode == "auto"
                vote = FovVote(fov_from_settings(self.settings.fov, bgr), VOTES if auto else 1)
                self._fov_cache[key] = vote
            elif vote.wants_detection():
                vote.add(detect_fov(bgr, self.settings.fov.margin))
            return vote.current

    def fov_settling(self) -> bool:
        """Whether a field of view still awaits detections (before any frame, the first's; then
        the auto vote's of a size seen so far): until then the order of frames decides it."""
        with self._fov_lock:
            return not self._fov_cache or not all(v.settled for v in self._fov_cache.values())

    def frames_until_fov_detection(self, width: int, height: int) -> int | None:
        """Frames of this size processed before the next one whose field of view is detected
        (0: the next; a size not seen yet is detected on its first), None once settled."""
        with self._fov_lock:
            vote = self._fov_cache.get((height, width))
            return 0 if vote is None else vote.frames_until_detection()

    def fov_uncertain(self, width: int, height: int) -> str:
        """Why the auto field of view of this frame size is uncertain ("" when its detections
        agreed, or before they are all in): a fixed camera is then best set by hand."""
        with self._fov_lock:
            vote = self._fov_cache.get((height, width))
            return vote.uncertain if vote is not None else ""

    def classify(self, bgr: np.ndarray, keypoints: Keypoints, fov: FieldOfView,
                 timings: dict[str, float] | None = None,
                 keep: dict[str, np.ndarray] | None = None,
                 grey: np.ndarray | None = None) -> np.ndarray:
        t0 = time.perf_counter()
        x = features.feature_matrix(bgr, keypoints, fov, self._columns, keep, grey)
        t1 = time.perf_counter()
        p = self.model.ensemble.predict_proba(x)
        if timings is not None:
            timings["features"] = (t1 - t0) * 1e3
            timings["classify"] = (time.perf_counter() - t1) * 1e3
        return p

    def process(self, image: np.ndarray, fov: FieldOfView | None = None,
                with_mask: bool = False, with_keypoints: bool = True,
                principal_row: float | None = None,
                gravity: elevation.Gravity | None = None) -> FilterResult:
        """Keypoints, sky probabilities and decisions for one uint8 image (mono or BGR).

        ``with_mask``: also the dense mask (IncompatibleModel when the model file has no mask
        forest). ``with_keypoints=False`` (with ``with_mask``): the mask alone, with no ORB
        pass and no keypoint classified, for a SLAM that detects its own features and reads
        only the mask or the masked image; the result then holds no keypoints, and the mask
        is the cell forest's alone (no keypoint votes).

        ``fov``: this image's field of view; by default the one of its frame size
        (:meth:`field_of_view`, as a node sees one camera). Training detects it on every image,
        since a folder mixes cameras. ``principal_row``: the camera's cy for this frame size
        (from its camera_info), the horizon of a forward camera. ``gravity``: the lens and up
        for ``camera.orientation: gravity`` (None: no rule this frame).
        """
        if isinstance(image, np.ndarray) and image.size > self.settings.max_image_pixels * 3:
            raise InputError("too_large", f"image of {image.shape} exceeds max_image_pixels")
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        bgr = features.to_bgr(image)
        if bgr.shape[0] * bgr.shape[1] > self.settings.max_image_pixels:
            raise InputError(
                "too_large", f"image of {bgr.shape[1]}x{bgr.shape[0]} exceeds max_image_pixels="
                f"{self.settings.max_image_pixels}")
        if bgr.shape[0] < 2 or bgr.shape[1] < 2:
            raise InputError("too_small", f"image of {bgr.shape[1]}x{bgr.shape[0]} is too small")
        grey = image if image.ndim == 2 else None  # a mono camera's frame is what ORB reads
        if self.model.input_kind == "mono" and image.ndim == 3:
            grey, bgr = features.mono_planes(bgr)  # what a model of mono cameras was trained on
        fov = fov or self.field_of_view(bgr)
        t1 = time.perf_counter()
        if not with_keypoints and with_mask:
            return self._mask_only(bgr, fov, timings, t0, t1, principal_row, gravity,
                                   image)
        if grey is None:
            grey = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)  # ORB's input; the features read it too
        keypoints = features.detect(self._orb, bgr, fov, grey)
        t2 = time.perf_counter()
        kept: dict[str, np.ndarray] = {}
        p = self.classify(bgr, keypoints, fov, timings, kept, grey)
        is_sky = p >= self.settings.sky_threshold
        ground = self.ground(keypoints.points, bgr.shape[0], bgr.shape[1], principal_row,
                             gravity)
        if ground is not None:  # below the horizon: never sky
            is_sky &= ~ground
        usable = None
        unreached = 0
        quarter = kept.get("quarter")
        if with_mask:
            t3 = time.perf_counter()
            if quarter is None:
                quarter = dense_mask.quarter_of(bgr)
            usable, decisions = self.usable_mask(bgr, keypoints, fov, is_sky, quarter,
                                                 principal_row, gravity)
            unreached = decisions.unreached
            timings["mask"] = (time.perf_counter() - t3) * 1e3
        timings["fov"] = (t1 - t0) * 1e3
        timings["orb"] = (t2 - t1) * 1e3
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return FilterResult(keypoints, p, is_sky, fov, timings, usable,
                            quarter if bgr is image else None, unreached)

    def _mask_only(self, bgr: np.ndarray, fov: FieldOfView, timings: dict[str, float],
                   t0: float, t1: float, principal_row: float | None,
                   gravity: elevation.Gravity | None, image: np.ndarray) -> FilterResult:
        """The mask route: the cell forest on the quarter-size copy, nothing of ORB."""
        none = features.Keypoints.empty()
        quarter = dense_mask.quarter_of(bgr)
        usable, decisions = self.usable_mask(bgr, none, fov, np.zeros(0, bool), quarter,
                                             principal_row=principal_row, gravity=gravity)
        timings["fov"] = (t1 - t0) * 1e3
        timings["mask"] = (time.perf_counter() - t1) * 1e3
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return FilterResult(none, np.zeros(0, np.float32), np.zeros(0, bool), fov, timings,
                            usable, quarter if bgr is image else None, decisions.unreached)
