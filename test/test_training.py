"""The training package: labels, balancing, splits, readers, and a tiny real end-to-end run."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
from helpers import SAMPLES, as_learnt, console_script, load_sample, sample_rows

from sky_filter_ros.errors import DatasetError, IncompatibleModel, SettingsError
from sky_filter_ros.filter import model
from sky_filter_ros.filter.features import OrbSettings, column_indices
from sky_filter_ros.filter.fov import detect_fov
from sky_filter_ros.filter.pipeline import BLUR_MODEL_PATH, DEFAULT_MODEL_PATH, SkyFilter
from sky_filter_training import extract, fit, samples
from sky_filter_training.evaluation import datasets, scoring
from sky_filter_training.evaluation.labels import label_keypoints, tree_convention


def test_labels_on_a_hand_made_mask():
    sky = np.zeros((100, 100), bool)
    sky[:50] = True  # top half sky
    void = np.zeros((100, 100), bool)
    void[90:, 90:] = True
    points = np.array([[10.5, 10.2], [10, 49.9], [10, 50], [50, 80], [95, 95], [50, 47]],
                      np.float32)
    labels = label_keypoints(points, sky, void)
    np.testing.assert_array_equal(labels.is_sky, [True, True, False, False, False, True])
    np.testing.assert_array_equal(labels.keep, [True, True, True, True, False, True])
    # the 31x31 patch around (10, 10) is clipped at the border: rows 0..25, all sky
    assert labels.sky_share[0] == 1.0
    # around (10, 50): rows 35..65, of which 35..49 are sky: 15 of 31 rows
    assert labels.sky_share[2] == pytest.approx(15 / 31)
    assert labels.sky_share[3] == 0.0
    assert labels.boundary_distance[1] == pytest.approx(1.0, abs=0.1)
    assert labels.boundary_distance[3] == pytest.approx(31.0, abs=1.0)
    assert labels.boundary_distance[5] == pytest.approx(3.0, abs=0.5)


def test_extraction_drops_void_and_uses_the_node_features(tmp_path):
    row = next(r for r in sample_rows() if r["source"] == "wsiseg_allsky")
    item = datasets.manifest(SAMPLES / "manifest.tsv")
    item = next(i for i in item.items if i.image_id == f"wsiseg_allsky/{row['stem']}")
    result = extract.extract_one(item, OrbSettings(), tmp_path)
    image, sky, void = load_sample(row)
    expected = SkyFilter.load().process(image)
    xs, ys = expected.points[:, 0].astype(int), expected.points[:, 1].astype(int)
    in_void = void[ys, xs]
    assert in_void.sum() > 0 and result["void_dropped"] == int(in_void.sum())
    with np.load(extract.sample_path(tmp_path, item)) as d:
        np.testing.assert_array_equal(d["points"], expected.points[~in_void])
        np.testing.assert_array_equal(d["label"], sky[ys, xs][~in_void])
    again = extract.extract_one(item, OrbSettings(), tmp_path)
    assert again["resumed"]
    with pytest.raises(DatasetError, match="labelled 'as-labelled', not 'tree'"):
        extract.extract_one(item, OrbSettings(), tmp_path, convention="tree")


def test_mono_extraction_reads_the_frame_as_a_greyscale_camera_gives_it(tmp_path):
    from sky_filter_ros.filter.features import FEATURE_INDEX, as_mono
    from sky_filter_ros.filter.features import extract as node_extract

    item = next(i for i in datasets.manifest(SAMPLES / "manifest.tsv").items
                if i.source == "fisheye_gnss_sky")  # no void: every keypoint is stored
    extract.extract_one(item, OrbSettings(), tmp_path, mono=True)
    image, _, _ = item.load()
    _, x, _ = node_extract(as_mono(image), OrbSettings())
    with np.load(extract.sample_path(tmp_path, item)) as d:
        assert str(d["input"]) == "mono"
        np.testing.assert_array_equal(d["x"], x)
        assert not d["x"][:, FEATURE_INDEX["centre_s"]].any()  # no colour left
    with pytest.raises(DatasetError, match="extracted from mono images, not colour"):
        extract.extract_one(item, OrbSettings(), tmp_path)


def test_extraction_in_the_tree_convention(tmp_path):
    """An upward fisheye frame whose mask calls the sky between leaves sky: relabelled, those
    keypoints become non-sky, exactly as tree_convention says, and no keypoint becomes sky."""
    row = next(r for r in sample_rows() if r["source"] == "fisheye_gnss_sky")
    items = datasets.manifest(SAMPLES / "manifest.tsv").items
    item = next(i for i in items if i.image_id == f"fisheye_gnss_sky/{row['stem']}")
    extract.extract_one(item, OrbSettings(), tmp_path / "as", convention="as-labelled")
    extract.extract_one(item, OrbSettings(), tmp_path / "tree", convention="tree")
    _, sky, _ = load_sample(row)
    tree = tree_convention(sky)
    with np.load(extract.sample_path(tmp_path / "as", item)) as a, \
            np.load(extract.sample_path(tmp_path / "tree", item)) as t:
        np.testing.assert_array_equal(a["points"], t["points"])
        xs, ys = t["points"][:, 0].astype(int), t["points"][:, 1].astype(int)
        np.testing.assert_array_equal(t["label"], tree[ys, xs])
        assert (a["label"] & ~t["label"]).sum() > 0 and not (t["label"] & ~a["label"]).any()
        assert str(t["label_convention"]) == "tree"


def _store(tmp_path):
    items = datasets.manifest(SAMPLES / "manifest.tsv").items
    extract.run(items, OrbSettings(n_features=500), tmp_path, jobs=1, progress=False)
    return samples.load_store(tmp_path)


def test_balancing_and_splits(tmp_path):
    store = _store(tmp_path)
    rows = np.arange(len(store))
    balanced = samples.balance(store, rows, seed=1)
    for source in set(store.sources):
        j = balanced[store.source[balanced] == source]
        assert store.label[j].sum() == (~store.label[j]).sum() > 0
    capped = samples.balance(store, rows, per_class=10, seed=1)
    assert len(capped) == 10 * 2 * len(set(store.sources))
    # equal sources: every source gives the smallest source's smaller class count, per class
    smallest = min(min(store.label[s].sum(), (~store.label[s]).sum())
                   for s in (rows[store.source == src] for src in set(store.sources)))
    own_counts = {src: (store.source[balanced] == src).sum() for src in set(store.sources)}
    assert len(set(own_counts.values())) > 1  # the samples' sources differ: the test can fail
    equal = samples.Balancing().rows(store, rows, seed=1)
    for source in set(store.sources):
        j = equal[store.source[equal] == source]
        assert store.label[j].sum() == (~store.label[j]).sum() == smallest
    assert len(samples.Balancing(per_class=3).rows(store, rows, seed=1)) == 3 * 2 * len(
        set(store.sources))
    assert samples.Balancing.from_dict(samples.Balancing().as_dict()) == samples.Balancing()
    # a model file from before balancing was recorded: each source's own count, capped at 10k
    assert samples.Balancing.from_dict(None) == samples.Balancing(10_000, True, False)
    train, val = samples.group_split(store, seed=0)
    assert len(train) and len(val) and len(train) + len(val) == len(store)
    assert not set(store.group[train]) & set(store.group[val])
    for source in set(store.sources):  # every source is on both sides
        assert source in set(store.source[train]) and source in set(store.source[val])
    rtrain, rval = samples.random_split(store, 0.2, seed=0)
    assert abs(len(rval) / len(store) - 0.2) < 0.01 and not set(rtrain) & set(rval)


def test_search_folds_hold_out_whole_sources_or_fall_back_to_groups(tmp_path):
    store = _store(tmp_path)
    rows = np.arange(len(store))
    sources = sorted(set(store.sources))
    assert len(sources) >= fit.MIN_SOURCE_FOLDS
    fold_of, cv = fit.search_folds(store, rows, "sources")
    held = [set(store.source[rows[va]]) for _, va in cv.split(rows, groups=fold_of[rows])]
    assert sorted(s for h in held for s in h) == sources  # one source per fold, each once
    two = rows[np.isin(store.source, sources[:2])]
    fold_of, cv = fit.search_folds(store, two, "sources")  # too few sources: groups
    assert np.array_equal(fold_of, store.group)
    for tr, va in cv.split(two, groups=fold_of[two]):
        assert not set(store.group[two[tr]]) & set(store.group[two[va]])
    fold_of, _ = fit.search_folds(store, rows, "groups")
    assert np.array_equal(fold_of, store.group)
    with pytest.raises(SettingsError, match="search folds"):
        fit.search_folds(store, rows, "cameras")


def test_woodscape_reader_rasterises_sky_in_z_order(tmp_path):
    root = tmp_path / "woodscape"
    (root / "rgb_images").mkdir(parents=True)
    (root / "instance_annotations").mkdir()
    cv2.imwrite(str(root / "rgb_images" / "00001_FV.png"), np.zeros((40, 60, 3), np.uint8))
    annotation = {"00001_FV.json": {"image_width": 60, "image_height": 40, "annotation": [
        {"id": 1, "tags": ["sky"], "z_order": 1,
         "segmentation": [[0, 0], [59, 0], [59, 19], [0, 19]]},
        {"id": 2, "tags": ["building"], "z_order": 2,  # in front of the sky
         "segmentation": [[10, 5], [19, 5], [19, 30], [10, 30]]},
        {"id": 3, "tags": ["road"], "z_order": 0,  # behind the sky: hidden
         "segmentation": [[40, 0], [50, 0], [50, 39], [40, 39]]},
    ]}}
    (root / "instance_annotations" / "00001_FV.json").write_text(json.dumps(annotation))
    col = datasets.woodscape(root)
    assert len(col.items) == 1 and col.items[0].group == "FV"
    _, sky, void = col.items[0].load()
    expected = np.zeros((40, 60), bool)
    expected[0:20, :] = True
    expected[5:31, 10:20] = False
    np.testing.assert_array_equal(sky, expected)
    assert void is None


def test_readers_name_what_they_skip(tmp_path):
    root = tmp_path / "set"
    (root / "images").mkdir(parents=True)
    (root / "sky_masks").mkdir()
    cv2.imwrite(str(root / "images" / "a_1.png"), np.zeros((10, 10, 3), np.uint8))
    cv2.imwrite(str(root / "images" / "b_1.png"), np.zeros((10, 10, 3), np.uint8))
    cv2.imwrite(str(root / "sky_masks" / "a_1.png"), np.zeros((12, 10), np.uint8))
    col = datasets.mask_folder(root)
    assert [s[1] for s in col.skipped] == ["no sky mask"]
    with pytest.raises(datasets.DatasetError, match="sky mask is 10x12"):
        col.items[0].load()
    empty = tmp_path / "empty"
    (empty / "images").mkdir(parents=True)
    (empty / "sky_masks").mkdir()
    with pytest.raises(datasets.DatasetError, match="no usable"):
        datasets.open_any(empty)
    labels = tmp_path / "labels"
    labels.mkdir()
    cv2.imwrite(str(labels / "a_1.png"), np.full((10, 10), 23, np.uint8))
    sem = datasets.semantic_labels(root / "images", labels, sky_class=23)
    assert sem.items[0].load()[1].all() and len(sem.skipped) == 1


@pytest.mark.parametrize("kind", ["rf", "extratrees", "rf+extratrees"])
def test_every_forest_the_search_proposes_is_at_least_the_floor_and_walks_the_fast_layout(kind):
    estimator, space = fit.estimator_and_space(kind, 0)
    assert set(space) <= set(estimator.get_params())  # the search can set what it draws
    assert space["n_estimators"].support() == (fit.MIN_TREES, fit.MAX_TREES)
    deepest = space["max_depth"].support()[1]
    assert deepest == fit.MAX_DEPTH
    # the largest proposal still gets the complete-tree layout, not the slower pointer walk
    assert fit.MAX_TREES * 2 ** (deepest + 1) <= model.MAX_LAYOUT_SLOTS
    drawn = space["n_estimators"].rvs(size=200, random_state=0)
    assert drawn.min() >= fit.MIN_TREES and drawn.max() <= fit.MAX_TREES


@pytest.mark.slow  # a real training / a full data scan: left out by --fast
def test_tiny_end_to_end_run(tmp_path):
    out, model_path = tmp_path / "run", tmp_path / "tiny.joblib"
    (out / "report").mkdir(parents=True)
    stale = out / "report" / "failure_camvid_9999.jpg"  # an earlier run's gallery
    stale.write_bytes(b"old")
    stale_missed = out / "report" / "missed_camvid_9999.jpg"
    stale_missed.write_bytes(b"old")
    run = subprocess.run([console_script("sky-filter-train"), "run", str(SAMPLES), "--out",
                          str(out), "--model-out", str(model_path), "--n-iter", "2", "--jobs",
                          "1", "--n-features", "800", "--quiet", "--name", "tiny", "--loso",
                          "--compare-features", "colour", "--label-convention", "tree",
                          "--loso-seeds", "2"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    assert "grouped validation: mean per-source balanced accuracy" in run.stdout
    report = (out / "report" / "report.md").read_text()
    assert "Grouped validation" in report and (out / "report" / "curves.png").exists()
    # leave-one-source-out: every source scored by a model fitted without it
    assert "## A camera it has never seen: leave-one-source-out" in report
    assert (out / "report" / "tradeoff_loso.png").exists()
    assert list((out / "report").glob("failure_*.jpg")) and not stale.exists()
    assert list((out / "report").glob("missed_*.jpg")) and not stale_missed.exists()
    summary = json.loads((out / "report" / "report.json").read_text())
    assert set(summary["unseen_camera"]["loso"]) == {"camvid", "fisheye_gnss_sky",
                                                     "wsiseg_allsky"}
    # the seed spread reuses the first run and adds one with seed 1
    spread = summary["unseen_camera"]["seed_spread"]
    assert spread["seeds"] == [0, 1] and len(spread["loso_mean"]) == 2
    assert spread["loso_mean"][0] == pytest.approx(summary["unseen_camera"]["loso_mean"])
    assert spread["per_source"]["camvid"]["balanced_accuracy"][0] == pytest.approx(
        summary["unseen_camera"]["loso"]["camvid"]["all"]["balanced_accuracy"])
    assert "### How far these figures move with the random seed (2 seeds: 0, 1)" in report
    assert "### How few frames decide a source's figure" in report
    compared = {(r["features"], r["n_features"], r["model"]): r
                for r in summary["unseen_camera"]["comparison"]}
    colour = compared[("colour", 36, "rf")]  # the compared set, grouped and left out
    assert 0 <= colour["grouped_min"] <= colour["grouped_mean"] <= 1
    assert 0 <= colour["loso_min"] <= colour["loso_mean"] <= 1
    for row in summary["unseen_camera"]["comparison"]:  # every compared set over both seeds
        assert len(row["loso_mean_over_seeds"]) == 2
        assert row["loso_mean_over_seeds"][0] == pytest.approx(row["loso_mean"])
    assert "over the seeds: mean of the means | range | lowest source |" in report
    assert set(summary["unseen_camera"]["worst_frames_share"]) == set(
        summary["unseen_camera"]["loso"])
    f = SkyFilter.load(model_path)
    assert f.settings.orb.n_features == 2000  # the node's own default unless told otherwise
    f = f.reconfigure(orb=OrbSettings(n_features=800))
    store = samples.load_store(out)
    columns = f._columns
    for i, image_id in enumerate(store.image_ids):
        if not image_id.startswith("fisheye_gnss_sky"):
            continue  # no void masks: every keypoint is in the store
        rows = store.image == i
        trained = f.model.ensemble.predict_proba(store.x[rows][:, columns])
        image = cv2.imread(store.image_paths[i])
        np.testing.assert_array_equal(f.process(image).sky_probability, trained)
    meta = f.model.metadata
    assert meta["training_data"]["images"] == 8 and meta["feature_schema"]
    assert meta["training_data"]["label_convention"] == "tree"  # the store's, recorded
    assert meta["feature_names"] == list(fit.DEFAULT_FEATURES)
    card = subprocess.run([console_script("sky-filter-train"), "card", str(out / "report" /
                                                                          "report.json"),
                           "--model", str(model_path), "--out", str(tmp_path / "card.md")],
                          capture_output=True, text=True, timeout=60)
    assert card.returncode == 0, card.stderr
    text = (tmp_path / "card.md").read_text()
    assert f"SHA-256 `{f.model.sha256}`" in text and "**Unseen cameras**" in text
    assert "Label convention: **tree**" in text
    assert "smooth bright regions" in text and "(8 px, 24 px boxes)" in text
    held = meta["validation"]["leave_one_source_out"]["per_source"]
    assert held["camvid"]["balanced_accuracy"] == pytest.approx(
        summary["unseen_camera"]["loso"]["camvid"]["all"]["balanced_accuracy"])
    other = type(f.model)(f.model.ensemble, {**meta, "feature_schema": "other"}, f.model.sha256)
    with pytest.raises(IncompatibleModel):
        SkyFilter(other, f.settings)


@pytest.mark.slow  # a real training / a full data scan: left out by --fast
def test_tiny_mask_run_adds_a_mask_forest_and_keeps_the_keypoint_model(tmp_path):
    from sky_filter_ros.filter import model
    from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH
    from sky_filter_training import mask

    out, report_dir = tmp_path / "with_mask.joblib", tmp_path / "mask_report"
    run = subprocess.run([console_script("sky-filter-train"), "mask", str(SAMPLES),
                          "--model-in", str(DEFAULT_MODEL_PATH), "--model-out", str(out),
                          "--report-dir", str(report_dir), "--n-iter", "2", "--jobs", "1",
                          "--dilate", "4", "--quiet"], capture_output=True, text=True,
                         timeout=600)
    assert run.returncode == 0, run.stderr
    summary = json.loads((report_dir / "mask_report.json").read_text())
    variants = {"0", "4", *(mask.threshold_key(t) for t in mask.THRESHOLDS)}
    assert set(summary["grouped"]) == set(summary["leave_one_source_out"]) == variants
    # the no-harm mask threshold: found on the left-out sources and written into the file
    assert summary["no_harm_threshold"] in mask.THRESHOLDS
    held = summary["leave_one_source_out"]["0"]
    assert set(held) == {"camvid", "fisheye_gnss_sky", "wsiseg_allsky", "pooled"}
    assert held["pooled"]["frames"] == 8  # every sample judged once, by a forest without it
    for row in held.values():
        assert 0.0 <= row["sky_iou"] <= 1.0 and 0.0 <= row["sky_share_outside_band"] <= 1.0
    assert "## Each source left out of training" in (report_dir / "mask_report.md").read_text()
    assert (report_dir / "mask_worst_frames.jpg").exists()
    written, shipped = model.load(out), model.load(DEFAULT_MODEL_PATH)
    np.testing.assert_array_equal(written.ensemble.threshold, shipped.ensemble.threshold)
    assert written.metadata["feature_names"] == shipped.metadata["feature_names"]
    assert written.mask is not None and written.mask.n_trees <= 6
    assert summary["model"]["sha256"] == written.sha256
    f = SkyFilter.load(out)
    assert written.mask_operating_threshold == summary["no_harm_threshold"]
    assert f.settings.mask.threshold == summary["no_harm_threshold"]
    image, _, _ = load_sample(sample_rows()[0])
    assert f.has_mask and f.process(image, with_mask=True).usable.shape == image.shape[:2]
    # with exposure copies: more training cells, the same frames judged, recorded in the file
    augmented_dir = tmp_path / "augmented_report"
    run = subprocess.run([console_script("sky-filter-train"), "mask", str(SAMPLES),
                          "--model-in", str(DEFAULT_MODEL_PATH), "--model-out",
                          str(tmp_path / "augmented.joblib"), "--report-dir",
                          str(augmented_dir), "--n-iter", "2", "--jobs", "1", "--no-loso",
                          "--augment", "random-exposure", "--quiet"],
                         capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    augmented = json.loads((augmented_dir / "mask_report.json").read_text())
    assert augmented["augment"] == "random-exposure"
    assert augmented["training_cells"] > summary["training_cells"]
    assert augmented["grouped"]["0"]["pooled"]["frames"] == \
        summary["grouped"]["0"]["pooled"]["frames"]
    assert model.load(tmp_path / "augmented.joblib").mask_metadata["augment"] == \
        "random-exposure"


def test_an_exposure_copy_scales_light_and_clips_as_a_camera_does():
    """exposure:GAIN multiplies the light in linear terms and clips at 255; gain 1 is the
    frame itself, and random-exposure gives each image its own gain, the same every run."""
    from sky_filter_training.evaluation.degrade import RANDOM_GAIN, Degradation

    levels = np.arange(256, dtype=np.uint8).reshape(16, 16)
    image = cv2.merge([levels, levels, levels])
    np.testing.assert_array_equal(Degradation.parse("exposure:1").apply(image, "a"), image)
    bright = Degradation.parse("exposure:3").apply(image, "a")[:, :, 0].ravel().astype(int)
    dark = Degradation.parse("exposure:0.5").apply(image, "a")[:, :, 0].ravel().astype(int)
    assert (np.diff(bright) >= 0).all() and (np.diff(dark) >= 0).all()  # order kept
    assert bright[0] == 0 and dark[255] < 255  # black stays black; darker unclips white
    # three times the light: grey 155 ((155/255)^2.2 * 3 = 1.01) and above clip
    assert (bright[155:] == 255).all() and bright[150] < 255
    assert abs(dark[128] - round(255 * (0.5 * (128 / 255) ** 2.2) ** (1 / 2.2))) <= 1
    d = Degradation.parse("random-exposure")
    assert d.spec == "random-exposure" and Degradation.parse("exposure:2").spec == "exposure:2"
    copies = {d.apply(image, f"img/{i}").tobytes() for i in range(6)}
    assert len(copies) == 6
    np.testing.assert_array_equal(d.apply(image, "img/1"), d.apply(image, "img/1"))
    assert RANDOM_GAIN[0] < 1 < RANDOM_GAIN[1]
    for bad in ("exposure", "exposure:0", "exposure:17", "random-exposure:2"):
        with pytest.raises(SettingsError, match="exposure:GAIN"):
            Degradation.parse(bad)


def test_a_colour_copy_renders_the_frame_as_another_camera_would():
    """random-colour: each image its own white balance and saturation, the same every run;
    grey pixels stay grey under saturation alone, a red gain warms them, grey frames pass."""
    from sky_filter_training.evaluation.degrade import Degradation, colour

    levels = np.arange(256, dtype=np.uint8).reshape(16, 16)
    grey = cv2.merge([levels, levels, levels])
    np.testing.assert_array_equal(colour(grey, 1.0, 1.0, 1.0), grey)
    np.testing.assert_array_equal(colour(grey, 1.0, 1.0, 1.4), grey)  # no colour to scale
    warm = colour(grey, 1.2, 1.0, 1.0).astype(int)
    assert (warm[..., 2] >= warm[..., 1]).all() and (warm[..., 2] > warm[..., 1]).sum() > 100
    np.testing.assert_array_equal(warm[..., 0], warm[..., 1])  # blue and green untouched
    sky = np.full((4, 4, 3), (200, 150, 100), np.uint8)  # BGR: a blue sky
    paler, bluer = colour(sky, 1.0, 1.0, 0.7), colour(sky, 1.0, 1.0, 1.4)
    assert int(paler[0, 0, 0]) - int(paler[0, 0, 2]) < 100 < int(bluer[0, 0, 0]) - int(
        bluer[0, 0, 2])
    np.testing.assert_array_equal(colour(levels, 1.3, 0.8, 1.4), levels)
    d = Degradation.parse("random-colour")
    assert d.spec == "random-colour"
    photo = cv2.merge([levels, levels[::-1], levels.T])
    copies = {d.apply(photo, f"img/{i}").tobytes() for i in range(6)}
    assert len(copies) == 6
    np.testing.assert_array_equal(d.apply(photo, "img/1"), d.apply(photo, "img/1"))
    with pytest.raises(SettingsError, match="random-colour"):
        Degradation.parse("random-colour:2")


def test_mask_cells_of_augmented_copies_are_kept_apart_from_the_originals():
    """--augment adds a degraded copy of every image as training cells, flagged, on the
    original's field of view; only originals are judged (mask.run filters on the flag)."""
    from sky_filter_training import mask
    from sky_filter_training.evaluation.degrade import Degradation

    items = datasets.open_all([SAMPLES]).items[:3]
    plain = mask.extract(items, progress=False)
    frames = mask.extract(items, progress=False, augment=Degradation.parse("exposure:3"))
    assert [f.copy for f in frames] == [False, True] * len(items)
    for i, original in enumerate(plain):
        again, copy = frames[2 * i], frames[2 * i + 1]
        np.testing.assert_array_equal(again.x, original.x)
        np.testing.assert_array_equal(copy.keep, original.keep)  # the same cells
        np.testing.assert_array_equal(copy.sky_fraction, original.sky_fraction)
        assert copy.item is original.item and not np.array_equal(copy.x, original.x)


