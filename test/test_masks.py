"""The dense sky mask, the masked image and their model-file forest, without DDS."""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import pytest
from helpers import enclosed_bright_region_frame

from sky_filter_ros.errors import IncompatibleModel, ModelError
from sky_filter_ros.filter import dense_mask, masked_image, model
from sky_filter_ros.filter.dense_mask import MaskSettings
from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH, SkyFilter
from sky_filter_training.evaluation import mask_scoring


def test_shipped_model_has_a_mask_forest(sky_filter):
    assert sky_filter.has_mask, sky_filter.mask_problem
    meta = sky_filter.model.mask_metadata
    assert meta["schema"] == dense_mask.CELL_SCHEMA and meta["cell_px"] == dense_mask.CELL_PX
    assert meta["feature_names"] == list(dense_mask.CELL_FEATURE_NAMES)
    assert sky_filter.model.mask.n_features == len(dense_mask.CELL_FEATURE_NAMES)


def test_mask_shape_values_and_field_of_view(sky_filter, fisheye_frames):
    for image, sky in fisheye_frames:
        result = sky_filter.process(image, with_mask=True)
        usable = result.usable
        assert usable.dtype == np.uint8 and usable.shape == image.shape[:2]
        assert set(np.unique(usable)) <= {0, 255}
        inside = dense_mask.fov_mask(result.fov, *image.shape[:2])
        assert inside is not None  # an upward fisheye frame: the lens circle was found
        assert not usable[inside == 0].any()  # nothing outside the lens is usable
        # a property of a working no-harm mask on these frames: the ground is kept (99.97% or
        # more of its pixels here) and more than half of the true sky is masked (58-83%)
        valid = inside > 0
        masked_sky = np.mean(usable[sky & valid] == 0)
        kept_ground = np.mean(usable[~sky & valid] == 255)
        assert masked_sky > 0.5 and kept_ground > 0.99, (masked_sky, kept_ground)
        # the keypoint path is the same with or without the mask
        plain = sky_filter.process(image)
        np.testing.assert_array_equal(plain.sky_probability, result.sky_probability)
        assert plain.usable is None


def test_dilation_only_grows_the_sky(sky_filter, fisheye_frames):
    image, _ = fisheye_frames[0]
    masks = {d: sky_filter.reconfigure(mask=replace(sky_filter.settings.mask, dilate_px=d)).process(
        image, with_mask=True).usable for d in (0, 4, 16)}
    assert np.all(masks[4][masks[0] == 0] == 0) and np.all(masks[16][masks[4] == 0] == 0)
    assert (masks[0] == 0).sum() < (masks[4] == 0).sum() < (masks[16] == 0).sum()


def test_usable_mask_is_clean_and_follows_the_cells():
    p = np.zeros((6, 8), np.float32)
    p[:3, :] = 0.9  # top half sky
    p[5, 7] = 0.95  # a lone sky cell: speckle, removed
    p[1, 1] = 0.1  # a lone ground cell inside the sky: a pinhole, filled
    usable = dense_mask.usable_mask(p, (6 * 16 + 5, 8 * 16 + 3), MaskSettings(), None)
    assert usable.shape == (101, 131)
    assert not usable[:40].any()  # sky rows, pinhole filled
    assert usable[56:].all()  # ground rows, speckle gone, partial last cells repeat the border



def _usable_by_full_upsample(cell_p: np.ndarray, shape: tuple[int, int],
                             settings: MaskSettings, fov: np.ndarray | None) -> np.ndarray:
    """The mask the long way: every frame interpolated to full size, padded, thresholded (what
    usable_mask did before its shortcuts; the cells' cleaning is the same function)."""
    height, width = shape
    rows, cols = cell_p.shape
    raw = (cell_p >= settings.threshold).astype(np.uint8)
    cleaned = dense_mask._clean(raw)
    p = np.where(cleaned == raw, cell_p, cleaned.astype(np.float32))
    p8 = np.clip(np.rint(p * 254.0), 0, 254).astype(np.uint8)
    up = cv2.resize(p8, (cols * 16, rows * 16),
                    interpolation=cv2.INTER_LINEAR_EXACT)[:height, :width]
    up = cv2.copyMakeBorder(up, 0, height - up.shape[0], 0, width - up.shape[1],
                            cv2.BORDER_REPLICATE)
    level = float(np.ceil(settings.threshold * 254.0)) - 1.0
    sky = up > level
    if settings.dilate_px:
        k = 2 * settings.dilate_px + 1
        sky = cv2.dilate(sky.astype(np.uint8),
                         cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k))) > 0
    usable = np.where(sky, 0, 255).astype(np.uint8)
    return usable if fov is None else usable & fov


