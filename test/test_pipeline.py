"""SkyFilter and the feature code, without DDS."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from helpers import as_learnt

import sky_filter_ros.filter.features as features
from sky_filter_ros.errors import IncompatibleModel, InputError, SettingsError
from sky_filter_ros.filter import dense_mask
from sky_filter_ros.filter.features import OrbSettings
from sky_filter_ros.filter.fov import FovSettings, detect_fov
from sky_filter_ros.filter.pipeline import SkyFilter


def synthetic_fisheye(border: int = 0) -> np.ndarray:
    """A textured disc of radius 150 at (210, 160) on a flat border of value ``border``."""
    rng = np.random.default_rng(1)
    image = np.full((320, 420, 3), border, np.uint8)
    texture = cv2.resize(rng.integers(0, 255, (40, 50, 3), dtype=np.uint8), (420, 320),
                         interpolation=cv2.INTER_NEAREST)
    disc = np.zeros((320, 420), np.uint8)
    cv2.circle(disc, (210, 160), 150, 255, -1)
    image[disc > 0] = texture[disc > 0]
    return image


@pytest.mark.parametrize("border", [0, 128, 255])
def test_fov_circle_is_detected_on_any_flat_border(border):
    fov = detect_fov(synthetic_fisheye(border))
    assert fov.is_circle
    assert abs(fov.center_x - 210) <= 3 and abs(fov.center_y - 160) <= 3
    assert abs(fov.radius - 150) <= 4


def test_no_circle_on_a_perspective_frame():
    rng = np.random.default_rng(2)
    image = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    fov = detect_fov(image)
    assert not fov.is_circle
    assert fov.inside(np.array([[0, 0], [319, 239]], np.float32)).all()


def test_keypoints_lie_inside_the_fov_only(sky_filter, fisheye_frames):
    for image, _ in fisheye_frames:
        r = sky_filter.process(image)
        assert len(r.points) > 100
        d = np.hypot(r.points[:, 0] - r.fov.center_x, r.points[:, 1] - r.fov.center_y)
        assert r.fov.is_circle and np.all(d <= r.fov.radius - r.fov.margin)
    r = sky_filter.process(synthetic_fisheye(0))
    d = np.hypot(r.points[:, 0] - 210, r.points[:, 1] - 160)
    assert len(d) > 50 and d.max() <= 150 - 8 + 4


def test_result_shapes_and_ranges(sky_filter, fisheye_frames):
    r = sky_filter.process(fisheye_frames[0][0])
    n = len(r.points)
    assert r.points.shape == (n, 2) and r.points.dtype == np.float32
    assert r.descriptors.shape == (n, 32) and r.descriptors.dtype == np.uint8
    assert r.sky_probability.shape == (n,) and r.sky_probability.dtype == np.float32
    assert np.all((r.sky_probability >= 0) & (r.sky_probability <= 1))
    np.testing.assert_array_equal(r.is_sky, r.sky_probability >= sky_filter.settings.sky_threshold)
    assert r.size.shape == r.angle.shape == r.response.shape == r.octave.shape == (n,)


def test_same_image_same_result(sky_filter, fisheye_frames):
    image = fisheye_frames[1][0]
    a, b = sky_filter.process(image), sky_filter.process(image.copy())
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.sky_probability, b.sky_probability)


def test_threshold_is_monotonic(sky_filter, fisheye_frames):
    image = fisheye_frames[2][0]
    removed = [sky_filter.reconfigure(sky_threshold=t).process(image).n_sky
               for t in np.linspace(0, 1, 11)]
    assert removed[0] == len(sky_filter.process(image).points)
    assert all(a >= b for a, b in zip(removed, removed[1:], strict=False))
    assert removed[0] > removed[-1]


def test_sky_keypoints_are_found_on_labelled_frames(sky_filter, fisheye_frames):
    """At the shipped no-harm operating point every frame keeps nearly all of its non-sky
    keypoints and still removes some of its sky ones; a lower threshold removes more sky (the
    trade a user with labelled frames of the camera makes, docs/accuracy.md)."""
    removed_total, sky_total = 0, 0
    lower = sky_filter.reconfigure(sky_threshold=0.6)
    for image, sky in fisheye_frames:
        r = sky_filter.process(image)
        sky = as_learnt(sky, sky_filter.model)  # the shipped model follows the tree convention
        labels = sky[r.points[:, 1].astype(int), r.points[:, 0].astype(int)]
        # shipped model at its threshold (0.93): non-sky kept 0.999-1.000 on the four frames,
        # sky removed 0.09-0.19
        assert (~r.is_sky[~labels]).mean() >= 0.98
        removed_total += int(r.is_sky[labels].sum())
        sky_total += int(labels.sum())
        assert lower.process(image).is_sky[labels].sum() >= r.is_sky[labels].sum()
    assert removed_total >= 0.05 * sky_total, (removed_total, sky_total)


def test_mono_image_is_accepted(sky_filter, fisheye_frames):
    grey = cv2.cvtColor(fisheye_frames[0][0], cv2.COLOR_BGR2GRAY)
    r = sky_filter.process(grey)
    assert len(r.points) > 100
    # ORB reads the mono frame itself; the result is the one of its 3-channel copy
    same = sky_filter.process(cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR))
    np.testing.assert_array_equal(r.points, same.points)
    np.testing.assert_array_equal(r.keypoints.descriptors, same.keypoints.descriptors)
    np.testing.assert_array_equal(r.sky_probability, same.sky_probability)


@pytest.mark.parametrize("bad", [np.zeros((10, 10), np.float32), np.zeros((10, 10, 4), np.uint8),
                                 np.zeros((1, 1, 3), np.uint8), "not an image"])
def test_bad_images_raise_input_error(sky_filter, bad):
    with pytest.raises(InputError):
        sky_filter.process(bad)


def test_max_image_pixels(sky_filter):
    small = sky_filter.reconfigure(max_image_pixels=1000)
    with pytest.raises(InputError, match="max_image_pixels") as info:
        small.process(np.zeros((100, 100, 3), np.uint8))
    assert info.value.kind == "too_large"


def test_fov_modes(sky_filter, fisheye_frames, tmp_path):
    image = fisheye_frames[0][0]
    circle = sky_filter.reconfigure(fov=FovSettings(mode="circle", center_x=463, center_y=463,
                                                    radius=200, margin=0))
    r = circle.process(image)
    assert np.all(np.hypot(r.points[:, 0] - 463, r.points[:, 1] - 463) <= 200)
    mask = np.zeros(image.shape[:2], np.uint8)
    mask[:, :400] = 255
    cv2.imwrite(str(tmp_path / "mask.png"), mask)
    r = sky_filter.reconfigure(fov=FovSettings(mode="file", mask_file=str(tmp_path / "mask.png"),
                                               margin=5)).process(image)
    assert len(r.points) > 0 and r.points[:, 0].max() < 400
    r = sky_filter.reconfigure(fov=FovSettings(mode="none")).process(image)
    assert not r.fov.is_circle
    with pytest.raises(SettingsError, match="radius"):
        sky_filter.reconfigure(fov=FovSettings(mode="circle"))
    with pytest.raises(SettingsError, match="no mask file '/nonexistent.png'"):
        sky_filter.reconfigure(fov=FovSettings(mode="file", mask_file="/nonexistent.png"))
    (tmp_path / "not_an_image.png").write_bytes(b"not a PNG")
    with pytest.raises(SettingsError, match="cannot read"):
        sky_filter.reconfigure(fov=FovSettings(
            mode="file", mask_file=str(tmp_path / "not_an_image.png"))).process(image)


def test_invalid_orb_settings_are_refused(sky_filter):
    for bad, name in ((dict(n_features=0), "n_features"), (dict(scale_factor=1.0), "scale"),
                      (dict(scale_factor=1.005), "scale_factor"), (dict(n_levels=0), "n_levels"),
                      (dict(wta_k=3), "wta_k"), (dict(score_type="best"), "score_type"),
                      (dict(first_level=8), "first_level"), (dict(n_features=2.5), "int")):
        with pytest.raises(SettingsError, match=name):
            sky_filter.reconfigure(orb=OrbSettings(**bad))
    with pytest.raises(SettingsError, match="sky_threshold"):
        sky_filter.reconfigure(sky_threshold=1.5)


def test_training_uses_the_same_feature_code():
    from sky_filter_training import extract

    assert extract.features is features
    assert extract.features.extract is features.extract


def test_model_with_unknown_feature_schema_is_refused(sky_filter):
    m = sky_filter.model
    other = type(m)(m.ensemble, {**m.metadata, "feature_schema": "sky-features-99"}, m.sha256)
    with pytest.raises(IncompatibleModel, match="sky-features-99"):
        SkyFilter(other, sky_filter.settings)
    renamed = type(m)(m.ensemble, {**m.metadata, "feature_names": ["no_such"] *
                                   m.ensemble.n_features}, m.sha256)
    with pytest.raises(IncompatibleModel, match="no_such"):
        SkyFilter(renamed, sky_filter.settings)


def test_orb_setting_that_changes_a_feature_must_match_the_model(sky_filter):
    m = sky_filter.model
    names = m.feature_names
    assert "kp_response" in names
    with pytest.raises(IncompatibleModel, match="score_type"):
        sky_filter.reconfigure(orb=OrbSettings(score_type="fast"))
    # settings that only change which keypoints are found stay free
    sky_filter.reconfigure(orb=OrbSettings(n_features=500, fast_threshold=10, n_levels=4))


def test_feature_matrix_columns_follow_the_schema(fisheye_frames):
    image = fisheye_frames[0][0]
    keypoints, x_all, fov = features.extract(image, OrbSettings(n_features=300))
    assert x_all.shape == (len(keypoints), len(features.FEATURE_NAMES))
    bits = x_all[:, features.column_indices(features.DESCRIPTOR_BITS)]
    np.testing.assert_array_equal(
        np.packbits(bits.astype(np.uint8), axis=1, bitorder="little"), keypoints.descriptors)
    cols = features.column_indices(["centre_b", "centre_g", "centre_r"])
    xs, ys = keypoints.points[:, 0].astype(int), keypoints.points[:, 1].astype(int)
    np.testing.assert_array_equal(x_all[:, cols], image[ys, xs].astype(np.float32))
    _, x_some, _ = features.extract(image, OrbSettings(n_features=300), fov, cols)
    np.testing.assert_array_equal(x_some, x_all[:, cols])


def test_structure_columns_alone_equal_their_columns_of_the_whole_matrix(fisheye_frames):
    """The texture maps, box sums and small-patch statistics are made only for the columns a
    model reads: each asked for alone, or a family at a time, gives exactly its columns of the
    whole matrix."""
    from sky_filter_ros.filter import sharpness, structure
    from sky_filter_training.fit import DEFAULT_FEATURES, FEATURE_SETS

    image = fisheye_frames[1][0]
    keypoints, x_all, fov = features.extract(image, OrbSettings(n_features=600))
    subsets = [[n] for n in structure.TEXTURE + sharpness.NAMES] + [
                                                  list(structure.TEXTURE_NEAR),
                                                  list(sharpness.NAMES),
                                                  list(structure.REGIONS),
                                                  list(structure.DENSITY),
                                                  list(features.SMALL_PATCH),
                                                  list(features.LARGE_PATCH),
                                                  list(DEFAULT_FEATURES),
                                                  *map(list, FEATURE_SETS.values())]
    for names in subsets:
        cols = features.column_indices(names)
        x = features.feature_matrix(image, keypoints, fov, cols)
        np.testing.assert_array_equal(x, x_all[:, cols], err_msg=str(names))


@pytest.mark.parametrize("feature_set, copies", [("keypoint-pixel", 0),
                                                 ("keypoint-pixel+sharpness", 0),
                                                 ("no-quarter", 1), ("colour", 2), ("", 2)])
def test_downsampled_copies_are_made_only_for_columns_that_read_them(
        feature_set, copies, fisheye_frames, monkeypatch):
    """A model of the keypoint's own pixel and full-resolution edges makes no half- or
    quarter-size copy of the frame (their cost is most of the feature stage's fixed part); the
    small patch needs the half-size one only; and the dense mask is handed the quarter-size
    copy only when one was made."""
    from sky_filter_training.fit import feature_names

    image = fisheye_frames[0][0]
    keypoints, _, fov = features.extract(image, OrbSettings(n_features=300))
    made = []
    downsample = features.downsample
    monkeypatch.setattr(features, "downsample", lambda *a: made.append(a[1]) or downsample(*a))
    kept: dict = {}
    features.feature_matrix(image, keypoints, fov,
                            features.column_indices(feature_names(feature_set)), kept)
    assert made == [2] * copies
    assert ("quarter" in kept) == (copies == 2)


def test_bright_share_from_the_histogram_is_numpys_percentile():
    from sky_filter_ros.filter.structure import _at_least_percentile

    rng = np.random.default_rng(3)
    for _ in range(500):
        values = rng.integers(0, rng.integers(1, 257), rng.integers(1, 400)).astype(np.uint8)
        if rng.random() < 0.2:
            values[:] = values[0]  # a flat frame
        for percent in (0.0, 40.0, 100.0, float(rng.uniform(0, 100))):
            np.testing.assert_array_equal(_at_least_percentile(values, percent),
                                          values >= np.percentile(values, percent))


def test_gradient_and_the_frames_sky_colour_match_their_definitions(fisheye_frames):
    """The fast forms (one-pass Sobel pair, masked cv2.mean) give exactly what the definitions
    give: |Sobel x| + |Sobel y|, and the numpy mean of the largest smooth bright region."""
    from sky_filter_ros.filter.structure import (
        EIGHTH_SMOOTH_GRADIENT,
        _at_least_percentile,
        _gradient,
        _regions,
    )

    rng = np.random.default_rng(5)
    eighths = [features.downsample(fisheye_frames[i][0], 8) for i in range(2)]
    eighths += [rng.integers(0, 256, (37, 53, 3)).astype(np.uint8),
                cv2.GaussianBlur(rng.integers(0, 256, (60, 80, 3)).astype(np.uint8), (9, 9), 4)]
    for eighth in eighths:
        grey = cv2.cvtColor(eighth, cv2.COLOR_BGR2GRAY)
        reference = (np.abs(cv2.Sobel(grey, cv2.CV_64F, 1, 0, ksize=3))
                     + np.abs(cv2.Sobel(grey, cv2.CV_64F, 0, 1, ksize=3)))
        np.testing.assert_array_equal(_gradient(grey), reference)
        value = eighth.max(axis=2)
        region = (reference < EIGHTH_SMOOTH_GRADIENT) & _at_least_percentile(value, 40.0)
        n, labels = cv2.connectedComponents(region.astype(np.uint8), connectivity=8)
        _, _, sky = _regions(eighth)
        if n <= 1:
            assert np.isnan(sky).all()
            continue
        largest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
        inside = labels == largest
        expected = np.array([*eighth[inside].mean(axis=0), value[inside].mean()], np.float32)
        np.testing.assert_array_equal(sky, expected)


def test_channel_means_are_numpys_means_exactly():
    from sky_filter_ros.filter.structure import channel_means

    rng = np.random.default_rng(8)
    for _ in range(200):
        h, w = (int(v) for v in rng.integers(1, 300, 2))
        c = int(rng.choice([3, 4]))
        image = rng.integers(0, 256, (h, w, c)).astype(np.uint8)
        mask = (rng.random((h, w)) < rng.random()).astype(np.uint8)
        np.testing.assert_array_equal(channel_means(image), image.reshape(-1, c).mean(axis=0))
        if mask.any():
            np.testing.assert_array_equal(channel_means(image, mask),
                                          image[mask.astype(bool)].mean(axis=0))


def _reference_stats(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and variance of B, G, R, H, S, V over an (M, 3) block of BGR pixels, in float64."""
    hsv = cv2.cvtColor(pixels[:, None, :], cv2.COLOR_BGR2HSV)[:, 0, :]
    values = np.hstack([pixels, hsv]).astype(np.float64)
    return values.mean(axis=0), values.var(axis=0)


def test_patch_statistics_match_a_per_keypoint_reference(fisheye_frames):
    """The vectorised statistics against the definition, one keypoint at a time: the small patch
    is 3x3 pixels of the half-size image (clamped at the border), the large one 9x9 of the
    quarter-size image (clipped), both area-averaged from the frame."""
    image = fisheye_frames[1][0][:901, :899]  # odd sizes: the downsampling drops a row/column
    keypoints, x, fov = features.extract(image, OrbSettings(n_features=400))
    assert len(keypoints) > 300
    half = cv2.resize(image[:900, :898], (449, 450), interpolation=cv2.INTER_AREA)
    quarter = cv2.resize(half[:450, :448], (224, 225), interpolation=cv2.INTER_AREA)
    names = features.FEATURE_NAMES
    col = {n: i for i, n in enumerate(names)}
    channels = ("b", "g", "r", "h", "s", "v")
    v_mean = cv2.cvtColor(quarter, cv2.COLOR_BGR2HSV)[:, :, 2].mean() + 1.0
    for i in range(0, len(keypoints), 5):
        px, py = keypoints.points[i]
        centre, _ = _reference_stats(image[int(py), int(px)][None, :])
        xs = np.clip(int(px / 2) + np.arange(-1, 2), 0, half.shape[1] - 1)
        ys = np.clip(int(py / 2) + np.arange(-1, 2), 0, half.shape[0] - 1)
        small_mean, small_var = _reference_stats(half[np.ix_(ys, xs)].reshape(-1, 3))
        cx, cy = int(px / 4), int(py / 4)
        box = quarter[max(cy - 4, 0):cy + 5, max(cx - 4, 0):cx + 5]
        large_mean, large_var = _reference_stats(box.reshape(-1, 3))
        for j, c in enumerate(channels):
            assert x[i, col[f"centre_{c}"]] == centre[j]
            assert x[i, col[f"small_mean_{c}"]] == pytest.approx(small_mean[j], abs=1e-4)
            assert x[i, col[f"small_std_{c}"]] ** 2 == pytest.approx(small_var[j], abs=0.02)
            assert x[i, col[f"large_mean_{c}"]] == pytest.approx(large_mean[j], abs=1e-4)
            assert x[i, col[f"large_std_{c}"]] ** 2 == pytest.approx(large_var[j], abs=0.02)
        assert x[i, col["centre_blue_minus_red"]] == centre[0] - centre[2]
        assert x[i, col["large_blue_minus_red"]] == pytest.approx(large_mean[0] - large_mean[2],
                                                                    abs=1e-4)
        assert x[i, col["large_v_over_image_v"]] == pytest.approx(large_mean[5] / v_mean,
                                                                    rel=1e-5)
        assert x[i, col["kp_size"]] == keypoints.size[i]
        assert x[i, col["kp_octave"]] == keypoints.octave[i]


def test_cli_options_are_generated_from_the_parameter_table():
    from sky_filter_ros import cli
    from sky_filter_ros.settings import parameters

    text = cli.build_parser().parse_args(["bag", "process", "a", "b"])
    options = {k[2:] for k in vars(text) if k.startswith("p:")}
    assert options == {s.name for s in parameters.SPECS if not s.read_only}


def test_build_filter_reuses_the_model_and_refuses_bad_values(sky_filter):
    from sky_filter_ros.settings import parameters

    f = parameters.build_filter({"orb.n_features": 300, "fov.mode": "none"}, sky_filter)
    assert f.model is sky_filter.model and f.settings.orb.n_features == 300
    assert f.settings.sky_threshold == sky_filter.model.operating_threshold
    for bad, reason in (({"orb.scale_factor": 1.005}, "outside"), ({"nope": 1}, "unknown"),
                        ({"orb.first_level": 8}, "below n_levels")):
        with pytest.raises(SettingsError, match=reason):
            parameters.build_filter(bad, sky_filter)


def test_opencv_threads_parameter_sets_the_process_pool():
    """The bag tools' ``--opencv_threads`` as the node's parameter: at most that many threads,
    0 (the default) for OpenCV's own default (one per core)."""
    from sky_filter_ros import cli
    from sky_filter_ros.settings import parameters

    try:
        assert parameters.apply_opencv_threads({"opencv_threads": 1}) == 1 == cv2.getNumThreads()
        assert parameters.apply_opencv_threads({}) == cv2.getNumberOfCPUs()
        for given, count in ((["--opencv_threads", "1"], 1), ([], cv2.getNumberOfCPUs())):
            args = cli.build_parser().parse_args(["bag", "process", "a", "b", "--fov.mode",
                                                  "none", *given])
            cli.filter_from_args(args)
            assert cv2.getNumThreads() == count
        assert "outside [0, 256]" in parameters.check_all({"opencv_threads": 257})
    finally:
        cv2.setNumThreads(-1)


def test_every_feature_column_is_written(sky_filter, fisheye_frames):
    """feature_matrix writes its columns by name: none of the schema is left at zero."""
    image = fisheye_frames[0][0]
    keypoints, x, _ = features.extract(image, OrbSettings(n_features=500))
    assert x.shape == (len(keypoints), len(features.FEATURE_NAMES))
    constant = [n for i, n in enumerate(features.FEATURE_NAMES) if np.all(x[:, i] == 0)]
    assert constant == []


def test_the_mono_model_sees_colour_frames_as_a_greyscale_camera_would(fisheye_frames):
    import cv2

    from sky_filter_ros.filter.pipeline import MONO_MODEL_PATH

    # a threshold below the no-harm one, so that these frames have sky calls to compare
    f = SkyFilter.load(MONO_MODEL_PATH, sky_threshold=0.6)
    assert f.model.input_kind == "mono" and f.has_mask
    assert SkyFilter.load().model.input_kind == "colour"
    image = fisheye_frames[0][0]
    colour = f.process(image, with_mask=True)
    grey = f.reconfigure().process(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), with_mask=True)
    np.testing.assert_array_equal(colour.sky_probability, grey.sky_probability)
    np.testing.assert_array_equal(colour.usable, grey.usable)
    assert 0 < colour.n_sky < len(colour.is_sky)