@pytest.mark.slow  # a real training / a full data scan: left out by --fast
@pytest.mark.parametrize("path", [None, BLUR_MODEL_PATH], ids=["default", "blur"])
def test_shipped_model_reproduces_its_recorded_validation(shared_data, path):
    """The headline figure of a shipped colour model, recomputed through the node's pipeline."""
    f = SkyFilter.load(path)
    meta = f.model.metadata
    groups = set(meta["validation"]["groups"])
    items = [i for i in datasets.open_any(shared_data).items
             if f"{i.source}/{i.group}" in groups]
    label, prob, source = [], [], []
    assert "label_convention" in meta["training_data"]  # recorded, not the default
    for item in items:
        image, sky, void = item.load()
        sky = as_learnt(sky, f.model)  # the masks as the model learnt them
        r = f.process(image, detect_fov(image))  # per image, as training detects it
        lab = label_keypoints(r.points, sky, void)
        label.append(lab.is_sky[lab.keep])
        prob.append(r.sky_probability[lab.keep])
        source += [item.source] * int(lab.keep.sum())
    b = scoring.breakdown(np.concatenate(label), np.concatenate(prob), np.array(source),
                          np.full(len(source), 99.0), 0.5)["all"]
    assert b.mean_per_source_balanced_accuracy == pytest.approx(
        meta["validation"]["mean_per_source_balanced_accuracy"], abs=1e-9)
    assert b.mean_per_source_balanced_accuracy >= 0.88
    assert b.min_per_source_balanced_accuracy >= 0.75