FULL_SIZE_PASSES = ["numpy"] + (["compiled"] if dense_mask.FULL_SIZE_PASS == "compiled" else [])


@pytest.mark.parametrize("full_size_pass", FULL_SIZE_PASSES)
@pytest.mark.parametrize("shape", [(966, 1280), (375, 1241), (101, 131), (10, 12), (1, 1),
                                   (31, 16)])
def test_usable_mask_shortcuts_give_the_full_upsample_bytes(shape, full_size_pass, monkeypatch):
    """A frame with no sky cell (or only sky) skips the full-size pass, frame rows past the
    last whole cell are written in place, and the compiled pass writes the runs between cells
    on one side of the threshold as constants: the bytes must be those of the long way, on
    either pass (a robot without a compiler gets the same mask)."""
    monkeypatch.setattr(dense_mask, "FULL_SIZE_PASS", full_size_pass)
    rng = np.random.default_rng(3)
    rows, cols = dense_mask.grid_shape(*shape)
    fov = np.zeros(shape, np.uint8)
    cv2.circle(fov, (shape[1] // 2, shape[0] // 2), max(shape) // 2, 255, -1)
    smooth = cv2.resize(rng.random((3, 4)).astype(np.float32), (cols, rows))
    maps = {"mixed": smooth, "no sky": smooth * 0.5, "all sky": 0.96 + smooth * 0.04,
            "noise": rng.random((rows, cols)).astype(np.float32)}
    for name, cell_p in maps.items():
        for settings in (MaskSettings(threshold=0.9), MaskSettings(threshold=0.5, dilate_px=3),
                         MaskSettings(threshold=0.5), MaskSettings(threshold=0.0),
                         MaskSettings(threshold=1.0)):
            for inside in (None, fov):
                got = dense_mask.usable_mask(cell_p, shape, settings, inside)
                want = _usable_by_full_upsample(cell_p, shape, settings, inside)
                assert got.shape == shape and got.dtype == np.uint8 and got.flags.c_contiguous
                assert np.array_equal(got, want), (name, settings, inside is None)
    # the no-sky shortcut hands out its own copy: the cached field-of-view mask stays intact
    got = dense_mask.usable_mask(maps["no sky"], shape, MaskSettings(threshold=0.9), fov)
    got[:] = 7
    assert set(np.unique(fov)) <= {0, 255}

def test_model_without_mask_forest_says_how_to_get_one(tmp_path, sky_filter, fisheye_frames):
    m = sky_filter.model
    path = tmp_path / "keypoints_only.joblib"
    model.save(path, m.ensemble, m.metadata, m.checks["check_x"], m.checks["check_p"])
    f = SkyFilter.load(path)
    assert not f.has_mask and "sky-filter-train mask" in f.mask_problem
    image, _ = fisheye_frames[0]
    assert f.process(image).n_kept == sky_filter.process(image).n_kept
    with pytest.raises(IncompatibleModel, match="sky-filter-train mask"):
        f.process(image, with_mask=True)


def test_mask_forest_is_verified_when_loaded(tmp_path, sky_filter):
    m = sky_filter.model
    good = tmp_path / "good.joblib"
    check = (m.checks["mask.check_x"], m.checks["mask.check_p"])
    model.with_mask(DEFAULT_MODEL_PATH, good, m.mask, m.mask_metadata, check)
    again = model.load(good)
    np.testing.assert_array_equal(again.mask.threshold, m.mask.threshold)
    # a mask forest whose self-check rows disagree with its trees is refused
    bad = tmp_path / "bad.joblib"
    model.with_mask(DEFAULT_MODEL_PATH, bad, m.mask, m.mask_metadata,
                    (check[0], 1.0 - check[1]))
    with pytest.raises(ModelError, match="mask forest self-check failed"):
        model.load(bad)
    # a mask forest of another cell size cannot be used, and says why
    other = tmp_path / "other.joblib"
    model.with_mask(DEFAULT_MODEL_PATH, other, m.mask, {**m.mask_metadata, "cell_px": 8}, check)
    f = SkyFilter.load(other)
    assert not f.has_mask and "retrain the mask" in f.mask_problem


@pytest.mark.parametrize("encoding", ["mono8", "mono16", "bgr8"])
def test_masked_image_keeps_usable_pixels_and_smooths_the_rest(sky_filter, fisheye_frames,
                                                               encoding):
    image, _ = fisheye_frames[0]
    usable = sky_filter.process(image, with_mask=True).usable
    source = {"mono8": cv2.cvtColor(image, cv2.COLOR_BGR2GRAY),
              "mono16": cv2.cvtColor(image, cv2.COLOR_BGR2GRAY).astype(np.uint16) * 257,
              "bgr8": image}[encoding]
    out = masked_image.apply(source, usable)
    assert out.dtype == source.dtype and out.shape == source.shape
    np.testing.assert_array_equal(out[usable == 255], source[usable == 255])
    deep = cv2.erode((usable == 0).astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    assert not np.array_equal(out[deep], source[deep])


def test_masked_image_reuses_the_pipelines_quarter_copy_only_of_the_same_array(sky_filter,
                                                                             fisheye_frames):
    """The fill reads the quarter-size copy the mask made: the same bytes as making its own,
    and never a copy of another array (an rgb8 frame's pipeline image is its BGR conversion)."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    from sky_filter_ros.ros.messages import frame_outputs

    def pixels(data: bytes) -> np.ndarray:
        return np.frombuffer(deserialize_message(data, Image).data, np.uint8).reshape(image.shape)

    image, _ = fisheye_frames[0]
    for with_keypoints in (False, True):
        result = sky_filter.process(image, with_mask=True, with_keypoints=with_keypoints)
        assert result.quarter is not None and result.usable is not None
        own = masked_image.apply(image, result.usable)
        assert np.array_equal(masked_image.apply(image, result.usable, result.quarter), own)
        msg = frame_outputs.image_masked(Header(), image, "bgr8", image, result)
        assert np.array_equal(pixels(msg), own)
    rgb = np.ascontiguousarray(image[:, :, ::-1])
    msg = frame_outputs.image_masked(Header(), rgb, "rgb8", image, result)
    assert np.array_equal(pixels(msg), masked_image.apply(rgb, result.usable))
    grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)  # a mono frame: the pipeline made BGR of it
    assert sky_filter.process(grey, with_mask=True, with_keypoints=False).quarter is None
    with pytest.raises(ValueError, match="quarter copy"):
        masked_image.apply(image, result.usable, result.quarter[1:])


def _exact_blend(image: np.ndarray, fill: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """The blend's definition, in 32-bit integers."""
    w = weight.astype(np.uint32)[..., None] if image.ndim == 3 else weight.astype(np.uint32)
    return ((image.astype(np.uint32) * (255 - w) + fill.astype(np.uint32) * w + 127)
            // 255).astype(np.uint8)


@pytest.mark.parametrize("shape", [(966, 1280, 3), (37, 53), (5, 7, 4), (1, 1, 3), (64, 1, 2)])
def test_the_blend_is_exact_compiled_or_not(shape):
    """Both forms of the masked image's blend give the formula's bytes, on weights that are
    random, all 0, all 255, and runs of each with a ramp between (what the kernel copies
    instead of mixing): a robot without a compiler gets the same masked image."""
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, shape, dtype=np.uint8)
    fill = rng.integers(0, 256, shape, dtype=np.uint8)
    ramp = np.zeros(shape[:2], np.uint8)
    ramp[:, shape[1] // 3:] = 255
    ramp[:, shape[1] // 3: shape[1] // 3 + 12] = np.linspace(1, 254, 12, dtype=np.uint8)[
        :ramp[:, shape[1] // 3: shape[1] // 3 + 12].shape[1]]
    blends = ["numpy"] + (["compiled"] if masked_image.BLEND == "compiled" else [])
    for weight in (rng.integers(0, 256, shape[:2], dtype=np.uint8), ramp,
                   np.zeros(shape[:2], np.uint8), np.full(shape[:2], 255, np.uint8)):
        for blend in blends:
            out = masked_image.blend_u8(image, fill, weight, blend=blend)
            np.testing.assert_array_equal(out, _exact_blend(image, fill, weight), blend)
    with pytest.raises(ValueError, match="a weight per pixel"):
        masked_image.blend_u8(image, fill, np.zeros((shape[0] + 1, shape[1]), np.uint8))


def test_the_compiled_blend_is_built_where_a_compiler_is_and_refuses_bad_arrays():
    """Optional at install like the forest walk: built wherever a C compiler exists, and its
    checks keep mismatched arrays from being read past their ends."""
    import shutil

    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler here: the numpy blend serves")
    assert masked_image.BLEND == "compiled"
    from sky_filter_ros.filter import _blend_kernel

    image = np.zeros((4, 6, 3), np.uint8)
    weight = np.zeros((4, 6), np.uint8)
    for args, error, message in (
            ((image, image[:3], weight, image.copy(), 3), ValueError, "same pixels"),
            ((image, image, weight[:3], image.copy(), 3), ValueError, "same pixels"),
            ((image, image, weight, np.zeros((4, 6, 2), np.uint8), 3), ValueError, "same pix"),
            ((image, image, weight, image.copy(), 4), ValueError, "same pixels"),
            ((image, image, weight, image.copy(), 0), ValueError, "channels must be"),
            ((image.astype(np.uint16), image, weight, image.copy(), 3), TypeError, "image must"),
            ((image, image, weight, np.zeros((4, 6, 3), np.float32), 3), TypeError, "out must"),
            ((image, image, weight, image.copy()[:, ::2], 3), ValueError, "contiguous"),
            ((image, image, weight, bytes(72), 3), BufferError, "writable")):
        with pytest.raises(error, match=message):
            _blend_kernel.blend(*args)


def test_the_compiled_mask_pass_is_built_where_a_compiler_is_and_refuses_bad_arrays():
    """Built wherever a C compiler exists, like the blend; its checks keep a cell map or a
    field of view of the wrong size from being read past its end."""
    import shutil

    if not (shutil.which("cc") or shutil.which("gcc")):
        pytest.skip("no C compiler here: OpenCV's passes serve")
    assert dense_mask.FULL_SIZE_PASS == "compiled"
    from sky_filter_ros.filter import _mask_kernel

    p8 = np.zeros((3, 4), np.uint8)
    out = np.zeros((48, 64), np.uint8)
    for args, error, message in (
            ((p8, 4, 4, 16, 127, None, out, 48, 64), ValueError, "rows \\* cols"),
            ((p8, 3, 4, 16, 127, out[:40], out, 48, 64), ValueError, "height \\* width"),
            ((p8, 3, 4, 16, 127, None, out, 47, 64), ValueError, "height \\* width"),
            ((p8, 3, 4, 12, 127, None, out, 48, 64), ValueError, "divisor of 256"),
            ((p8, 0, 4, 16, 127, None, out, 48, 64), ValueError, "positive"),
            ((p8.astype(np.float32), 3, 4, 16, 127, None, out, 48, 64), TypeError, "p8 must"),
            ((p8, 3, 4, 16, 127, out.astype(np.uint16), out, 48, 64), TypeError, "fov must"),
            ((p8, 3, 4, 16, 127, None, bytes(48 * 64), 48, 64), BufferError, "writable")):
        with pytest.raises(error, match=message):
            _mask_kernel.usable(*args)
    with pytest.raises(ValueError, match="not one of"):
        dense_mask.mask_from_cells(dense_mask.CellDecisions(np.zeros((3, 4), np.float32), 0),
                                   (48, 64), MaskSettings(), None, "fortran")


def _band_keypoints(orb, grey: np.ndarray, edge_band: np.ndarray) -> int:
    points = mask_scoring.detect_points(orb, grey, None)
    xs, ys = points[:, 0].astype(int), points[:, 1].astype(int)
    return int(edge_band[ys, xs].sum())


def test_smooth_fill_adds_no_corners_at_the_mask_edge_and_black_fill_does(sky_filter,
                                                                           fisheye_frames):
    orb = cv2.ORB_create(5000)
    totals = {"original": 0, "smooth": 0, "black": 0}
    sky_left = {"original": 0, "smooth": 0}
    for image, _ in fisheye_frames:
        usable = sky_filter.process(image, with_mask=True).usable
        edge = mask_scoring.boundary_band(usable == 0)
        deep_sky = cv2.erode((usable == 0).astype(np.uint8), np.ones((11, 11), np.uint8)) > 0
        inside = dense_mask.fov_mask(sky_filter.field_of_view(image), *image.shape[:2]) > 0
        edge &= inside
        for name, frame in (("original", image), ("smooth", masked_image.apply(image, usable)),
                            ("black", masked_image.black_fill(image, usable))):
            grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            totals[name] += _band_keypoints(orb, grey, edge)
            if name in sky_left:
                sky_left[name] += _band_keypoints(orb, grey, deep_sky & inside)
    # the smooth fill finds about the original's count (the mask edge runs through the sky,
    # 170 corners on these frames; +-1 a frame either way), the black fill twenty times more
    assert totals["smooth"] <= totals["original"] * 1.03 + 2, totals
    assert totals["black"] > 5 * totals["original"], totals
    assert sky_left["smooth"] < 0.1 * max(sky_left["original"], 1), sky_left


def test_keypoint_votes_mark_cells_the_keypoints_call_sky():
    p = np.zeros((3, 3), np.float32)
    c = dense_mask.CELL_PX
    points, sky = [], []
    for _ in range(4):  # cell (0, 0): four keypoints, all sky -> sky
        points.append((2, 3))
        sky.append(True)
    for k in range(4):  # cell (1, 1): three of four sky, below the 0.8 share -> unchanged
        points.append((c + 5, c + 5))
        sky.append(k < 3)
    for _ in range(3):  # cell (2, 2): three keypoints, all sky, fewer than four votes
        points.append((2 * c + 1, 2 * c + 1))
        sky.append(True)
    pts, is_sky = np.array(points, np.float32), np.array(sky)
    voted = dense_mask.keypoint_votes(p, pts, is_sky, MaskSettings(keypoint_votes=4))
    expected = np.zeros((3, 3), np.float32)
    expected[0, 0] = 1.0
    np.testing.assert_array_equal(voted, expected)
    assert dense_mask.keypoint_votes(p, pts, is_sky, MaskSettings(keypoint_votes=0)) is p
    three = dense_mask.keypoint_votes(p, pts, is_sky, MaskSettings(keypoint_votes=3))
    assert three[2, 2] == 1.0 and three[1, 1] == 0.0


def test_keypoint_votes_only_add_sky(sky_filter, fisheye_frames):
    alone = sky_filter.reconfigure(mask=replace(sky_filter.settings.mask, keypoint_votes=0))
    voting = sky_filter.reconfigure(mask=replace(sky_filter.settings.mask, keypoint_votes=4),
                                    sky_threshold=0.5)
    for image, _ in fisheye_frames:
        voted = voting.process(image, with_mask=True).usable
        plain = alone.process(image, with_mask=True).usable
        assert np.all(voted[plain == 0] == 0)


@pytest.mark.parametrize("shape", [(2, 2, 3), (5, 7, 3), (15, 15), (16, 16, 3), (17, 33, 3),
                                   (40, 1000, 3), (1000, 20, 3)])
def test_mask_of_any_frame_size(sky_filter, shape):
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, shape, dtype=np.uint8)
    result = sky_filter.reconfigure().process(image, with_mask=True)
    assert result.usable.shape == shape[:2] and result.usable.dtype == np.uint8
    assert set(np.unique(result.usable)) <= {0, 255}
    filled = masked_image.apply(image, result.usable)
    assert filled.shape == image.shape


def test_sky_regions_must_reach_the_top_or_an_edge_as_the_camera_allows():
    """A sky region enclosed by ground (a sunlit wall between roofs, a window indoors) is not
    sky in a frame without a lens circle; an upright camera's sky must reach the top row."""
    p = np.zeros((20, 30), np.float32)
    p[:4, :] = 0.95  # the sky strip along the top
    p[8:12, 12:18] = 0.95  # a bright region enclosed by ground
    p[8:14, :3] = 0.95  # a region reaching the left edge only
    shape = (20 * 16, 30 * 16)
    settings = MaskSettings(threshold=0.9)

    def masked(reach: str) -> list[bool]:
        sky = dense_mask.usable_mask(p, shape, settings, None, reach) == 0
        return [bool(sky[16, 240]), bool(sky[160, 240]), bool(sky[176, 16])]

    assert masked("anywhere") == [True, True, True]
    assert masked("edge") == [True, False, True]
    assert masked("top") == [True, False, False]
    # what the rule gave back to the ground is counted (the node's /diagnostics)
    assert [dense_mask.cell_decisions(p, settings, r).unreached
            for r in ("anywhere", "edge", "top")] == [0, 4 * 6, 4 * 6 + 6 * 3]
    with pytest.raises(ValueError, match="reach 'bottom'"):
        dense_mask.cell_decisions(p, settings, "bottom")
    # a large enclosed region is sky wherever it lies (an all-sky imager whose circle was not
    # found), under the edge rule; an upright camera's sky must still reach the top
    big = np.zeros((20, 30), np.float32)
    big[3:17, 4:26] = 0.95  # 308 of 600 cells, reaching no edge
    assert dense_mask.cell_decisions(big, settings, "edge").unreached == 0
    assert dense_mask.cell_decisions(big, settings, "top").unreached == 14 * 22

    from sky_filter_ros.filter.fov import Circle, FieldOfView

    whole = FieldOfView(1280, 966)
    lens = FieldOfView(1280, 966, (Circle(640.0, 483.0, 470.0),))
    with_file = FieldOfView(1280, 966, mask=np.ones((966, 1280), bool))
    reach = dense_mask.sky_reach
    assert reach("forward", lens) == reach("forward", whole) == "top"
    assert reach("gravity", lens, upright=True) == "top"
    assert reach("gravity", whole, upright=False) == reach("unknown", whole) == "edge"
    assert reach("unknown", lens) == reach("up", whole) == reach("unknown", with_file) == \
        "anywhere"


def test_default_mask_leaves_a_bright_region_enclosed_by_ground_usable(sky_filter):
    """At the defaults (camera.orientation unknown) a frame without a lens circle keeps a flat
    bright region in its middle; declared an upward camera, the same cells are masked."""
    from sky_filter_ros.filter.pipeline import CameraSettings

    image = enclosed_bright_region_frame()
    up = sky_filter.reconfigure(camera=CameraSettings(orientation="up"))
    upward = up.process(image, with_mask=True, with_keypoints=False)
    assert upward.fov.kind == "whole frame" and upward.mask_cells_unreached == 0
    assert (upward.usable[216:284, 266:384] == 0).mean() > 0.9  # the forest calls it sky
    for with_keypoints in (False, True):
        default = sky_filter.process(image, with_mask=True, with_keypoints=with_keypoints)
        assert (default.usable[216:284, 266:384] == 255).all()
        assert (default.usable[:80] == 0).mean() > 0.9  # the sky along the top stays masked
        assert default.mask_cells_unreached > 0