def test_overlay_marks_each_keypoint_in_its_class_colour():
    """Every pixel of a keypoint's disc (clamped at the border) takes its class colour, sky
    drawn over kept; every other pixel keeps the image's."""
    from sky_filter_ros.filter import overlay

    image = np.full((200, 300, 3), 128, np.uint8)
    rng = np.random.default_rng(2)
    points = np.vstack([rng.uniform(0, [299, 199], (60, 2)), [[0, 0], [299, 199], [1.4, 198.6]]])
    is_sky = rng.random(len(points)) < 0.5
    drawn = overlay.draw(image, points.astype(np.float32), is_sky)
    radius = 2  # the drawing's radius for a 300 px wide frame
    expected = image.copy()
    for colour, which in ((overlay.KEPT_BGR, ~is_sky), (overlay.SKY_BGR, is_sky)):
        for x, y in points[which]:
            for dy in range(-radius, radius + 1):
                for dx in range(-radius, radius + 1):
                    if dx * dx + dy * dy <= radius * radius + radius:
                        expected[min(max(int(round(y)) + dy, 0), 199),
                                 min(max(int(round(x)) + dx, 0), 299)] = colour
    np.testing.assert_array_equal(drawn, expected)


def test_the_model_parameter_chooses_a_shipped_model_by_name_or_a_file_by_path(tmp_path):
    import shutil

    from sky_filter_ros.filter.pipeline import BLUR_MODEL_PATH, DEFAULT_MODEL_PATH, MONO_MODEL_PATH
    from sky_filter_ros.settings import parameters

    chosen = {c: parameters.build_filter({"model": c}).model_path
              for c in ("default", "mono", "blur")}
    assert chosen == {"default": str(DEFAULT_MODEL_PATH), "mono": str(MONO_MODEL_PATH),
                      "blur": str(BLUR_MODEL_PATH)}
    assert parameters.build_filter({}).model_path == str(DEFAULT_MODEL_PATH)  # auto, colour
    assert parameters.build_filter({}, input_kind="mono").model_path == str(MONO_MODEL_PATH)
    own = tmp_path / "mine.joblib"
    shutil.copy(MONO_MODEL_PATH, own)
    f = parameters.build_filter({"model": str(own)}, input_kind="colour")
    assert f.model_path == str(own)
    # each model's own threshold unless one is given
    assert f.settings.sky_threshold == f.model.operating_threshold
    assert parameters.build_filter({"model": "mono", "sky_threshold": 0.3}).settings \
        .sky_threshold == 0.3
    assert parameters.build_filter({"model": "mono", "sky_threshold": 0.3},
                                   from_model={"sky_threshold"}).settings.sky_threshold == \
        f.model.operating_threshold
    # the mask's threshold likewise: the model file's own no-harm point unless one is given
    assert f.settings.mask.threshold == f.model.mask_operating_threshold
    both = parameters.build_filter({"model": "mono", "sky_threshold": 0.3,
                                    "mask.threshold": 0.4}, from_model={"mask.threshold"})
    assert both.settings.sky_threshold == 0.3
    assert both.settings.mask.threshold == f.model.mask_operating_threshold