def test_worst_frames_share_counts_each_kind_of_error_per_frame():
    from sky_filter_training.loso import HeldOut, worst_frames_share

    # frame 0: 3 sky kept; frame 1: 1 non-sky removed, 1 sky kept; frame 2: 2 non-sky removed;
    # frame 3: right everywhere
    label = np.array([1, 1, 1, 0, 1, 0, 0, 0, 1], bool)
    image = np.array([0, 0, 0, 1, 1, 2, 2, 3, 3], np.int32)
    p = np.array([0.1, 0.2, 0.3, 0.9, 0.4, 0.8, 0.7, 0.1, 0.9], np.float32)
    n = len(label)
    store = samples.Samples(np.zeros((n, 1), np.float32), label, np.zeros(n, np.float32),
                            np.full(n, 9.0, np.float32), image, ["a", "b", "c", "d"],
                            ["s"] * 4, ["s/g"] * 4, [""] * 4)
    held = HeldOut("s", 0.5, np.arange(n), p, {})
    share = worst_frames_share(store, [held], frames=1)["s"]
    assert share == {"frames": 4.0, "non_sky_removed": 2 / 3, "sky_kept": 3 / 4}
    everything = worst_frames_share(store, [held], frames=2)["s"]
    assert everything["non_sky_removed"] == 1.0 and everything["sky_kept"] == 1.0


def test_no_harm_threshold_keeps_95_percent_of_non_sky_on_the_worst_source():
    """Source a's non-sky probabilities are 0.00..0.99 (one each): it keeps 95% of them from
    0.95 on; source b keeps all from 0.5 on. The rule takes the lowest threshold at which both
    keep 95%: 0.95; when no threshold does, the highest of the worst source's best."""
    a_non_sky = np.round(np.arange(100) / 100.0, 2)
    label = np.array([False] * 100 + [True] * 5 + [False] * 10 + [True] * 5)
    p = np.concatenate([a_non_sky, [0.99] * 5, [0.1] * 10, [0.9] * 5])
    source = np.array(["a"] * 105 + ["b"] * 15)
    t = scoring.no_harm_threshold(label, p, source)
    assert t == 0.95
    assert scoring.scores(label[:105], p[:105], t).non_sky_kept == pytest.approx(0.95)
    assert scoring.scores(label[:105], p[:105], 0.94).non_sky_kept < 0.95
    # a source whose non-sky keypoints are all certain sky: no threshold keeps 95%
    hopeless = scoring.no_harm_threshold(np.zeros(10, bool), np.ones(10), np.array(["c"] * 10))
    assert hopeless == scoring.THRESHOLD_CEILING  # all keep none: the least harm, the highest