def test_orb_settings_the_features_need_come_from_the_model_and_are_refused_as_parameters():
    from sky_filter_ros.settings import parameters

    f = parameters.build_filter({})
    trained = f.model.metadata["orb"]
    assert (f.settings.orb.patch_size, f.settings.orb.score_type) == \
        (trained["patch_size"], trained["score_type"])
    assert "orb.patch_size" not in parameters.SPEC_BY_NAME
    for name, value in (("orb.patch_size", 15), ("orb.score_type", "fast")):
        with pytest.raises(SettingsError, match=f"{name} is fixed by the model"):
            parameters.build_filter({name: value})
    with pytest.raises(SettingsError, match="model_path is now 'model'"):
        parameters.build_filter({"model_path": "x.joblib"})


def test_a_forward_camera_never_calls_the_ground_sky():
    """``camera.orientation: forward``: nothing below the horizon row is sky, keypoints and mask
    alike; above it the decisions are the model's own, as with ``unknown``."""
    from helpers import load_sample, sample_rows

    from sky_filter_ros.settings import parameters

    image = next(load_sample(r)[0] for r in sample_rows() if r["source"] == "camvid")
    # below the no-harm threshold, so that the model alone calls some of the ground sky
    plain = parameters.build_filter({"sky_threshold": 0.6})
    forward = parameters.build_filter({"sky_threshold": 0.6, "camera.orientation": "forward",
                                       "camera.horizon_row": 0.1, "camera.below_horizon": 0.0})
    a, b = plain.process(image, with_mask=True), forward.process(image, with_mask=True)
    ground = 0.1 * image.shape[0]
    below = a.keypoints.points[:, 1] >= ground
    assert a.is_sky[below].any()  # the model alone takes some of this car frame's ground for sky
    assert not b.is_sky[below].any()
    np.testing.assert_array_equal(a.is_sky[~below], b.is_sky[~below])
    np.testing.assert_array_equal(a.sky_probability, b.sky_probability)
    rows = int(np.ceil(ground / 16) * 16) + 16  # the first whole cell row below, and its ramp
    assert (b.usable[rows:] == 255).all() and (a.usable[rows:] == 0).any()
    with pytest.raises(SettingsError, match="camera.orientation"):
        parameters.build_filter({"camera.orientation": "sideways"})