@pytest.mark.slow  # a real fit, with its out-of-fold calls
def test_the_trained_threshold_keeps_98_percent_out_of_fold_on_every_source(tree_sample_store):
    """Training asks its out-of-fold calls for a margin over the 95% an unseen camera should
    keep (NO_HARM_OUT_OF_FOLD_KEPT): the threshold written is the lowest at which every
    source keeps 98% of its non-sky keypoints out of fold, above the 95% rule's."""
    store = samples.load_store(tree_sample_store)
    rows = np.arange(len(store.label))
    columns = model.load(DEFAULT_MODEL_PATH).feature_names
    result = fit.search_and_fit(store, rows, column_indices(columns),
                                forest=fit.Forest(8, 5, 5), verbose=False, folds_by="sources")
    assert scoring.NO_HARM_OUT_OF_FOLD_KEPT == 0.98
    t, judged, oof = result.operating_threshold, result.threshold_rows, result.oof_probability
    label, source = store.label[judged], store.source[judged]

    def worst(threshold: float) -> float:
        return min(scoring.non_sky_kept_curve(label[source == s], oof[source == s],
                                              np.array([threshold]))[0]
                   for s in np.unique(source))

    assert worst(t) >= 0.98 or t == scoring.THRESHOLD_CEILING
    assert t == scoring.THRESHOLD_FLOOR or worst(round(t - 0.01, 2)) < 0.98
    assert scoring.no_harm_threshold(label, oof, source, kept=0.95) <= t


def test_the_mask_judged_in_training_is_the_mask_the_node_makes():
    """sky-filter evaluate --dense-mask (the pipeline, as the node runs it) and the training
    judge (dense_mask's functions, as training calls them) give the same counts on every
    sample: one definition of the mask."""
    from sky_filter_ros.filter import features, model
    from sky_filter_ros.filter.dense_mask import MaskSettings
    from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH
    from sky_filter_training import mask
    from sky_filter_training.evaluation import evaluate, mask_scoring

    items = datasets.manifest(SAMPLES / "manifest.tsv").items
    shipped = model.load(DEFAULT_MODEL_PATH)
    judge = mask.KeypointJudge(shipped.ensemble, features.column_indices(shipped.feature_names),
                               shipped.operating_threshold)
    frames = [mask.Frame(i, None, None, None) for i in items]
    # at the model's own mask threshold and without votes, as the node runs by default
    settings = MaskSettings(threshold=shipped.mask_operating_threshold)
    counts = mask.judge(frames, shipped.mask, OrbSettings(), (0,), settings, judge)[0]
    assert evaluate.evaluate_masks(SkyFilter.load(), items) == mask_scoring.summarise(counts)


def test_features_option_takes_a_named_set_or_names():
    assert fit.feature_names("") == list(fit.DEFAULT_FEATURES)
    assert fit.feature_names("colour+density") == list(fit.COLOUR_FEATURES) + [
        "kp_density_24", "kp_density_96"]
    assert fit.feature_names("centre_b, kp_size") == ["centre_b", "kp_size"]
    assert len(fit.DEFAULT_FEATURES) == 53 and "radius_norm" not in fit.DEFAULT_FEATURES
    cheaper = fit.feature_names("without-small-patch")
    assert len(cheaper) == 41 and cheaper == [n for n in fit.DEFAULT_FEATURES
                                               if not n.startswith("small_")]
    pixel = fit.feature_names("keypoint-pixel")
    assert pixel == ["centre_b", "centre_g", "centre_r", "centre_h", "centre_s", "centre_v",
                     "centre_blue_minus_red", "kp_size", "kp_response", "kp_octave"]
    assert fit.feature_names("keypoint-pixel+sharpness") == pixel + [
        "sharp_grad_mean_7", "sharp_grad_max_7", "sharp_lap_mean_3"]
    assert sorted(fit.feature_names("no-quarter")) == sorted(
        pixel + ["sharp_grad_mean_7", "sharp_grad_max_7", "sharp_lap_mean_3", "kp_density_24",
                 "kp_density_96", *(n for n in fit.DEFAULT_FEATURES if n.startswith("small_"))])