def test_gravity_horizon_follows_the_tilt_of_the_camera():
    """``camera.orientation: gravity``: nothing whose ray points more than below_horizon_deg
    below the horizontal is sky, keypoints and mask alike, wherever the tilt puts the horizon;
    above it the model's own decisions; without a gravity for the frame, no rule at all."""
    import math

    from helpers import load_sample, sample_rows

    from sky_filter_ros.filter.elevation import Gravity, Lens
    from sky_filter_ros.settings import parameters

    image = next(load_sample(r)[0] for r in sample_rows() if r["source"] == "camvid")
    height, width = image.shape[:2]
    # the calibration at twice the frame size (a stream binned 2x2): scaled to the frame
    lens = Lens(2 * width, 2 * height, 2 * 0.8 * width, 2 * 0.8 * width, width, height)
    # below the no-harm threshold, so that the model alone calls some of the ground sky
    plain = parameters.build_filter({"sky_threshold": 0.6})
    gravity = parameters.build_filter({"sky_threshold": 0.6, "camera.orientation": "gravity",
                                       "camera.below_horizon_deg": 0.0})
    a = plain.process(image, with_mask=True)
    np.testing.assert_array_equal(gravity.process(image, with_mask=True).usable, a.usable)
    for pitch_deg in (0.0, 20.0):  # level, then nose down 20 degrees: the horizon rises
        pitch = math.radians(pitch_deg)
        up = (0.0, -math.cos(pitch), -math.sin(pitch))
        b = gravity.process(image, with_mask=True, gravity=Gravity(lens, up))
        horizon = height / 2 - 0.8 * width * math.tan(pitch)
        below = a.keypoints.points[:, 1] > horizon + 1
        above = a.keypoints.points[:, 1] < horizon - 1
        assert not b.is_sky[below].any()
        np.testing.assert_array_equal(a.is_sky[above], b.is_sky[above])
        rows = int(np.ceil(horizon / 16) * 16) + 16  # the first whole cell row below, its ramp
        assert (b.usable[rows:] == 255).all()
    assert a.is_sky[a.keypoints.points[:, 1] > height / 2 - 0.8 * width * math.tan(pitch)].any()
    # another lens (a wider one: the same tilt's horizon nearer the middle), then the first
    # again: the cells' rays are kept per lens, never mixed
    wide = Lens(width, height, 0.3 * width, 0.3 * width, width / 2, height / 2)
    c = gravity.process(image, with_mask=True, gravity=Gravity(wide, up)).usable
    d = gravity.process(image, with_mask=True, gravity=Gravity(lens, up)).usable
    np.testing.assert_array_equal(d, b.usable)
    assert not np.array_equal(c, d)
    with pytest.raises(SettingsError, match="imu_to_camera"):
        parameters.build_filter({"camera.imu_to_camera": "upside down"})


def test_mask_only_route_runs_no_orb_and_gives_the_same_mask(sky_filter, fisheye_frames):
    """With only a mask wanted, no keypoint is detected or classified, and the mask is the
    one the keypoint route makes (the default mask is the cell forest alone)."""
    for image, _ in fisheye_frames:
        full = sky_filter.process(image, with_mask=True)
        alone = sky_filter.process(image, with_mask=True, with_keypoints=False)
        assert len(full.points) > 1000 and len(alone.points) == 0 and "orb" not in alone.timings_ms
        np.testing.assert_array_equal(alone.usable, full.usable)


def test_forward_camera_horizon_from_the_principal_point(sky_filter, fisheye_frames):
    """camera.orientation forward: nothing below the horizon (+ below_horizon) is sky, and the
    horizon is the calibration's cy when one is given (camera.horizon_from_camera_info)."""
    from sky_filter_ros.filter.pipeline import CameraSettings

    image, _ = fisheye_frames[2]
    height = image.shape[0]
    forward = sky_filter.reconfigure(camera=CameraSettings(orientation="forward"))
    for cy in (None, 0.25 * height):
        r = forward.process(image, with_mask=True, principal_row=cy)
        ground = (0.5 if cy is None else 0.25) * height + 0.05 * height
        assert not r.is_sky[r.points[:, 1] >= ground].any()
        inside = dense_mask.fov_mask(r.fov, *image.shape[:2])
        below = slice(int(ground) + dense_mask.CELL_PX, None)
        assert (r.usable[below][inside[below] > 0] == 255).all()
    no_info = forward.reconfigure(camera=CameraSettings(orientation="forward",
                                                        horizon_from_camera_info=False))
    a = no_info.process(image, with_mask=True, principal_row=0.25 * height).usable
    b = forward.process(image, with_mask=True).usable
    np.testing.assert_array_equal(a, b)