@pytest.mark.parametrize("command", [["card", "report.json"], ["mask", "data"]])
def test_the_model_read_by_default_is_the_shipped_one_from_any_folder(command, tmp_path,
                                                                      monkeypatch):
    """A path relative to the repository's root failed from any other folder ('cannot read
    model file sky_filter_ros/models/...') and after colcon install."""
    from sky_filter_ros.filter.pipeline import DEFAULT_MODEL_PATH
    from sky_filter_training.cli import build_parser

    monkeypatch.chdir(tmp_path)
    args = build_parser().parse_args(command)
    model = getattr(args, "model", None) or args.model_in
    assert Path(model) == DEFAULT_MODEL_PATH and Path(model).is_file()


def test_the_mask_panel_draws_sky_orange_as_the_captions_say(tmp_path):
    """OpenCV draws (B, G, R): the panel's sky was (255, 160, 60), a light blue beside keypoints
    drawn sky blue, under captions that said orange."""
    from sky_filter_training import report

    (tmp_path / "images").mkdir()
    (tmp_path / "sky_masks").mkdir()
    image = np.full((20, 30, 3), 90, np.uint8)
    mask = np.zeros((20, 30), np.uint8)
    mask[:8] = 255
    cv2.imwrite(str(tmp_path / "images" / "a.png"), image)
    cv2.imwrite(str(tmp_path / "sky_masks" / "a.png"), mask)
    panel = report._mask_panel(image, str(tmp_path / "images" / "a.png"))
    blue, green, red = (int(c) for c in panel[0, 0])
    assert red > green > blue and red == 255  # orange
    np.testing.assert_array_equal(panel[10:], image[10:] // 3)
